"""The ``"compiled"`` backend of :class:`~controllers.controller.TaskPriorityController`.

The WHOLE step -- the controller model's M, C, D_L, g (``model.symbolic()``, CasADi SX built
from the Pinocchio model), the task stack's x, J, Jdot (``stack.symbolic``), the references
(traced where their class is ``traceable``), the task errors (``task.error`` traced), the
projector chain, the law (``law.force`` traced), tau -- is ONE CasADi SX function of
(q, zeta, t, x_d, xdot_d, xddot_d) -- and the measured tau^_ext with ``force_feedback``
(Remark 4, :class:`~controllers.force_feedback.Remark4Terms`) -- built into C by
:mod:`eelume.codegen`. Python only writes
the inputs, samples the non-traceable references and reads the outputs.

The extension points are the SAME objects the ``"numpy"`` backend evaluates: the law's
``force``, ``sliding_variable`` and ``lyapunov``, every task's ``error`` and every reference's
``sample`` are called once with CasADi symbols at construction. Whatever cannot be traced raises
:class:`~eelume.errors.BackendError` naming it; what can is checked at construction against
its NumPy evaluation on random inputs (relative 1e-9), so the two backends never silently
differ.

``whole_step=False`` keeps only the model terms and the tasks in the compiled call and runs the
chain below in NumPy on the same equations (for large n, where the generated code of the whole
step is too big to compile).

The projector chain is reorganised so that no n x n projector is formed (the equations of
:mod:`controllers.projectors`, only associativity changes):

* M^-1 once (Cholesky inverse); per level, with A = J^aug_{i-1}:
  J^{M+} = M^-1 A^T L, L = (A M^-1 A^T)^-1 and its derivative (Mdot = C + C^T;
  d/dt (M^-1 A^T) = M^-1 (Adot^T - Mdot M^-1 A^T), one product with M^-1);
* B_i = J_i J^{M+}, Bdot_i = Jdot_i J^{M+} + J_i d/dt J^{M+}                           (13)
* Jbar_i = J_i N_i^T = J_i - B_i A, Jbardot_i = Jdot_i - Bdot_i A - B_i Adot            (12)
* Mbar_i = (Jbar_i M^-1 Jbar_i^T)^-1, Jbar^-1 column block M^-1 Jbar_i^T Mbar_i          (16)
* only what (19)-(20) uses of mu and delta (17), which enter only as their sum (so C + D_L is
  formed once): with y = Jbar^-1 v (= zeta),
  (mu v)_i = Jbar^-1_i^T C y - Mbar_i (Jbardot y)_i, (delta v)_i = Jbar^-1_i^T D_L y,
  mu_ii = Jbar^-1_i^T C Jbar^-1_i - Mbar_i Jbardot_i Jbar^-1_i (Jbar^-T M Jbar^-1 = Mbar),
  so sum_{j != i} (mu_ij + delta_ij) v_j = (mu v + delta v)_i - (mu_ii + delta_ii) v_i;
* gamma_i(a, b) = -Mbar_i (Bdot_i a + B_i b) - (mu_ii + delta_ii) B_i a.              (23)-(24)

:func:`reorganised_chain` computes these per level; the law, the feedforward, Remark 4 and tau
are the controller's one level loop (:func:`controllers._levels.level_loop`), traced
(:func:`chain_step` is the two together).

O(n^2 r) per level plus one O(n^3) inverse, against ~30 dense n x n products of the literal
chain. A stack whose last level is a constant selector S (a :class:`tasks.JointTask`: rows of
the identity, Jdot = 0) takes :func:`selector_chain`, the same equations in the structure of
``projectors="structured"`` (:mod:`controllers._chain`): no n x n inverse (two Cholesky solves
with M on the p columns of the higher levels), the higher levels from their p x p Gram matrix,
and the last level's column block of Jbar^-1 Q = [-A_B^-1 A_J ; I], so Mbar_r = Q^T M Q without
an m x m inverse (the paper's Eelume: 15,000 fewer operations in tau, a quarter).

Assumption 4 (``checks``): ``"fast"`` -- the Cholesky pivots of Jbar_i Jbar_i^T - sigma_lim^2 I
and of Jbar Jbar^T - (|Jbar|_F / cond_lim)^2 I computed inside the compiled call must be
positive (a conservative test); ``"exact"`` -- sigma_min of every Jbar_i and cond(Jbar) by SVD
as the NumPy backend, also logged; ``"off"``. A flagged or non-finite step is redone by the
NumPy backend, which decides exactly and raises / warns with its own message. The call this
controller makes itself returns one flag more (:meth:`CompiledStep._checked`): the state and
the results finite, the fast pivots positive, the unit-norm blocks of q of unit norm; a flagged
call has its state checked in Python (the errors of ``TaskPriorityController.command``) before
the NumPy backend redoes it. The closed loops that fuse this step (``fusion()``) use the step
without the flag and check for themselves.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
import scipy.linalg as sla

from controllers._chain import higher_level_blocks, higher_levels
from controllers._levels import Level, Operator, level_loop, plain_law
from controllers._numpy import NumpyStep
from controllers._step import StepFusion
from controllers.laws import LevelTerms
from controllers.parameters import (
    controller_parameters,
    controller_structure,
    symbolic_parameters,
    traced_law,
)
from controllers.projectors import SingularityWarning
from eelume.codegen import BufferedFunction, memo
from eelume.errors import BackendError
from eelume.library_index import LazyLibrary
from eelume.ops import CASADI, NUMPY, ArrayOps
from eelume.parameters import ParameterLayout, Parameters
from eelume.symbolic_linalg import cholesky_solve, inv_spd, min_pivot, solve_qr

if TYPE_CHECKING:
    from controllers._step import StepOptions
    from controllers.controller import TaskPriorityController

__all__ = [
    "CompiledStep",
    "StepFusion",
    "chain_step",
    "check_extensions",
    "diagnostics_layout",
    "step_layout",
    "trace_reference",
    "traced_references",
]

#: Relative tolerance of the construction-time check traced extension == NumPy evaluation.
TRACE_CHECK_RTOL = 1e-9


# --------------------------------------------------------------------------- linear algebra
def _np_inv_spd(A: np.ndarray) -> np.ndarray:
    """(L L^T)^-1 = L^-T L^-1; LinAlgError if A is not positive definite."""
    Li = np.linalg.inv(np.linalg.cholesky(0.5 * (A + A.T)))
    return Li.T @ Li


def _np_cholesky_solve(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A^-1 B by a Cholesky factorisation of A; LinAlgError if A is not positive definite."""
    return sla.cho_solve(sla.cho_factor(A, lower=True), B)


