"""The vehicle-manipulator model of eq. (1): robot loading, hydrodynamic parameters and forces,
actuators, and :class:`VehicleModel` (its terms from Pinocchio + NumPy, or compiled)."""

from eelume.model.actuators import Allocation, Allocator
from eelume.model.vehicle import DynamicsTerms, VehicleModel

__all__ = ["Allocation", "Allocator", "DynamicsTerms", "VehicleModel"]
