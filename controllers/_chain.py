"""``projectors="structured"``: the NumPy backend's step in O(n^2) per level for stacks whose
last level is a joint selector (long snakes, docs/control.md section 11).

The SAME controller as :mod:`controllers._numpy` (same model terms, tasks, references, law,
errors, feedforward and Remark 4: the one level loop of :mod:`controllers._levels`), the
projector chain evaluated with the structure of the stack instead of n x n projectors. Paper
levels 1..r (list index k = level - 1); the last level r is a selector J_r = S (rows of the
identity, Jdot_r = 0: a :class:`tasks.JointTask`) of the index set I_J (m = n - p entries); the
higher levels J^aug_{r-1} = A (p x n) are arbitrary, with I_B the p velocity indices S does not
select (the free-flyer's six for the Eelume stack).

* Levels k < r (p rows in all): as the reorganised chain of :mod:`controllers._compiled`, with
  every M^-1 X a Cholesky solve on p columns (one factorisation of M, n^3/3 flops, the only
  cubic term; no n x n inverse):
  J^{M+} = M^-1 A^T L, L = (A M^-1 A^T)^-1 and its derivative; B_i, Bdot_i (13);
  Jbar_i = J_i - B_i A (12); Mbar_i = (Jbar_i M^-1 Jbar_i^T)^-1 (16); Jbar^-1_i = M^-1 Jbar_i^T
  Mbar_i.
* Level r: B_r = S J^{M+}, Bdot_r = S d/dt J^{M+} (rows I_J); Jbar_r = S - B_r A is never formed.
  Its block of Jbar^-1 is Q = [-A_B^-1 A_J ; I] (rows I_B ; I_J): A Q = 0 and S Q = I, so
  Jbar_k Q = delta_kr I. Hence (16) Mbar_r = Q^T M Q -- the Schur-complement structure of
  (S M^-1 S^T)^-1 without any m x m inverse -- and
  h_rr = Q^T (C + D_L) Q + (Mbar_r B_r)(Adot Q)   (17), since Jbardot_r Q = -B_r Adot Q.
  Every product is O(n^2 p) (Q is the identity plus a rank-p block).
* (19)-(20) as in :mod:`controllers._compiled`: with y = Jbar^-1 v = zeta,
  coupling_i = Jbar^-1_i^T (C + D_L) zeta - Mbar_i Jbardot_i zeta - h_ii v_i,
  tau_level_i = Jbar_i^T (F_i + coupling_i), Jbar_r^T w = S^T w - A^T (B_r^T w).
* Assumption 4 in O(n p^2): sigma_min(Jbar_k) by SVD for k < r (m_k x n); the last level and the
  whole Jbar are the identity plus a low-rank term,
  Jbar_r Jbar_r^T = I + U Phi U^T, U = [B_r, A_J^T];
  Jbar^T Jbar = I + V Psi V^T, V = [E_B, A^T, S^T B_r] (Jbar_up = T A, docs/control.md),
  so their spectra are 1 and the eigenvalues of I + R Phi R^T for U = Q_U R (thin QR). As the
  compiled backend's ``checks="fast"``, the decision is conservative: a step whose sigma_min_i <
  2 sigma_lim, or cond(Jbar) > cond_lim / 1e3 (the Gram matrix squares the condition number),
  or that fails any factorisation, is redone by the literal NumPy step, which decides exactly
  and raises / warns with its own message (``fallbacks`` counts them).

Model terms: M, C, D_L, g from ``model.composite_terms(q, v)`` where the model offers it
(:class:`~controllers.protocols.CompositeModel`; :class:`eelume.model.VehicleModel` in O(n^2),
:mod:`eelume.model.composite`), else ``model.terms(q, v)``.

Cost per step: O(n^2 p) + n^3/3 (one Cholesky of M) + the model's terms and the tasks. At n = 64
the arithmetic is small; what the step costs is ~60 NumPy/LAPACK calls here and ~70 more in the
references, errors and laws (1-5 us each, by how warm the caches are), so the chain is written
for few calls (index sets as slices where contiguous, [M, C + D_L] Q-products batched).
"""

