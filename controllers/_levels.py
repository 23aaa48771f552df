"""The level loop of (19)-(20), written once for every projector chain and both evaluators.

A *chain* (the literal :class:`~controllers.projectors.ProjectorChain`, the reorganised chain of
:mod:`controllers._compiled`, the structured chains of :mod:`controllers._chain` and
:mod:`controllers._compiled_chain`) computes, per level i, the quantities of Section III as a
:class:`Level`; :func:`level_loop` turns them into tau, from the top level down:

    x~dot_i = J_i zeta - xdot_{i,d}
    gamma_i = gamma_i(a, b)                          (23)-(24), :func:`top_down`, the feedforward
    F_i     = law(Mbar_i, h_i, x~_i, x~dot_i, xdot_{i,d}, xddot_{i,d}, gamma_i)   (26)/(28)/(33)
    tau_i   = Jbar_i^T (F_i - [i not in C] f^_ext,i + coupling_i)                  (19)-(20)
    tau     = g + sum_i tau_i

with (a, b) = (xdot^aug_{i-1,d}, xddot^aug_{i-1,d}) for ``feedforward="desired"``, the ACTUAL
higher-level motion of Remark 4 (b) for ``"actual"`` (:class:`controllers.force_feedback.
Remark4Terms`), none for ``"off"``; f^_ext,i = (Jbar^-1)_i^T tau^_ext of Remark 4 (a) (25) when a
measured tau^_ext is given. The same code runs on NumPy arrays (the ``"numpy"`` backend, and the
compiled backend's ``whole_step=False``) and is traced on CasADi SX (the compiled backend): the
operations are those of :mod:`eelume.ops` and ``@``, so a chain may hand Mbar_i, h_i, B_i,
Bdot_i as matrices or as :class:`Operator` objects known by their products only.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.force_feedback import Remark4Terms
from controllers.laws import LevelTerms
from eelume.errors import ControllerError
from eelume.ops import ArrayOps

__all__ = [
    "FEEDFORWARDS",
    "Level",
    "LevelLoop",
    "Operator",
    "level_loop",
    "plain_law",
    "solver",
    "top_down",
]

#: The ``feedforward`` options of the controller (docs/control.md, controllers.controller).
FEEDFORWARDS: tuple[str, ...] = ("desired", "off", "actual")

#: (F_i, s_i, V_i) of level k from its :class:`~controllers.laws.LevelTerms` (the law's
#: ``force``, ``sliding_variable`` and ``lyapunov``, with the evaluator's checks).
LawTerms = Callable[[int, LevelTerms], tuple[Any, Any, Any]]


class Operator:
    """A square matrix known by its products only: ``op @ u`` is ``apply(u)`` (what the level
    loop, the laws and Remark 4 use of Mbar_i, h_i, B_i, Mbar_i^-1)."""

    __slots__ = ("_apply", "name", "shape")

    def __init__(self, apply: Callable[[Any], Any], shape: tuple[int, int], name: str) -> None:
        self._apply, self.shape, self.name = apply, shape, name

    def __matmul__(self, u: Any) -> Any:
        return self._apply(u)

    def __array__(self, dtype: Any = None, copy: bool | None = None) -> np.ndarray:
        """The matrix itself, ``op @ I``, for an operator that also applies to NumPy matrices."""
        return np.asarray(self._apply(np.eye(self.shape[1])), dtype=dtype)

    def __repr__(self) -> str:
        return f"<Operator {self.name} {self.shape}>"


@dataclass
class Level:
    """What the level loop needs of level i = k + 1 (list index k), from a chain.

    ``Mbar`` Mbar_i (16) and ``h`` mu_ii + delta_ii (17) (m_i x m_i); ``B`` B_i and ``Bdot``
    its rate (13) (m_i x p_i, p_i = m_1 + .. + m_{i-1}; unused at the top level); ``xdot`` the
    task velocity J_i zeta (8) and ``v`` the decoupled velocity Jbar_i zeta (13) (m_i);
    ``coupling`` sum_{j != i} (mu_ij + delta_ij) v_j of (20) (m_i); ``JbarT(w)`` Jbar_i^T w
    (n); ``Jbar_inv_T(tau)`` (Jbar^-1)_i^T tau, the level's part of Jbar^-T tau (25) (m_i);
    ``Mbar_inv()`` Mbar_i^-1 as a matrix or :class:`Operator` (Remark 4 (b) only: the
    predicted acceleration of level i, which only the levels below read, so the last level may
    have None). Matrices are NumPy arrays or CasADi SX, or :class:`Operator` objects."""

    Mbar: Any
    h: Any
    B: Any
    Bdot: Any
    xdot: Any
    v: Any
    coupling: Any
    JbarT: Callable[[Any], Any]
    Jbar_inv_T: Callable[[Any], Any]
    Mbar_inv: Callable[[], Any] | None


def solver(A: Any, name: str) -> Operator:
    """A^-1 of a small square NumPy matrix as an :class:`Operator` (``@ u`` solves A x = u)."""
    return Operator(functools.partial(np.linalg.solve, A), A.shape, name)


def top_down(Mbar: Any, h: Any, B: Any, Bdot: Any, a: Any, b: Any) -> Any:
    """gamma_i(a, b) = Gamma_i a + Psi_i b = -Mbar_i (Bdot_i a + B_i b) - (mu_ii + delta_ii) B_i a
    of (23)-(24) (signs as docs/control.md), for the stacked higher-level velocities a and
    accelerations b (p_i) [task force units]; also the matrices Gamma_i, Psi_i when a, b are
    identity / zero matrices (:class:`~controllers.projectors.ProjectorChain`)."""
    return -(Mbar @ (Bdot @ a + B @ b)) - h @ (B @ a)


@dataclass
class LevelLoop:
    """The result of :func:`level_loop`: ``tau`` (19) and per level (lists, index k) ``F``,
    ``s``, ``V`` (41), ``gamma_d`` (the feedforward gamma_i), ``x_tilde_dot``, ``tau_level``
    (Jbar_i^T (F_i + ...), tau = g + sum_i tau_level_i) and ``f_ext`` (f^_ext,i of Remark 4 (a);
    empty without a measured tau^_ext)."""

    tau: Any
    F: list[Any]
    s: list[Any]
    V: list[Any]
    gamma_d: list[Any]
    x_tilde_dot: list[Any]
    tau_level: list[Any]
    f_ext: list[Any]


def plain_law(law: Any) -> LawTerms:
    """(F_k, s_k, V_k) of ``law`` (a :class:`~controllers.laws.ControlLaw`) as they are: its
    ``force`` (26)/(28)/(33), ``sliding_variable`` (29) and ``lyapunov`` (41)."""

    def terms(k: int, level: LevelTerms) -> tuple[Any, Any, Any]:
        F = law.force(k, level)
        s = law.sliding_variable(k, level.x_tilde, level.x_tilde_dot)
        return F, s, law.lyapunov(k, s, level.Mbar, level.x_tilde)

    return terms


def _higher_motion(
    ops: ArrayOps, k: int, xd_dot: Sequence[Any], xd_ddot: Sequence[Any], r4: Remark4Terms | None
) -> tuple[Any, Any]:
    """(a, b) of gamma_k: the desired higher-level motion, or Remark 4 (b)'s actual one."""
    if r4 is not None and r4.actual:
        return r4.higher_motion()
    return ops.concat(xd_dot[:k]), ops.concat(xd_ddot[:k])


