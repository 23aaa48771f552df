"""The dynamically consistent projector chain of the paper, Section III: (11)-(18), (23)-(24).

Everything the task-priority control law (19) needs at one state (q, zeta) is computed here, once,
from the controller model's M, C, D_L and the task stack's J_i, Jdot_i. The implementation mirrors
``docs/control.md`` line by line and favours clarity over speed: it is the oracle of any faster
path.

Notation (docs/control.md; paper levels are numbered 1..r, Python lists are indexed 0..r-1, so list
entry ``k`` belongs to paper level ``k + 1``):

- ``n = nv``; zeta = Pinocchio's ``v`` (body-fixed for a free flyer) [m/s, rad/s, rad/s].
- J^aug_i = [J_1; ...; J_i]                                                   (7)
- J^{M+} = M^-1 J^T (J M^-1 J^T)^-1, the dynamically consistent pseudo-inverse
- N_1 = I,  N_i = I - (J^aug_{i-1})^T (J^aug_{i-1, M+})^T                    (11)
- Jbar_i = J_i N_i^T                                                          (12)
- v_i = Jbar_i zeta = xdot_i - B_i xdot^aug_{i-1},  B_i = J_i J^aug_{i-1, M+}  (13)
- Jbar = [Jbar_1; ...; Jbar_r], v = Jbar zeta, vdot = Jbardot zeta + Jbar zetadot       (14)
- Mbar = Jbar^-T M Jbar^-1 = blockdiag(Mbar_i),  Mbar_i = (Jbar_i M^-1 Jbar_i^T)^-1     (16)
- Jbar^-1 = [M^-1 Jbar_1^T Mbar_1, ..., M^-1 Jbar_r^T Mbar_r]  (no general inverse)
- mu = Jbar^-T (C - M Jbar^-1 Jbardot) Jbar^-1,  delta = Jbar^-T D_L Jbar^-1            (17)
- gamma_i(a, b) = Gamma_i a + Psi_i b with
  Gamma_i = -[Mbar_i Bdot_i + (mu_ii + delta_ii) B_i],  Psi_i = -Mbar_i B_i              (23)-(24)

(The paper's (24b) prints Gamma_ij, Psi_ij with a plus sign and the OCR lost the overall sign;
docs/control.md fixes it: with these signs Mbar_i xddot_i + (mu_ii + delta_ii) xdot_i + gamma_i
= F_i.)

Time derivatives use Mdot = C + C^T (valid for any model with Mdot - 2C skew-symmetric):
Wdot = d/dt M^-1 = -M^-1 Mdot M^-1, Ldot = -L Sdot L for L = S^-1, S = J M^-1 J^T, and the product
rule.

Assumption 4 (no singularity) is checked while the chain is built, level by level: the smallest
singular value of each Jbar_i and cond(Jbar) are compared with a :class:`SingularityPolicy`.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg as sla

from controllers._levels import Level, solver, top_down
from eelume.errors import ControllerError, ShapeError, SingularityError, StateError

__all__ = ["ProjectorChain", "SingularityPolicy", "SingularityWarning"]


class SingularityWarning(RuntimeWarning):
    """Emitted instead of :class:`SingularityError` when the policy's action is ``"warn"``."""


@dataclass(frozen=True)
class SingularityPolicy:
    """What to do when the extended Jacobian approaches a singularity (paper Assumption 4).

    Attributes:
        action: ``"raise"`` a :class:`SingularityError` naming the level, ``"warn"`` with a
            :class:`SingularityWarning` and carry on, or ``"ignore"``.
        min_singular_value: level ``i`` is flagged when sigma_min(Jbar_i) falls below this value.
            Jbar_i maps zeta [m/s, rad/s] to the task velocity of level i, so the unit is the task's
            unit per unit of zeta (e.g. m per m for a position task, dimensionless for joints).
        max_condition: the chain is flagged when cond(Jbar) = sigma_max / sigma_min exceeds this;
            the level named is the one with the smallest sigma_min.

    Even with ``"warn"`` / ``"ignore"``, a level whose matrix can no longer be factored at all
    (numerically rank deficient) raises :class:`SingularityError`: there is nothing to compute.
    """

    action: Literal["raise", "warn", "ignore"] = "raise"
    min_singular_value: float = 1e-4
    max_condition: float = 1e8

    def __post_init__(self) -> None:
        if self.action not in ("raise", "warn", "ignore"):
            raise ControllerError(
                f"SingularityPolicy.action must be 'raise', 'warn' or 'ignore', got {self.action!r}"
            )
        for field in ("min_singular_value", "max_condition"):
            value = getattr(self, field)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ControllerError(
                    f"SingularityPolicy.{field} must be a positive finite number, got {value!r}"
                )

    def flag(self, message: str) -> None:
        """Apply the action to a detected (near-)singularity described by ``message``."""
        if self.action == "raise":
            raise SingularityError(message)
        if self.action == "warn":
            warnings.warn(message, SingularityWarning, stacklevel=4)


