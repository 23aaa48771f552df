"""The compiled backend of priority-preserving saturation (``Allocator(saturation="priority",
backend="compiled")``): the whole saturated step as ONE generated C call.

It evaluates what :meth:`eelume.model.actuators.Allocator._solve_levels` and
:func:`eelume.model.actuators.priority_allocation` do in NumPy -- the readable oracle, which the
tests compare it with (tests/test_priority_saturation.py: 60 random infeasible commands, the
study's start state, a closed loop) -- with CasADi SX, for a fixed number of actuators n_u, of
DoF nv and of levels L (one function per (nv, L), built on first use):

* the minimum-norm commands of every level by the normal equations with forward solves only:
  Bw Bw^T = L L^T (Bw = B W^-1/2), Y = L^-1 Bw, u_l = W^-1/2 Y^T L^-1 tau_l; the null direction
  n from ONE column of the projector I - Y^T Y, the one of largest diagonal 1 - |Y_j|^2 (as
  the NumPy oracle's argmax; n_u = nv + 1 on the Eelume);
* per level l, the largest alpha_l in [0, 1] for which some z keeps |sum_{i<l} u_i +
  alpha_l u_l + z n| <= lim (the Fourier-Motzkin closed form of
  :func:`eelume.model.actuators._largest_scales_null`: all pairs (i, j) of actuators), and z;
  written without data-dependent branches (they cost the generated code mispredictions on
  changing inputs) and generated ONCE, evaluated for the L (base, step) pairs by
  ``Function.map`` (gravity alone from zero is the first pair);
* the lowest level with a feasible alpha, the scales (1 above, alpha, 0 below), the fallback
  (gravity alone infeasible), u_sat = sum_l scale_l u_l + z n clipped as a rounding guard, B u_sat
  and the actuators at a limit.

~21 k instructions for the Eelume with its 4 levels (41.5 k when every level and the whole
projector were written out): ~10 us per call, and a library small enough to stay in the CPU's
caches next to the controller's when both run at every sample
(:class:`controllers.actuation.Actuation` builds the two into one library).

The caller (the allocator) calls it only for a command whose minimum-norm allocation is
infeasible, after the same checks of the levels as the NumPy backend, and falls back to the
NumPy path where the Cholesky factorisation is not safe (as :class:`CompiledAllocation`).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from eelume.codegen import BufferedFunction, compile_functions
from eelume.model._compiled import MIN_PIVOT_RATIO
from eelume.symbolic_linalg import cholesky_lower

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
    threshold, as SX booleans).

    Per unordered pair (i, j), with C = p_j - p_i, S = r_i + r_j, d = q_i - q_j, the two bounds
    alpha C <= S + d and -alpha C <= S - d are alpha <= (S + d sgn C) / |C| and alpha >=
    -(S - d sgn C) / |C| (sgn C = copysign(1, C), also for C = +-0: both signs give the same
    pair of bounds then): for C = 0 they are +-inf by the sign of S +- d, i.e. the pair holds
    for every alpha or for none, as the NumPy oracle decides (the same IEEE quotients: D / C
    there, D / |C| with the sign moved here). Written without a data-dependent branch (the
    sign by copysign), which costs the generated code mispredictions on changing inputs."""
    m = len(base)
    w = [ca.if_else(moved[j], 1.0 / n[j], 0.0) for j in range(m)]
    p = [step[j] * w[j] for j in range(m)]
    q = [base[j] * w[j] for j in range(m)]
    r = [ca.if_else(moved[j], lim[j] * ca.fabs(w[j]), INF) for j in range(m)]
    uppers, lowers = [ca.SX(1.0)], [ca.SX(0.0)]
    for i in range(m):  # each unordered pair once: (i, j) and (j, i) bound alpha both ways
        for j in range(i + 1, m):
            C = p[j] - p[i]
            d = q[i] - q[j]
            S = r[i] + r[j]
            sd = d * ca.copysign(1.0, C)  # no branch: C's sign is data-dependent
            inv = 1.0 / ca.fabs(C)
            uppers.append((S + sd) * inv)
            lowers.append((sd - S) * inv)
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


