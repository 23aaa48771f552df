"""The compiled backend of priority-preserving saturation (``Allocator(saturation="priority",
backend="compiled")``): the whole saturated step as ONE generated C call.

It evaluates what :meth:`eelume.model.actuators.Allocator._solve_levels` and
:func:`eelume.model.actuators.priority_allocation` do in NumPy -- the readable oracle, which the
tests compare it with (tests/test_priority_saturation.py: 60 random infeasible commands, the
study's start state, a closed loop) -- with CasADi SX, for a fixed number of actuators n_u, of
DoF nv and of levels L (one function per (nv, L), built on first use):

* the minimum-norm commands of tau and of every level by the normal equations (Cholesky of
  Bw Bw^T, Bw = B W^-1/2), the null direction n from the largest column of the projector
  I - Bw^T (Bw Bw^T)^-1 Bw (n_u = nv + 1 on the Eelume);
* per level l, the largest alpha_l in [0, 1] for which some z keeps |sum_{i<l} u_i +
  alpha_l u_l + z n| <= lim (the Fourier-Motzkin closed form of
  :func:`eelume.model.actuators._largest_scales_null`: all pairs (i, j) of actuators), and z;
* the lowest level with a feasible alpha, the scales (1 above, alpha, 0 below), the fallback
  (gravity alone infeasible), u_sat = sum_l scale_l u_l + z n clipped as a rounding guard, B u_sat
  and the actuators at a limit.

The caller (the allocator) calls it only for a command whose minimum-norm allocation is
infeasible, after the same checks of the levels as the NumPy backend, and falls back to the
NumPy path where the Cholesky factorisation is not safe (as :class:`CompiledAllocation`).
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from eelume.codegen import BufferedFunction, compile_functions
from eelume.model._compiled import MIN_PIVOT_RATIO
from eelume.symbolic_linalg import cholesky_solve, ldl_pivots

__all__ = ["CompiledPriorityAllocation"]

INF = float("inf")


def _fmin_all(xs: list[Any]) -> Any:
    out = xs[0]
    for x in xs[1:]:
        out = ca.fmin(out, x)
    return out


def _fmax_all(xs: list[Any]) -> Any:
    out = xs[0]
    for x in xs[1:]:
        out = ca.fmax(out, x)
    return out


def _largest_scale_null(
    base: list[Any], step: list[Any], n: list[Any], moved: list[Any], lim: np.ndarray
) -> tuple[Any, Any, Any]:
    """(feasible, alpha, z) of one level: the symbolic twin of
    ``eelume.model.actuators._largest_scales_null`` for one row (``moved``: |n_j| above the
    threshold, as SX booleans)."""
    m = len(base)
    w = [ca.if_else(moved[j], 1.0 / n[j], 0.0) for j in range(m)]
    p = [step[j] * w[j] for j in range(m)]
    q = [base[j] * w[j] for j in range(m)]
    r = [ca.if_else(moved[j], lim[j] * ca.fabs(w[j]), INF) for j in range(m)]
    uppers, lowers = [ca.SX(1.0)], [ca.SX(0.0)]
    for i in range(m):  # each unordered pair once: (i, j) and (j, i) bound alpha both ways
        for j in range(i + 1, m):
            C = p[j] - p[i]
            D_ij = r[i] + r[j] + q[i] - q[j]  # alpha C <= D_ij
            D_ji = r[i] + r[j] + q[j] - q[i]  # -alpha C <= D_ji
            zero = C == 0  # then both hold for every alpha, or for none
            pos = C > 0
            inv = 1.0 / C
            none = ca.fmin(D_ij, D_ji) < 0
            upper = ca.if_else(pos, D_ij, -D_ji) * inv
            lower = ca.if_else(pos, -D_ji, D_ij) * inv
            uppers.append(ca.if_else(zero, ca.if_else(none, -INF, INF), upper))
            lowers.append(ca.if_else(zero, -INF, lower))
    # the actuators that z does not move: |base + alpha step| <= lim directly
    for j in range(m):
        a = (-lim[j] - base[j]) / step[j]
        b = (lim[j] - base[j]) / step[j]
        zero = step[j] == 0
        inside = ca.fabs(base[j]) <= lim[j]
        lo = ca.if_else(zero, ca.if_else(inside, -INF, INF), ca.fmin(a, b))
        hi = ca.if_else(zero, ca.if_else(inside, INF, -INF), ca.fmax(a, b))
        uppers.append(ca.if_else(moved[j], INF, hi))
        lowers.append(ca.if_else(moved[j], -INF, lo))
    alpha_hi = _fmin_all(uppers)
    alpha_lo = _fmax_all(lowers)
    feasible = alpha_hi >= alpha_lo
    alpha = ca.if_else(feasible, alpha_hi, 0.0)
    centre = [-(q[j] + p[j] * alpha) for j in range(m)]
    zlo = _fmax_all([ca.if_else(moved[j], centre[j] - r[j], -INF) for j in range(m)])
    zhi = _fmin_all([ca.if_else(moved[j], centre[j] + r[j], INF) for j in range(m)])
    z = ca.if_else(zlo <= zhi, ca.fmin(ca.fmax(0.0, zlo), zhi), 0.5 * (zlo + zhi))
    return feasible, alpha, z


class CompiledPriorityAllocation:
    """``saturation="priority"`` of an infeasible command as one compiled call (module doc)."""

    def __init__(
        self, w_inv_sqrt: np.ndarray, limits: np.ndarray, null_space: bool, build: str = "auto"
    ) -> None:
        self.w_inv_sqrt = np.asarray(w_inv_sqrt, dtype=float)
        self.limits = np.asarray(limits, dtype=float)
        self.null_space = bool(null_space)
        self.build_option = build
        self.n_u = self.limits.size
        self._functions: dict[tuple[int, int], BufferedFunction] = {}

    def _function(self, nv: int, L: int) -> BufferedFunction:
        key = (nv, L)
        if key not in self._functions:
            self._functions[key] = self._build(nv, L)
        return self._functions[key]

    def _build(self, nv: int, L: int) -> BufferedFunction:
        n_u, lim = self.n_u, self.limits
        BT = ca.SX.sym("B_T", n_u, nv)  # column-major buffer = row-major B
        T = ca.SX.sym("levels", nv, L)  # column l: tau_l (buffer = the levels stacked)
        B = BT.T
        wis = ca.DM(self.w_inv_sqrt)
        Bw = B * ca.repmat(wis.T, nv, 1)
        G = ca.mtimes(Bw, Bw.T)
        with_null = self.null_space and n_u > nv
        rhs = ca.horzcat(T, Bw) if with_null else T
        X = cholesky_solve(G, rhs)
        U = ca.repmat(wis, 1, L) * ca.mtimes(Bw.T, X[:, :L])  # column l: u_l
        u_lv = [[U[j, lv] for j in range(n_u)] for lv in range(L)]
        if with_null:
            P = ca.SX.eye(n_u) - ca.mtimes(Bw.T, X[:, L:])
            best, best_d = P[:, 0], P[0, 0]
            for j in range(1, n_u):
                better = P[j, j] > best_d
                best = ca.if_else(better, P[:, j], best)
                best_d = ca.if_else(better, P[j, j], best_d)
            nvec = wis * best
            nvec = nvec / ca.norm_2(nvec)
            n = [nvec[j] for j in range(n_u)]
            nmax = _fmax_all([ca.fabs(x) for x in n])
            moved = [ca.fabs(x) > 1e-12 * nmax for x in n]
        else:
            n = [ca.SX(0.0)] * n_u
            moved = [ca.SX(0)] * n_u
        cumulative = [list(u_lv[0])]
        for lv in range(1, L):
            cumulative.append([cumulative[-1][j] + u_lv[lv][j] for j in range(n_u)])
        levels = [
            _largest_scale_null(cumulative[lv - 1], u_lv[lv], n, moved, lim) for lv in range(1, L)
        ]
        # the lowest feasible level: scanned from the top, the last one wins
        chosen: Any = ca.SX(0)
        alpha: Any = ca.SX(0.0)
        z: Any = ca.SX(0.0)
        for lv, (feasible, a, zz) in enumerate(levels, start=1):
            chosen = ca.if_else(feasible, lv, chosen)
            alpha = ca.if_else(feasible, a, alpha)
            z = ca.if_else(feasible, zz, z)
        any_level = chosen > 0
        # fallback: gravity alone, with the null space, else scaled as by "scale"
        zero = [ca.SX(0.0)] * n_u
        g_ok, beta, z_g = _largest_scale_null(zero, u_lv[0], n, moved, lim)
        ratio = _fmin_all([ca.SX(1.0)] + [lim[j] / ca.fabs(u_lv[0][j]) for j in range(n_u)])
        beta = ca.if_else(g_ok, beta, ratio)
        z_g = ca.if_else(g_ok, z_g, 0.0)
        scales = [ca.if_else(any_level, 1.0, beta)]
        for lv in range(1, L):
            keep = ca.if_else(lv < chosen, 1.0, ca.if_else(lv == chosen, alpha, 0.0))
            scales.append(ca.if_else(any_level, keep, 0.0))
        shift = ca.if_else(any_level, z, z_g)
        fallback = ca.logic_and(ca.logic_not(any_level), beta < 1.0)
        s = ca.vertcat(*scales)
        u_sat = ca.mtimes(U, s) + shift * ca.vertcat(*n)
        u_sat = ca.fmin(ca.fmax(u_sat, -ca.DM(lim)), ca.DM(lim))
        at_limit = ca.fabs(u_sat) >= ca.DM(lim * (1 - 1e-9))
        out = [u_sat, ca.mtimes(B, u_sat), s, fallback, shift, at_limit, ldl_pivots(G)]
        f = ca.Function(f"priority_{nv}_{L}", [BT, T], [ca.densify(o) for o in out])
        (cf,) = compile_functions([f], self.build_option, what="Allocator (priority)").functions
        return BufferedFunction(cf)

    def allocate_flat(
        self, B_T: np.ndarray, T: np.ndarray, nv: int, L: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool, float, np.ndarray] | None:
        """As :meth:`allocate` from flat buffers (row-major B, the L levels stacked) when the
        caller has accepted the Cholesky pivots of the same B (its base allocation): only the
        finiteness of u_sat is checked here."""
        f = self._function(nv, L)
        f.args[0][:] = B_T
        f.args[1][:] = T
        f()
        u_sat, applied, scales, fallback, z, at_limit, _ = f.res
        if not math.isfinite(float(u_sat.sum())):
            return None
        return (
            u_sat.copy(),
            applied.copy(),
            scales.copy(),
            bool(fallback[0] > 0.5),
            float(z[0]),
            at_limit > 0.5,
        )

    def allocate(
        self, B: np.ndarray, T: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool, float, np.ndarray] | None:
        """(u_sat, B u_sat, scales, fallback, z, at_limit) for B (nv, n_u) and the levels T
        (L, nv), or None where the solve is left to the NumPy path."""
        nv, n_u = B.shape
        if nv > n_u:
            return None
        f = self._function(nv, T.shape[0])
        f.args[0][:] = B.ravel()
        f.args[1][:] = T.ravel()
        f()
        u_sat, applied, scales, fallback, z, at_limit, piv = f.res
        if not (np.all(np.isfinite(u_sat)) and piv.min() > MIN_PIVOT_RATIO * piv.max()):
            return None
        return (
            u_sat.copy(),
            applied.copy(),
            scales.copy(),
            bool(fallback[0] > 0.5),
            float(z[0]),
            at_limit > 0.5,
        )
