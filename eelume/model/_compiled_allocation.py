"""The compiled backend of :class:`~eelume.model.Allocator`: ``Allocator(backend="compiled")``.

:class:`CompiledAllocation` evaluates the minimum-norm solve of tau = B u (weights W), the
saturation and the residual in one compiled call (module doc of :mod:`eelume.model.actuators`,
where the NumPy backend, the oracle, lives). The pieces it shares with the saturated
``"priority"`` step (:mod:`eelume.model._compiled_priority`) are written here once: the weighted
Gram matrix (:func:`weighted_gram`) and the layout and reading of the parameter vector ``p``
(:func:`allocation_parameters`, :func:`allocation_numbers`; W^-1/2, then the finite limits, in N
or N m). A result is accepted only where the Cholesky factorisation is safe
(:data:`MIN_PIVOT_RATIO`); elsewhere the allocator solves with ``numpy.linalg.lstsq``.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from eelume.codegen import BufferedFunction, compile_functions
from eelume.library_index import stored
from eelume.symbolic_linalg import cholesky_factor, cholesky_solve

__all__ = [
    "MIN_PIVOT_RATIO",
    "CompiledAllocation",
    "allocation_numbers",
    "allocation_parameter_size",
    "allocation_parameters",
    "weighted_gram",
]


#: Smallest accepted ratio of the Gram matrix's smallest to largest Cholesky pivot; below it the
#: compiled allocation leaves the solve to ``numpy.linalg.lstsq`` (rank deficient or badly
#: conditioned B).
MIN_PIVOT_RATIO = 1e-12


def weighted_gram(BT: Any, w_inv_sqrt: Any) -> tuple[Any, Any]:
    """(Bw, G): Bw = B W^-1/2 and the Gram matrix G = Bw Bw^T of the minimum-norm allocation,
    for B_T (n_u x nv, SX). The ONE construction of both the base allocation
    (:meth:`CompiledAllocation.symbolic`) and the priority step
    (:func:`eelume.model._compiled_priority.gram_factor`): where they share a graph (the fused
    actuation step), common-subexpression elimination then computes G and its Cholesky factor
    once."""
    nv = BT.shape[1]
    w = w_inv_sqrt if isinstance(w_inv_sqrt, ca.SX) else ca.DM(w_inv_sqrt)
    Bw = BT.T * ca.repmat(w.T, nv, 1)
    return Bw, ca.mtimes(Bw, Bw.T)


def allocation_parameter_size(limits: np.ndarray) -> int:
    """The length of the allocation's parameter vector for these limits: n_u entries of W^-1/2,
    then one per finite limit (:attr:`CompiledAllocation.parameters`)."""
    return int(limits.size + np.isfinite(limits).sum())


def allocation_parameters(w_inv_sqrt: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """The allocation's parameter vector: W^-1/2 (n_u) then the finite limits [N | N m] (the
    input ``p`` of the base allocation and of the priority step)."""
    return np.concatenate([w_inv_sqrt, limits[np.isfinite(limits)]])


def allocation_numbers(p: Any, limits: np.ndarray) -> tuple[Any, Any]:
    """(W^-1/2 (n_u,), lim (n_u,)) as SX of the allocation's parameter vector ``p`` (SX,
    :attr:`CompiledAllocation.parameters`: W^-1/2 then the finite limits [N | N m]): the ONE
    reading of ``p`` by the base allocation and the priority step
    (:mod:`eelume.model._compiled_priority`). Which limits are infinite is structure (their
    entries of lim are the constant inf); the numbers of the finite ones are p's."""
    n_u = limits.size
    finite = np.isfinite(limits)
    lim = ca.SX(ca.DM(np.where(finite, 0.0, limits)))  # infinite limits: structure
    lim[np.flatnonzero(finite).tolist()] = p[n_u:]
    return p[:n_u], lim