class _Linalg:
    """What the chain needs beyond :mod:`eelume.ops`, per backend."""

    inv_spd: Callable[[Any], Any]
    cholesky_solve: Callable[[Any, Any], Any]
    solve: Callable[[Any, Any], Any]
    eye: Callable[[int], Any]
    zeros: Callable[[int, int], Any]
    vstack: Callable[[Sequence[Any]], Any]
    hstack: Callable[[Sequence[Any]], Any]

    def __init__(self, ops: ArrayOps) -> None:
        self.ops = ops
        if ops.symbolic:
            self.inv_spd = inv_spd
            self.cholesky_solve = cholesky_solve
            self.solve = solve_qr
            self.vstack = lambda xs: ca.vertcat(*xs)
            self.hstack = lambda xs: ca.horzcat(*xs)
            self.eye = ca.SX.eye
            self.zeros = ca.SX.zeros
        else:
            self.inv_spd = _np_inv_spd
            self.cholesky_solve = _np_cholesky_solve
            self.solve = np.linalg.solve
            self.vstack = np.vstack
            self.hstack = np.hstack
            self.eye = np.eye
            self.zeros = lambda r, c: np.zeros((r, c))


def selector_rows(J: Any, Jd: Any) -> list[int] | None:
    """The indices I_J of the velocity entries J selects when J is a constant selector (distinct
    rows of the identity) with Jdot = 0 -- entry by entry constants of the SX, or the values of
    a NumPy array -- else None."""
    if isinstance(J, ca.SX):
        if not (J.is_constant() and Jd.is_constant()):
            return None
        J, Jd = np.array(ca.DM(J)), np.array(ca.DM(Jd))
    J, Jd = np.asarray(J), np.asarray(Jd)
    if J.ndim != 2 or Jd.any() or not np.all((J == 0.0) | (J == 1.0)):
        return None
    rows = [int(i) for i in np.argmax(J, axis=1)]
    if not np.all(J.sum(axis=1) == 1.0) or len(set(rows)) != len(rows):
        return None
    return rows


@dataclasses.dataclass
class _SelectorLevel:
    """The last level r when J_r = S is a constant selector of the velocity entries I_J (Jdot_r
    = 0) below higher levels A = J^aug_{r-1} (p x n), I_B the p entries S does not select: its
    column block of Jbar^-1 is Q = [-A_B^-1 A_J ; I] (rows I_B ; I_J), since A Q = 0 and
    S Q = I; so (16) Mbar_r = Q^T M Q and (17) mu_rr + delta_rr = Q^T (C + D_L) Q +
    Mbar_r B_r (Adot Q) (Jbardot_r Q = -B_r Adot Q), without M^-1 Jbar_r^T or an m x m
    inverse. The level loop reads mu_rr + delta_rr by its products only (:attr:`h`, an
    :class:`~controllers._levels.Operator`): each is a few matrix-vector products with C + D_L,
    Adot and R instead of the m x m matrix's n x m x m products."""

    iJ: list[int]
    iB: list[int]
    R: Any  # A_B^-1 A_J (p x m)
    Mbar: Any
    CD: Any  # C + D_L
    Ad: Any  # Adot
    B: Any  # B_r
    Jbard_zeta: Any  # Jbardot_r zeta = -Bdot_r A zeta - B_r Adot zeta

    @classmethod
    def make(
        cls,
        la: _Linalg,
        iJ: list[int],
        A: Any,
        Ad: Any,
        M: Any,
        CD: Any,
        B: Any,
        Bd: Any,
        zeta: Any,
    ) -> _SelectorLevel:
        """The level from A, Adot, M, C + D_L, B_r, Bdot_r and zeta."""
        iB = [i for i in range(A.shape[1]) if i not in set(iJ)]
        R = la.solve(A[:, iB], A[:, iJ])
        MQ = M[:, iJ] - M[:, iB] @ R
        Mbar = MQ[iJ, :] - R.T @ MQ[iB, :]
        Mbar = 0.5 * (Mbar + Mbar.T)
        return cls(iJ, iB, R, Mbar, CD, Ad, B, -(Bd @ (A @ zeta)) - B @ (Ad @ zeta))

    @property
    def h(self) -> Operator:
        """mu_rr + delta_rr (17) as an :class:`~controllers._levels.Operator`: u -> Q^T (C +
        D_L) Q u + Mbar_r B_r (Adot Q u), with Q u = [-R u ; u] (rows I_B ; I_J)."""
        return Operator(self._h_times, self.Mbar.shape, "mu_rr + delta_rr")

    def _h_times(self, u: Any) -> Any:
        Ru = self.R @ u
        CDQu = self.CD[:, self.iJ] @ u - self.CD[:, self.iB] @ Ru
        AdQu = self.Ad[:, self.iJ] @ u - self.Ad[:, self.iB] @ Ru
        return self.Jbar_inv_T(CDQu) + self.Mbar @ (self.B @ AdQu)

    def Jbar_inv_T(self, tau: Any) -> Any:
        """Q^T tau, the level's part of Jbar^-T tau."""
        return tau[self.iJ] - self.R.T @ tau[self.iB]


