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
  priorities); only its magnitude is lost while saturated. ONE alpha for every actuator: a
  single joint motor at its torque limit shrinks the thrusters' commands (and every other
  joint's) by the same factor, even where they have room. That is what keeping the direction
  takes -- scaling thrusters and joint motors apart would turn tau_applied away from tau and
  mix the levels -- so it stays one factor; ``"priority"`` is the mode that gives up only what
  the limits force;
* ``"priority"``: the lexicographic optimum of the level scales (docs/control.md, "Actuator
  saturation"). Needs the levels of the command, ``allocate(B, tau, levels=[tau_g, tau_1, ...,
  tau_r])`` with tau = tau_g + sum_i tau_i (the controller's diagnostics ``tau_g``,
  ``tau_level_i``: tau_i = Jbar_i^T (F_i + coupling_i) of (19)-(20)); applies
  tau = sum_l s_l tau_l with s_0 (gravity) as large as any feasible command allows, then s_1
  as large as the limits allow with that s_0, and so on (:func:`priority_allocation`), the
  allocation null space (u + z n, B n = 0: 15 actuators for 14 DoF on the Eelume and the
  BlueVolta) free throughout. A lower level is kept wherever it costs the higher ones nothing,
  and may help them (its command can pull a saturated actuator back). A feasible command is
  returned unchanged, as by every mode. The allocation reports the level scales, the
  null-space shift and the actuators at a limit (``level_scale``, ``null_shift``,
  ``at_limit``).

The applied force is tau = B u_sat and the result says which actuators saturated.

Backends (``Allocator(..., backend=...)``; the same :class:`Allocation` to ~1e-10 relative,
tests/test_model_backends.py):

* ``"numpy"``: ``numpy.linalg.lstsq`` (an SVD) and the saturation in NumPy, ~30-45 us per call
  for the Eelume -- the readable oracle;
* ``"compiled"`` (default): where B W^-1/2 has full row rank (nv <= n_u, the usual case) the same
  u follows from the normal equations, u = W^-1/2 Bw^T (Bw Bw^T)^-1 tau, evaluated with the
  saturation and the residual in ONE compiled call (~10 us,
  :class:`eelume.model._compiled_allocation.CompiledAllocation`, built on first use for each
  nv). Where the Cholesky factorisation of Bw Bw^T is not safe (nv > n_u, or its smallest
  pivot below 1e-12 of the largest: rank deficient or badly conditioned B) that allocation
  falls back to ``lstsq``.
  ``"priority"`` of a saturated command adds one compiled call
  (:class:`eelume.model._compiled_priority.CompiledPriorityAllocation`: an active-set method of
  fixed size on the linear programme of the scales, ~10 us at -O2), where the NumPy backend
  solves one HiGHS linear programme per level (``scipy.optimize.linprog``, 5-13 ms per
  saturated call on the Eelume).

