"""The vehicle-manipulator model of eq. (1): robot loading, hydrodynamic parameters and forces,
actuators, and :class:`VehicleModel` (its terms from Pinocchio + NumPy, or compiled).

``VehicleModel`` and ``Allocator`` each take ``backend="compiled"`` (default: generated C code,
:mod:`eelume.model._compiled` and :mod:`eelume.model._compiled_allocation`) or
``backend="numpy"`` (the readable oracle); see their modules."""

from eelume.model.actuators import Allocation, Allocator
from eelume.model.vehicle import BACKENDS, DynamicsTerms, VehicleModel

__all__ = ["BACKENDS", "Allocation", "Allocator", "DynamicsTerms", "VehicleModel"]