# --------------------------------------------------------------------------- the chain
def reorganised_chain(
    ops: ArrayOps, M: Any, C: Any, D: Any, J: list, Jd: list, zeta: Any
) -> tuple[list[Level], list[Any]]:
    """The levels of the reorganised chain (module doc) for :func:`controllers._levels.
    level_loop`, and Jbar_i per level (for the Assumption-4 checks); NumPy arrays or SX
    (``ops``), M, C, D = D_L (n x n) of the controller model, J[k], Jd[k] (m_k x n), zeta (n).
    A stack whose last level r > 1 is a constant selector (:func:`selector_rows`) takes
    :func:`selector_chain` instead."""
    la = _Linalg(ops)
    r = len(J)
    rows = selector_rows(J[-1], Jd[-1]) if r > 1 else None
    if rows is not None:
        return selector_chain(la, M, C, D, J, Jd, zeta, rows)
    dims = [Jk.shape[0] for Jk in J]
    Minv = la.inv_spd(M)
    Mdot = C + C.T
    Jbar: list[Any] = []
    Jbard: list[Any] = []
    Ji: list[Any] = []
    Mbar: list[Any] = []
    Bs: list[Any] = []
    Bds: list[Any] = []
    A: Any = None
    Ad: Any = None
    for k in range(r):
        Jk, Jdk = J[k], Jd[k]
        if k == 0:
            Jbar_k, Jbard_k = Jk, Jdk
            Bk = Bdk = None
        else:
            W_AT = Minv @ A.T
            L = la.inv_spd(A @ W_AT)
            Jp = W_AT @ L
            # d/dt (M^-1 A^T) = M^-1 (Adot^T - Mdot M^-1 A^T): one product with M^-1
            dW_AT = Minv @ (Ad.T - Mdot @ W_AT)
            S_dot = Ad @ W_AT + A @ dW_AT
            L_dot = -(L @ S_dot @ L)
            Jp_dot = dW_AT @ L + W_AT @ L_dot
            Bk = Jk @ Jp
            Bdk = Jdk @ Jp + Jk @ Jp_dot
            Jbar_k = Jk - Bk @ A
            Jbard_k = Jdk - Bdk @ A - Bk @ Ad
        Minv_JbarT = Minv @ Jbar_k.T
        Mbar_k = la.inv_spd(Jbar_k @ Minv_JbarT)
        Jbar.append(Jbar_k)
        Jbard.append(Jbard_k)
        Ji.append(Minv_JbarT @ Mbar_k)
        Mbar.append(Mbar_k)
        Bs.append(Bk)
        Bds.append(Bdk)
        A = Jk if k == 0 else la.vstack([A, Jk])
        Ad = Jdk if k == 0 else la.vstack([Ad, Jdk])
    vlev = la.vstack(Jbar) @ zeta
    y = la.hstack(Ji) @ vlev
    CD = C + D  # mu and delta of (17) enter (19)-(20) only as their sum
    CDy = CD @ y
    Jbd_y = la.vstack(Jbard) @ y
    off = np.cumsum([0, *dims])
    levels = []
    for k in range(r):
        sl = slice(int(off[k]), int(off[k + 1]))
        Jik, Mb, Jbar_k = Ji[k], Mbar[k], Jbar[k]
        v_k = vlev[sl]
        h_kk = Jik.T @ (CD @ Jik) - Mb @ (Jbard[k] @ Jik)  # mu_kk + delta_kk
        levels.append(
            Level(
                Mbar=Mb,
                h=h_kk,
                B=Bs[k],
                Bdot=Bds[k],
                xdot=J[k] @ zeta,
                v=v_k,
                coupling=Jik.T @ CDy - Mb @ Jbd_y[sl] - h_kk @ v_k,
                JbarT=Jbar_k.T.__matmul__,
                Jbar_inv_T=Jik.T.__matmul__,
                Mbar_inv=functools.partial(_gram, Jbar_k, Minv),
            )
        )
    return levels, Jbar


def selector_chain(
    la: _Linalg, M: Any, C: Any, D: Any, J: list, Jd: list, zeta: Any, rows: list[int]
) -> tuple[list[Level], list[Any]]:
    """:func:`reorganised_chain` of a stack whose last level r selects the velocity entries rows.

    The last level is the constant selector S of ``rows`` (I_J); the higher levels A =
    J^aug_{r-1} (p x n) come from the Gram matrix G = A M^-1 A^T and its rate, the last level
    from Q (:class:`_SelectorLevel`). Two Cholesky solves with M on p columns, W = M^-1 A^T
    and Z = M^-1 (Adot^T - Mdot W) (d/dt (M^-1 A^T) = Z, Mdot = C + C^T), and no n x n
    inverse:

    * Gdot = Adot W + A Z = Adot W + W^T (Adot^T - Mdot W) (A M^-1 = W^T); the leading blocks
      G_{<=k}^-1, whose last diagonal block is Mbar_k (16); B_k = G_{k,<k} G_{<k}^-1 and
      Bdot_k = (Gdot_{k,<k} - B_k Gdot_{<k}) G_{<k}^-1 (13); T = I - [B_k] (unit lower
      block-triangular), Jbar_up = T A and its rate T Adot + Tdot A (12); the higher levels'
      column blocks of Jbar^-1 are W T^T blockdiag(Mbar_k);
    * B_r = S W G^-1, Bdot_r = (S Z - B_r Gdot) G^-1, Jbar_r = S - B_r A.

    Then, with y = Jbar^-1 v = zeta, the terms of (19)-(20) as in :func:`reorganised_chain`."""
    r = len(J)
    ends = [0]
    for Jk in J[:-1]:
        ends.append(ends[-1] + Jk.shape[0])
    p = ends[-1]
    A, Ad = la.vstack(J[:-1]), la.vstack(Jd[:-1])
    W = la.cholesky_solve(M, A.T)
    Y = Ad.T - (C + C.T) @ W
    Z = la.cholesky_solve(M, Y)  # only its rows I_J are read (B_r's rate)
    G = A @ W
    G = 0.5 * (G + G.T)
    Gd = Ad @ W + W.T @ Y  # A Z = W^T Y (A M^-1 = W^T): Z's rows I_B are never formed
    Gd = 0.5 * (Gd + Gd.T)
    Linv = [la.inv_spd(G[:e, :e]) for e in ends[1:]]
    T, Td, Mbd = la.eye(p), la.zeros(p, p), la.zeros(p, p)
    Bs: list[Any] = [None]
    Bds: list[Any] = [None]
    higher_level_blocks(G, Gd, Linv, ends, (T, Td, Mbd), Bs, Bds)
    Jbar_up = T @ A
    Jbard_up = T @ Ad + Td @ A
    Ji = W @ (T.T @ Mbd)
    CD = C + D  # mu and delta of (17) enter (19)-(20) only as their sum
    c = CD @ zeta
    H = Ji.T @ (CD @ Ji) - Mbd @ (Jbard_up @ Ji)  # diagonal blocks: mu_kk + delta_kk (17)
    Az = A @ zeta
    v_up = T @ Az
    coupling_up = Ji.T @ c - Mbd @ (Jbard_up @ zeta)
    levels = higher_levels(
        ends,
        (Mbd, H, Bs, Bds),
        (Az, v_up, coupling_up),
        (Jbar_up, Ji),
        lambda sl: functools.partial(_gram, T[sl, :], G),  # (T G T^T)_kk (16)
    )
    Jbar = [Jbar_up[ends[k] : ends[k + 1], :] for k in range(r - 1)]
    Gi = Linv[-1]
    B_r = W[rows, :] @ Gi
    Bd_r = (Z[rows, :] - B_r @ Gd) @ Gi
    sel = _SelectorLevel.make(la, rows, A, Ad, M, CD, B_r, Bd_r, zeta)
    h_r = sel.h
    Jbar.append(J[-1] - B_r @ A)
    v_r = zeta[rows] - B_r @ Az
    levels.append(
        Level(
            Mbar=sel.Mbar,
            h=h_r,
            B=B_r,
            Bdot=Bd_r,
            xdot=zeta[rows],
            v=v_r,
            coupling=sel.Jbar_inv_T(c) - sel.Mbar @ sel.Jbard_zeta - h_r @ v_r,
            JbarT=Jbar[-1].T.__matmul__,
            Jbar_inv_T=sel.Jbar_inv_T,
            Mbar_inv=None,  # the last level's acceleration is never needed
        )
    )
    return levels, Jbar


