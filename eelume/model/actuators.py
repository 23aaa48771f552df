"""Thruster and joint-motor allocation with saturation.

The actuator matrix B(q) (nv x n_u, from :meth:`eelume.model.vehicle.VehicleModel.terms`) maps the
actuator commands u = [thrusts (N); joint torques (N m)] to the generalized force tau = B u.
A thruster k on link j pushing along its frame's x axis d contributes the column
J_t^T e_1 = J_j^T [d; p x d] (J_t: LOCAL Jacobian of the thruster frame).

Allocation is the (optionally weighted) least-squares solution u = W^-1/2 (B W^-1/2)^+ tau,
i.e. the minimum-norm u (in the W metric) that reproduces tau exactly when tau is in the range
of B. Saturation, chosen per allocator:

* ``"clip"``: each command is clipped at its own limit. Cheap, but where B is ill-conditioned
  (the Eelume's base-thruster block has sigma_min = 0.025 in the study's start pose) clipping a
  few thrusters turns the applied tau far away from the commanded one;
* ``"scale"``: the whole command vector is scaled by the largest alpha <= 1 that respects every
  limit, so tau_applied = alpha tau keeps the direction of the command (and so the strict task
  priorities); only its magnitude is lost while saturated;
* ``"priority"``: keep as much of the higher priority levels as the limits allow and give up the
  lowest levels first. Needs the levels of the command, ``allocate(B, tau, levels=[tau_g,
  tau_1, ..., tau_r])`` with tau = tau_g + sum_i tau_i (the controller's diagnostics ``tau_g``,
  ``tau_level_i``: tau_i = Jbar_i^T (F_i + coupling_i) of (19)-(20)); see
  :func:`priority_scales`. A feasible command is returned unchanged, as by every mode.

The applied force is tau = B u_sat and the result says which actuators saturated.

Backends (``Allocator(..., backend=...)``; the same :class:`Allocation` to ~1e-10 relative,
tests/test_model_backends.py):

* ``"numpy"``: ``numpy.linalg.lstsq`` (an SVD) and the saturation in NumPy, ~30-45 us per call
  for the Eelume -- the readable oracle;
* ``"compiled"`` (default): where B W^-1/2 has full row rank (nv <= n_u, the usual case) the same
  u follows from the normal equations, u = W^-1/2 Bw^T (Bw Bw^T)^-1 tau, evaluated with the
  saturation and the residual in ONE compiled call (~10 us,
  :class:`eelume.model._compiled.CompiledAllocation`, built on first use for each nv). Where the
  Cholesky factorisation of Bw Bw^T is not safe (nv > n_u, or its smallest pivot below 1e-12 of
  the largest: rank deficient or badly conditioned B) that allocation falls back to ``lstsq``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from eelume.errors import ParameterError, ShapeError
from eelume.model.vehicle import check_backend, check_build

if TYPE_CHECKING:
    from eelume.model._compiled import CompiledAllocation

__all__ = ["SATURATION_MODES", "Allocation", "Allocator", "priority_scales"]

SATURATION_MODES = ("clip", "scale", "priority")


def _largest_scales(base: np.ndarray, step: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """Per row l, the largest alpha in [0, 1] with |base_l + alpha step_l| <= limits
    elementwise, or NaN where no alpha in [0, 1] is feasible (rows: (L, n_u)).

    Per actuator the feasible alphas are one interval (linear in alpha); their intersection
    with [0, 1] is an interval whose upper end is the answer when it is not empty."""
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (-limits - base) / step
        b = (limits - base) / step
    zero = step == 0  # feasible for every alpha or for none
    inside = np.abs(base) <= limits
    lo = np.where(zero, np.where(inside, -np.inf, np.inf), np.minimum(a, b))
    hi = np.where(zero, np.where(inside, np.inf, -np.inf), np.maximum(a, b))
    alpha_hi = np.minimum(1.0, hi.min(axis=1))
    alpha_lo = np.maximum(0.0, lo.max(axis=1))
    return np.where(alpha_hi >= alpha_lo, alpha_hi, np.nan)


def priority_scales(u_levels: np.ndarray, limits: np.ndarray) -> tuple[np.ndarray, bool]:
    """Per-level scales of priority-preserving saturation (``saturation="priority"``).

    ``u_levels`` (L, n_u): the minimum-norm commands P tau_l of the levels l = 0 (g), 1 .. r
    (priority order, level r the lowest); ``limits`` (n_u,). Returns (scales (L,), fallback).

    Level r is scaled first: u(alpha_r) = sum_{l<r} u_l + alpha_r u_r with the largest alpha_r
    in [0, 1] such that |u_j| <= lim_j for every actuator j (closed form:
    :func:`_largest_scales`); if no alpha_r in [0, 1] is feasible, alpha_r = 0 and level r-1 is
    scaled the same way, and so on up to level 1. The levels above the scaled one are kept
    WHOLE (scale 1), the levels below it are dropped (scale 0). If even u_0 (gravity alone) is
    infeasible, every level 1..r is dropped and u_0 is scaled as by ``"scale"``: scales =
    [beta, 0, ..., 0] and ``fallback`` = True.

    NOT done: the issue's null-space refinement (u + N_B z, pulling actuators away from their
    limits before scaling anything); the scales are those of the minimum-norm commands.
    """
    L = u_levels.shape[0]
    scales = np.ones(L)
    cumulative = np.cumsum(u_levels, axis=0)  # cumulative[l] = sum_{i<=l} u_i
    alphas = _largest_scales(cumulative[:-1], u_levels[1:], limits)  # alphas[l-1]: level l
    feasible = np.flatnonzero(~np.isnan(alphas))
    if feasible.size:
        level = int(feasible[-1]) + 1  # the lowest level that can be kept in part
        scales[level] = alphas[level - 1]
        scales[level + 1 :] = 0.0
        return scales, False
    scales[1:] = 0.0
    u0 = np.abs(u_levels[0])
    over = u0 > limits
    scales[0] = float(np.min(limits[over] / u0[over])) if over.any() else 1.0
    return scales, bool(over.any())


@dataclass(frozen=True)
class Allocation:
    """One allocation: commands before and after saturation, and what was applied."""

    u: np.ndarray  # unsaturated commands (n_u,) [N | N m]
    u_sat: np.ndarray  # commands within the limits (n_u,)
    tau_applied: np.ndarray  # B u_sat (nv,)
    saturated: np.ndarray  # bool (n_u,): |u| > limit
    residual: float  # ||B u - tau|| : > 0 when tau is not in the range of B
    # "priority" only: the scale of each level [tau_g, tau_1, .., tau_r] (1.0 = kept whole),
    # u_sat = sum_l level_scale[l] P tau_l; None for the other modes
    level_scale: np.ndarray | None = None
    # "priority" only: True when even tau_g alone was infeasible and was scaled as by "scale"
    priority_fallback: bool = False

    @property
    def any_saturated(self) -> bool:
        return bool(self.saturated.any())


class Allocator:
    """Least-squares allocation u = B^+ tau with per-actuator weights and limits.

    ``limits``: |u_k| <= limits[k] (N or N m; ``inf`` for none). ``weights``: positive, the
    cost sum w_k u_k^2 (default 1: plain minimum norm). ``saturation``: ``"clip"``,
    ``"scale"`` or ``"priority"`` (:meth:`allocate` then needs ``levels``).
    ``backend``: ``"compiled"`` (default) or ``"numpy"``; ``build``: how the compiled backend
    builds (:func:`eelume.codegen.compile_functions`). See the module doc.
    The compiled backend is not re-entrant (preallocated buffers): one allocator per thread.
    """

    def __init__(
        self,
        limits: np.ndarray,
        weights: np.ndarray | None = None,
        names: tuple[str, ...] = (),
        *,
        saturation: str = "clip",
        backend: str = "compiled",
        build: str = "auto",
    ) -> None:
        self.backend = check_backend(backend, "Allocator")
        self.build = check_build(build, "Allocator")
        if saturation not in SATURATION_MODES:
            raise ParameterError(
                f"saturation must be one of {SATURATION_MODES}, got {saturation!r}"
            )
        self.saturation = saturation
        limits = np.asarray(limits, dtype=float)
        if limits.ndim != 1 or np.any(~(limits > 0)):
            raise ParameterError(f"actuator limits must be positive (n_u,), got {limits}")
        self.limits = limits
        self.n_u = limits.size
        w = np.ones(self.n_u) if weights is None else np.asarray(weights, dtype=float)
        if w.shape != (self.n_u,) or np.any(~(w > 0)) or not np.all(np.isfinite(w)):
            raise ParameterError(
                f"allocation weights must be {self.n_u} positive finite numbers, got {w}"
            )
        self.weights = w
        self._w_inv_sqrt = 1.0 / np.sqrt(w)
        self.names = names
        self._compiled: CompiledAllocation | None = None

    def replace(self, **changes: Any) -> Allocator:
        """A copy with options changed, e.g. ``replace(backend="numpy")``."""
        options: dict[str, Any] = {
            "limits": self.limits,
            "weights": self.weights,
            "names": self.names,
            "saturation": self.saturation,
            "backend": self.backend,
            "build": self.build,
        }
        unknown = set(changes) - set(options)
        if unknown:
            raise ParameterError(f"Allocator.replace: unknown option(s) {sorted(unknown)}")
        options.update(changes)
        return Allocator(**options)

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without the compiled functions (rebuilt on first use)."""
        state = self.__dict__.copy()
        state["_compiled"] = None
        return state

    def _check(self, B: np.ndarray, tau: np.ndarray) -> None:
        if B.ndim != 2 or B.shape[1] != self.n_u or tau.shape != (B.shape[0],):
            raise ShapeError(
                f"allocation: B must be (nv, {self.n_u}) and tau (nv,), got {B.shape} and "
                f"{tau.shape}"
            )

    def solve(self, B: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """The weighted least-squares commands u (n_u,) for tau (nv,), by the backend."""
        self._check(B, tau)
        if self.backend == "compiled":
            return self._allocate_unsaturated(B, tau).u
        return self._solve_lstsq(B, tau)

    def _solve_lstsq(self, B: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """u for tau (nv,), or the columns u_l for the columns tau_l of tau (nv, L)."""
        Bw = B * self._w_inv_sqrt
        y, *_ = np.linalg.lstsq(Bw, tau, rcond=None)
        return self._w_inv_sqrt * y if y.ndim == 1 else self._w_inv_sqrt[:, None] * y

    def allocate(
        self,
        B: np.ndarray,
        tau: np.ndarray,
        levels: np.ndarray | list[np.ndarray] | tuple[np.ndarray, ...] | None = None,
    ) -> Allocation:
        """Allocate, saturate at the limits, and report what was applied (module doc).

        ``levels``: the priority levels [tau_g, tau_1, ..., tau_r] of tau (each (nv,), summing
        to tau), needed by ``saturation="priority"`` (:func:`priority_scales`) and ignored by
        the other modes."""
        self._check(B, tau)
        if self.saturation == "priority":
            return self._allocate_priority(B, tau, levels)
        return self._allocate_unsaturated(B, tau)

    def _allocate_unsaturated(self, B: np.ndarray, tau: np.ndarray) -> Allocation:
        """The allocation by the backend (for ``"priority"`` its ``u_sat`` is the ``"scale"``
        one, replaced by :meth:`_allocate_priority` when saturated)."""
        return self._allocate_by_backend(B, tau)[0]

    def _allocate_by_backend(self, B: np.ndarray, tau: np.ndarray) -> tuple[Allocation, bool]:
        """(allocation, True if by the compiled normal equations / False if by lstsq)."""
        if self.backend == "compiled":
            out = self._compiled_allocation().allocate(B, tau)
            if out is not None:
                u, u_sat, applied, saturated, residual = out
                return Allocation(u, u_sat, applied, saturated, residual), True
        return self._allocate_lstsq(B, tau), False

    def _compiled_allocation(self) -> CompiledAllocation:
        if self._compiled is None:
            from eelume.model._compiled import CompiledAllocation

            mode = "scale" if self.saturation == "priority" else self.saturation
            self._compiled = CompiledAllocation(self._w_inv_sqrt, self.limits, mode, self.build)
        return self._compiled

    def symbolic(self, nv: int):
        """The compiled backend's allocation for nv DoF as an SX ``casadi.Function`` (B_T, tau)
        -> (u, u_sat, B u_sat, saturated, residual, pivots), for a compiled closed loop; a
        result is the allocator's only where u is finite and the smallest pivot exceeds
        ``MIN_PIVOT_RATIO`` of the largest (else :meth:`allocate` solves by lstsq).
        ParameterError for ``saturation="priority"`` (levels scaled in NumPy)."""
        if self.saturation == "priority":
            raise ParameterError(
                'saturation="priority" is not a single compiled function (its level scales '
                "are computed in NumPy); use allocate()"
            )
        return self._compiled_allocation().symbolic(nv)

    def _check_levels(self, B: np.ndarray, tau: np.ndarray, levels: Any) -> np.ndarray:
        if levels is None:
            raise ParameterError(
                'saturation="priority" needs the priority levels of the command: '
                "allocate(B, tau, levels=[tau_g, tau_level_1, ..., tau_level_r]) (the "
                "controller's diagnostics tau_g, tau_level_i); levels is missing"
            )
        try:
            T = np.asarray(levels, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"priority levels must be arrays of shape ({B.shape[0]},)") from exc
        if T.ndim != 2 or T.shape[0] < 1 or T.shape[1] != B.shape[0]:
            raise ShapeError(
                f"priority levels must be L >= 1 arrays of shape ({B.shape[0]},), got an array "
                f"of shape {T.shape}"
            )
        gap = float(np.abs(T.sum(axis=0) - tau).max())
        if not gap <= 1e-8 * max(1.0, float(np.abs(T).max())):  # also NaN / inf
            raise ParameterError(
                f"priority levels must be finite and sum to tau: they differ from it by "
                f"{gap:.3e} (levels of another command?)"
            )
        return T

    def _solve_levels(self, B: np.ndarray, T: np.ndarray, normal: bool) -> np.ndarray:
        """The minimum-norm commands P tau_l of every level (rows of T): (L, n_u), by the
        normal equations where the compiled backend could use them (``normal``; the same
        solve as its compiled function, here for several right-hand sides), else lstsq."""
        if normal:
            wis = self._w_inv_sqrt
            Bw = B * wis
            X = np.linalg.solve(Bw @ Bw.T, T.T)
            return (wis[:, None] * (Bw.T @ X)).T
        return self._solve_lstsq(B, T.T).T

    def _allocate_priority(self, B: np.ndarray, tau: np.ndarray, levels: Any) -> Allocation:
        """``"priority"``: :func:`priority_scales` of the levels' commands (both backends; the
        backend only solves u_l = P tau_l)."""
        T = self._check_levels(B, tau, levels)
        base, normal = self._allocate_by_backend(B, tau)
        if not base.any_saturated:  # feasible: unchanged, as by every mode
            return Allocation(
                base.u, base.u_sat, base.tau_applied, base.saturated, base.residual, np.ones(len(T))
            )
        u_levels = self._solve_levels(B, T, normal)
        scales, fallback = priority_scales(u_levels, self.limits)
        # clip: a rounding guard only (the scales keep |u_sat| <= limits up to rounding)
        u_sat = np.clip(scales @ u_levels, -self.limits, self.limits)
        return Allocation(
            u=base.u,
            u_sat=u_sat,
            tau_applied=B @ u_sat,
            saturated=base.saturated,
            residual=base.residual,
            level_scale=scales,
            priority_fallback=fallback,
        )

    def _allocate_lstsq(self, B: np.ndarray, tau: np.ndarray) -> Allocation:
        """The NumPy backend of :meth:`allocate` (and the compiled backend's fallback)."""
        u = self._solve_lstsq(B, tau)
        saturated = np.abs(u) > self.limits
        if self.saturation == "clip":
            u_sat = np.clip(u, -self.limits, self.limits)
        elif saturated.any():  # "scale" (and the base of "priority")
            u_sat = u * float(np.min(self.limits[saturated] / np.abs(u[saturated])))
        else:
            u_sat = u
        return Allocation(
            u=u,
            u_sat=u_sat,
            tau_applied=B @ u_sat,
            saturated=saturated,
            residual=float(np.linalg.norm(B @ u - tau)),
        )