The controller step WITH the allocation as one compiled call: :class:`controllers.actuation.
Actuation` (the SX functions :meth:`Allocator.symbolic` and :meth:`Allocator.symbolic_priority`
composed with the controller's step).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from eelume.errors import ParameterError, ShapeError

# the compiled allocation's accepted pivot ratio, public for the callers outside this package
# that compose the allocation's SX functions themselves (also Allocator.min_pivot_ratio)
from eelume.model._compiled_allocation import MIN_PIVOT_RATIO
from eelume.model.vehicle import check_backend, check_build
from eelume.parameters import ParameterLayout, Parameters, replace_options

if TYPE_CHECKING:
    from eelume.model._compiled_allocation import CompiledAllocation
    from eelume.model._compiled_priority import CompiledPriorityAllocation

__all__ = [
    "MIN_PIVOT_RATIO",
    "SATURATION_MODES",
    "Allocation",
    "Allocator",
    "priority_allocation",
    "priority_scales",
]

SATURATION_MODES = ("clip", "scale", "priority")

#: level scales within this of 0 or 1 are set to 0 or 1 (the LP solutions' rounding)
SCALE_SNAP = 1e-12


#: HiGHS's options, tried in order until one solves a level's programme: the tightest
#: feasibility tolerances (its defaults are 1e-7), the same without presolve (which can call a
#: programme infeasible whose feasible set is the single point that rounding of the scales
#: fixed before it left, ~1e-12 away), then the defaults
HIGHS_OPTIONS: tuple[dict[str, Any], ...] = (
    {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
    {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10, "presolve": False},
    {},
)


def _highs(c: np.ndarray, **problem: Any) -> Any:
    """``scipy.optimize.linprog(c, method="highs", **problem)`` with the first of
    :data:`HIGHS_OPTIONS` that finds an optimum (the last result if none does)."""
    from scipy.optimize import linprog

    for options in HIGHS_OPTIONS:
        res = linprog(c, method="highs", options=options, **problem)
        if res.status == 0:
            break
    return res


def null_shift_closest_to_zero(base: np.ndarray, null: np.ndarray, limits: np.ndarray) -> float:
    """The z closest to 0 with |base + z null| <= limits elementwise (all (n_u,)).

    Actuator j with |null_j| > 1e-12 max |null| bounds z to the interval of centre
    -base_j / null_j and half-width lim_j / |null_j|; z = clip(0, lo, hi) over their
    intersection [lo, hi], or its midpoint where rounding left it empty (lo > hi by ulps)."""
    moved = np.abs(null) > 1e-12 * np.abs(null).max()
    w = 1.0 / null[moved]
    centre, radius = -base[moved] * w, limits[moved] * np.abs(w)
    lo = float((centre - radius).max(initial=-np.inf))
    hi = float((centre + radius).min(initial=np.inf))
    return float(np.clip(0.0, lo, hi)) if lo <= hi else 0.5 * (lo + hi)


def priority_scales(
    u_levels: np.ndarray, limits: np.ndarray, null: np.ndarray | None = None
) -> tuple[np.ndarray, bool]:
    """Per-level scales of priority-preserving saturation (``saturation="priority"``).

    ``u_levels`` (L, n_u): the minimum-norm commands P tau_l of the levels l = 0 (g), 1 .. r
    (priority order, level r the lowest); ``limits`` (n_u,); ``null``: optionally a basis of
    the allocation null space (B null = 0), (n_u,) or (n_u, k). Returns (scales (L,),
    fallback); :func:`priority_allocation` also gives the null-space shift.
    """
    scales, fallback, _ = priority_allocation(u_levels, limits, null)
    return scales, fallback


def priority_allocation(
    u_levels: np.ndarray, limits: np.ndarray, null: np.ndarray | None = None
) -> tuple[np.ndarray, bool, np.ndarray]:
    """(scales s (L,), fallback, z (k,)) of priority-preserving saturation: the lexicographic
    optimum (docs/control.md, "Actuator saturation"); the commands are
    u_sat = sum_l s_l u_l + null z, the applied force B u_sat = sum_l s_l tau_l.

    The feasible set is every (s, z) with s in [0, 1]^L and |sum_l s_l u_l + null z| <= lim
    elementwise (actuators without a finite limit unconstrained); ``null`` (n_u,) or (n_u, k),
    B null = 0, or None (z absent, k = 0). Maximised in priority order: s_0 (gravity and
    buoyancy) over the whole set, then s_1 over the (s, z) that keep that s_0, and so on to
    s_r: one linear programme per level, solved by HiGHS (``scipy.optimize.linprog``,
    :data:`HIGHS_OPTIONS`) with the scales already chosen fixed as bounds. So a lower level is
    kept as far as it costs a higher one nothing, and may HELP a higher one (its command pulls
    a saturated actuator back). Then z: for k = 1 the feasible shift closest to 0
    (:func:`null_shift_closest_to_zero`, the least change of the minimum-norm allocation), for
    k > 1 the one of least max |z_i| (one more linear programme). Scales within
    :data:`SCALE_SNAP` of 0 or 1 are set to it. ``fallback``: s_0 < 1 (even gravity alone
    could not be kept whole). EelumeError if HiGHS finds no optimum (the programme always has
    one: s = 0, z = 0 is feasible and s is bounded).
    """
    from eelume.errors import EelumeError

    L, n_u = u_levels.shape
    N = np.zeros((n_u, 0)) if null is None else np.asarray(null, dtype=float).reshape(n_u, -1)
    k = N.shape[1]
    finite = np.isfinite(limits)
    A = np.hstack([u_levels.T, N])[finite]
    A_ub, b_ub = np.vstack([A, -A]), np.concatenate([limits[finite], limits[finite]])
    bounds: list[tuple[float | None, float | None]] = [(0.0, 1.0)] * L + [(None, None)] * k
    scales = np.zeros(L)
    x = np.zeros(L + k)
    for lv in range(L):
        c = np.zeros(L + k)
        c[lv] = -1.0
        res = _highs(c, A_ub=A_ub, b_ub=b_ub, bounds=bounds)
        if res.status != 0:
            raise EelumeError(
                f"priority saturation: HiGHS found no optimum for the scale of level {lv} "
                f"({res.message})"
            )
        x = res.x
        s = float(np.clip(x[lv], 0.0, 1.0))
        s = 0.0 if s <= SCALE_SNAP else (1.0 if s >= 1.0 - SCALE_SNAP else s)
        scales[lv] = s
        bounds[lv] = (s, s)
    base = scales @ u_levels
    if k == 1:
        z = np.array([null_shift_closest_to_zero(base, N[:, 0], limits)])
    elif k > 1:  # the shift of least max |z_i|: variables (z, t), |z_i| <= t
        Az = np.hstack([N[finite], np.zeros((int(finite.sum()), 1))])
        cap = np.hstack([np.eye(k), -np.ones((k, 1))])
        flip = np.hstack([-np.eye(k), -np.ones((k, 1))])
        res = _highs(
            np.r_[np.zeros(k), 1.0],
            A_ub=np.vstack([Az, -Az, cap, flip]),
            b_ub=np.concatenate(
                [limits[finite] - base[finite], limits[finite] + base[finite], np.zeros(2 * k)]
            ),
            bounds=[(None, None)] * k + [(0.0, None)],
        )
        z = res.x[:k] if res.status == 0 else x[L:]
    else:
        z = np.zeros(0)
    return scales, bool(scales[0] < 1.0), z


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
    # "priority" only: True when even tau_g could not be kept whole (level_scale[0] < 1)
    priority_fallback: bool = False
    # "priority" only: the shift z along the allocation null space (u_sat = sum_l level_scale[l]
    # P tau_l + z n, B n = 0, |n| = 1), 0.0 without a null space or when feasible; with a null
    # space of more than one dimension the length of the shift |u_sat - sum_l ... P tau_l|
    null_shift: float = 0.0
    # "priority" only: bool (n_u,), the applied commands at their limit (to 1e-9 relative; all
    # False for a feasible command)
    at_limit: np.ndarray | None = None

    @property
    def any_saturated(self) -> bool:
        return bool(self.saturated.any())


class Allocator:
    """Least-squares allocation u = B^+ tau with per-actuator weights and limits.

    ``limits``: |u_k| <= limits[k] (N or N m; ``inf`` for none). ``weights``: positive, the
    cost sum w_k u_k^2 (default 1: plain minimum norm). ``saturation``: ``"clip"``,
    ``"scale"`` or ``"priority"`` (:meth:`allocate` then needs ``levels``).
    ``backend``: ``"compiled"`` (default) or ``"numpy"``; ``build``: how the compiled backend
    builds (:func:`eelume.codegen.compile_functions`). ``null_space``: ``"priority"`` optimises
    over the allocation null space too (B n = 0, when n_u > nv; default True; False: the
    scales of the minimum-norm commands alone). See the module doc.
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
        null_space: bool = True,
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
        self.null_space = bool(null_space)
        self._compiled: CompiledAllocation | None = None
        self._compiled_priority: CompiledPriorityAllocation | None = None

    def replace(self, **changes: Any) -> Allocator:
        """A copy with options changed, e.g. ``replace(backend="numpy")``."""
        options: dict[str, Any] = {
            "limits": self.limits,
            "weights": self.weights,
            "names": self.names,
            "saturation": self.saturation,
            "backend": self.backend,
            "build": self.build,
            "null_space": self.null_space,
        }
        options = replace_options(options, changes, "Allocator.replace")
        return Allocator(**options)

    def prepare(self, nv: int, n_levels: int = 0) -> None:
        """Build the compiled backend's functions for nv DoF now instead of at the first
        allocation (and, for ``"priority"`` with ``n_levels`` levels, the saturated step's);
        nothing for the NumPy backend."""
        if self.backend != "compiled":
            return
        B = np.zeros((nv, self.n_u))
        self._allocate_by_backend(B, np.zeros(nv))  # builds (a zero B: lstsq answers)
        if self.saturation == "priority" and n_levels > 0 and nv <= self.n_u:
            self._priority_step()._function(nv, n_levels)

    def _priority_step(self) -> CompiledPriorityAllocation:
        """The compiled priority step (created on first use; its functions built per (nv, L))."""
        if self._compiled_priority is None:
            from eelume.model._compiled_priority import CompiledPriorityAllocation

            self._compiled_priority = CompiledPriorityAllocation(
                self._w_inv_sqrt, self.limits, self.null_space, self.build, snap=SCALE_SNAP
            )
        return self._compiled_priority

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without the compiled functions (rebuilt on first use)."""
        state = self.__dict__.copy()
        state["_compiled"] = None
        state["_compiled_priority"] = None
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
            from eelume.model._compiled_allocation import CompiledAllocation

            mode = "scale" if self.saturation == "priority" else self.saturation
            self._compiled = CompiledAllocation(self._w_inv_sqrt, self.limits, mode, self.build)
        return self._compiled

    def parameter_vector(self) -> np.ndarray:
        """The numbers of the compiled allocation, the input ``p`` of :meth:`symbolic` and of
        :meth:`symbolic_priority` (the same vector): the weights' W^-1/2 (n_u) then the finite
        limits [N | N m] in actuator order (:meth:`parameter_layout` names them)."""
        return self._compiled_allocation().parameters

    def parameter_layout(self) -> ParameterLayout:
        """The named blocks of :meth:`parameter_vector`: ``allocation.w_inv_sqrt`` (n_u,), the
        weights' W^-1/2 = 1 / sqrt(w), and ``allocation.limits`` (one entry per actuator with
        a finite limit, in actuator order: :attr:`finite_limit_names`; absent without one)
        [N | N m]."""
        layout = Parameters("Allocator", symbolic=False)
        layout.add("allocation.w_inv_sqrt", self._w_inv_sqrt, dense=True)
        finite = self.limits[np.isfinite(self.limits)]
        if finite.size:
            layout.add("allocation.limits", finite, dense=True)
        return layout.layout

    @property
    def finite_limit_names(self) -> tuple[str, ...]:
        """The actuators with a finite limit, in the order of ``allocation.limits`` (their
        :attr:`names`, or ``u[k]`` where the allocator has none)."""
        names = self.names if len(self.names) == self.n_u else ()
        return tuple(
            names[k] if names else f"u[{k}]" for k in np.flatnonzero(np.isfinite(self.limits))
        )

    def structure(self) -> tuple[Any, ...]:
        """What the compiled allocation's generated code depends on besides its numbers
        (:meth:`parameter_vector`): the saturation mode, the number of actuators and which
        limits are infinite (an infinite limit is a constant of the code: making it finite, or
        a finite one infinite, is another structure); for ``"priority"`` also its step's
        (``null_space`` and the scales' snap). The weights are all positive and finite, so
        none is structural."""
        base = self._compiled_allocation().structure()
        if self.saturation != "priority":
            return base
        return (*base, self._priority_step().structure())

    def symbolic(self, nv: int, *, base: bool = False):
        """The compiled backend's allocation for nv DoF as an SX ``casadi.Function`` (B_T, tau,
        p) -> (u, u_sat, B u_sat, saturated, residual, pivots), ``p`` the numbers
        (:meth:`parameter_vector`), for a compiled closed loop; a
        result is the allocator's only where u is finite and the smallest pivot exceeds
        ``MIN_PIVOT_RATIO`` of the largest (else :meth:`allocate` solves by lstsq).
        ParameterError for ``saturation="priority"`` (its scales need the levels of the
        command: :meth:`symbolic_priority`), unless ``base``: then the allocation that
        "priority" starts from (its ``u_sat`` the ``"scale"`` one, which the priority step
        replaces when a command is saturated)."""
        if self.saturation == "priority" and not base:
            raise ParameterError(
                'saturation="priority" is not this function (its level scales need the levels '
                "of the command): use symbolic_priority() or allocate()"
            )
        return self._compiled_allocation().symbolic(nv)

    @property
    def min_pivot_ratio(self) -> float:
        """The compiled allocation's acceptance test (:meth:`symbolic`'s ``pivots``): its result
        stands where the smallest Cholesky pivot of Bw Bw^T exceeds this fraction of the
        largest, else :meth:`allocate` solves by lstsq."""
        return MIN_PIVOT_RATIO

    def unpack_priority(
        self, packed: np.ndarray, nv: int, n_levels: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool, float, np.ndarray]:
        """(u_sat, B u_sat, level scales, fallback, null-space shift z, at_limit) of the packed
        output of :meth:`symbolic_priority`'s step (views of ``packed``)."""
        from eelume.model._compiled_priority import unpack

        return unpack(packed, nv, n_levels, self.n_u)

    def symbolic_priority(self, nv: int, n_levels: int, *, factored: bool = False):
        """The compiled backend's priority-preserving saturation for nv DoF and ``n_levels``
        levels as a ``casadi.Function`` (B_T, levels (nv x n_levels), p) -> (packed, pivots),
        ``p`` the numbers (:meth:`parameter_vector`, the same as :meth:`symbolic`'s):
        what :meth:`allocate` computes for a command whose base allocation (:meth:`symbolic`
        with ``base=True``) was accepted and is saturated, packed as
        :func:`eelume.model._compiled_priority.unpack` reads it (u_sat, B u_sat, scales,
        fallback, z, at_limit, and whether u_sat is finite; where it is not, :meth:`allocate`
        takes the NumPy backend). ``factored=True``: the pair (factor, step) of
        :meth:`~eelume.model._compiled_priority.CompiledPriorityAllocation.factored` instead,
        factor (B_T, p) -> (Lc packed, pivots) by the base allocation's own operations and
        step (B_T, levels, Lc packed, p) -> packed, for a fused controller step
        (:class:`controllers.actuation.Actuation`: its graph computes the factor once)."""
        if self.saturation != "priority":
            raise ParameterError(
                f'symbolic_priority: needs saturation="priority", got {self.saturation!r}'
            )
        step = self._priority_step()
        return step.factored(nv, n_levels) if factored else step.symbolic(nv, n_levels)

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
        # (the bound is >= 1e-8: only a larger gap needs the levels' magnitude)
        if not gap <= 1e-8 and not gap <= 1e-8 * max(1.0, float(np.abs(T).max())):  # NaN too
            raise ParameterError(
                f"priority levels must be finite and sum to tau: they differ from it by "
                f"{gap:.3e} (levels of another command?)"
            )
        return T

    def _solve_levels(
        self, B: np.ndarray, T: np.ndarray, normal: bool
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The minimum-norm commands P tau_l of every level (rows of T): (L, n_u), and a basis
        N (n_u, k) of the allocation null space (B N = 0, unit columns; None if B has none, or
        with ``null_space=False``). By the normal equations where the compiled backend could
        use them (``normal``; the same solve as its compiled function, here for several
        right-hand sides), else lstsq. A one-dimensional null space (n_u = nv + 1 with
        ``normal``) is the column of largest diagonal of the projector I - Bw^T (Bw Bw^T)^-1 Bw
        (as the compiled step); otherwise the basis comes from the SVD of Bw = B W^-1/2 (its
        right singular vectors beyond the rank), mapped back by W^-1/2."""
        wis = self._w_inv_sqrt
        Bw = B * wis
        nv, n_u, L = B.shape[0], B.shape[1], T.shape[0]
        want_null = self.null_space and n_u > nv
        if normal:
            one = want_null and n_u == nv + 1
            rhs = np.concatenate([T.T, Bw], axis=1) if one else T.T
            X = np.linalg.solve(Bw @ Bw.T, rhs)
            u_levels = (wis[:, None] * (Bw.T @ X[:, :L])).T
            if one:
                projector = np.eye(n_u) - Bw.T @ X[:, L:]
                n = wis * projector[:, int(np.argmax(np.diag(projector)))]
                return u_levels, (n / np.linalg.norm(n))[:, None]
        else:
            u_levels = self._solve_lstsq(B, T.T).T
        if not want_null:
            return u_levels, None
        _, sv, Vt = np.linalg.svd(Bw)
        rank = int(np.sum(sv > sv.max() * max(Bw.shape) * np.finfo(float).eps))
        N = wis[:, None] * Vt[rank:].T  # rank <= nv < n_u: at least one column
        return u_levels, N / np.linalg.norm(N, axis=0)

    def _allocate_priority(self, B: np.ndarray, tau: np.ndarray, levels: Any) -> Allocation:
        """``"priority"``: the lexicographic optimum of the level scales (module doc): the
        compiled step where it applies (it reports whether it reached the optimum), else
        :func:`priority_allocation` of the levels' commands (HiGHS)."""
        T = self._check_levels(B, tau, levels)
        base, normal = self._allocate_by_backend(B, tau)
        if not base.any_saturated:  # feasible: unchanged, as by every mode
            return Allocation(
                base.u,
                base.u_sat,
                base.tau_applied,
                base.saturated,
                base.residual,
                np.ones(len(T)),
                at_limit=base.saturated,  # all False: within the limits
            )
        if normal and self._compiled_priority is None:  # built on first use
            self.prepare(B.shape[0], len(T))
        priority = self._compiled_priority if normal else None
        if priority is not None:  # the compiled backend: the whole saturated step in one call
            out = priority.allocate(B, T)
            if out is not None:
                c_sat, c_applied, c_scales, c_fallback, c_shift, c_limit = out
                return Allocation(
                    u=base.u,
                    u_sat=c_sat,
                    tau_applied=c_applied,
                    saturated=base.saturated,
                    residual=base.residual,
                    level_scale=c_scales,
                    priority_fallback=c_fallback,
                    null_shift=c_shift,
                    at_limit=c_limit,
                )
        u_levels, null = self._solve_levels(B, T, normal)
        scales, fallback, z = priority_allocation(u_levels, self.limits, null)
        u_sat = scales @ u_levels
        shift = 0.0
        if null is not None:
            step = null @ z
            u_sat = u_sat + step
            # signed along n for a 1-D null space; its length for a larger one
            shift = float(z[0]) if z.size == 1 else float(np.linalg.norm(step))
        # clip: a rounding guard only (the scales keep |u_sat| <= limits up to rounding)
        u_sat = np.clip(u_sat, -self.limits, self.limits)
        return Allocation(
            u=base.u,
            u_sat=u_sat,
            tau_applied=B @ u_sat,
            saturated=base.saturated,
            residual=base.residual,
            level_scale=scales,
            priority_fallback=fallback,
            null_shift=shift,
            at_limit=np.abs(u_sat) >= self.limits * (1 - 1e-9),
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