def _gram(X: Any, Y: Any) -> Any:
    """X Y X^T: Mbar_k^-1 = Jbar_k M^-1 Jbar_k^T (16), or (T G T^T)_kk."""
    return X @ (Y @ X.T)


def chain_step(
    ops: ArrayOps,
    M: Any,
    C: Any,
    D: Any,
    g: Any,
    J: list,
    Jd: list,
    zeta: Any,
    x_tilde: list,
    xd_dot: list,
    xd_ddot: list,
    law: Any,
    feedforward: str,
    tau_ext: Any = None,
    compliant: Sequence[bool] | None = None,
) -> dict[str, Any]:
    """tau of (19)-(20) with the reorganised chain (module doc) and the one level loop
    (:func:`controllers._levels.level_loop`), for NumPy arrays or SX.

    ``law`` is the controller's :class:`~controllers.laws.ControlLaw` (its ``force``,
    ``sliding_variable`` and ``lyapunov`` are called with ``ops``' arrays). Vectors are 1-D
    arrays (NumPy) or columns (SX). Returns a dict with ``tau`` and per level lists ``F``,
    ``s``, ``V``, ``gamma_d``, ``x_tilde_dot``, ``Jbar`` and ``tau_level`` (Jbar_i^T (F_i +
    coupling_i), tau = g + sum_i tau_level_i), and ``f_ext`` (per level f^_ext,i of Remark 4
    (a) with a measured ``tau_ext``, else empty; ``compliant`` per level, default all).
    """
    levels, Jbar = reorganised_chain(ops, M, C, D, J, Jd, zeta)
    out = level_loop(
        ops, levels, plain_law(law), g, x_tilde, xd_dot, xd_ddot, feedforward, tau_ext, compliant
    )
    return {**vars(out), "Jbar": Jbar}


# --------------------------------------------------------------------------- tracing helpers
def _traced(what: str, hint: str, fn, *args):
    """fn(*args) with CasADi symbols; any failure -> BackendError naming ``what``."""
    try:
        with warnings.catch_warnings():
            # CasADi's notice when a NumPy function is applied to a CasADi value: the trace
            # is checked numerically against the NumPy evaluation right after.
            warnings.simplefilter("ignore", FutureWarning)
            return fn(*args)
    except BackendError:
        raise
    except Exception as exc:
        raise BackendError(
            f"the compiled backend cannot trace {what}: {type(exc).__name__}: {exc}. {hint}"
        ) from exc


def _column(value: Any, dim: int, what: str) -> ca.SX:
    """``value`` as an SX column of ``dim`` rows, or BackendError naming ``what``."""
    if isinstance(value, np.ndarray) and value.dtype != object:
        value = ca.DM(value.reshape(-1, 1) if value.ndim == 1 else value)
    try:
        col = ca.SX(value)
    except Exception as exc:
        raise BackendError(
            f"{what} returned {type(value).__name__}, not a CasADi expression: it cannot be "
            "traced by the compiled backend (use the operations of eelume.ops)"
        ) from exc
    if col.shape == (1, dim) and dim > 1:
        col = col.T
    if col.shape != (dim, 1):
        raise BackendError(f"{what} has shape {col.shape} when traced, expected ({dim}, 1)")
    return col


def _check_close(what: str, traced: np.ndarray, reference: np.ndarray) -> None:
    traced, reference = np.ravel(traced), np.ravel(np.asarray(reference, dtype=float))
    if traced.shape != reference.shape:
        raise BackendError(
            f"{what}: the traced result has {traced.size} entries, the NumPy result "
            f"{reference.size}; the compiled backend would differ from the numpy backend"
        )
    scale = max(1.0, float(np.abs(reference).max(initial=0.0)))
    err = float(np.abs(traced - reference).max(initial=0.0))
    if not err <= TRACE_CHECK_RTOL * scale:
        raise BackendError(
            f"{what}: the traced expression differs from the NumPy evaluation by {err:.3g} "
            f"(relative tolerance {TRACE_CHECK_RTOL:g}); it uses an operation that NumPy and "
            "CasADi evaluate differently (write it with eelume.ops), or use backend='numpy'"
        )


def _spd(rng: np.random.Generator, m: int) -> np.ndarray:
    X = rng.standard_normal((m, m))
    return X @ X.T + m * np.eye(m)


# --------------------------------------------------------------------------- trace checks
def check_extensions(ctl: TaskPriorityController) -> None:
    """Trace every law level and task error of ``ctl`` once and compare with NumPy (module
    doc); BackendError naming what cannot be traced or differs."""
    law = ctl.law
    rng = np.random.default_rng(20261215)
    hint_law = (
        "Write force() with operations NumPy and CasADi share and terms.ops "
        "(eelume.ops), or use backend='numpy'."
    )
    for k, (m, name) in enumerate(zip(ctl.dims, ctl.names, strict=True)):
        sym = {
            "Mbar": ca.SX.sym("Mbar", m, m),
            "h": ca.SX.sym("h", m, m),
            **{key: ca.SX.sym(key, m) for key in _VECTORS},
        }
        what = f"law {ctl.law_name!r} ({type(law).__name__}.force) at level {k + 1} ({name!r})"
        F = _traced(what, hint_law, law.force, k, LevelTerms(**sym, ops=CASADI))
        F = _column(F, m, what)
        try:
            f = ca.Function("law_check", list(sym.values()), [F])
        except RuntimeError as exc:
            raise BackendError(f"{what}: {exc} (does it create its own symbols?)") from exc
        num: dict[str, Any] = {"Mbar": _spd(rng, m), "h": rng.standard_normal((m, m))}
        num.update({key: rng.standard_normal(m) for key in _VECTORS})
        _check_close(what, np.asarray(f(*num.values())), law.force(k, LevelTerms(**num)))
    for task, m in zip(ctl.stack.tasks, ctl.dims, strict=True):
        what = f"task {task.name!r} ({type(task).__name__}.error)"
        hint = (
            "Write error() with operations NumPy and CasADi share and eelume.ops.ops_for(x), "
            "or use backend='numpy'."
        )
        x, xd = ca.SX.sym("x", m), ca.SX.sym("x_d", m)
        e = _column(_traced(what, hint, task.error, x, xd), m, what)
        f = ca.Function("error_check", [x, xd], [e])
        for _ in range(3):
            a, b = rng.uniform(-3, 3, m), rng.uniform(-3, 3, m)
            _check_close(what, np.asarray(f(a, b)), task.error(a, b))


