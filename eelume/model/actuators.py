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
  priorities); only its magnitude is lost while saturated.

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

__all__ = ["SATURATION_MODES", "Allocation", "Allocator"]

SATURATION_MODES = ("clip", "scale")


@dataclass(frozen=True)
class Allocation:
    """One allocation: commands before and after saturation, and what was applied."""

    u: np.ndarray  # unsaturated commands (n_u,) [N | N m]
    u_sat: np.ndarray  # commands within the limits (n_u,)
    tau_applied: np.ndarray  # B u_sat (nv,)
    saturated: np.ndarray  # bool (n_u,): |u| > limit
    residual: float  # ||B u - tau|| : > 0 when tau is not in the range of B

    @property
    def any_saturated(self) -> bool:
        return bool(self.saturated.any())


class Allocator:
    """Least-squares allocation u = B^+ tau with per-actuator weights and limits.

    ``limits``: |u_k| <= limits[k] (N or N m; ``inf`` for none). ``weights``: positive, the
    cost sum w_k u_k^2 (default 1: plain minimum norm). ``saturation``: ``"clip"`` or
    ``"scale"``. ``backend``: ``"compiled"`` (default) or ``"numpy"``; ``build``: how the
    compiled backend builds (:func:`eelume.codegen.compile_functions`). See the module doc.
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
        if self.backend == "compiled":
            return self.allocate(B, tau).u
        self._check(B, tau)
        return self._solve_lstsq(B, tau)

    def _solve_lstsq(self, B: np.ndarray, tau: np.ndarray) -> np.ndarray:
        Bw = B * self._w_inv_sqrt
        y, *_ = np.linalg.lstsq(Bw, tau, rcond=None)
        return self._w_inv_sqrt * y

    def allocate(self, B: np.ndarray, tau: np.ndarray) -> Allocation:
        """Allocate, saturate at the limits, and report what was applied (module doc)."""
        self._check(B, tau)
        if self.backend == "compiled":
            if self._compiled is None:
                from eelume.model._compiled import CompiledAllocation

                self._compiled = CompiledAllocation(
                    self._w_inv_sqrt, self.limits, self.saturation, self.build
                )
            out = self._compiled.allocate(B, tau)
            if out is not None:
                u, u_sat, applied, saturated, residual = out
                return Allocation(u, u_sat, applied, saturated, residual)
        return self._allocate_lstsq(B, tau)

    def _allocate_lstsq(self, B: np.ndarray, tau: np.ndarray) -> Allocation:
        """The NumPy backend of :meth:`allocate` (and the compiled backend's fallback)."""
        u = self._solve_lstsq(B, tau)
        saturated = np.abs(u) > self.limits
        if self.saturation == "clip":
            u_sat = np.clip(u, -self.limits, self.limits)
        elif saturated.any():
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
