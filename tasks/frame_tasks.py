"""Frame tasks: world position and orientation of a Pinocchio frame (paper eq. (4)).

* :class:`FramePositionTask`      x = p_frame(q), world coordinates (m). Its Jacobian is the
  linear part of Pinocchio's frame Jacobian in LOCAL_WORLD_ALIGNED.
* :class:`FrameOrientationRPYTask` x = rpy(R_ref^T R(q)) (rad), R(q) = world <- frame.
  Its Jacobian is E_W(x)^-1 R_ref^T J_ang, with J_ang the angular part of the
  LOCAL_WORLD_ALIGNED (= WORLD) frame Jacobian and E_W = pin.rpy.computeRpyJacobian(x, WORLD).
  With R_ref = the tip orientation of the configuration where x_d = 0 the task
  stays away from wrap-around and gimbal lock (docs/control.md, "Orientation task").
* :class:`FrameOrientationLogTask` x = log3(R_ref^T R(q)) (angle-axis, rad), valid for
  rotation angles below pi.
* :class:`BasePositionTask`, :class:`BaseOrientationTask`: the same on the root joint
  (joint 1, e.g. the free-flyer ``root_joint`` of a vehicle).
"""

from __future__ import annotations

import abc
from typing import Any

import casadi as ca
import numpy as np

from eelume.errors import TaskError
from tasks.base import Task
from tasks.derivatives import TaskDerivatives, placement_derivatives
from tasks.kinematics import Placement, SymbolicKinematics
from tasks.rotations import as_rotation, log3_sx, rpy_sx, wrap_angle

__all__ = [
    "BaseOrientationTask",
    "BasePositionTask",
    "FrameOrientationLogTask",
    "FrameOrientationRPYTask",
    "FramePositionTask",
]


def _check_frame_name(frame: object, kind: str) -> str:
    if not isinstance(frame, str) or not frame:
        raise TaskError(f"{kind}: frame must be a non-empty string (a frame name), got {frame!r}")
    return frame


class _FrameTask(Task):
    """A task x = phi(P) on the world placement P of one frame (resolved by name when
    compiled): subclasses implement :meth:`of_placement` (phi)."""

    def __init__(self, frame: str, name: str | None, dim: int, units: tuple[str, ...]) -> None:
        kind = type(self).__name__
        self.frame = _check_frame_name(frame, kind)
        super().__init__(name if name is not None else f"{frame}_{self._suffix}", dim, units)

    _suffix = "task"

    def _placement(self, kin: SymbolicKinematics) -> Placement:
        return kin.frame_placement(self.frame, task=self.name)

    @abc.abstractmethod
    def of_placement(self, P: Placement) -> ca.SX:
        """phi(P): the task of the frame's world placement P (m_i x 1)."""

    def expression(self, kin: SymbolicKinematics) -> ca.SX:
        """:meth:`of_placement` of the frame's world placement (m_i x 1)."""
        return self.of_placement(self._placement(kin))


class _OrientationMixin:
    """The offset rotation R_ref shared by the orientation tasks."""

    name: str

    def _set_offset(self, R_ref: object | None) -> None:
        self.R_ref = np.eye(3) if R_ref is None else as_rotation(R_ref, "R_ref", self.name)

    def _relative(self, P: Placement) -> ca.SX:
        return ca.mtimes(ca.SX(ca.DM(self.R_ref.T)), P.R)


class FramePositionTask(_FrameTask):
    """World position of the origin of frame ``frame`` (3, m); J = LOCAL_WORLD_ALIGNED linear."""

    _suffix = "position"

    def __init__(self, frame: str, name: str | None = None) -> None:
        super().__init__(frame, name, 3, ("m", "m", "m"))

    def of_placement(self, P: Placement) -> ca.SX:
        """p_frame(q), world coordinates (3 x 1, m)."""
        return P.p


