"""Whole-model and user tasks: centre of mass and custom CasADi expressions (paper eq. (4)).

* :class:`CenterOfMassTask` x = world centre of mass (3, m), as ``pin.centerOfMass``; its
  Jacobian equals ``pin.jacobianCenterOfMass`` (world frame).
* :class:`CustomTask` x = ``function(kin)``, any SX of the symbolic kinematics
  (:class:`~tasks.kinematics.SymbolicKinematics`: ``kin.q``, ``kin.frame_position(name)``,
  ``kin.frame_rotation(name)``, ``kin.oMi``, ``kin.com``, ...). J, Jdot and Jdot*zeta follow
  by automatic differentiation.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import casadi as ca

from eelume.errors import TaskError
from tasks.base import Task
from tasks.kinematics import SymbolicKinematics

__all__ = ["CenterOfMassTask", "CustomTask"]


class CenterOfMassTask(Task):
    """World position of the centre of mass (3, m); a massless model raises TaskError."""

    def __init__(self, name: str = "com") -> None:
        super().__init__(name, 3, ("m", "m", "m"))

    def expression(self, kin: SymbolicKinematics) -> ca.SX:
        """The world centre of mass (3 x 1, m); TaskError for a massless model."""
        if kin.total_mass <= 0.0:
            raise TaskError(
                f"task {self.name!r}: model {kin.model.name!r} has zero total mass, "
                f"its centre of mass is undefined"
            )
        return kin.com


class CustomTask(Task):
    """A user task: ``function(kin) -> casadi.SX`` of shape (dim, 1) depending on ``kin.q``.

    ``units``: one string per component (default ``"-"``). A wrong shape, an expression that
    does not depend on q, or one with other free symbols raises TaskError when compiled.

    Example (distance from the end-effector to a fixed point, m)::

        CustomTask("ee_distance", lambda kin: ca.norm_2(kin.frame_position("end_effector")
                                                        - ca.DM([1.0, 0.0, 0.0])), 1, "m")
    """

    def __init__(
        self,
        name: str,
        function: Callable[[SymbolicKinematics], ca.SX],
        dim: int,
        units: Sequence[str] | str | None = None,
    ) -> None:
        if not callable(function):
            raise TaskError(
                f"CustomTask {name!r}: function must be callable as function(kin) -> casadi.SX, "
                f"got {type(function).__name__}"
            )
        super().__init__(name, dim, "-" if units is None else units)
        self.function = function

    def expression(self, kin: SymbolicKinematics) -> ca.SX:
        """The user's ``function(kin)`` (checked by the stack)."""
        return self.function(kin)
