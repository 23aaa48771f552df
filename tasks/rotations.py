"""Rotation helpers: symbolic RPY and log3 maps (CasADi) and numeric validation of rotations.

Conventions (as Pinocchio's ``pin.rpy`` and ``pin.log3``):

* roll-pitch-yaw ``(r, p, y)`` (rad) with ``R = Rz(y) Ry(p) Rx(r)``; r, y in (-pi, pi],
  p in [-pi/2, pi/2]. Singular (gimbal lock) at p = +-pi/2.
* log3: ``R = exp([theta u]x)``, returns ``theta u`` (rad) with theta in [0, pi). Singular at
  theta = pi (the axis flips); smooth and exact through theta = 0 (series branch).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from eelume.errors import ShapeError, TaskError
from eelume.ops import is_symbolic, ops_for

__all__ = ["as_rotation", "log3_sx", "rpy_sx", "wrap_angle"]

#: Tolerance on ||R^T R - I||_max and |det R - 1| for a user-given rotation.
ROTATION_TOL = 1e-6


def rpy_sx(R: ca.SX) -> ca.SX:
    """Roll-pitch-yaw angles (3x1, rad) of the rotation expression ``R`` (3x3), away from
    gimbal lock (equal to ``pin.rpy.matrixToRpy`` there)."""
    r = ca.atan2(R[2, 1], R[2, 2])
    p = ca.atan2(-R[2, 0], ca.sqrt(R[2, 1] ** 2 + R[2, 2] ** 2))
    y = ca.atan2(R[1, 0], R[0, 0])
    return ca.vertcat(r, p, y)


# Below this sin^2(theta) the series branch is used: asin(s)/s = 1 + u/6 + 3u^2/40 + 5u^3/112
# (+ O(u^4) < 1e-25 for u < 1e-6).
_LOG3_SMALL = 1e-6


def log3_sx(R: ca.SX) -> ca.SX:
    """Angle-axis vector theta*u (3x1, rad) of the rotation expression ``R`` (3x3).

    ``w = vee(R - R^T)/2 = sin(theta) u`` and ``log3 = theta/sin(theta) w``; theta =
    atan2(|w|, (tr R - 1)/2). For theta -> 0 the factor is the series in u = |w|^2 so the
    value and every derivative stay finite (the other branch is fed a safe argument so that
    AD never multiplies a NaN by zero).
    """
    w = 0.5 * ca.vertcat(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1])
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1)
    u = ca.sumsqr(w)
    small = ca.logic_and(u < _LOG3_SMALL, c > 0)
    u_safe = ca.if_else(small, 1.0, u)
    s_safe = ca.sqrt(u_safe)
    factor_big = ca.atan2(s_safe, c) / s_safe
    factor_small = 1 + u / 6 + 3 * u**2 / 40 + 5 * u**3 / 112
    return ca.if_else(small, factor_small, factor_big) * w


def as_rotation(R: object, what: str, task: str) -> np.ndarray:
    """Validate a numeric rotation matrix (3x3, finite, orthonormal, det +1 within
    :data:`ROTATION_TOL`) and return it, projected onto SO(3) (polar decomposition) if it is
    off by more than 1e-12."""
    try:
        arr = np.asarray(R, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TaskError(f"task {task!r}: {what} must be a 3x3 rotation matrix: {exc}") from exc
    if arr.shape != (3, 3):
        raise ShapeError(f"task {task!r}: {what} must have shape (3, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise TaskError(f"task {task!r}: {what} has non-finite entries")
    ortho = float(np.max(np.abs(arr.T @ arr - np.eye(3))))
    det = float(np.linalg.det(arr))
    if ortho > ROTATION_TOL or abs(det - 1.0) > ROTATION_TOL:
        raise TaskError(
            f"task {task!r}: {what} is not a rotation matrix (need R^T R = I and det R = +1 "
            f"within {ROTATION_TOL:g}; got max|R^T R - I| = {ortho:.3g}, det R = {det:.6g})"
        )
    if ortho <= 1e-12:
        return arr.copy()  # already a rotation to round-off: keep it bit-identical
    U, _, Vt = np.linalg.svd(arr)
    return U @ Vt


def wrap_angle(a: Any) -> Any:
    """Wrap angles (rad) to (-pi, pi]: pi - mod(pi - a, 2 pi), elementwise.

    Written once for both backends: ``a`` is a float array or a CasADi column
    (:mod:`eelume.ops`)."""
    if not is_symbolic(a):
        a = np.asarray(a, dtype=float)
    return np.pi - ops_for(a).mod(np.pi - a, 2 * np.pi)