def trace_reference(ref: Any, t: ca.SX, name: str) -> list[ca.SX] | None:
    """(x_d, xdot_d, xddot_d) of a traceable reference as SX of t, checked against
    ``evaluate`` at its knots and random times; None if it is sampled in Python."""
    if not getattr(ref, "traceable", False):
        return None
    what = f"the reference of task {name!r} ({type(ref).__name__}.sample)"
    hint = "Write sample() with eelume.ops (ops.where, not if), or set traceable = False."
    out = _traced(what, hint, ref.sample, t)
    cols = [_column(part, ref.dim, what) for part in out]
    f = ca.Function("reference_check", [t], cols)
    knots = np.asarray(getattr(ref, "times", [0.0]), dtype=float)
    span = max(1.0, float(knots[-1] - knots[0]))
    rng = np.random.default_rng(7)
    times = np.concatenate([knots, knots[0] + span * rng.uniform(-0.2, 1.2, 8)])
    for tk in times:
        sample = ref.evaluate(float(tk))
        for traced, num in zip(f(float(tk)), sample, strict=True):
            _check_close(what, np.asarray(traced), num)
    return cols


def traced_references(
    ctl: TaskPriorityController, t: ca.SX, ext: list[ca.SX], slices: list[slice]
) -> tuple[list[ca.SX], list[int]]:
    """(x_d, xdot_d, xddot_d) of all levels stacked, as SX of t where the reference is
    traceable (:func:`trace_reference`) and else the level's rows of the inputs ``ext`` (sampled
    in Python), and the levels sampled in Python."""
    py_refs: list[int] = []
    parts: list[list[ca.SX]] = [[], [], []]
    for k, (ref, sl, name) in enumerate(zip(ctl.references, slices, ctl.names, strict=True)):
        sym = trace_reference(ref, t, name)
        if sym is None:
            py_refs.append(k)
            sym = [e[sl] for e in ext]
        for part, expr in zip(parts, sym, strict=True):
            part.append(expr)
    return [ca.vertcat(*part) for part in parts], py_refs


# --------------------------------------------------------------------------- the backend
def _controller_blocks(ctl: TaskPriorityController) -> Parameters:
    """The controller's own blocks (:func:`controllers.parameters.controller_parameters`),
    collected without symbols."""
    params = Parameters(f"TaskPriorityController ({ctl.law_name})", symbolic=False)
    for name, value, symmetric in controller_parameters(ctl):
        params.add(name, value, symmetric=symmetric)
    return params


def step_parameters(ctl: TaskPriorityController, whole_step: bool = True) -> np.ndarray:
    """The parameter input ``p`` of the compiled step of ``ctl``: the controller model's numbers
    (:meth:`eelume.model.VehicleModel.parameter_vector`) then, for the whole step, the
    controller's (:func:`controllers.parameters.controller_parameters`)."""
    p_model = ctl.model.parameter_vector()
    if not whole_step:
        return p_model
    return np.concatenate([p_model, _controller_blocks(ctl).values])


def step_layout(ctl: TaskPriorityController) -> ParameterLayout:
    """The layout of :func:`step_parameters` of the whole step: the controller model's blocks
    (:meth:`~eelume.model.VehicleModel.parameter_layout`) then the controller's, their offsets
    those of the concatenated ``p``."""
    model = ctl.model.parameter_layout()
    own = _controller_blocks(ctl).layout
    shifted = [dataclasses.replace(b, offset=b.offset + model.size) for b in own.blocks]
    return ParameterLayout(f"{own.owner} step", model.blocks + tuple(shifted))


def effective_checks(ctl: TaskPriorityController, checks: str) -> str:
    """The Assumption-4 checks a compiled step runs: ``checks`` ("fast" | "exact"), or "off"
    where the controller's singularity policy ignores singular steps (nothing to decide)."""
    return "off" if ctl.policy.action == "ignore" else checks


#: The structures whose laws and tasks (:func:`check_extensions`) and traceable references
#: (:func:`trace_reference`) were accepted in this process.
_CHECKED: set[str] = set()


