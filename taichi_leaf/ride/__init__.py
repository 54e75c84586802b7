"""Ride: ISO 8608 roads, ISO 2631-1 comfort, the plane front-suspension vehicle (linear and coupled to the FE
spring), run budgets, the Table 5 study and its sweeps (paired statistics, stand sweeps, fatigue, sensitivity,
uncertainty). Knows nothing of measurements."""
