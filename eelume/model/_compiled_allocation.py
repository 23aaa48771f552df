"""A compiled allocator with the API and results of :class:`eelume.model.actuators.Allocator`.

``Allocator.allocate`` costs ~30-45 us per call for the Eelume (``numpy.linalg.lstsq``, an SVD,
plus a dozen small NumPy calls). When B W^-1/2 has full row rank (nv <= n_u, the usual case:
the minimum-norm solution is then unique) the same u follows from the normal equations of the
minimum-norm problem, u = W^-1/2 Bw^T (Bw Bw^T)^-1 tau; :class:`FastAllocator` evaluates that
solve, the saturation ("clip" | "scale") and the residual in ONE compiled CasADi call. Where
the Cholesky factorisation is not safe (smallest pivot below 1e-12 of the largest: rank
deficient or badly conditioned B) it falls back to the base class (``lstsq``). Results equal
``Allocator``'s to ~1e-10 relative (tests/test_fast_plant.py).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from eelume.model.actuators import Allocation, Allocator

__all__ = ["FastAllocator"]

_MIN_PIVOT_RATIO = 1e-12


class FastAllocator(Allocator):
    """:class:`~eelume.model.Allocator` with a compiled minimum-norm solve (module doc)."""

    @classmethod
    def like(cls, allocator: Allocator) -> FastAllocator:
        """The fast twin of an existing allocator (same limits, weights, names, saturation)."""
        w = 1.0 / allocator._w_inv_sqrt**2
        return cls(allocator.limits, w, allocator.names, saturation=allocator.saturation)

    def _compiled(self, nv: int):
        cache = getattr(self, "_functions", None)
        if cache is None:
            cache = self._functions = {}
        if nv not in cache:
            from eelume.codegen import BufferedFunction, compile_functions
            from eelume.symbolic_linalg import cholesky_solve, ldl_pivots

            n_u = self.n_u
            BT = ca.SX.sym("B_T", n_u, nv)  # column-major buffer = row-major B
            tau = ca.SX.sym("tau", nv)
            B = BT.T
            wis = ca.DM(self._w_inv_sqrt)
            Bw = B * ca.repmat(wis.T, nv, 1)
            G = ca.mtimes(Bw, Bw.T)
            y = cholesky_solve(G, tau)
            u = wis * ca.mtimes(Bw.T, y)
            lim = ca.DM(self.limits)
            # pivots of G's Cholesky: their squares are the diagonal of L
            piv = ldl_pivots(G)
            if self.saturation == "clip":
                u_sat = ca.fmin(ca.fmax(u, -lim), lim)
            else:
                ratio = lim / ca.fabs(u)
                alpha = 1.0
                for i in range(n_u):
                    alpha = ca.fmin(alpha, ratio[i])
                u_sat = u * alpha
            sat = ca.fabs(u) > lim
            out = [u, u_sat, ca.mtimes(B, u_sat), sat, ca.norm_2(ca.mtimes(B, u) - tau), piv]
            f = ca.Function("fast_allocate", [BT, tau], [ca.densify(o) for o in out])
            (cf,) = compile_functions([f]).functions
            cache[nv] = BufferedFunction(cf)
        return cache[nv]

    def allocate(self, B: np.ndarray, tau: np.ndarray) -> Allocation:
        nv, n_u = B.shape
        if nv > n_u or n_u != self.n_u or tau.shape != (nv,):
            return super().allocate(B, tau)
        f = self._compiled(nv)
        f.args[0][:] = B.ravel()
        f.args[1][:] = tau
        f()
        u, u_sat, applied, sat, res, piv = f.res
        if not (np.all(np.isfinite(u)) and piv.min() > _MIN_PIVOT_RATIO * piv.max()):
            return super().allocate(B, tau)
        return Allocation(
            u=u.copy(),
            u_sat=u_sat.copy(),
            tau_applied=applied.copy(),
            saturated=sat > 0.5,
            residual=float(res[0]),
        )
