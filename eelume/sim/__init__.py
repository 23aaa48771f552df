"""Simulation: the RKMK4 integrator, the closed-loop simulator, results and contact models."""