class CompiledStep:
    """The compiled step of a :class:`~controllers.controller.TaskPriorityController`."""

    def __init__(self, ctl: TaskPriorityController, options: StepOptions) -> None:
        self.ctl = ctl
        self.oracle = NumpyStep(ctl)  # decides flagged steps exactly (and raises / warns)
        build = options.build
        self.checks = effective_checks(ctl, options.checks)
        self.keep_diagnostics = bool(options.diagnostics)
        self.whole_step = bool(options.whole_step)
        self.fallbacks = 0
        self._diag: dict[str, np.ndarray] | None = {}
        self._pending: tuple[float, np.ndarray, tuple[np.ndarray, float] | None]
        self._sigma_min = np.zeros(ctl.r)
        self._cond = float("nan")
        ends = np.cumsum([0, *ctl.dims])
        self.slices = [slice(int(ends[k]), int(ends[k + 1])) for k in range(ctl.r)]
        # traced and compiled once per structure (controllers.parameters): the numbers are p
        built_as = (build, self.checks, self.keep_diagnostics, self.whole_step)
        self.structure = controller_structure(ctl, built_as)
        key = ("TaskPriorityController", self.structure)
        #: the unit-norm blocks of q checked inside the compiled call (None: in Python)
        self._unit_blocks = getattr(ctl.stack, "unit_norm_blocks", None)
        self._python_norms = self._unit_blocks is None
        self._key = key
        if self.structure not in _CHECKED:  # laws, tasks, references: once per structure
            check_extensions(ctl)
            if self.whole_step:
                t = ca.SX.sym("t")
                for ref, name in zip(ctl.references, ctl.names, strict=True):
                    trace_reference(ref, t, name)
            _CHECKED.add(self.structure)
        # the library of this structure, found without a trace where a process compiled it
        self._library = LazyLibrary(self._own, build, what="controller", key=key)
        #: the levels whose references are sampled in Python (not traceable) and passed in
        self._py_refs: list[tuple[slice, Any]] = [
            (self.slices[k], ref)
            for k, ref in enumerate(ctl.references)
            if self.whole_step and not getattr(ref, "traceable", False)
        ]
        #: ``command`` checks the state's finiteness and unit norms itself (inside the call)
        self.checks_state = self.whole_step
        #: the step's parameter input: the controller model's numbers, then the controller's
        self.parameters = step_parameters(ctl, self.whole_step)
        self._buffered: BufferedFunction | None = None

    @property
    def build(self) -> str:
        """The build of the compiled step ("codegen", "jit", "function"; compiled now if not
        yet)."""
        return self._library.get().build

    @property
    def _fn(self) -> BufferedFunction:
        """The compiled step on this controller's buffers (compiled on first use: a step that
        only runs inside a fused closed loop never needs its own library)."""
        if self._buffered is None:
            f = BufferedFunction(self._library.get().function)
            f.args[-1][:] = self.parameters
            self._buffered = f
        return self._buffered

    # ------------------------------------------------------------------ construction
    def _sx_checks(self, Jbar: list, sym: dict[str, Any]) -> ca.SX:
        """Pivots that are all > 0 when Assumption 4 holds with margin (module doc)."""
        lim2 = sym["singularity.sigma_min_squared"]
        inv_cond2 = sym["singularity.inverse_condition_squared"]
        piv = []
        for Jk in Jbar:
            G = ca.mtimes(Jk, Jk.T)
            piv.append(min_pivot(G - lim2 * ca.SX.eye(G.shape[0])))
        Jb = ca.vertcat(*Jbar)
        G = ca.mtimes(Jb, Jb.T)
        frob2 = ca.sum1(ca.diag(G))
        piv.append(min_pivot(G - frob2 * inv_cond2 * ca.SX.eye(self.ctl.nv)))
        return ca.vertcat(*piv)

    @property
    def symbolic(self) -> ca.Function:
        """The SX step of this structure (traced on first use, once per structure and
        process): the whole step (:meth:`_trace_whole_step`), or for ``whole_step=False`` the
        terms (q, v, p) -> (M, C, D_L, g, x, J^T, Jdot^T)."""
        return memo(self._key, self._trace)

    def _trace(self) -> ca.Function:
        ctl = self.ctl
        sd = ctl.model.symbolic()
        t = sd.terms
        q, v = t.q, t.v
        x, JT, JdT, _ = ctl.stack.symbolic.call([q, v])
        d = ca.densify
        if not self.whole_step:
            return ca.Function(
                "tpic_terms",
                [q, v, sd.params.sx],
                ca.cse([d(t.M), d(t.C), d(t.D_L), d(t.g), d(x), d(JT), d(JdT)]),
            )
        f, py_refs = self._trace_whole_step(sd, x, JT.T, JdT.T)
        sampled = [self.slices.index(sl) for sl, _ in self._py_refs]
        if py_refs != sampled:  # pragma: no cover - trace_reference decides as traceable says
            raise BackendError(f"references sampled in Python: traced {py_refs}, not {sampled}")
        return f

    def _own(self, link: Any) -> list[ca.Function]:
        """The functions of this controller's own library: the step (the whole step as a
        compiled part, checked)."""
        if not self.whole_step:
            return [self.symbolic]
        f = self.symbolic
        return [self._checked(link(f, f"the controller step ({f.name()})"))]

    def _trace_whole_step(
        self, sd: Any, x: ca.SX, J_all: ca.SX, Jd_all: ca.SX
    ) -> tuple[ca.Function, list[int]]:
        """The whole step as one SX function of (q, v, t, x_d, xdot_d, xddot_d(, tau_ext_hat),
        p) -> (tau, diagnostics, Jbar_T, pivots) from the model's symbolic terms ``sd`` and
        the stack's x, J, Jdot; and the levels whose references are sampled in Python."""
        ctl = self.ctl
        t = sd.terms
        q, v = t.q, t.v
        n = ctl.nv
        d = ca.densify
        tt = ca.SX.sym("t")
        ext = [ca.SX.sym(name, n) for name in ("x_d", "xdot_d", "xddot_d")]
        (xd, xdd, xddd), py_refs = traced_references(ctl, tt, ext, self.slices)
        # Remark 4 (a): the measured tau^_ext is one more input (controllers.force_feedback)
        tau_hat = [ca.SX.sym("tau_ext_hat", n)] if ctl.force_feedback is not None else []
        sl = self.slices
        x_tilde = [
            _column(task.error(x[s_], xd[s_]), task.dim, task.name)
            for task, s_ in zip(ctl.stack.tasks, sl, strict=True)
        ]
        params, psym = symbolic_parameters(ctl)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # checked in check_extensions
            out = chain_step(
                CASADI,
                t.M,
                t.C,
                t.D_L,
                t.g,
                [J_all[s_, :] for s_ in sl],
                [Jd_all[s_, :] for s_ in sl],
                v,
                x_tilde,
                [xdd[s_] for s_ in sl],
                [xddd[s_] for s_ in sl],
                traced_law(ctl, psym),
                ctl.feedforward,
                tau_ext=tau_hat[0] if tau_hat else None,
                compliant=ctl.compliant,
            )
        diag = ca.vertcat(
            xd,
            *x_tilde,
            *out["x_tilde_dot"],
            *out["s"],
            *out["F"],
            *out["gamma_d"],
            *out["V"],
            out["tau"],
            t.g,
            *out["tau_level"],
            *out["f_ext"],
        )
        outputs = [
            out["tau"],
            diag,
            ca.vertcat(*out["Jbar"]).T,  # column-major buffer = row-major Jbar
            self._sx_checks(out["Jbar"], psym),
        ]
        f = ca.Function(
            f"tpic_{ctl.law_name}",
            [q, v, tt, *ext, *tau_hat, ca.vertcat(sd.params.sx, params.sx)],
            ca.cse([d(o) for o in outputs]),  # merge the two kinematics passes
            ["q", "v", "t", "x_d", "xdot_d", "xddot_d"] + ["tau_ext_hat"] * len(tau_hat) + ["p"],
            ["tau", "diagnostics", "Jbar_T", "pivots"],
        )
        return f, py_refs

    def _checked(self, f: ca.Function) -> ca.Function:
        """The whole step ``f`` (SX, or its compiled part) with one more output ``ok``: 1.0 when
        its result may be taken as computed -- q, v, t, the diagnostics (tau among them) and the
        pivots finite, the pivots all > 0 (``checks="fast"``) and every unit-norm block of q
        (quaternions, (cos, sin) pairs, ``stack.unit_norm_blocks``) of norm 1 within the
        stack's tolerance (conservatively, tol (1 - 1e-9)) -- else 0.0: the state is then
        checked in Python (raising as ``ctl.command`` does) and the step redone by the NumPy
        backend."""
        sym: Any = ca.SX if f.is_a("SXFunction") else ca.MX  # MX: the step's compiled part
        args = [sym.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
        tau, diag, JbT, piv = f.call(args)
        q, v, t = args[:3]
        finite = sum(ca.sum1(ca.fabs(ca.vec(x))) for x in (q, v, t, diag, piv))
        ok = finite < math.inf
        if self.checks == "fast":
            ok = ca.logic_and(ok, ca.mmin(piv) > 0.0)
        tol = float(getattr(self.ctl.stack, "unit_norm_tol", 0.0))
        for lo, hi, _name in self._unit_blocks or ():
            ok = ca.logic_and(ok, ca.fabs(ca.sqrt(ca.sumsqr(q[lo:hi])) - 1.0) <= tol * (1 - 1e-9))
        names_in = [f.name_in(i) for i in range(f.n_in())]
        names_out = [f.name_out(i) for i in range(f.n_out())] + ["ok"]
        return ca.Function(
            f"{f.name()}_checked", args, [tau, diag, JbT, piv, ok], names_in, names_out
        )

    def fusion(self) -> StepFusion:
        """This step for a compiled closed loop (:class:`StepFusion`)."""
        reasons = []
        if not self.whole_step:
            reasons.append("whole_step=False (the chain runs in NumPy)")
        if self._py_refs:
            names = [self.ctl.names[self.slices.index(sl)] for sl, _ in self._py_refs]
            reasons.append(f"the references of {names} are sampled in Python (not traceable)")
        if self.checks == "exact":
            reasons.append('checks="exact" (an SVD per step in NumPy)')
        if self.ctl.force_feedback is not None:
            reasons.append("force_feedback (the measured tau_ext comes from Python)")
        if reasons:
            return StepFusion(None, reason="; ".join(reasons))
        n, r = self.ctl.nv, self.ctl.r
        layout = (
            diagnostics_layout(self.ctl)
            if self.keep_diagnostics
            else [("tau", 6 * n + r, 7 * n + r, None)]
        )
        return StepFusion(
            lambda: self.symbolic,
            tuple(layout),
            self.checks == "fast",
            adopt=self.adopt,
            parameters=self.parameters.copy(),
            structure=self.structure,
            parameter_layout=step_layout(self.ctl),
        )

    def adopt(self, t: float, flat: np.ndarray) -> None:
        """The diagnostics of a step evaluated elsewhere (the fused closed loop, the fused
        actuation) at time t [s]: ``flat`` is that step's ``diagnostics`` output; afterwards
        :meth:`diagnostics` is what :meth:`command` at t would have left."""
        if self.keep_diagnostics:
            self._views(t, np.array(flat, dtype=float))
        else:
            n, r = self.ctl.nv, self.ctl.r
            self._diag = {"t": np.array(t), "tau": np.array(flat[6 * n + r : 7 * n + r])}

    def adopt_view(self, t: float, flat: np.ndarray) -> None:
        """:meth:`adopt` of a read-only ``flat`` that nobody changes later, with
        ``diagnostics=True`` (what the fused actuation hands over at every sample; no copy)."""
        self._pending = (t, flat, None)  # checks="exact" is never fused
        self._diag = None

    # ------------------------------------------------------------------ evaluation
    def command(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """tau at (t, q, v), float arrays of the right shapes; with the whole step compiled,
        finiteness and unit norms are checked inside the call (:meth:`_checked`)."""
        ctl = self.ctl
        if not self.whole_step:
            ctl.stack.check_unit_norms(q)  # as stack.evaluate (numpy); the rest: ctl.command
            return self._command_numpy_chain(t, q, v)
        if self._python_norms:  # a stack without unit_norm_blocks
            ctl.stack.check_unit_norms(q)
        f = self._fn
        a = f.args
        a[0][:] = q
        a[1][:] = v
        a[2][0] = t
        for sl, ref in self._py_refs:
            sample = ref.evaluate(t)
            a[3][sl], a[4][sl], a[5][sl] = sample.x, sample.xdot, sample.xddot
        if ctl.force_feedback is not None:  # Remark 4: tau^_ext, checked
            a[6][:] = ctl.force_feedback.measure(t, q, v, ctl.nv)
        f()
        tau, diag, JbT, _, ok = f.res
        if ok[0] != 1.0:  # a state or a result to look at closely (the NumPy backend's)
            t, q, v = ctl._check_state(t, q, v)  # raises naming a non-finite input
            ctl.stack.check_unit_norms(q)  # raises naming a quaternion off unit norm
            return self._fallback(t, q, v)
        if self.checks == "exact" and self._assumption4(JbT.reshape(ctl.nv, ctl.nv)):
            return self._fallback(t, q, v)
        if self.keep_diagnostics:
            self._views(t, diag.copy())
        else:
            self._diag = {"t": np.array(t), "tau": tau.copy()}
        return tau.copy()

    def _samples(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        samples = [ref.evaluate(t) for ref in self.ctl.references]
        return (
            np.concatenate([s.x for s in samples]),
            np.concatenate([s.xdot for s in samples]),
            np.concatenate([s.xddot for s in samples]),
        )

    def _command_numpy_chain(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        ctl = self.ctl
        xd, xdd, xddd = self._samples(t)
        f = self._fn
        f.args[0][:] = q
        f.args[1][:] = v
        f()
        n, sl = ctl.nv, self.slices
        M, C, D, g, x, JT, JdT = f.res
        M, C, D = M.reshape(n, n).T, C.reshape(n, n).T, D.reshape(n, n).T
        J_all, Jd_all = JT.reshape(n, n), JdT.reshape(n, n)
        fb = ctl.force_feedback
        tau_hat = None if fb is None else fb.measure(t, q, v, n)
        x_t = np.concatenate(
            [task.error(x[s], xd[s]) for task, s in zip(ctl.stack.tasks, sl, strict=True)]
        )
        try:
            out = chain_step(
                NUMPY,
                M,
                C,
                D,
                g.copy(),
                [J_all[s] for s in sl],
                [Jd_all[s] for s in sl],
                v,
                [x_t[s] for s in sl],
                [xdd[s] for s in sl],
                [xddd[s] for s in sl],
                ctl.law,
                ctl.feedforward,
                tau_hat,
                ctl.compliant,
            )
        except np.linalg.LinAlgError:
            return self._fallback(t, q, v)
        tau = out["tau"]
        Jbar = np.vstack(out["Jbar"])
        if not np.isfinite(tau).all():
            return self._fallback(t, q, v)
        if self.checks == "exact" and self._assumption4(Jbar):
            return self._fallback(t, q, v)
        if self.checks == "fast" and not self._numpy_checks(Jbar):
            return self._fallback(t, q, v)
        if self.keep_diagnostics:
            cat = np.concatenate
            V = np.array(out["V"], dtype=float)
            blocks = [cat(out[key]) for key in _DIAG_BLOCKS]
            flat = cat([xd, x_t, *blocks, V, tau, g, *out["tau_level"], *out["f_ext"]])
            self._views(t, flat)
        else:
            self._diag = {"t": np.array(t), "tau": tau.copy()}
        return tau

    def _numpy_checks(self, Jbar: np.ndarray) -> bool:
        """The conservative test of ``checks="fast"`` by Cholesky factorisations."""
        policy = self.ctl.policy
        lim, kappa = policy.min_singular_value, policy.max_condition
        try:
            for sl in self.slices:
                G = Jbar[sl] @ Jbar[sl].T
                np.linalg.cholesky(G - lim**2 * np.eye(G.shape[0]))
            G = Jbar @ Jbar.T
            np.linalg.cholesky(G - np.trace(G) / kappa**2 * np.eye(self.ctl.nv))
        except np.linalg.LinAlgError:
            return False
        return True

    def _assumption4(self, Jbar: np.ndarray) -> bool:
        """sigma_min per level and cond(Jbar) as the NumPy backend; True if the policy is hit
        (the NumPy backend then redoes the step and raises or warns with its own message)."""
        policy = self.ctl.policy
        sig = [np.linalg.svd(Jbar[s], compute_uv=False) for s in self.slices]
        self._sigma_min = np.array([float(x[-1]) for x in sig])
        full = np.linalg.svd(Jbar, compute_uv=False)
        self._cond = float(full[0] / full[-1]) if full[-1] > 0 else float("inf")
        return bool(
            np.any(self._sigma_min < policy.min_singular_value) or self._cond > policy.max_condition
        )

    def _fallback(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Redo the step with the NumPy backend (raises or warns as it does)."""
        self.fallbacks += 1
        with warnings.catch_warnings():
            warnings.simplefilter("always", SingularityWarning)
            tau = self.oracle.command(t, q, v)
        diag = self.oracle.last
        if self.checks != "exact":  # keep the keys of the compiled steps
            diag = {k: v for k, v in diag.items() if not k.startswith(("sigma_min", "cond"))}
        self._diag = diag if self.keep_diagnostics else {"t": diag["t"], "tau": diag["tau"]}
        return tau

    def _views(self, t: float, flat: np.ndarray) -> None:
        """Diagnostics as read-only views of one fresh block [x_d | x~ | x~dot | s | F |
        gamma_d | V | tau | tau_g | tau_level_1 .. tau_level_r (| f^_ext with force feedback)]
        (the compiled function's ``diagnostics`` output)."""
        flat.flags.writeable = False
        exact = (self._sigma_min.copy(), self._cond) if self.checks == "exact" else None
        self._pending = (t, flat, exact)  # the dictionary is made when asked for
        self._diag = None

    def _view_dict(self) -> dict[str, np.ndarray]:
        t, flat, exact = self._pending
        layout = self.__dict__.get("_layout_cache")
        if layout is None:
            layout = self._layout_cache = diagnostics_layout(self.ctl)
        diag: dict[str, np.ndarray] = {"t": np.array(t)}
        for key, a, b, shape in layout:
            diag[key] = flat[a:b] if shape is None else flat[a:b].reshape(shape)
        if exact is not None:
            sigma_min, cond = exact
            for k in range(self.ctl.r):
                diag[f"sigma_min_{k + 1}"] = np.array(sigma_min[k])
            diag["sigma_min"] = sigma_min
            diag["cond_Jbar"] = np.array(cond)
        return diag

    def diagnostics(self) -> dict[str, np.ndarray]:
        """Read-only views of a block allocated fresh at every step (later steps never change
        them), so no copy is made; the dictionary is built on the first call after a step."""
        if self._diag is None:
            self._diag = self._view_dict()
        return dict(self._diag)


def diagnostics_layout(ctl: TaskPriorityController) -> list[tuple[str, int, int, tuple | None]]:
    """(key, start, stop, shape) of every diagnostic in the flat ``diagnostics`` block of a
    compiled step: [x_d | x~ | x~dot | s | F | gamma_d | V | tau | tau_g | tau_level_1 ..
    tau_level_r (| f^_ext with force feedback)], vectors of n = nv stacked by level."""
    n, r = ctl.nv, ctl.r
    ends = np.cumsum([0, *ctl.dims])
    slices = [slice(int(ends[k]), int(ends[k + 1])) for k in range(r)]
    out: list[tuple[str, int, int, tuple | None]] = []
    names = ("x_d", "x_tilde", "x_tilde_dot", "s", "F", "gamma_d")
    for k, sl in enumerate(slices):
        for b, name in enumerate(names[:4]):
            out.append((f"{name}_{k + 1}", b * n + sl.start, b * n + sl.stop, None))
        out.append((f"V_{k + 1}", 6 * n + k, 6 * n + k + 1, ()))
        for b, name in enumerate(names[4:], start=4):
            out.append((f"{name}_{k + 1}", b * n + sl.start, b * n + sl.stop, None))
    out.append(("V", 6 * n, 6 * n + r, None))
    out.append(("tau", 6 * n + r, 7 * n + r, None))
    out.append(("tau_g", 7 * n + r, 8 * n + r, None))
    for k in range(r):
        out.append((f"tau_level_{k + 1}", (8 + k) * n + r, (9 + k) * n + r, None))
    if ctl.force_feedback is not None:  # Remark 4: f^_ext,i after tau_level_r
        base = (8 + r) * n + r
        for k, sl in enumerate(slices):
            out.append((f"f_ext_hat_{k + 1}", base + sl.start, base + sl.stop, None))
    return out


_VECTORS = ("x_tilde", "x_tilde_dot", "xd_dot", "xd_ddot", "gamma_d")
_DIAG_BLOCKS = ("x_tilde_dot", "s", "F", "gamma_d")
