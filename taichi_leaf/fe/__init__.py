"""The finite-element engine: mesh, hex8 element, loads, contact and friction, mass scaling, the explicit solver
and its State, surface stress. Knows nothing of leaf springs, vehicles or measurements."""
