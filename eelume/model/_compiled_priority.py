"""The compiled backend of priority-preserving saturation (``Allocator(saturation="priority",
backend="compiled")``): the whole saturated step as ONE generated C call, exact.

It computes what :func:`eelume.model.actuators.priority_allocation` computes with HiGHS -- the
lexicographic optimum of the level scales s (docs/control.md, "Actuator saturation"): s_0
maximal over the whole feasible set, then s_1, ..., s_r, the null-space shift z free -- by a
method of fixed size that stays plain C (no solver plugin, no allocation, no loop whose count
depends on the data), for a fixed number of actuators n_u, of DoF nv and of levels L (one
function per (nv, L), built on first use):

* the Cholesky factor Bw Bw^T = Lc Lc^T (Bw = B W^-1/2) by the SAME operations as the base
  allocation's normal equations (:class:`eelume.model._compiled_allocation.CompiledAllocation`:
  :func:`gram_factor`), so that where both are in one SX graph (the fused step of
  :class:`controllers.actuation.Actuation`) common-subexpression elimination computes it once
  and the step takes it as an input (:meth:`CompiledPriorityAllocation.factored`);
* the minimum-norm commands of every level by forward solves only: Y = Lc^-1 Bw,
  u_l = W^-1/2 Y^T Lc^-1 tau_l; the null direction n from ONE column of the projector
  I - Y^T Y, the one of largest diagonal 1 - |Y_j|^2 (as the NumPy backend; n_u = nv + 1 on the
  Eelume and the BlueVolta);
* the linear programme in x = (s_0 .. s_{L-1}, z) (d = L + 1 variables; d = L without a null
  space): rows a_j x <= 1 and -a_j x <= 1 per actuator j with a finite limit (a_j = [u_0j ..
  u_{L-1}j, n_j] / lim_j), s_l <= 1, -s_l <= 0; solved by a primal active-set (simplex) method
  on the vertices of that polytope, which carries the inverse D of the d x d matrix of the
  active rows (product-form updates) and the values a_j x:

  - start: the vertex s = 0, z = 1 / max_j |n_j / lim_j| (feasible: every |u_j| = |z n_j| <=
    lim_j; active: the L rows s_l >= 0 and the actuator row reaching its limit);
  - the lexicographic test: at a vertex the multiplier of active row p for the objective s_l
    is D[l, p] (A_B^T lambda = e_l); the vertex is lexicographically optimal iff every column
    (D[0, p], .., D[L-1, p]) is lexicographically >= 0, its first entry above ``TOL_MULT`` in
    magnitude positive. Leaving active row p (direction -D[:, p]) raises the first such level
    without lowering any before it;
  - a pivot: the active row to leave is the one of the best level (the first component that
    is negative), most negative multiplier there (Dantzig's rule); the ratio test over every
    row the direction moves towards (a_j dir > ``TOL_RATIO`` |dir|_inf) gives the step and the
    row to enter; D, x and a_j x are updated (Sherman-Morrison);
  - at most ``N_PIVOTS`` pivots of ONE pivot function, unrolled as a chain of
    ``Function.if_else`` switches ("optimal: return the vertex, else pivot and go on"): a fixed
    count, no loop, and the generated code stops at the optimal vertex. The method is exact
    there (x solves the active rows, to rounding; the tests compare HiGHS to 1e-9). Dantzig's
    rule can cycle on degenerate vertices; the step reports ``ok`` = 0 where the pivots did not
    reach the optimum (never seen: at most 13 pivots, median 5 on 300 random infeasible
    states of the Eelume and 6 on 300 of the BlueVolta), and the caller takes the NumPy backend
    then;
* z: the feasible shift closest to 0 at the optimal s (the closed form of
  :func:`eelume.model.actuators.null_shift_closest_to_zero`), u_sat = sum_l s_l u_l + z n clipped
  as a rounding guard, B u_sat, the actuators at a limit, fallback (s_0 < 1), packed into ONE
  output (:func:`unpack` layout) whose last entry says whether the result is the optimum
  (u_sat finite, the iterations converged, the null space at most one-dimensional: with
  n_u > nv + 1 the exact optimum over the whole null space is the NumPy backend's).

The allocation's numbers are the step's input ``p``, the base allocation's vector
(:meth:`eelume.model.actuators.Allocator.parameter_vector`: W^-1/2 of the weights, then the
finite limits [N | N m]), read by the same
:func:`eelume.model._compiled_allocation.allocation_numbers`: an allocator with another
thrust limit or other weights runs the same generated code (one compiled function per
:meth:`CompiledPriorityAllocation.structure` and (nv, L) in a process,
:func:`eelume.codegen.memo`; the disk cache across processes). What stays structural: n_u,
which limits are infinite (their rows are absent from the programme), ``null_space``, ``snap``.
Reading them from ``p`` costs the operations that constants would let CasADi fold (the
scaling of Bw by W^-1/2 and of the rows by 1 / lim: on the Eelume, nv = 14, L = 4, about 350 of
the ~10,000 SX operations of the solves, the start and the finish); a pivot reads none (its rows
come scaled).

The caller (the allocator) calls it only for a command whose minimum-norm allocation is
infeasible, after the same checks of the levels as the NumPy backend, and falls back to the
NumPy backend where the Cholesky factorisation is not safe (as :class:`CompiledAllocation`).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from eelume.codegen import BufferedFunction, compile_functions, default_flags
from eelume.library_index import stored
from eelume.model._compiled_allocation import (
    MIN_PIVOT_RATIO,
    allocation_numbers,
    allocation_parameter_size,
    allocation_parameters,
    weighted_gram,
)
from eelume.symbolic_linalg import cholesky_factor, dot, forward_substitute, positive_reciprocal

__all__ = ["N_PIVOTS", "CompiledPriorityAllocation", "gram_factor", "unpack"]

INF = float("inf")
#: iterations of the active-set method (the most pivots seen: 13; module doc)
N_PIVOTS = 24
#: a multiplier D[l, p] of magnitude below this counts as zero (rows scaled by 1 / lim)
TOL_MULT = 1e-9
#: a row enters the ratio test when a_j dir > TOL_RATIO |dir|_inf (active rows give ~1e-16)
TOL_RATIO = 1e-11
#: the C compiler's optimisation of the allocator's priority library: measured on the Eelume's
#: saturated step (300 random infeasible commands, median): 12.2 us at -O1, 10.4 us at -O2
OPTIMISATION: tuple[str, ...] = ("-O2", "-march=native")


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


def gram_factor(BT: Any, w_inv_sqrt: Any) -> tuple[Any, list[list], list]:
    """(Bw, Lc, d): Bw = B W^-1/2, the lower Cholesky factor of Bw Bw^T = Lc Lc^T and its
    pivots d for B_T (n_u x nv, SX) and W^-1/2 (SX: the allocation's parameters, or numbers),
    from :func:`eelume.model._compiled_allocation.weighted_gram` and
    :func:`eelume.symbolic_linalg.cholesky_factor` (the base allocation's own construction and
    factorisation), so that CSE merges the two in one graph."""
    Bw, G = weighted_gram(BT, w_inv_sqrt)
    Lc, _, d = cholesky_factor(G)
    return Bw, Lc, d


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


def _select(flags: list[Any], rows: list[list[Any]]) -> list[Any]:
    """sum_i flags_i rows_i (flags: 0/1, exactly one 1): a row chosen by the data, no branch."""
    out = [flags[0] * x for x in rows[0]]
    for f, row in zip(flags[1:], rows[1:], strict=True):
        out = [o + f * x for o, x in zip(out, row, strict=True)]
    return out


class CompiledPriorityAllocation:
    """``saturation="priority"`` of an infeasible command as one compiled call (module doc)."""

    def __init__(
        self,
        w_inv_sqrt: np.ndarray,
        limits: np.ndarray,
        null_space: bool,
        build: str = "auto",
        *,
        snap: float,
    ) -> None:
        """``snap``: scales within it of 0 or 1 are set to 0 or 1 (the allocator passes
        :data:`eelume.model.actuators.SCALE_SNAP`, the NumPy backend's)."""
        self.snap = float(snap)
        self.limits = np.asarray(limits, dtype=float)
        self.null_space = bool(null_space)
        self.build_option = build
        self.n_u = self.limits.size
        #: the step's input ``p``: W^-1/2 then the finite limits (the base allocation's, so a
        #: changed limit or weight is new numbers of the same code)
        self.parameters = allocation_parameters(np.asarray(w_inv_sqrt, dtype=float), self.limits)
        self._rows = [int(j) for j in np.flatnonzero(np.isfinite(self.limits))]
        self._functions: dict[tuple[int, int], BufferedFunction] = {}

    def structure(self) -> tuple[Any, ...]:
        """What the generated step depends on besides its numbers (:attr:`parameters`): the
        number of actuators, which limits are infinite, ``null_space`` and ``snap``."""
        n_inf = tuple(bool(x) for x in np.isinf(self.limits))
        return ("allocation priority", self.n_u, n_inf, self.null_space, self.snap)

    def _function(self, nv: int, L: int) -> BufferedFunction:
        key = (nv, L)
        if key not in self._functions:
            cf = stored(
                ("Allocator (priority)", self.structure(), nv, L, self.build_option),
                lambda: self._build(nv, L),
            )
            self._functions[key] = BufferedFunction(cf)
            self._functions[key].args[2][:] = self.parameters
        return self._functions[key]

    def _build(self, nv: int, L: int) -> ca.Function:
        f = self.symbolic(nv, L)
        flags = default_flags(None, OPTIMISATION)
        built = compile_functions([f], self.build_option, flags, what="Allocator (priority)")
        (cf,) = built.functions
        return cf

    @property
    def n_p(self) -> int:
        """The length of the step's input ``p`` (:attr:`parameters`)."""
        return allocation_parameter_size(self.limits)

    def packed_size(self, nv: int, L: int) -> int:
        """The length of the step's packed output (:func:`unpack`)."""
        return 2 * self.n_u + nv + L + 3

    def _shift_dims(self, nv: int) -> tuple[int, bool]:
        """(k, exact): k = 1 where the step shifts along one null direction (``null_space``,
        n_u > nv and some finite limit), else 0; exact = False where the null space has more
        than one dimension (the step's ``ok`` is then 0: the NumPy backend decides)."""
        moves = self.null_space and self.n_u > nv and bool(self._rows)
        return int(moves), not (self.null_space and self.n_u > nv + 1)

    def symbolic(self, nv: int, L: int) -> ca.Function:
        """The step for nv DoF and L levels: (B_T (n_u x nv), levels (nv x L), p) -> (packed
        (:func:`unpack`: u_sat, B u_sat, scales, fallback, z, at_limit, ok), Cholesky pivots
        of Bw Bw^T), ``p`` = :attr:`parameters`: :func:`gram_factor` then the step of
        :meth:`factored`."""
        factor, step = self.factored(nv, L)
        BT = ca.MX.sym("B_T", self.n_u, nv)
        T = ca.MX.sym("levels", nv, L)
        p = ca.MX.sym("p", self.n_p)
        Lc, pivots = factor(BT, p)
        return ca.Function(f"priority_{nv}_{L}", [BT, T, p], [step(BT, T, Lc, p), pivots])

    def factored(self, nv: int, L: int) -> tuple[ca.Function, ca.Function]:
        """(factor, step): factor: SX (B_T, p) -> (Lc packed row by row, its pivots Lc_jj^2
        before the square root) by :func:`gram_factor`; step: (B_T, levels, Lc packed, p) ->
        packed (:func:`unpack`);
        ``p`` = :attr:`parameters` (W^-1/2, the finite limits), read by
        :func:`eelume.model._compiled_allocation.allocation_numbers` as the base allocation
        reads it.

        The step joins SX parts by MX: the solves, the start vertex, at most ``N_PIVOTS``
        pivots (:meth:`_iterations`: they stop at the optimal vertex) and the result (module
        doc)."""
        n_u = self.n_u
        BTs = ca.SX.sym("B_T", n_u, nv)
        ps = ca.SX.sym("p", self.n_p)
        _, Lc, d = gram_factor(BTs, allocation_numbers(ps, self.limits)[0])
        pivots = ca.vertcat(*d)
        factor = ca.Function(
            f"priority_factor_{nv}",
            [BTs, ps],
            [ca.densify(_packed_factor(Lc)), ca.densify(pivots)],
        )
        k, exact = self._shift_dims(nv)
        BT = ca.MX.sym("B_T", n_u, nv)
        T = ca.MX.sym("levels", nv, L)
        F = ca.MX.sym("factor", nv * (nv + 1) // 2)
        p = ca.MX.sym("p", self.n_p)
        U, n, moved = self._solves(nv, L)(BT, T, F, p)
        A1, state = self._start(L, k)(U, n, p)
        state = self._iterations(L, k)(A1, state)
        out = self._finish(nv, L, k, exact)(BT, U, n, moved, state, p)
        step = ca.Function(f"priority_step_{nv}_{L}", [BT, T, F, p], [out])
        return factor, step

    # ---------------------------------------------------------------- the active-set state
    def _state_size(self, L: int, k: int) -> int:
        d = L + k
        return d * d + d + len(self._rows) + 2

    def _split(self, st: Any, L: int, k: int) -> tuple[list, list, list, Any, Any]:
        """(D (d x d), x (d), g = A1 x (m), done, fail) of a state vector."""
        m, d = len(self._rows), L + k
        it = iter(range(self._state_size(L, k)))
        D = [[st[next(it)] for _ in range(d)] for _ in range(d)]
        x = [st[next(it)] for _ in range(d)]
        g = [st[next(it)] for _ in range(m)]
        return D, x, g, st[next(it)], st[next(it)]

    @staticmethod
    def _join(D: list, x: list, g: list, done: Any, fail: Any) -> Any:
        return ca.vertcat(*[a for row in D for a in row], *x, *g, done, fail)

    def _rows_of(self, U: Any, n: Any, lim: Any, L: int, k: int) -> list[list[Any]]:
        """A1: per actuator j with a finite limit the row [u_0j .. u_{L-1}j, n_j] / lim_j
        (``lim``: SX, :func:`eelume.model._compiled_allocation.allocation_numbers`)."""
        return [[U[j, lv] / lim[j] for lv in range(L)] + [n[j] / lim[j]] * k for j in self._rows]

    def _start(self, L: int, k: int) -> ca.Function:
        """(U (n_u x L), n, p) -> (A1 (m x d, flat by rows: :meth:`_rows_of`), the state at the
        start vertex s = 0, z = 1 / max_j |n_j / lim_j|) (module doc): D = A_B^-1 for the
        active rows [-e_l (l < L); the actuator row at its limit] in closed form,
        [[-I, 0], [a_s / a_z, 1 / a_z]]; fail (and done) where no finite-limit actuator moves
        with n."""
        n_u = self.n_u
        U, n = ca.SX.sym("U", n_u, L), ca.SX.sym("n", n_u)
        p = ca.SX.sym("p", self.n_p)
        A1 = self._rows_of(U, n, allocation_numbers(p, self.limits)[1], L, k)
        D = [[ca.SX(-1.0 if i == p else 0.0) for p in range(L + k)] for i in range(L + k)]
        x = [ca.SX(0.0)] * (L + k)
        g = [ca.SX(0.0)] * len(A1)
        fail = ca.SX(0.0)
        if k:
            nf = [row[L] for row in A1]
            amax = _fmax_all([ca.fabs(a) for a in nf])
            first = [ca.SX(0.0)] * len(nf)  # one-hot: the first actuator of largest |n_j / lim_j|
            taken = ca.SX(0.0)
            for i, a in enumerate(nf):
                hit = ca.logic_and(ca.fabs(a) == amax, ca.logic_not(taken))
                first[i], taken = hit, ca.logic_or(taken, hit)
            sign = ca.sign(_select(first, [[a] for a in nf])[0])
            row = [sign * a for a in _select(first, A1)]  # its row at the limit: row . x = 1
            z0 = 1.0 / amax
            D[L] = [row[p] / row[L] for p in range(L)] + [1.0 / row[L]]
            x = [ca.SX(0.0)] * L + [z0]
            g = [a * z0 for a in nf]
            fail = ca.logic_not(amax > 0.0)
        st = self._join(D, x, g, fail, fail)
        rows = ca.vertcat(*[a for row in A1 for a in row])
        outs = [ca.densify(rows), ca.densify(st)]
        return ca.Function(f"priority_start_{L}_{k}", [U, n, p], outs)

    def _pivot(self, L: int, k: int) -> ca.Function:
        """(A1, state) -> state after one pivot of the active-set method (module doc); an
        optimal vertex (no lexicographically negative multiplier) or an unbounded direction
        (fail) is kept and marked done."""
        d, m = L + k, len(self._rows)
        flat = ca.SX.sym("A1", m * d)
        A1 = [[flat[i * d + q] for q in range(d)] for i in range(m)]
        st = ca.SX.sym("state", self._state_size(L, k))
        D, x, g, _, _ = self._split(st, L, k)
        # the active row to leave: its multipliers' first entry above TOL_MULT is negative
        found, best_lev, best_val, best_p = ca.SX(0.0), ca.SX(L), ca.SX(0.0), ca.SX(-1.0)
        for p in range(d):
            lev, val = ca.SX(L), ca.SX(0.0)
            for lv in reversed(range(L)):
                big = ca.fabs(D[lv][p]) > TOL_MULT
                lev, val = ca.if_else(big, lv, lev), ca.if_else(big, D[lv][p], val)
            cand = val < 0.0
            earlier = ca.logic_or(lev < best_lev, ca.logic_and(lev == best_lev, val < best_val))
            better = ca.logic_and(cand, ca.logic_or(ca.logic_not(found), earlier))
            best_lev = ca.if_else(better, lev, best_lev)
            best_val = ca.if_else(better, val, best_val)
            best_p = ca.if_else(better, p, best_p)
            found = ca.logic_or(found, cand)
        w = [best_p == q for q in range(d)]
        direction = [-a for a in _select(w, [[D[i][q] for i in range(d)] for q in range(d)])]
        scale = _fmax_all([ca.fabs(a) for a in direction])
        Ad = [dot(row, direction) for row in A1]
        # the ratio test over the rows [a_i <= 1 | -a_i <= 1 | s_l <= 1 | -s_l <= 0]:
        # (a . dir, slack); the row that enters is found by its index and rebuilt after
        m = len(A1)
        rows = [(Ad[i], 1.0 - g[i]) for i in range(m)] + [(-Ad[i], 1.0 + g[i]) for i in range(m)]
        rows += [(direction[lv], 1.0 - x[lv]) for lv in range(L)]
        rows += [(-direction[lv], x[lv]) for lv in range(L)]
        threshold = TOL_RATIO * scale
        best_t, best_r = ca.SX(INF), ca.SX(-1.0)
        for r, (den, slack) in enumerate(rows):
            t = ca.if_else(den > threshold, ca.fmax(slack, 0.0) / den, INF)
            better = t < best_t
            best_t, best_r = ca.fmin(t, best_t), ca.if_else(better, r, best_r)
        up = [(best_r == i) - (best_r == m + i) for i in range(m)]
        bound = [(best_r == 2 * m + lv) - (best_r == 2 * m + L + lv) for lv in range(L)]
        picked = _select(up, A1) if m else [ca.SX(0.0)] * d  # m = 0: no finite limit
        best_a = [a + b for a, b in zip(picked, bound + [ca.SX(0.0)] * k, strict=True)]
        best_den = dot(best_a, direction)
        unbounded = ca.logic_not(best_t < INF)
        stop = ca.logic_or(ca.logic_not(found), unbounded)
        t = ca.if_else(stop, 0.0, best_t)
        # Sherman-Morrison: row p of A_B replaced by a, D' = D + dir (a^T D - e_p^T) / (a . D_p)
        gv = [dot(best_a, [D[i][q] for i in range(d)]) for q in range(d)]
        inv = ca.if_else(stop, 0.0, -1.0 / best_den)  # a . D[:, p] = -a . dir
        D = [[D[i][q] + direction[i] * (gv[q] - w[q]) * inv for q in range(d)] for i in range(d)]
        x = [a + t * b for a, b in zip(x, direction, strict=True)]
        g = [a + t * b for a, b in zip(g, Ad, strict=True)]
        fail = ca.logic_and(found, unbounded)
        out = self._join(D, x, g, stop, fail)
        return ca.Function(f"priority_pivot_{L}_{k}", [flat, st], [ca.densify(out)])

    def _iterations(self, L: int, k: int) -> ca.Function:
        """(A1, state) -> state after at most ``N_PIVOTS`` pivots: a chain of
        ``Function.if_else`` switches, "done: return the state, else pivot and go on", so the
        generated code stops at the optimal vertex (a fixed, unrolled count: no loop)."""
        m, d = len(self._rows), L + k
        A1 = ca.MX.sym("A1", m * d)
        st = ca.MX.sym("state", self._state_size(L, k))
        pivot, done = self._pivot(L, k), st[self._state_size(L, k) - 2]
        keep = ca.Function(f"priority_keep_{L}_{k}", [A1, st], [st])
        chain = keep  # after the last pivot: the state as it is (ok = done)
        for i in reversed(range(N_PIVOTS)):
            go_on = ca.Function(f"priority_pivot_{i}_{L}_{k}", [A1, st], [chain(A1, pivot(A1, st))])
            either = ca.Function.if_else(f"priority_if_{i}_{L}_{k}", keep, go_on)
            chain = ca.Function(f"priority_from_{i}_{L}_{k}", [A1, st], [either(done, A1, st)])
        return chain

    def _solves(self, nv: int, L: int) -> ca.Function:
        """(B_T, levels, Lc packed, p) -> (U: column l = u_l, the null direction n (zeros without
        one), moved (|n_j| > 1e-12 max |n|))."""
        n_u = self.n_u
        BT = ca.SX.sym("B_T", n_u, nv)  # column-major buffer = row-major B
        T = ca.SX.sym("levels", nv, L)  # column l: tau_l (buffer = the levels stacked)
        F = ca.SX.sym("factor", nv * (nv + 1) // 2)
        p = ca.SX.sym("p", self.n_p)
        wis = allocation_numbers(p, self.limits)[0]
        Bw = BT.T * ca.repmat(wis.T, nv, 1)
        Lc = _unpacked_factor(F, nv)
        r = [positive_reciprocal(Lc[i][i]) for i in range(nv)]
        # only forward solves: with Y = Lc^-1 Bw, u_l = W^-1/2 Y^T Lc^-1 tau_l and the
        # null-space projector I - Y^T Y
        Y = [
            forward_substitute(Lc, r, [Bw[i, j] for i in range(nv)]) for j in range(n_u)
        ]  # Y[j]: column j
        u_lv = []
        for lv in range(L):
            zl = forward_substitute(Lc, r, [T[i, lv] for i in range(nv)])
            u_lv.append([wis[j] * dot(Y[j], zl) for j in range(n_u)])
        if self._shift_dims(nv)[0]:  # the projector's column of largest diagonal (argmax)
            diag = [1.0 - dot(Y[j], Y[j]) for j in range(n_u)]
            best, best_d, best_j = Y[0], diag[0], ca.SX(0)
            for j in range(1, n_u):
                better = diag[j] > best_d
                best = [ca.if_else(better, a, b) for a, b in zip(Y[j], best, strict=True)]
                best_d = ca.if_else(better, diag[j], best_d)
                best_j = ca.if_else(better, j, best_j)
            col = [(best_j == j) - dot(Y[j], best) for j in range(n_u)]
            nvec = wis * ca.vertcat(*col)
            nvec = nvec / ca.norm_2(nvec)
            nmax = _fmax_all([ca.fabs(nvec[j]) for j in range(n_u)])
            moved = ca.fabs(nvec) > 1e-12 * nmax
        else:
            nvec, moved = ca.SX.zeros(n_u), ca.SX.zeros(n_u)
        U = ca.horzcat(*[ca.vertcat(*u) for u in u_lv])
        outs = [U, nvec, moved]
        return ca.Function(
            f"priority_solves_{nv}_{L}", [BT, T, F, p], [ca.densify(o) for o in outs]
        )

    def _finish(self, nv: int, L: int, k: int, exact: bool) -> ca.Function:
        """(B_T, U, n, moved, state, p) -> packed (:func:`unpack`): the scales x[:L] (clipped to
        [0, 1], within ``snap`` of 0 or 1 set to it), z closest to 0 at them, u_sat,
        B u_sat, fallback (s_0 < 1), at_limit and ok (module doc)."""
        n_u = self.n_u
        p = ca.SX.sym("p", self.n_p)
        lim = allocation_numbers(p, self.limits)[1]
        BT = ca.SX.sym("B_T", n_u, nv)
        U, n, moved = ca.SX.sym("U", n_u, L), ca.SX.sym("n", n_u), ca.SX.sym("moved", n_u)
        st = ca.SX.sym("state", self._state_size(L, k))
        _, x, _, done, fail = self._split(st, L, k)
        scales = []
        for lv in range(L):
            s = ca.fmin(ca.fmax(x[lv], 0.0), 1.0)
            snapped = ca.if_else(s >= 1 - self.snap, 1.0, s)
            scales.append(ca.if_else(s <= self.snap, 0.0, snapped))
        s = ca.vertcat(*scales)
        base = ca.mtimes(U, s)
        if k:  # the feasible shift closest to 0 (null_shift_closest_to_zero)
            w = [ca.if_else(moved[j], 1.0 / n[j], 0.0) for j in range(n_u)]
            centre = [-base[j] * w[j] for j in range(n_u)]
            radius = [ca.if_else(moved[j], lim[j] * ca.fabs(w[j]), INF) for j in range(n_u)]
            lo = _fmax_all([c - r for c, r in zip(centre, radius, strict=True)])
            hi = _fmin_all([c + r for c, r in zip(centre, radius, strict=True)])
            z = ca.if_else(lo <= hi, ca.fmin(ca.fmax(0.0, lo), hi), 0.5 * (lo + hi))
        else:
            z = ca.SX(0.0)
        u_sat = base + z * n
        u_sat = ca.fmin(ca.fmax(u_sat, -lim), lim)  # a rounding guard
        at_limit = ca.fabs(u_sat) >= lim * (1 - 1e-9)
        finite = ca.sum1(ca.fabs(u_sat)) < INF
        ok = ca.logic_and(ca.logic_and(done, ca.logic_not(fail)), finite)
        ok = ok if exact else ca.SX(0.0)
        fallback = scales[0] < 1.0
        out = ca.vertcat(u_sat, ca.mtimes(BT.T, u_sat), s, fallback, z, at_limit, ok)
        return ca.Function(
            f"priority_finish_{nv}_{L}_{k}", [BT, U, n, moved, st, p], [ca.densify(out)]
        )

    def allocate(
        self, B: np.ndarray, T: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool, float, np.ndarray] | None:
        """(u_sat, B u_sat, scales, fallback, z, at_limit) for B (nv, n_u) and the levels T
        (L, nv), or None where the solve is left to the NumPy backend (a factorisation that is
        not safe, or ``ok`` = 0: module doc)."""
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
