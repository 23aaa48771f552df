"""Eelume vehicle-manipulator model: Pinocchio rigid-body dynamics, hydrodynamics, simulator."""
