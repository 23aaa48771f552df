"""Task Jacobians with respect to zeta and their time derivatives, by CasADi AD only.

For a task x = f(q) (paper eq. (4)) and the velocity map q_dot = Q(q) zeta of
:class:`tasks.kinematics.SymbolicKinematics`:

* ``J(q) = (df/dq)(q) Q(q)``, so ``x_dot = J zeta`` (paper eq. (5), J_i = J'_i T_Theta),
  shape (m, nv); columns follow Pinocchio's v (LOCAL twist of a free-flyer root first).
* ``Jdot(q, zeta) = d/dt J(q(t)) = sum_k (dJ/dq_k) q_dot_k`` with ``q_dot = Q(q) zeta``:
  the forward directional derivative (``casadi.jtimes``) of vec(J) along q_dot, shape (m, nv).
* ``Jdot_v = Jdot zeta`` (m,), the drift term of x_ddot = J zeta_dot + Jdot zeta (eq. (6)).

Only the tangential part of the derivative along the configuration manifold is used (q_dot
is tangent to the unit quaternion sphere / unit circle), so the result does not depend on
how the formulas extend off the manifold.
"""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca

from tasks.kinematics import SymbolicKinematics

__all__ = ["TaskDerivatives", "task_derivatives"]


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