class _FrameOrientationTask(_OrientationMixin, _FrameTask):
    """An orientation of one frame relative to the offset R_ref (3, rad); J and Jdot follow
    from the frame's Jacobians by the chain rule (:func:`tasks.derivatives.
    placement_derivatives`: the AD of phi alone, on a symbolic rotation)."""

    def __init__(self, frame: str, R_ref: object | None = None, name: str | None = None) -> None:
        super().__init__(frame, name, 3, ("rad", "rad", "rad"))
        self._set_offset(R_ref)

    def derivatives(self, kin: SymbolicKinematics) -> TaskDerivatives:
        """x, J = Phi J_frame and Jdot = Phidot J_frame + Phi Jdot_frame from the frame's
        LOCAL_WORLD_ALIGNED Jacobians (:meth:`~tasks.kinematics.SymbolicKinematics.
        frame_jacobians`; :func:`~tasks.derivatives.placement_derivatives`)."""
        return placement_derivatives(
            kin,
            self._placement(kin),
            kin.frame_jacobians(self.frame, task=self.name),
            self.of_placement,
            self.checked_expression(kin),
        )


class FrameOrientationRPYTask(_FrameOrientationTask):
    """Roll-pitch-yaw angles (3, rad) of R_ref^T R(q), R(q) = world <- frame.

    ``R_ref``: the offset rotation the orientation is measured from (world <- offset frame,
    3x3, default identity); a non-rotation
    raises TaskError. :meth:`error` wraps each angle difference to (-pi, pi].
    """

    _suffix = "orientation_rpy"

    def of_placement(self, P: Placement) -> ca.SX:
        """rpy(R_ref^T R(q)) (3 x 1, rad), R(q) = world <- frame."""
        return rpy_sx(self._relative(P))

    def error(self, x: Any, x_d: Any) -> Any:
        """x - x_d with the angles wrapped to (-pi, pi]."""
        return wrap_angle(super().error(x, x_d))


class FrameOrientationLogTask(_FrameOrientationTask):
    """Angle-axis vector log3(R_ref^T R(q)) (3, rad), R(q) = world <- frame.

    The vector is expressed in the offset frame of R_ref (rotation angle < pi). Error: x - x_d.
    """

    _suffix = "orientation_log"

    def of_placement(self, P: Placement) -> ca.SX:
        """log3(R_ref^T R(q)) (3 x 1, rad), R(q) = world <- frame."""
        return log3_sx(self._relative(P))


def _root_placement(kin: SymbolicKinematics, task: str) -> Placement:
    if kin.model.njoints < 2:
        raise TaskError(f"task {task!r}: model {kin.model.name!r} has no joint (no base)")
    return kin.oMi[1]


class BasePositionTask(Task):
    """World position of the root joint (joint 1, e.g. the vehicle ``root_joint``) (3, m)."""

    def __init__(self, name: str = "base_position") -> None:
        super().__init__(name, 3, ("m", "m", "m"))

    def expression(self, kin: SymbolicKinematics) -> ca.SX:
        """The root joint's world position (3 x 1, m)."""
        return _root_placement(kin, self.name).p


class BaseOrientationTask(_OrientationMixin, Task):
    """Orientation of the root joint relative to ``R_ref`` (3, rad).

    ``representation="rpy"`` (default): rpy(R_ref^T R_base), errors wrapped to (-pi, pi];
    ``"log"``: log3(R_ref^T R_base).
    """

    def __init__(
        self,
        R_ref: object | None = None,
        representation: str = "rpy",
        name: str = "base_orientation",
    ) -> None:
        super().__init__(name, 3, ("rad", "rad", "rad"))
        if representation not in ("rpy", "log"):
            raise TaskError(
                f"task {name!r}: representation must be 'rpy' or 'log', got {representation!r}"
            )
        self.representation = representation
        self._set_offset(R_ref)

    def expression(self, kin: SymbolicKinematics) -> ca.SX:
        """rpy or log3 of R_ref^T R_root(q) (3 x 1, rad)."""
        R = self._relative(_root_placement(kin, self.name))
        return rpy_sx(R) if self.representation == "rpy" else log3_sx(R)

    def error(self, x: Any, x_d: Any) -> Any:
        """x - x_d, the angles wrapped for the rpy representation."""
        e = super().error(x, x_d)
        return wrap_angle(e) if self.representation == "rpy" else e
