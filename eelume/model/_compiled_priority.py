"""The compiled backend of priority-preserving saturation (``Allocator(saturation="priority",
backend="compiled")``): the whole saturated step as ONE generated C call.

It evaluates what :meth:`eelume.model.actuators.Allocator._solve_levels` and
:func:`eelume.model.actuators.priority_allocation` do in NumPy -- the readable oracle, which the
tests compare it with (tests/test_priority_saturation.py: 60 random infeasible commands, the
study's start state, a closed loop) -- with CasADi, for a fixed number of actuators n_u, of
DoF nv and of levels L (one function per (nv, L), built on first use):

* the Cholesky factor Bw Bw^T = Lc Lc^T (Bw = B W^-1/2) by the SAME operations as the base
  allocation's normal equations (:class:`eelume.model._compiled.CompiledAllocation`:
  :func:`gram_factor`), so that where both are in one SX graph (the fused step of
  :class:`controllers.actuation.Actuation`) common-subexpression elimination computes it once
  and the step takes it as an input (:meth:`CompiledPriorityAllocation.factored`);
* the minimum-norm commands of every level by forward solves only: Y = Lc^-1 Bw,
  u_l = W^-1/2 Y^T Lc^-1 tau_l; the null direction n from ONE column of the projector
  I - Y^T Y, the one of largest diagonal 1 - |Y_j|^2 (as the NumPy oracle's argmax; n_u = nv + 1
  on the Eelume);
* per level l, the largest alpha_l in [0, 1] for which some z keeps |sum_{i<l} u_i +
  alpha_l u_l + z n| <= lim (the Fourier-Motzkin closed form of
  :func:`eelume.model.actuators._largest_scales_null`: all pairs (i, j) of actuators), and z;
  written without data-dependent branches (they cost the generated code mispredictions on
  changing inputs) and generated ONCE;
* the scan for the lowest level with a feasible alpha, from level L-1 up, as a chain of CasADi
  ``Function.if_else`` switches: the generated code evaluates a level only when every lower one
  was infeasible (level 1 is the one scaled at most saturated states of the study, so most
  calls evaluate 3 of the 4 levels), and gravity alone (level 0 from zero) only when no level is
  feasible (the fallback);
* the scales (1 above, alpha, 0 below), the fallback (gravity alone infeasible), u_sat =
  sum_l scale_l u_l + z n clipped as a rounding guard, B u_sat, the actuators at a limit and
  whether u_sat is finite, packed into ONE output (:data:`PACKED` layout).

The caller (the allocator) calls it only for a command whose minimum-norm allocation is
infeasible, after the same checks of the levels as the NumPy backend, and falls back to the
NumPy path where the Cholesky factorisation is not safe (as :class:`CompiledAllocation`).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from eelume.codegen import BufferedFunction, compile_functions
from eelume.model._compiled import MIN_PIVOT_RATIO, weighted_gram
from eelume.symbolic_linalg import cholesky_lower

__all__ = ["CompiledPriorityAllocation", "gram_factor", "unpack"]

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


def gram_factor(BT: Any, w_inv_sqrt: np.ndarray) -> tuple[Any, list[list]]:
    """(Bw, Lc): Bw = B W^-1/2 and the lower Cholesky factor of Bw Bw^T = Lc Lc^T for B_T
    (n_u x nv, SX), from :func:`eelume.model._compiled.weighted_gram` and
    :func:`eelume.symbolic_linalg.cholesky_lower` (the base allocation's own construction and
    factorisation), so that CSE merges the two in one graph."""
    Bw, G = weighted_gram(BT, w_inv_sqrt)
    return Bw, cholesky_lower(G)


def _packed_factor(Lc: list[list]) -> Any:
    """The lower triangle of Lc row by row (Lc[0][0], Lc[1][0], Lc[1][1], ...) as one vector."""
    return ca.vertcat(*[Lc[i][j] for i in range(len(Lc)) for j in range(i + 1)])


def _unpacked_factor(x: Any, nv: int) -> list[list]:
    out: list[list] = [[None] * nv for _ in range(nv)]
    k = 0
    for i in range(nv):
        for j in range(i + 1):
            out[i][j] = x[k]
            k += 1
    return out


def unpack(
    out: np.ndarray, nv: int, L: int, n_u: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool, float, np.ndarray]:
    """(u_sat, B u_sat, scales, fallback, z, at_limit) as views of the packed output of the step
    (layout [u_sat (n_u) | B u_sat (nv) | scales (L) | fallback | z | at_limit (n_u) | finite])."""
    a = n_u + nv
    b = a + L
    return (
        out[:n_u],
        out[n_u:a],
        out[a:b],
        bool(out[b] > 0.5),
        float(out[b + 1]),
        out[b + 2 : b + 2 + n_u] > 0.5,
    )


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
        self._level_fn: ca.Function | None = None

    def _function(self, nv: int, L: int) -> BufferedFunction:
        key = (nv, L)
        if key not in self._functions:
            self._functions[key] = self._build(nv, L)
        return self._functions[key]

    def _build(self, nv: int, L: int) -> BufferedFunction:
        f = self.symbolic(nv, L)
        (cf,) = compile_functions([f], self.build_option, what="Allocator (priority)").functions
        return BufferedFunction(cf)

    def packed_size(self, nv: int, L: int) -> int:
        """The length of the step's packed output (:func:`unpack`)."""
        return 2 * self.n_u + nv + L + 3

    def symbolic(self, nv: int, L: int) -> ca.Function:
        """The step for nv DoF and L levels: (B_T (n_u x nv), levels (nv x L)) -> (packed
        (:func:`unpack`: u_sat, B u_sat, scales, fallback, z, at_limit, finite), Cholesky pivots
        of Bw Bw^T): :func:`gram_factor` then the step of :meth:`factored`."""
        factor, step = self.factored(nv, L)
        BT = ca.MX.sym("B_T", self.n_u, nv)
        T = ca.MX.sym("levels", nv, L)
        Lc, pivots = factor(BT)
        return ca.Function(f"priority_{nv}_{L}", [BT, T], [step(BT, T, Lc), pivots])

    def factored(self, nv: int, L: int) -> tuple[ca.Function, ca.Function]:
        """(factor, step): factor: SX (B_T) -> (Lc packed row by row, pivots Lc_jj^2) by
        :func:`gram_factor`; step: (B_T, levels, Lc packed) -> packed (:func:`unpack`).

        The step joins SX parts by MX: the solves, the closed form of one level (ONE copy of
        its generated code, called per level), the scan of the levels from the lowest up by
        ``Function.if_else`` (a level is evaluated only when every lower one is infeasible,
        gravity alone only when none is feasible), and the choice of the scaled level."""
        n_u = self.n_u
        BTs = ca.SX.sym("B_T", n_u, nv)
        _, Lc = gram_factor(BTs, self.w_inv_sqrt)
        pivots = ca.vertcat(*[Lc[j][j] * Lc[j][j] for j in range(nv)])
        factor = ca.Function(
            f"priority_factor_{nv}", [BTs], [ca.densify(_packed_factor(Lc)), ca.densify(pivots)]
        )
        pre, post = self._solves(nv, L), self._choice(nv, L)
        BT = ca.MX.sym("B_T", n_u, nv)
        T = ca.MX.sym("levels", nv, L)
        F = ca.MX.sym("factor", nv * (nv + 1) // 2)
        U, bases, n, moved = pre(BT, T, F)
        chosen, alpha, z = self._scan(L)(bases, U, n, moved)
        gravity = self._gravity(L)(chosen == 0, bases, U, n, moved)
        out = post(BT, U, n, chosen, alpha, z, *gravity)
        step = ca.Function(f"priority_step_{nv}_{L}", [BT, T, F], [out])
        return factor, step

    def _level(self) -> ca.Function:
        """(base, step, n, moved) -> (feasible, alpha, z) of :func:`_largest_scale_null` (one
        Function object: one copy of its code in a library)."""
        if self._level_fn is None:
            n_u = self.n_u
            base, step, n, moved = (ca.SX.sym(name, n_u) for name in ("base", "step", "n", "moved"))
            out = _largest_scale_null(
                [base[j] for j in range(n_u)],
                [step[j] for j in range(n_u)],
                [n[j] for j in range(n_u)],
                [moved[j] for j in range(n_u)],
                self.limits,
            )
            self._level_fn = ca.Function("priority_level", [base, step, n, moved], list(out))
        return self._level_fn

    def _scan(self, L: int) -> ca.Function:
        """(bases, U, n, moved) -> (chosen, alpha, z): the lowest level l in 1..L-1 with a
        feasible alpha (chosen = 0: none), its alpha and z; level l is evaluated only if the
        levels below it are infeasible (``Function.if_else`` in the generated code)."""
        n_u, level = self.n_u, self._level()
        syms = [ca.MX.sym(name, n_u, L) for name in ("bases", "U")]
        syms += [ca.MX.sym(name, n_u) for name in ("n", "moved")]
        bases, U, n, moved = syms
        a_s, z_s = ca.MX.sym("alpha"), ca.MX.sym("z")
        zero = ca.MX(0.0)
        scan = ca.Function(f"priority_scan_0_{L}", syms, [zero, zero, zero])  # no level (L = 1)
        for lv in range(1, L):
            feasible, alpha, z = level(bases[:, lv], U[:, lv], n, moved)
            done = ca.Function(
                f"priority_done_{lv}_{L}", [*syms, a_s, z_s], [ca.MX(float(lv)), a_s, z_s]
            )
            below = ca.Function(f"priority_above_{lv}_{L}", [*syms, a_s, z_s], scan.call(syms))
            pick = ca.Function.if_else(f"priority_pick_{lv}_{L}", done, below)
            outs = pick.call([feasible, *syms, alpha, z])
            scan = ca.Function(f"priority_scan_{lv}_{L}", syms, outs)
        return scan

    def _gravity(self, L: int) -> ca.Function:
        """(when, bases, U, n, moved) -> (feasible, alpha, z) of gravity alone (level 0 from
        zero) when ``when`` (no level feasible), else zeros (not evaluated)."""
        n_u, level = self.n_u, self._level()
        syms = [ca.MX.sym(name, n_u, L) for name in ("bases", "U")]
        syms += [ca.MX.sym(name, n_u) for name in ("n", "moved")]
        bases, U, n, moved = syms
        grav = ca.Function(
            f"priority_gravity_{L}", syms, level.call([bases[:, 0], U[:, 0], n, moved])
        )
        zero = ca.MX(0.0)
        skip = ca.Function(f"priority_no_gravity_{L}", syms, [zero, zero, zero])
        return ca.Function.if_else(f"priority_fallback_{L}", grav, skip)

    def _solves(self, nv: int, L: int) -> ca.Function:
        """(B_T, levels, Lc packed) -> (U: column l = u_l, bases: column l = sum_{i<l} u_i
        (column 0: zero), the null direction n, moved (|n_j| > 1e-12 max |n|))."""
        n_u = self.n_u
        BT = ca.SX.sym("B_T", n_u, nv)  # column-major buffer = row-major B
        T = ca.SX.sym("levels", nv, L)  # column l: tau_l (buffer = the levels stacked)
        F = ca.SX.sym("factor", nv * (nv + 1) // 2)
        wis = self.w_inv_sqrt
        Bw = BT.T * ca.repmat(ca.DM(wis).T, nv, 1)
        Lc = _unpacked_factor(F, nv)
        # only forward solves: with Y = Lc^-1 Bw, u_l = W^-1/2 Y^T Lc^-1 tau_l and the
        # null-space projector I - Y^T Y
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
        outs = [U, Bases, nvec, moved]
        return ca.Function(f"priority_solves_{nv}_{L}", [BT, T, F], [ca.densify(o) for o in outs])

    def _choice(self, nv: int, L: int) -> ca.Function:
        """(B_T, U, n, chosen, alpha, z, and gravity's feasible, alpha, z) -> packed
        (:func:`unpack`): levels above ``chosen`` kept, ``chosen`` scaled by alpha, the rest
        dropped; chosen = 0: gravity alone, scaled if infeasible (the fallback)."""
        n_u, lim = self.n_u, self.limits
        BT = ca.SX.sym("B_T", n_u, nv)
        U, n = ca.SX.sym("U", n_u, L), ca.SX.sym("n", n_u)
        chosen, alpha, z, feas0, alpha0, z0 = (
            ca.SX.sym(name) for name in ("chosen", "alpha", "z", "feas0", "alpha0", "z0")
        )
        any_level = chosen > 0
        # fallback: gravity alone (level 0), with the null space, else scaled as by "scale"
        ratio = _fmin_all([ca.SX(1.0)] + [lim[j] / ca.fabs(U[j, 0]) for j in range(n_u)])
        beta = ca.if_else(feas0, alpha0, ratio)
        z_g = ca.if_else(feas0, z0, 0.0)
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
        finite = ca.sum1(ca.fabs(u_sat)) < INF
        out = ca.vertcat(u_sat, ca.mtimes(BT.T, u_sat), s, fallback, shift, at_limit, finite)
        return ca.Function(
            f"priority_choice_{nv}_{L}",
            [BT, U, n, chosen, alpha, z, feas0, alpha0, z0],
            [ca.densify(out)],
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
        packed, piv = f.res
        if not (packed[-1] > 0.5 and piv.min() > MIN_PIVOT_RATIO * piv.max()):
            return None
        return unpack(packed.copy(), nv, T.shape[0], n_u)