from __future__ import annotations

import functools
import itertools
import math
import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg as sla

from controllers._levels import Level, solver
from controllers._numpy import NumpyStep, checked_law, level_diagnostics, run_levels
from controllers._step import StepFusion
from controllers.projectors import ProjectorChain, SingularityWarning
from controllers.protocols import CompositeModel, missing
from eelume.errors import ControllerError, ShapeError

if TYPE_CHECKING:
    from controllers.controller import TaskPriorityController

__all__ = [
    "LazyDiagnostics",
    "StructuredStep",
    "higher_level_blocks",
    "higher_levels",
    "structured_support",
]

#: a step is handed to the literal chain when sigma_min_i < SIGMA_MARGIN * sigma_lim ...
SIGMA_MARGIN = 2.0
#: ... or cond(Jbar) > cond_lim / COND_MARGIN (eigenvalues of a Gram matrix: cond squared)
COND_MARGIN = 1e3


def structured_support(ctl: TaskPriorityController) -> str | None:
    """Why ``projectors="structured"`` cannot take this controller, or None if it can."""
    from tasks import JointTask  # the selector level

    if ctl.r < 2:
        return "it needs at least two levels (higher levels above a joint selector)"
    last = ctl.stack.tasks[-1]
    if not isinstance(last, JointTask):
        return (
            f"its last level {ctl.names[-1]!r} is a {type(last).__name__}, not a JointTask "
            "(a selector of joint velocities)"
        )
    return None


# LAPACK without the Python layers of numpy.linalg / scipy.linalg (a step makes ~20 calls)
_potrf, _potrs = sla.lapack.dpotrf, sla.lapack.dpotrs
_syevd, _geqrf, _gesv = sla.lapack.dsyevd, sla.lapack.dgeqrf, sla.lapack.dgesv
_EYE: dict[int, np.ndarray] = {}


def _eye(k: int) -> np.ndarray:
    """I_k, made once per size (read-only: LAPACK copies its right-hand side)."""
    if k not in _EYE:
        _EYE[k] = np.eye(k)
        _EYE[k].flags.writeable = False
    return _EYE[k]


_UPPER: dict[tuple[int, int], np.ndarray] = {}


def _upper(r: int, c: int) -> np.ndarray:
    """The 0/1 mask of the upper triangle of an r x c matrix, made once per shape."""
    if (r, c) not in _UPPER:
        _UPPER[(r, c)] = np.triu(np.ones((r, c)))
        _UPPER[(r, c)].flags.writeable = False
    return _UPPER[(r, c)]