def _level_label(k: int, names: Sequence[str] | None) -> str:
    """'level 2 (orientation)' for list index k = 1."""
    if names is not None and k < len(names):
        return f"level {k + 1} ({names[k]!r})"
    return f"level {k + 1}"


class ProjectorChain:
    """All projector-chain quantities of equations (11)-(18), (23)-(24) at one state.

    Build it with the controller model's terms and the task stack's Jacobians at (q, zeta):
    ``ProjectorChain(M, C, D_L, J, Jdot, zeta)``. All results are plain NumPy attributes, computed
    eagerly in ``__init__`` (list entry ``k`` = paper level ``k + 1``):

    Inputs (copied): ``M``, ``C``, ``D_L`` (n, n); ``J[k]``, ``Jdot[k]`` (m_k, n); ``zeta`` (n,);
    ``Mdot`` = C + C^T (n, n).

    Per level k:
        ``J_aug[k]``        J^aug_{k+1} = [J_1; ...; J_{k+1}]                 (7)    (p_k + m_k, n)
        ``J_aug_Mpinv[k]``  (J^aug_k)^{M+}, higher levels' pseudo-inverse         (n, p_k)
        ``N[k]``            torque projector N_{k+1}                          (11)   (n, n)
        ``NT_dot[k]``       d/dt N_{k+1}^T                                           (n, n)
        ``Jbar_levels[k]``  extended Jacobian Jbar_{k+1} = J N^T              (12)   (m_k, n)
        ``Jbardot_levels[k]``                                                         (m_k, n)
        ``B[k]``, ``Bdot[k]`` B_{k+1} = J_{k+1} (J^aug_k)^{M+} and its derivative (13) (m_k, p_k)
        ``Mbar_blocks[k]``  Mbar_{k+1} = (Jbar M^-1 Jbar^T)^-1               (16)   (m_k, m_k)
        ``Jbar_inv_blocks[k]`` column block M^-1 Jbar^T Mbar of Jbar^-1              (n, m_k)
        ``v_levels[k]``     decoupled velocity v_{k+1} = Jbar_{k+1} zeta      (13)   (m_k,)
        ``xdot[k]``         task velocity J_{k+1} zeta                        (8)    (m_k,)
        ``Gamma[k]``, ``Psi[k]`` the two matrices of gamma_{k+1}            (23)-(24) (m_k, p_k)
        ``sigma_min[k]``    smallest singular value of Jbar_{k+1} (Assumption 4)

    where p_k = m_1 + ... + m_k (p_0 = 0: level 1 has zero-width B, Gamma, Psi).

    Whole chain: ``Jbar``, ``Jbar_inv``, ``Jbardot`` (n, n); ``Mbar`` = blockdiag(Mbar_i) (n, n);
    ``mu``, ``delta`` (n, n) of (17); ``v`` (n,) = Jbar zeta; ``cond`` = cond(Jbar).
    Methods: :meth:`mu_block`, :meth:`delta_block`, :meth:`gamma`, :meth:`Mbar_from_definition`.

    Units: J_i maps zeta to task velocities (m/s, rad/s); Mbar_i is a task-space inertia
    (kg for position rows, kg m^2 for angle rows); mu, delta in N s/m-like units (force per
    decoupled velocity).
    """

    def __init__(
        self,
        M: np.ndarray,
        C: np.ndarray,
        D_L: np.ndarray,
        J: Sequence[np.ndarray],
        Jdot: Sequence[np.ndarray],
        zeta: np.ndarray,
        *,
        policy: SingularityPolicy | None = None,
        names: Sequence[str] | None = None,
    ) -> None:
        self.policy = policy if policy is not None else SingularityPolicy()
        self.names = list(names) if names is not None else None
        self.M, self.C, self.D_L, self.zeta = self._check_model(M, C, D_L, zeta)
        n = self.n = self.M.shape[0]
        self.J, self.Jdot = self._check_tasks(J, Jdot, n)
        self.dims = tuple(Ji.shape[0] for Ji in self.J)
        self.r = len(self.J)
        if sum(self.dims) != n:
            raise ControllerError(
                f"Assumption 2: the task dimensions {self.dims} sum to {sum(self.dims)}, "
                f"but the system has n = nv = {n} degrees of freedom"
            )
        ends = np.cumsum(self.dims)
        self.slices = [slice(int(e - m), int(e)) for e, m in zip(ends, self.dims, strict=True)]

        # Mdot = C + C^T  (Mdot - 2C skew-symmetric, docs/control.md "Model (1)")
        self.Mdot = self.C + self.C.T
        try:
            self._M_factor = sla.cho_factor(self.M, lower=True, check_finite=False)
        except np.linalg.LinAlgError as exc:
            raise ControllerError("the model inertia matrix M is not positive definite") from exc

        self._build_levels()
        self._build_whole_chain()

    # ------------------------------------------------------------------ input checks
    @staticmethod
    def _check_model(M, C, D_L, zeta):
        M = np.array(M, dtype=float)
        if M.ndim != 2 or M.shape[0] != M.shape[1]:
            raise ShapeError(f"M must be a square (n, n) matrix, got shape {M.shape}")
        n = M.shape[0]
        C = np.array(C, dtype=float)
        D_L = np.array(D_L, dtype=float)
        zeta = np.array(zeta, dtype=float)
        for label, arr, shape in (("C", C, (n, n)), ("D_L", D_L, (n, n)), ("zeta", zeta, (n,))):
            if arr.shape != shape:
                raise ShapeError(f"{label} must have shape {shape}, got {arr.shape}")
        for label, arr in (("M", M), ("C", C), ("D_L", D_L), ("zeta", zeta)):
            if not np.all(np.isfinite(arr)):
                raise StateError(f"{label} has non-finite entries")
        return M, C, D_L, zeta

    def _check_tasks(self, J, Jdot, n):
        if len(J) != len(Jdot):
            raise ShapeError(f"got {len(J)} task Jacobians but {len(Jdot)} time derivatives")
        if len(J) == 0:
            raise ControllerError("the task stack is empty")
        Js, Jds = [], []
        for k, (Jk, Jdk) in enumerate(zip(J, Jdot, strict=True)):
            Jk = np.array(Jk, dtype=float)
            Jdk = np.array(Jdk, dtype=float)
            label = _level_label(k, self.names)
            if Jk.ndim != 2 or Jk.shape[1] != n or Jk.shape[0] == 0:
                raise ShapeError(f"{label}: J must have shape (m_i, {n}), got {Jk.shape}")
            if Jdk.shape != Jk.shape:
                raise ShapeError(f"{label}: Jdot must have shape {Jk.shape}, got {Jdk.shape}")
            if not (np.all(np.isfinite(Jk)) and np.all(np.isfinite(Jdk))):
                raise StateError(f"{label}: J or Jdot has non-finite entries")
            Js.append(Jk)
            Jds.append(Jdk)
        return Js, Jds

    # ------------------------------------------------------------------ helpers
    def _Minv(self, X: np.ndarray) -> np.ndarray:
        """M^-1 X by a Cholesky solve (M factored once)."""
        return sla.cho_solve(self._M_factor, X, check_finite=False)

    def _label(self, k: int) -> str:
        return _level_label(k, self.names)

    # ------------------------------------------------------------------ per level
    def _build_levels(self) -> None:
        n = self.n
        eye = np.eye(n)
        self.J_aug: list[np.ndarray] = []
        self.Jdot_aug: list[np.ndarray] = []
        self.J_aug_Mpinv: list[np.ndarray] = []
        self.J_aug_Mpinv_dot: list[np.ndarray] = []
        self.N: list[np.ndarray] = []
        self.NT_dot: list[np.ndarray] = []
        self.Jbar_levels: list[np.ndarray] = []
        self.Jbardot_levels: list[np.ndarray] = []
        self.B: list[np.ndarray] = []
        self.Bdot: list[np.ndarray] = []
        self.Mbar_blocks: list[np.ndarray] = []
        self.Jbar_inv_blocks: list[np.ndarray] = []
        self.sigma_min: list[float] = []

        for k in range(self.r):
            Jk, Jdk = self.J[k], self.Jdot[k]
            if k == 0:
                # N_1 = I (11): the top level is not projected.
                Jp = np.zeros((n, 0))
                Jp_dot = np.zeros((n, 0))
                NT = eye.copy()
                NT_dot = np.zeros((n, n))
            else:
                A, A_dot = self.J_aug[k - 1], self.Jdot_aug[k - 1]  # J^aug_{i-1} and its rate
                Jp, Jp_dot = self._dyn_consistent_pinv(A, A_dot, k)
                # N_i^T = I - J^aug_{i-1,M+} J^aug_{i-1}   (11, transposed)
                NT = eye - Jp @ A
                # d/dt N_i^T = -(d/dt J^aug_{i-1,M+}) J^aug_{i-1} - J^aug_{i-1,M+} Jdot^aug_{i-1}
                NT_dot = -(Jp_dot @ A + Jp @ A_dot)

            # (12) Jbar_i = J_i N_i^T and its derivative Jdot_i N_i^T + J_i Ndot_i^T
            Jbar_k = Jk @ NT
            Jbardot_k = Jdk @ NT + Jk @ NT_dot
            # (13) B_i = J_i J^aug_{i-1,M+},
            #      Bdot_i = Jdot_i J^aug_{i-1,M+} + J_i d/dt J^aug_{i-1,M+}
            B_k = Jk @ Jp
            Bdot_k = Jdk @ Jp + Jk @ Jp_dot

            # Assumption 4, level by level, before anything is inverted with this level.
            sig = np.linalg.svd(Jbar_k, compute_uv=False)
            smin = float(sig[-1])
            self.sigma_min.append(smin)
            if smin < self.policy.min_singular_value:
                self.policy.flag(
                    f"Assumption 4 violated at {self._label(k)}: the extended Jacobian "
                    f"Jbar_{k + 1} lost rank (smallest singular value {smin:.3e} < "
                    f"{self.policy.min_singular_value:.3e})"
                )

            # (16) Mbar_i = (Jbar_i M^-1 Jbar_i^T)^-1, and the column block M^-1 Jbar_i^T Mbar_i
            Minv_JbarT = self._Minv(Jbar_k.T)
            Mbar_inv_k = Jbar_k @ Minv_JbarT
            Mbar_inv_k = 0.5 * (Mbar_inv_k + Mbar_inv_k.T)
            try:
                f = sla.cho_factor(Mbar_inv_k, lower=True, check_finite=False)
            except np.linalg.LinAlgError as exc:
                raise SingularityError(
                    f"Assumption 4 violated at {self._label(k)}: Jbar_{k + 1} M^-1 Jbar_{k + 1}^T "
                    f"is singular (smallest singular value of Jbar_{k + 1}: {smin:.3e})"
                ) from exc
            Mbar_k = sla.cho_solve(f, np.eye(Jk.shape[0]), check_finite=False)
            Mbar_k = 0.5 * (Mbar_k + Mbar_k.T)

            self.J_aug.append(Jk if k == 0 else np.vstack([self.J_aug[k - 1], Jk]))
            self.Jdot_aug.append(Jdk if k == 0 else np.vstack([self.Jdot_aug[k - 1], Jdk]))
            self.J_aug_Mpinv.append(Jp)
            self.J_aug_Mpinv_dot.append(Jp_dot)
            self.N.append(NT.T)
            self.NT_dot.append(NT_dot)
            self.Jbar_levels.append(Jbar_k)
            self.Jbardot_levels.append(Jbardot_k)
            self.B.append(B_k)
            self.Bdot.append(Bdot_k)
            self.Mbar_blocks.append(Mbar_k)
            self.Jbar_inv_blocks.append(Minv_JbarT @ Mbar_k)

    def _dyn_consistent_pinv(
        self, A: np.ndarray, A_dot: np.ndarray, k: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """A^{M+} = M^-1 A^T L with L = (A M^-1 A^T)^-1, and its time derivative (docs/control.md).

        d/dt A^{M+} = Wdot A^T L + W Adot^T L + W A^T Ldot,  W = M^-1, Wdot = -W Mdot W,
        Ldot = -L (Adot W A^T + A Wdot A^T + A W Adot^T) L.
        """
        W_AT = self._Minv(A.T)  # M^-1 A^T  (n, p)
        S = A @ W_AT
        S = 0.5 * (S + S.T)
        try:
            S_factor = sla.cho_factor(S, lower=True, check_finite=False)
        except np.linalg.LinAlgError as exc:
            weakest = int(np.argmin(self.sigma_min[:k]))
            raise SingularityError(
                f"Assumption 4 violated at {self._label(weakest)}: the augmented Jacobian "
                f"J^aug_{k} of levels 1..{k} is rank deficient (smallest singular value of "
                f"Jbar_{weakest + 1}: {self.sigma_min[weakest]:.3e})"
            ) from exc
        L = sla.cho_solve(S_factor, np.eye(S.shape[0]), check_finite=False)
        L = 0.5 * (L + L.T)
        Jp = W_AT @ L
        Wdot_AT = -self._Minv(self.Mdot @ W_AT)  # Wdot A^T = -M^-1 Mdot M^-1 A^T
        W_ATdot = self._Minv(A_dot.T)  # M^-1 Adot^T
        S_dot = A_dot @ W_AT + A @ Wdot_AT + A @ W_ATdot
        L_dot = -L @ S_dot @ L
        Jp_dot = Wdot_AT @ L + W_ATdot @ L + W_AT @ L_dot
        return Jp, Jp_dot

    # ------------------------------------------------------------------ whole chain
    def _build_whole_chain(self) -> None:
        self.Jbar = np.vstack(self.Jbar_levels)
        self.Jbardot = np.vstack(self.Jbardot_levels)
        # Jbar^-1 = [M^-1 Jbar_1^T Mbar_1, ..., M^-1 Jbar_r^T Mbar_r]   (docs/control.md, cheap)
        self.Jbar_inv = np.hstack(self.Jbar_inv_blocks)
        self.Mbar = np.zeros((self.n, self.n))  # blockdiag(Mbar_1, ..., Mbar_r)
        for sl, Mbar_k in zip(self.slices, self.Mbar_blocks, strict=True):
            self.Mbar[sl, sl] = Mbar_k

        sig = np.linalg.svd(self.Jbar, compute_uv=False)
        self.cond = float(sig[0] / sig[-1]) if sig[-1] > 0 else float("inf")
        if self.cond > self.policy.max_condition:
            worst = int(np.argmin(self.sigma_min))
            self.policy.flag(
                f"Assumption 4 violated: cond(Jbar) = {self.cond:.3e} > "
                f"{self.policy.max_condition:.3e}; weakest is {self._label(worst)} "
                f"(smallest singular value {self.sigma_min[worst]:.3e})"
            )

        Ji = self.Jbar_inv
        # (17) mu = Jbar^-T (C - M Jbar^-1 Jbardot) Jbar^-1,  delta = Jbar^-T D_L Jbar^-1
        self.mu = Ji.T @ (self.C - self.M @ Ji @ self.Jbardot) @ Ji
        self.delta = Ji.T @ self.D_L @ Ji

        # (13)/(14) decoupled velocities and task velocities
        self.v = self.Jbar @ self.zeta
        self.v_levels = [self.v[s] for s in self.slices]
        self.xdot = [Jk @ self.zeta for Jk in self.J]

        # (23)-(24) top-down coupling: gamma_i(a, b) = Gamma_i a + Psi_i b, the matrices of
        # controllers._levels.top_down (gamma_i(I, 0) = Gamma_i, gamma_i(0, I) = Psi_i)
        self.Gamma: list[np.ndarray] = []
        self.Psi: list[np.ndarray] = []
        for k in range(self.r):
            h_kk = self.mu_block(k, k) + self.delta_block(k, k)
            p = self.B[k].shape[1]
            I, O = np.eye(p), np.zeros((p, p))
            self.Gamma.append(top_down(self.Mbar_blocks[k], h_kk, self.B[k], self.Bdot[k], I, O))
            self.Psi.append(top_down(self.Mbar_blocks[k], h_kk, self.B[k], self.Bdot[k], O, I))

    # ------------------------------------------------------------------ accessors
    def mu_block(self, i: int, j: int) -> np.ndarray:
        """mu_ij (m_i, m_j) of (17); 0-based level indices."""
        return self.mu[self.slices[i], self.slices[j]]

    def delta_block(self, i: int, j: int) -> np.ndarray:
        """delta_ij (m_i, m_j) of (17); 0-based level indices."""
        return self.delta[self.slices[i], self.slices[j]]

    def gamma(self, k: int, xdot_aug_prev: np.ndarray, xddot_aug_prev: np.ndarray) -> np.ndarray:
        """gamma_i(a, b) = Gamma_i a + Psi_i b of (23)-(24) for 0-based level ``k``.

        ``xdot_aug_prev``, ``xddot_aug_prev``: stacked velocities/accelerations of levels 1..k,
        shape (p_k,) (empty for the top level, whose gamma is zero).
        """
        a = np.asarray(xdot_aug_prev, dtype=float).reshape(-1)
        b = np.asarray(xddot_aug_prev, dtype=float).reshape(-1)
        p = self.Gamma[k].shape[1]
        if a.shape != (p,) or b.shape != (p,):
            raise ShapeError(
                f"{self._label(k)}: gamma needs the stacked higher-level velocities and "
                f"accelerations of shape ({p},), got {a.shape} and {b.shape}"
            )
        return self.Gamma[k] @ a + self.Psi[k] @ b

    def levels(self) -> list[Level]:
        """The chain's levels for the controller's level loop (:func:`controllers._levels.
        level_loop`), read off the literal matrices: Mbar_i (16), h_i = mu_ii + delta_ii and
        the coupling sum_{j != i} (mu_ij + delta_ij) v_j of (17), (20), B_i, Bdot_i (13),
        Jbar_i^T, the column block of Jbar^-1 and Mbar_i^-1 by a solve."""
        out = []
        for k in range(self.r):
            Mbar_k = self.Mbar_blocks[k]
            coupling = np.zeros(self.dims[k])
            for j in range(self.r):
                if j != k:
                    coupling += (self.mu_block(k, j) + self.delta_block(k, j)) @ self.v_levels[j]
            out.append(
                Level(
                    Mbar=Mbar_k,
                    h=self.mu_block(k, k) + self.delta_block(k, k),
                    B=self.B[k],
                    Bdot=self.Bdot[k],
                    xdot=self.xdot[k],
                    v=self.v_levels[k],
                    coupling=coupling,
                    JbarT=self.Jbar_levels[k].T.__matmul__,
                    Jbar_inv_T=self.Jbar_inv_blocks[k].T.__matmul__,
                    Mbar_inv=functools.partial(solver, Mbar_k, "Mbar^-1"),
                )
            )
        return out

    def Mbar_from_definition(self) -> np.ndarray:
        """Mbar = Jbar^-T M Jbar^-1 as written in (16) (full matrix, for inspection/tests)."""
        return self.Jbar_inv.T @ self.M @ self.Jbar_inv

    @property
    def singular_values_min(self) -> np.ndarray:
        """sigma_min(Jbar_i) per level as an array (r,)."""
        return np.asarray(self.sigma_min)