def level_loop(
    ops: ArrayOps,
    levels: Sequence[Level],
    law_terms: LawTerms,
    g: Any,
    x_tilde: Sequence[Any],
    xd_dot: Sequence[Any],
    xd_ddot: Sequence[Any],
    feedforward: str,
    tau_ext: Any = None,
    compliant: Sequence[bool] | None = None,
) -> LevelLoop:
    """tau of (19)-(20) from the chain's ``levels`` (module doc), for NumPy arrays or SX.

    ``law_terms(k, terms)`` gives (F_k, s_k, V_k) of the law; ``g`` the gravity/buoyancy term
    (n); per level ``x_tilde`` (10), ``xd_dot``, ``xd_ddot`` (the references); ``feedforward``
    one of :data:`FEEDFORWARDS`; ``tau_ext`` the measured tau^_ext (Remark 4 (a), None: none)
    and ``compliant`` per level (default all). Vectors are 1-D arrays (NumPy) or columns (SX).
    """
    r = len(levels)
    r4 = (
        Remark4Terms(ops, tau_ext, compliant or (True,) * r, feedforward == "actual")
        if feedforward == "actual" or tau_ext is not None
        else None
    )
    per_level: list[tuple[Any, ...]] = []  # (F, s, V, gamma_d, x_tilde_dot, tau_level) of each
    tau = g
    for k, lv in enumerate(levels):
        xt = x_tilde[k]
        xtd = lv.xdot - xd_dot[k]
        if r4 is not None:
            r4.external(lv.Jbar_inv_T)  # f^_ext,k (25)
        if feedforward != "off" and k > 0:
            a, b = _higher_motion(ops, k, xd_dot, xd_ddot, r4)
            gamma = top_down(lv.Mbar, lv.h, lv.B, lv.Bdot, a, b)
        else:
            gamma = 0 * xt
        terms = LevelTerms(
            Mbar=lv.Mbar,
            h=lv.h,
            x_tilde=xt,
            x_tilde_dot=xtd,
            xd_dot=xd_dot[k],
            xd_ddot=xd_ddot[k],
            gamma_d=gamma,
            ops=ops,
        )
        F, s, V = law_terms(k, terms)
        F_fb = F if r4 is None else r4.feedback(k, F)  # Remark 4 (a)
        tau_level = lv.JbarT(F_fb + lv.coupling)  # (19)
        tau = tau + tau_level
        if r4 is not None and r4.actual and k < r - 1:
            # the predicted acceleration of this level by its loop (22): the levels below read it
            if lv.Mbar_inv is None:
                raise ControllerError(
                    f"level {k + 1}: the projector chain gives no Mbar_{k + 1}^-1, which "
                    "feedforward='actual' needs for every level but the last"
                )
            r4.record(k, lv.Mbar_inv(), lv.h, lv.v, F, lv.B, lv.Bdot, lv.xdot)
        per_level.append((F, s, V, gamma, xtd, tau_level))
    F, s, V, gamma_d, x_tilde_dot, tau_level = (list(c) for c in zip(*per_level, strict=True))
    f_ext = [] if r4 is None or tau_ext is None else r4.f_ext
    return LevelLoop(tau, F, s, V, gamma_d, x_tilde_dot, tau_level, f_ext)