def _inv(A: np.ndarray) -> np.ndarray:
    """A^-1 of a small (p x p) SPD matrix by Cholesky, symmetrised; LinAlgError if A is not
    positive definite (the literal chain then decides)."""
    c, info = _potrf(A, lower=1, clean=0)
    if info != 0:
        raise np.linalg.LinAlgError("not positive definite")
    X, info = _potrs(c, _eye(A.shape[0]), lower=1)
    return 0.5 * (X + X.T)


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """slice(a, b) if idx is a, a + 1, ..., b - 1 (indexing gives the same entries, as a
    view), else idx."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


def _eigvalsh(A: np.ndarray) -> np.ndarray:
    """Eigenvalues of a symmetric matrix (ascending)."""
    w, _, info = _syevd(A, compute_v=0, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError("eigenvalues did not converge")
    return w


def _identity_plus_lowrank_eigs(U: np.ndarray, Phi: np.ndarray) -> np.ndarray:
    """Eigenvalues (ascending) of I_n + U Phi U^T (Phi symmetric) that can differ from 1, with
    1 itself when U has fewer columns than rows: U = Q R, spectrum = 1 and eig(I + R Phi R^T)
    (LAPACK reads the lower triangle of the symmetric core)."""
    n, k = U.shape
    qr, _, _, info = _geqrf(U)
    if info != 0:
        raise np.linalg.LinAlgError("QR failed")
    kk = min(n, k)
    R = qr[:kk] * _upper(kk, k)  # economic R: (min(n, k), k)
    lam = 1.0 + _eigvalsh(R @ Phi @ R.T)
    if R.shape[0] < n:  # 1 is in the spectrum: keep the order
        lam = np.array([min(lam[0], 1.0), max(lam[-1], 1.0)])
    return lam


def higher_level_blocks(
    G: Any, Gd: Any, Linv: list, ends: list[int], out: tuple[Any, Any, Any], Bs: list, Bds: list
) -> None:
    """The higher levels k < r of a structured chain from the Gram matrix G = A M^-1 A^T of
    A = J^aug_{r-1}, its rate Gd and the inverses Linv[k] = (G_{<=k})^-1 of its leading blocks
    up to level k (``ends``: the levels' row offsets): ``out`` = (T, Tdot, blockdiag(Mbar_k))
    filled in place (T = I, Tdot = 0, Mbar = 0 on entry) -- Mbar_k the last diagonal block
    of Linv[k] (16), T = I - [B_k] below the diagonal (Jbar_up = T A (12)) -- and B_k =
    G_{k,<k} G_{<k}^-1, Bdot_k = (Gdot_{k,<k} - B_k Gdot_{<k}) G_{<k}^-1 (13) of the levels
    k > 1 appended to ``Bs``, ``Bds``. NumPy arrays or CasADi SX."""
    T, Td, Mbd = out
    for k, Lk in enumerate(Linv):
        a, b = ends[k], ends[k + 1]
        Mbd[a:b, a:b] = Lk[a:b, a:b]
        if k == 0:
            continue
        Li = Linv[k - 1]
        B = G[a:b, :a] @ Li
        Bd = (Gd[a:b, :a] - B @ Gd[:a, :a]) @ Li
        T[a:b, :a] = -B
        Td[a:b, :a] = -Bd
        Bs.append(B)
        Bds.append(Bd)


def higher_levels(
    ends: list[int],
    blocks: tuple[Any, Any, list, list],
    vectors: tuple[Any, Any, Any],
    maps: tuple[Any, Any],
    mbar_inv: Callable[[slice], Callable[[], Any]],
) -> list[Level]:
    """The :class:`Level` of every higher level k < r of a structured chain (rows
    ``ends[k]:ends[k + 1]`` of the stacked higher levels): ``blocks`` = (blockdiag(Mbar_k),
    H (its diagonal blocks mu_kk + delta_kk), B_k, Bdot_k per level), ``vectors`` = (A zeta,
    Jbar_up zeta, Jbar^-1_up^T (C + D_L) zeta - Mbar Jbardot_up zeta), ``maps`` = (Jbar_up,
    the column blocks of Jbar^-1), ``mbar_inv(rows)`` the level's Mbar_k^-1. NumPy or SX."""
    Mbd, H, Bs, Bds = blocks
    Az, v_up, coupling_up = vectors
    Jbar_up, Ji = maps
    levels = []
    for k in range(len(ends) - 1):
        sl = slice(ends[k], ends[k + 1])
        Hk = H[sl, sl]
        levels.append(
            Level(
                Mbar=Mbd[sl, sl],
                h=Hk,
                B=Bs[k],
                Bdot=Bds[k],
                xdot=Az[sl],
                v=v_up[sl],
                coupling=coupling_up[sl] - Hk @ v_up[sl],
                JbarT=Jbar_up[sl, :].T.__matmul__,
                Jbar_inv_T=Ji[:, sl].T.__matmul__,
                Mbar_inv=mbar_inv(sl),
            )
        )
    return levels


class LazyDiagnostics:
    """``last`` and ``diagnostics()`` of a step that makes its diagnostics dictionary on the
    first request after a step (``_diag`` None; ``_make_diag`` builds it)."""

    _diag: dict[str, np.ndarray] | None

    def _make_diag(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    @property
    def last(self) -> dict[str, np.ndarray]:
        """The diagnostics of the last step (the keys of :attr:`NumpyStep.last`)."""
        if self._diag is None:
            self._diag = self._make_diag()
        return self._diag

    def diagnostics(self) -> dict[str, np.ndarray]:
        return {key: np.array(val, copy=True) for key, val in self.last.items()}


class StructuredStep(LazyDiagnostics):
    """tau of (19)-(20) at (t, q, v), the chain in O(n^2) per level (module doc)."""

    def __init__(self, ctl: TaskPriorityController) -> None:
        why = structured_support(ctl)
        if why is not None:
            raise ControllerError(f"projectors='structured' cannot take this stack: {why}")
        self.ctl = ctl
        self.oracle = NumpyStep(ctl)  # decides flagged steps exactly (and raises / warns)
        self.fallbacks = 0
        self.build: str | None = None  # nothing is compiled
        self.checks_state = False  # the controller checks the state first
        self.checks = ctl.policy.action != "ignore"
        # no ProjectorChain is built (the oracle's, after a fallback)
        self.chain: ProjectorChain | None = None
        self._S: np.ndarray | None = None  # the selector J_r, fixed at the first step
        self._iJ = np.zeros(0, dtype=int)
        self._iB = np.zeros(0, dtype=int)
        # the same index sets as slices where they are contiguous (views instead of copies)
        self._sJ: slice | np.ndarray = self._iJ
        self._sB: slice | np.ndarray = self._iB
        self._a4: tuple[np.ndarray, ...] | None = None  # constant parts of the A4 matrices
        self._law = checked_law(ctl)
        self._last: tuple[Any, ...] = ()
        self._diag: dict[str, np.ndarray] | None = {}
        # M, C, D_L, g in O(n^2) where the model offers it (protocols.CompositeModel)
        self._composite = not missing(ctl.model, CompositeModel)

    def fusion(self) -> StepFusion:
        """Not fused: the structured chain runs in NumPy."""
        return StepFusion(None, reason="backend='numpy' (the readable step runs in Python)")

    # ------------------------------------------------------------------ the selector
    def _selector(self, Jr: np.ndarray, Jdr: np.ndarray) -> None:
        """Index sets I_J (rows of J_r) and I_B (the rest) at the first step; later steps check
        that J_r is the same selector (cheap) and Jdot_r = 0."""
        name = self.ctl.names[-1]
        if self._S is None:
            rows_ok = np.all((Jr == 0.0) | (Jr == 1.0)) and np.all(Jr.sum(axis=1) == 1.0)
            iJ = np.argmax(Jr, axis=1)
            if not rows_ok or len(set(iJ.tolist())) != Jr.shape[0]:
                raise ControllerError(
                    f"projectors='structured': the last level {name!r} must have a selector "
                    "Jacobian (distinct rows of the identity); use projectors='dense'"
                )
            self._iJ = iJ
            self._iB = np.setdiff1d(np.arange(Jr.shape[1]), iJ)
            self._sJ, self._sB = _as_slice(self._iJ), _as_slice(self._iB)
            self._S = Jr.copy()
        elif not np.array_equal(Jr, self._S):  # J_r == S exactly (S is 0 / 1)
            raise ControllerError(
                f"projectors='structured': the Jacobian of the last level {name!r} changed "
                "(no longer the selector of the first step); use projectors='dense'"
            )
        if Jdr.any():
            raise ControllerError(
                f"projectors='structured': the last level {name!r} has Jdot != 0 (not a "
                "constant selector); use projectors='dense'"
            )

    # ------------------------------------------------------------------ one step
    def model_terms(
        self, q: np.ndarray, v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """M, C, D_L (n x n) and g (n,) of the controller model as float arrays, from
        ``composite_terms`` where the model offers it; ShapeError for a wrong shape."""
        ctl = self.ctl
        if self._composite:
            M, C, D, g = ctl.model.composite_terms(q, v)
        else:
            terms = ctl.model.terms(q, v)
            M, C, D, g = terms.M, terms.C, terms.D_L, terms.g
        n = ctl.nv
        g = np.asarray(g, dtype=float)
        if g.shape != (n,):
            raise ShapeError(f"model g must have shape ({n},), got {g.shape}")
        M = np.asarray(M, dtype=float)
        C = np.asarray(C, dtype=float)
        D = np.asarray(D, dtype=float)
        for label, X in (("M", M), ("C", C), ("D_L", D)):
            if X.shape != (n, n):
                raise ShapeError(f"{label} must have shape {(n, n)}, got {X.shape}")
        return M, C, D, g

    def command(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        ctl = self.ctl
        M, C, D, g = self.model_terms(q, v)
        state = ctl.stack.evaluate(q, v)
        J = [np.asarray(Jk, dtype=float) for Jk in state.J]
        Jd = [np.asarray(Jk, dtype=float) for Jk in state.Jdot]
        self._selector(J[-1], Jd[-1])
        if not math.isfinite(float(M.sum() + C.sum() + D.sum())):
            return self._fallback(t, q, v)  # the literal chain names the non-finite term
        try:
            levels, sigma_min, cond = self._chain(M, C, D, J, Jd, v)
        except np.linalg.LinAlgError:  # M not PD, or Assumption 4 lost: the oracle says which
            return self._fallback(t, q, v)
        if self.checks and self._flagged(sigma_min, cond):
            return self._fallback(t, q, v)
        x_d, x_tilde, out = run_levels(ctl, self._law, levels, g, state.x, t, q, v)
        if not np.all(np.isfinite(out.tau)):
            return self._fallback(t, q, v)
        self._last = (t, x_d, x_tilde, out, g.copy(), sigma_min, cond)
        self._diag = None  # the dictionary is made when asked for
        return out.tau.copy()

    def _chain(self, M, C, D, J, Jd, zeta) -> tuple[list[Level], np.ndarray, float]:
        """The levels of the structured chain (Mbar_i, h_ii, B_i, Bdot_i, coupling_i,
        Jbar_i^T, xdot_i, v_i, the Jbar^-1 blocks and Mbar_i^-1 as products, module doc) for
        the level loop, sigma_min(Jbar_i) per level and cond(Jbar). Two Cholesky solves in
        all, on p columns each; the higher levels from the p x p Gram matrix G = A M^-1 A^T and
        its rate. Written for few NumPy calls (each costs ~1-3 us of Python, more than its
        arithmetic here)."""
        r = len(J)
        dims = [Jk.shape[0] for Jk in J]
        ends = [0]
        for d in dims[:-1]:
            ends.append(ends[-1] + d)
        p = ends[-1]
        cM, info = _potrf(M, lower=1, clean=0)  # the only O(n^3) (n^3 / 3 flops)
        if info != 0:
            raise np.linalg.LinAlgError("M is not positive definite")
        AAd = np.concatenate(J[:-1] + Jd[:-1])  # [J^aug_{r-1}; its rate] (2p, n)
        A, Ad = AAd[:p], AAd[p:]
        n = M.shape[0]
        MCD = np.empty((2, n, n))  # [M, C + D]: their Q products in one batched call
        MCD[0] = M
        CD = np.add(C, D, out=MCD[1])
        WAT, _ = _potrs(cM, A.T, lower=1)  # M^-1 A^T
        # Z = M^-1 Adot^T + d/dt(M^-1) A^T = M^-1 (Adot^T - Mdot M^-1 A^T), Mdot = C + C^T
        Z, _ = _potrs(cM, Ad.T - (C + C.T) @ WAT, lower=1)
        K = AAd @ np.concatenate((WAT, Z), axis=1)  # [[A WAT, A Z], [Ad WAT, Ad Z]]
        G = K[:p, :p]
        G = 0.5 * (G + G.T)  # A M^-1 A^T
        Gd = K[p:, :p] + K[:p, p:]  # d/dt G = Ad M^-1 A^T + A Z
        Gd = 0.5 * (Gd + Gd.T)
        zz = AAd @ zeta  # [A zeta; Adot zeta]
        Az = zz[:p]
        # levels k < r: B_k = G_{k,<k} G_{<k}^-1 (13), Bdot_k = (Gdot_{k,<k} - B_k Gdot_{<k})
        # G_{<k}^-1; T = I - [B_k] (unit lower block-triangular), Jbar_up = T A (12)
        # Linv[k] = (G_{<=k})^-1, the leading blocks up to level k; its last diagonal block is
        # Mbar_k = (G_kk - G_{k,<k} G_{<k}^-1 G_{<k,k})^-1 (16) (T G T^T = blockdiag(Mbar_k^-1))
        Linv = [_inv(G[: ends[k + 1], : ends[k + 1]]) for k in range(r - 1)]
        T = np.eye(p)
        Td = np.zeros((p, p))
        Mbd = np.zeros((p, p))
        Bs: list[np.ndarray] = [np.zeros((dims[0], 0))]
        Bds: list[np.ndarray] = [np.zeros((dims[0], 0))]
        higher_level_blocks(G, Gd, Linv, ends, (T, Td, Mbd), Bs, Bds)
        Jbar_up = T @ A
        Jbard_up = T @ Ad + Td @ A
        Ji = WAT @ (T.T @ Mbd)  # the column blocks of Jbar^-1 of the higher levels
        CDX = CD @ np.concatenate((Ji, zeta[:, None]), axis=1)  # (C + D_L) [Ji, zeta]
        c = CDX[:, p]
        H = Ji.T @ CDX[:, :p] - Mbd @ (Jbard_up @ Ji)  # diagonal blocks: mu_kk + delta_kk (17)
        v_up = T @ Az  # Jbar_up zeta
        coupling_up = Ji.T @ c - Mbd @ (Jbard_up @ zeta)
        sig = np.empty(r)
        levels = higher_levels(
            ends,
            (Mbd, H, Bs, Bds),
            (Az, v_up, coupling_up),
            (Jbar_up, Ji),
            lambda sl: functools.partial(solver, Mbd[sl, sl], "Mbar^-1"),
        )
        sig[: r - 1] = self._upper_sigma_min(Jbar_up, ends)
        last, B_r = self._selector_level(A, Ad, WAT, Z, Linv[-1], Gd, MCD, c, zeta, zz)
        levels.append(last)
        sig[r - 1], cond = self._assumption4_numbers(A, A[:, self._sJ], B_r, T)
        return levels, sig, cond

    @staticmethod
    def _upper_sigma_min(Jbar_up: np.ndarray, ends: list[int]) -> list[float]:
        """sigma_min(Jbar_k) of the levels k < r from the Gram matrix Jbar_up Jbar_up^T."""
        Gram = Jbar_up @ Jbar_up.T
        out = []
        for a, b in itertools.pairwise(ends):
            out.append(math.sqrt(max(_eigvalsh(Gram[a:b, a:b])[0], 0.0)))
        return out

    def _selector_level(self, A, Ad, WAT, Z, Gi, Gd, MCD, c, zeta, zz) -> tuple[Level, Any]:
        """The selector level r of the structured chain (module doc) and its B_r, from the
        higher levels' A, Adot, W = M^-1 A^T, Z, G^-1, Gdot, [M, C + D_L], (C + D_L) zeta and
        [A zeta; Adot zeta]: J^{M+} = M^-1 A^T G^-1 of A, Q = [-A_B^-1 A_J ; I] (rows I_B ;
        I_J), never an m x m inverse; S J^{M+} and S d/dt J^{M+} (Jdot_r = 0)."""
        sJ, sB, iJ = self._sJ, self._sB, self._iJ
        p = A.shape[0]
        Az, Adz = zz[:p], zz[p:]
        B = WAT[sJ] @ Gi
        Bd = (Z[sJ] - B @ Gd) @ Gi  # S d/dt(M^-1 A^T) G^-1 - B Gdot G^-1
        _, _, Rm, info = _gesv(A[:, sB], A[:, sJ])  # A_B^-1 A_J (p x m)
        if info != 0:  # J^aug_r singular (Assumption 4): the literal chain says how
            raise np.linalg.LinAlgError("A_B is singular")
        XQ = MCD[:, :, sJ] - MCD[:, :, sB] @ Rm  # [M Q, (C + D_L) Q]
        QXQ = XQ[:, sJ] - Rm.T @ XQ[:, sB]  # [Q^T M Q, Q^T (C + D_L) Q]
        Mbar = QXQ[0]
        Mbar = 0.5 * (Mbar + Mbar.T)  # (16)
        AdQ = Ad[:, sJ] - Ad[:, sB] @ Rm
        h = QXQ[1] + (Mbar @ B) @ AdQ  # (17), Jbardot_r Q = -B_r Adot Q
        v_r = zeta[sJ] - B @ Az
        Jbard_z = -(Bd @ Az) - B @ Adz

        def JbarT_r(w: np.ndarray) -> np.ndarray:
            y = -(A.T @ (B.T @ w))  # Jbar_r^T w = S^T w - A^T B_r^T w
            y[iJ] += w
            return y

        level = Level(
            Mbar=Mbar,
            h=h,
            B=B,
            Bdot=Bd,
            xdot=zeta[sJ],
            v=v_r,
            coupling=(c[sJ] - Rm.T @ c[sB]) - Mbar @ Jbard_z - h @ v_r,
            JbarT=JbarT_r,
            Jbar_inv_T=lambda tau: tau[sJ] - Rm.T @ tau[sB],  # Q^T tau (Jbar^-1_r = Q)
            Mbar_inv=None,  # the last level's acceleration is never needed
        )
        return level, B

    def _assumption4_numbers(self, A, A_J, B, T) -> tuple[float, float]:
        """sigma_min(Jbar_r) and cond(Jbar) from identity-plus-low-rank Gram matrices
        (Jbar_up = T A)."""
        p, n = A.shape
        m = B.shape[0]
        if self._a4 is None:  # the constant parts, made once
            eye = np.eye(p)
            Phi = np.zeros((2 * p, 2 * p))
            Phi[:p, p:] = Phi[p:, :p] = -eye
            V = np.zeros((n, 3 * p))
            V[self._iB, np.arange(p)] = 1.0  # E_B
            Psi = np.zeros((3 * p, 3 * p))
            Psi[:p, :p] = -eye
            Psi[p : 2 * p, 2 * p :] = Psi[2 * p :, p : 2 * p] = -eye
            self._a4 = (Phi, V, Psi)
        Phi, V, Psi = (X.copy() for X in self._a4)
        # Jbar_r Jbar_r^T = I - B A_J - A_J^T B^T + B A A^T B^T = I + U Phi U^T
        Phi[:p, :p] = A @ A.T
        lam_r = _identity_plus_lowrank_eigs(np.concatenate((B, A_J.T), axis=1), Phi)
        # Jbar^T Jbar = I - E_B E_B^T + A^T (T^T T + B^T B) A - A^T B^T S - S^T B A
        #             = I + V Psi V^T,  V = [E_B, A^T, S^T B_r]
        V[:, p : 2 * p] = A.T
        V[self._sJ, 2 * p :] = B  # S^T B_r
        Psi[p : 2 * p, p : 2 * p] = T.T @ T + B.T @ B
        lam = _identity_plus_lowrank_eigs(V, Psi)
        sig_r = math.sqrt(max(lam_r[0], 0.0)) if m else math.inf
        lo, hi = max(lam[0], 0.0), lam[-1]
        cond = math.sqrt(hi / lo) if lo > 0 else math.inf
        return sig_r, cond

    def _flagged(self, sigma_min: np.ndarray, cond: float) -> bool:
        """Conservative Assumption-4 test (module doc): True hands the step to the oracle."""
        policy = self.ctl.policy
        return bool(
            np.any(sigma_min < SIGMA_MARGIN * policy.min_singular_value)
            or cond > policy.max_condition / COND_MARGIN
        )

    def _fallback(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Redo the step with the literal chain (raises or warns as it does)."""
        self.fallbacks += 1
        with warnings.catch_warnings():
            warnings.simplefilter("always", SingularityWarning)
            tau = self.oracle.command(t, q, v)
        self.chain = self.oracle.chain
        self._last = ()
        self._diag = self.oracle.last
        return tau

    # ------------------------------------------------------------------ diagnostics
    def _make_diag(self) -> dict[str, np.ndarray]:
        return level_diagnostics(*self._last)
