"""Diagnosis: candidate missing effects and the workflow that finds, calibrates and checks them against
measured data. Calls the forward runs only."""