class CompiledAllocation:
    """The compiled backend of :class:`~eelume.model.Allocator` (module doc of
    :mod:`eelume.model.actuators`).

    When B W^-1/2 has full row rank (nv <= n_u, the usual case: the minimum-norm solution is then
    unique) u follows from the normal equations of the minimum-norm problem,
    u = W^-1/2 Bw^T (Bw Bw^T)^-1 tau, Bw = B W^-1/2; one compiled call per allocation evaluates
    that solve, the saturation (``"clip"`` | ``"scale"``) and the residual. :meth:`allocate`
    returns None where the Cholesky factorisation is not safe (nv > n_u, or smallest pivot below
    :data:`MIN_PIVOT_RATIO` of the largest), and the allocator falls back to ``lstsq``. One
    function per nv, built on first use.
    """

    def __init__(
        self, w_inv_sqrt: np.ndarray, limits: np.ndarray, saturation: str, build: str = "auto"
    ) -> None:
        self.w_inv_sqrt = np.asarray(w_inv_sqrt, dtype=float)
        self.limits = np.asarray(limits, dtype=float)
        self.saturation = saturation
        self.build_option = build
        self.n_u = self.limits.size
        self._functions: dict[int, BufferedFunction] = {}
        self._symbolic: dict[int, ca.Function] = {}

    def structure(self) -> tuple[Any, ...]:
        """What the generated allocation depends on besides its numbers (:attr:`parameters`):
        the saturation mode, the number of actuators and which limits are infinite."""
        return ("allocation", self.saturation, self.n_u, tuple(np.isinf(self.limits)))

    @property
    def parameters(self) -> np.ndarray:
        """The allocation's input ``p``: W^-1/2 (n_u) then the finite limits [N | N m]."""
        return allocation_parameters(self.w_inv_sqrt, self.limits)

    def _function(self, nv: int) -> BufferedFunction:
        if nv not in self._functions:
            f = stored(
                ("Allocator", self.structure(), nv, self.build_option), lambda: self._make(nv)
            )
            self._functions[nv] = BufferedFunction(f)
            self._functions[nv].args[2][:] = self.parameters
        return self._functions[nv]

    def _make(self, nv: int) -> ca.Function:
        (cf,) = compile_functions(
            [self.symbolic(nv)], self.build_option, what="Allocator"
        ).functions
        return cf

    def symbolic(self, nv: int) -> ca.Function:
        """The SX allocation for nv: (B_T (n_u x nv), tau, p) -> (u, u_sat, B u_sat, saturated,
        residual, the Cholesky pivots L_jj^2 of the Gram matrix, before the square root),
        ``p`` = :attr:`parameters`; :meth:`allocate` accepts a result only if u is finite and
        the smallest pivot exceeds :data:`MIN_PIVOT_RATIO` of the largest."""
        if nv not in self._symbolic:
            n_u = self.n_u
            BT = ca.SX.sym("B_T", n_u, nv)  # column-major buffer = row-major B
            tau = ca.SX.sym("tau", nv)
            p = ca.SX.sym("p", allocation_parameter_size(self.limits))
            B = BT.T
            wis, lim = allocation_numbers(p, self.limits)
            Bw, G = weighted_gram(BT, wis)
            factor = cholesky_factor(G)  # its pivots are the acceptance test's
            u = wis * ca.mtimes(Bw.T, cholesky_solve(G, tau, factor))
            if self.saturation == "clip":
                u_sat = ca.fmin(ca.fmax(u, -lim), lim)
            else:
                ratio = lim / ca.fabs(u)
                alpha: Any = 1.0
                for i in range(n_u):
                    alpha = ca.fmin(alpha, ratio[i])
                u_sat = u * alpha
            sat = ca.fabs(u) > lim
            residual = ca.norm_2(ca.mtimes(B, u) - tau)
            out = [u, u_sat, ca.mtimes(B, u_sat), sat, residual, ca.vertcat(*factor[2])]
            self._symbolic[nv] = ca.Function(
                f"allocate_{nv}", [BT, tau, p], [ca.densify(o) for o in out]
            )
        return self._symbolic[nv]

    def allocate(
        self, B: np.ndarray, tau: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float] | None:
        """(u, u_sat, B u_sat, saturated, residual), or None where the solve is left to lstsq."""
        nv, n_u = B.shape
        if nv > n_u:
            return None
        f = self._function(nv)
        f.args[0][:] = B.ravel()
        f.args[1][:] = tau
        f()
        u, u_sat, applied, sat, res, piv = f.res
        if not (np.isfinite(u).all() and piv.min() > MIN_PIVOT_RATIO * piv.max()):
            return None
        return u.copy(), u_sat.copy(), applied.copy(), sat > 0.5, float(res[0])