def _dot(a: list[Any], b: list[Any]) -> Any:
    out = a[0] * b[0]
    for x, y in zip(a[1:], b[1:], strict=True):
        out = out + x * y
    return out


def _forward(Lc: list[list], b: list[Any]) -> list[Any]:
    """L^-1 b for a lower Cholesky factor (:func:`eelume.symbolic_linalg.cholesky_lower`)."""
    y: list[Any] = []
    for i in range(len(b)):
        s = b[i]
        for k in range(i):
            s = s - Lc[i][k] * y[k]
        y.append(s / Lc[i][i])
    return y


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
        f = self.symbolic(nv, L)
        (cf,) = compile_functions([f], self.build_option, what="Allocator (priority)").functions
        return BufferedFunction(cf)

    def symbolic(self, nv: int, L: int) -> ca.Function:
        """The step for nv DoF and L levels: (B_T (n_u x nv), levels (nv x L)) -> (u_sat,
        B u_sat, scales (L), fallback, z, at_limit (n_u), Cholesky pivots of Bw Bw^T).

        Three SX parts joined by an MX function: the solves, the closed form of one level
        (evaluated for the L (base, step) pairs by ``Function.map``: level 0 is gravity alone
        from zero, level l the sum of the levels above plus alpha u_l; ONE copy of its
        generated code, which keeps the library small enough to stay in the CPU's caches next
        to the controller's), and the choice of the scaled level."""
        n_u = self.n_u
        pre, level, post = self._solves(nv, L), self._level(), self._choice(nv, L)
        BT = ca.MX.sym("B_T", n_u, nv)
        T = ca.MX.sym("levels", nv, L)
        U, bases, n, moved, pivots = pre(BT, T)
        feasible, alpha, z = level.map(L, "serial")(
            bases, U, ca.repmat(n, 1, L), ca.repmat(moved, 1, L)
        )
        outs = post(BT, U, n, feasible, alpha, z)
        return ca.Function(f"priority_{nv}_{L}", [BT, T], [*outs, pivots])

    def _solves(self, nv: int, L: int) -> ca.Function:
        """(B_T, levels) -> (U: column l = u_l, bases: column l = sum_{i<l} u_i, the null
        direction n, moved (|n_j| > 1e-12 max |n|), Cholesky pivots)."""
        n_u = self.n_u
        BT = ca.SX.sym("B_T", n_u, nv)  # column-major buffer = row-major B
        T = ca.SX.sym("levels", nv, L)  # column l: tau_l (buffer = the levels stacked)
        B = BT.T
        wis = self.w_inv_sqrt
        Bw = B * ca.repmat(ca.DM(wis).T, nv, 1)
        # G = Bw Bw^T (lower triangle), G = Lc Lc^T; only forward solves: with Y = Lc^-1 Bw,
        # u_l = W^-1/2 Y^T Lc^-1 tau_l and the null-space projector I - Y^T Y
        G = ca.SX(nv, nv)
        for i in range(nv):
            for j in range(i + 1):
                G[i, j] = G[j, i] = ca.dot(Bw[i, :], Bw[j, :])
        Lc = cholesky_lower(G)
        pivots = ca.vertcat(*[Lc[j][j] * Lc[j][j] for j in range(nv)])
        Y = [_forward(Lc, [Bw[i, j] for i in range(nv)]) for j in range(n_u)]  # Y[j]: column j
        u_lv = []
        for lv in range(L):
            zl = _forward(Lc, [T[i, lv] for i in range(nv)])
            u_lv.append([wis[j] * _dot(Y[j], zl) for j in range(n_u)])
        if self.null_space and n_u > nv:  # the projector's column of largest diagonal (argmax)
            diag = [1.0 - _dot(Y[j], Y[j]) for j in range(n_u)]
            best, best_d, best_j = Y[0], diag[0], ca.SX(0)
            for j in range(1, n_u):
                better = diag[j] > best_d
                best = [ca.if_else(better, a, b) for a, b in zip(Y[j], best, strict=True)]
                best_d = ca.if_else(better, diag[j], best_d)
                best_j = ca.if_else(better, j, best_j)
            col = [(best_j == j) - _dot(Y[j], best) for j in range(n_u)]
            nvec = ca.DM(wis) * ca.vertcat(*col)
            nvec = nvec / ca.norm_2(nvec)
            nmax = _fmax_all([ca.fabs(nvec[j]) for j in range(n_u)])
            moved = ca.fabs(nvec) > 1e-12 * nmax
        else:
            nvec, moved = ca.SX.zeros(n_u), ca.SX.zeros(n_u)
        bases = [[ca.SX(0.0)] * n_u, list(u_lv[0])]  # gravity from zero; level l on sum_{i<l}
        for lv in range(1, L - 1):
            bases.append([bases[-1][j] + u_lv[lv][j] for j in range(n_u)])
        U = ca.horzcat(*[ca.vertcat(*u) for u in u_lv])
        Bases = ca.horzcat(*[ca.vertcat(*b) for b in bases[:L]])
        outs = [U, Bases, nvec, moved, pivots]
        return ca.Function(f"priority_solves_{nv}_{L}", [BT, T], [ca.densify(o) for o in outs])

    def _level(self) -> ca.Function:
        """(base, step, n, moved) -> (feasible, alpha, z) of :func:`_largest_scale_null`."""
        n_u = self.n_u
        base, step, n, moved = (ca.SX.sym(name, n_u) for name in ("base", "step", "n", "moved"))
        out = _largest_scale_null(
            [base[j] for j in range(n_u)],
            [step[j] for j in range(n_u)],
            [n[j] for j in range(n_u)],
            [moved[j] for j in range(n_u)],
            self.limits,
        )
        return ca.Function("priority_level", [base, step, n, moved], list(out))

    def _choice(self, nv: int, L: int) -> ca.Function:
        """(B_T, U, n, feasible, alpha, z of the L levels) -> (u_sat, B u_sat, scales,
        fallback, z, at_limit): the lowest level with a feasible alpha is scaled (module doc)."""
        n_u, lim = self.n_u, self.limits
        BT = ca.SX.sym("B_T", n_u, nv)
        U, n = ca.SX.sym("U", n_u, L), ca.SX.sym("n", n_u)
        feas, alphas, zs = (ca.SX.sym(name, 1, L) for name in ("feasible", "alpha", "z"))
        # the lowest feasible level: scanned from the top, the last one wins
        chosen: Any = ca.SX(0)
        alpha: Any = ca.SX(0.0)
        z: Any = ca.SX(0.0)
        for lv in range(1, L):
            chosen = ca.if_else(feas[lv], lv, chosen)
            alpha = ca.if_else(feas[lv], alphas[lv], alpha)
            z = ca.if_else(feas[lv], zs[lv], z)
        any_level = chosen > 0
        # fallback: gravity alone (level 0), with the null space, else scaled as by "scale"
        ratio = _fmin_all([ca.SX(1.0)] + [lim[j] / ca.fabs(U[j, 0]) for j in range(n_u)])
        beta = ca.if_else(feas[0], alphas[0], ratio)
        z_g = ca.if_else(feas[0], zs[0], 0.0)
        scales = [ca.if_else(any_level, 1.0, beta)]
        for lv in range(1, L):
            keep = ca.if_else(lv < chosen, 1.0, ca.if_else(lv == chosen, alpha, 0.0))
            scales.append(ca.if_else(any_level, keep, 0.0))
        shift = ca.if_else(any_level, z, z_g)
        fallback = ca.logic_and(ca.logic_not(any_level), beta < 1.0)
        s = ca.vertcat(*scales)
        u_sat = ca.mtimes(U, s) + shift * n
        u_sat = ca.fmin(ca.fmax(u_sat, -ca.DM(lim)), ca.DM(lim))
        at_limit = ca.fabs(u_sat) >= ca.DM(lim * (1 - 1e-9))
        outs = [u_sat, ca.mtimes(BT.T, u_sat), s, fallback, shift, at_limit]
        return ca.Function(
            f"priority_choice_{nv}_{L}",
            [BT, U, n, feas, alphas, zs],
            [ca.densify(o) for o in outs],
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
