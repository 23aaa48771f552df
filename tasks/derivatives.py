"""Task Jacobians with respect to zeta and their time derivatives, by CasADi AD only.

For a task x = f(q) (paper eq. (4)) and the velocity map q_dot = Q(q) zeta of
:class:`tasks.kinematics.SymbolicKinematics`:

* ``J(q) = (df/dq)(q) Q(q)``, so ``x_dot = J zeta`` (paper eq. (5), J_i = J'_i T_Theta),
  shape (m, nv); columns follow Pinocchio's v (LOCAL twist of a free-flyer root first).
* ``Jdot(q, zeta) = d/dt J(q(t)) = sum_k (dJ/dq_k) q_dot_k`` with ``q_dot = Q(q) zeta``:
  the forward directional derivative (``casadi.jtimes``) of vec(J) along q_dot, shape (m, nv).
* ``Jdot_v = Jdot zeta`` (m,), the drift term of x_ddot = J zeta_dot + Jdot zeta (eq. (6)).

A task of a frame's world placement, x = phi(R, p), may take J and Jdot from the frame's
Jacobians instead (:func:`placement_derivatives`): J = Phi J_frame and Jdot = Phidot J_frame +
Phi Jdot_frame, with Phi = d phi((I + [dtheta]x) R, p + dp) / d(dp, dtheta) at 0 (m x 6) by AD
of phi alone, Phidot its rate along (Rdot, pdot) = ([w]x R, v), (v, w) = J_frame zeta, and
J_frame, Jdot_frame the LOCAL_WORLD_ALIGNED frame Jacobian and its rate
(:meth:`~tasks.kinematics.SymbolicKinematics.frame_jacobians`, from the same columns as the
dynamics, so a controller's generated code holds one kinematics pass).

Only the tangential part of the derivative along the configuration manifold is used (q_dot
is tangent to the unit quaternion sphere / unit circle), so the result does not depend on
how the formulas extend off the manifold.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import casadi as ca

from eelume.symbolic_linalg import skew
from tasks.kinematics import Placement, SymbolicKinematics

__all__ = ["TaskDerivatives", "placement_derivatives", "task_derivatives"]


class TaskDerivatives(NamedTuple):
    """x (m x 1), J (m x nv), Jdot (m x nv) and Jdot_v (m x 1) as SX of (kin.q, kin.v)."""

    x: ca.SX
    J: ca.SX
    Jdot: ca.SX
    Jdot_v: ca.SX


def task_derivatives(kin: SymbolicKinematics, x: ca.SX) -> TaskDerivatives:
    """Differentiate the task expression ``x(q)`` (m x 1) as described in the module docstring."""
    m = x.shape[0]
    J = ca.mtimes(ca.jacobian(x, kin.q), kin.Q)
    q_dot = ca.mtimes(kin.Q, kin.v)
    Jdot = ca.reshape(ca.jtimes(ca.vec(J), kin.q, q_dot), m, kin.nv)
    Jdot_v = ca.mtimes(Jdot, kin.v)
    return TaskDerivatives(x, J, Jdot, Jdot_v)


def placement_derivatives(
    kin: SymbolicKinematics,
    P: Placement,
    frame_jacobians: tuple[ca.SX, ca.SX],
    phi: Callable[[Placement], ca.SX],
    x: ca.SX,
) -> TaskDerivatives:
    """x = ``phi(P)`` (m x 1, given as ``x``) of the world placement P of a frame whose
    (J_frame, Jdot_frame) are ``frame_jacobians`` (LOCAL_WORLD_ALIGNED, 6 x nv), differentiated
    by the chain rule of the module docstring (AD of ``phi`` on a symbolic placement only)."""
    Rs, ps = ca.SX.sym("R", 3, 3), ca.SX.sym("p", 3)
    d, tw = ca.SX.sym("d", 6), ca.SX.sym("w", 6)  # (dp, dtheta) and the twist (v, w)
    moved = Placement(ca.mtimes(ca.SX.eye(3) + skew(d[3:6]), Rs), ps + d[0:3])
    Phi = ca.substitute(ca.jacobian(phi(moved), d), d, ca.SX.zeros(6, 1))
    m = Phi.shape[0]
    rate = ca.vertcat(ca.vec(ca.mtimes(skew(tw[3:6]), Rs)), tw[0:3])
    Phid = ca.reshape(ca.jtimes(ca.vec(Phi), ca.vertcat(ca.vec(Rs), ps), rate), m, 6)
    Jf, Jdf = frame_jacobians
    Phi, Phid = ca.substitute([Phi, Phid], [Rs, ps, tw], [P.R, P.p, ca.mtimes(Jf, kin.v)])
    J = ca.mtimes(Phi, Jf)
    Jdot = ca.mtimes(Phid, Jf) + ca.mtimes(Phi, Jdf)
    return TaskDerivatives(x, J, Jdot, ca.mtimes(Jdot, kin.v))
