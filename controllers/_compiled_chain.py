"""``backend="compiled", projectors="structured"``: the structured chain of
:mod:`controllers._chain` (docs/control.md section 11) with its O(n^2 p) algebra, the
references, the task errors, the law and the Assumption-4 tests in generated code.

The SAME equations as :class:`controllers._chain.StructuredStep` (its module doc; the stack's last
level a selector S of the joints I_J, A = J^aug_{r-1} the p higher rows, Q = [-A_B^-1 A_J; I]),
evaluated in four stages per step, each where it is fastest at n = 70:

1. The model's M, C, D_L, g (``composite_terms``); the task stack's x, J, Jdot (its symbolic
   function compiled into this step's library and read in place); NumPy/LAPACK: one Cholesky
   factor of M (n^3/3 flops, the only cubic term), W = M^-1 A^T and Z = M^-1 (Adot^T - Mdot W)
   (Mdot = C + C^T), in one BLAS call the Gram matrix of [A; Adot; W^T; Z^T], which holds
   every p x p product the chain needs (G = A W, Gdot = Adot W + A Z, A A^T, W^T W), and
   (C + D_L) W (n x p, for h_k = mu_kk + delta_kk of the levels k < r (17)).
2. Compiled (``pre``): everything of size p x p, p x n or m x p -- G = A W, Gdot = Adot W + A Z,
   the levels k < r (B_k, Bdot_k (13), Mbar_k (16), T), B_r, Bdot_r, R = A_B^-1 A_J -- the
   references, the task errors and the controller's one level loop
   (:func:`controllers._levels.level_loop`: the LAW, gamma (23)-(24), Remark 4), traced once
   (the same ``force``, ``error`` and ``sample`` the NumPy backend evaluates,
   :func:`controllers._compiled.check_extensions`). The
   last level's Mbar_r and h_r = mu_rr + delta_rr (m x m) are never formed: the law receives
   them as operators (:class:`_Product`) whose products are
   Mbar_r u = Q^T M (Q u), h_r u = Q^T (C + D_L)(Q u) + Mbar_r (B_r (Adot Q u))     (16)-(17)
   so the law's ``Mbar @ u`` and ``h @ u``, the feedforward gamma_r (23)-(24), the coupling of
   (20) and V_r (41) need only products M Y and (C + D_L) Y with n-vectors Y. ``pre`` returns
   those right-hand sides Y (all of them: none depends on another product; the higher levels'
   forces and, for ``feedforward="actual"``, their predicted accelerations need none).
3. NumPy/BLAS: the two products M Y_M and (C + D_L) Y_C (one matrix product each; Y_C also holds
   zeta, for (C + D_L) zeta).
4. Compiled (``post``, same inputs plus the products): tau (19)-(20), the diagnostics block of
   the compiled backend and the Assumption-4 tests. With ``force_feedback`` (Remark 4 (a)) the
   measured tau^_ext is one more input of ``pre`` and ``post``: f^_ext,k = (Jbar^-1_k)^T tau^_ext
   from Jbar^-1_up = W T^T Mbar_up and Jbar^-1_r = Q.

The three compiled functions (tasks, ``pre``, ``post``) are built together into one library
(:mod:`eelume.codegen`); the code of ``pre`` and ``post`` is O(n p) in size (no n x n or m x m
matrix is an SX expression). ``post`` reads ``pre``'s inputs and its vector K of the p x p
quantities in place (nothing is computed twice). A law that uses the last level's Mbar or h
otherwise than ``@ u``, or applies one to a product with the other, is refused (BackendError
naming it; the NumPy structured step takes it). The last level's selector is proven constant
once (its rows of J and Jdot do not depend on (q, v)), else checked every step as by the NumPy
structured step. Speed: docs/performance.md, "Long snakes".

Assumption 4, with the same margins as the NumPy structured step (a step whose sigma_min_i <
2 sigma_lim or cond(Jbar) > cond_lim / 1e3 is redone by the literal chain, ``fallbacks``), in
two tiers: ``post`` evaluates sufficient conditions -- sigma_min_k > 2 sigma_lim for k < r by the
Cholesky pivots of Jbar_k Jbar_k^T - 4 sigma_lim^2 I; sigma_min(Jbar_r) >= 1 / ||Q||_2 >= 1 /
sqrt(1 + ||R||_F^2) (Q is a right inverse of Jbar_r); cond(Jbar) <= ||Jbar||_F ||Jbar^-1||_F with
Jbar^-1 = [Jbar^-1_up, Q] -- and a step that passes them is accepted; otherwise the exact
numbers are computed as the NumPy structured step computes them (identity-plus-low-rank
spectra) and the step is decided as there. ``checks="exact"`` always computes them; the
diagnostics ``sigma_min_i``, ``sigma_min`` and ``cond_Jbar`` are computed when asked for. A step
whose Cholesky factorisation fails or whose outputs are not finite is redone by the literal
chain, which raises or warns with its own message.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from controllers._chain import (
    COND_MARGIN,
    SIGMA_MARGIN,
    LazyDiagnostics,
    StructuredStep,
    _eigvalsh,
    _potrf,
    _potrs,
)
from controllers._compiled import (
    StepFusion,
    _column,
    _traced,
    check_extensions,
    diagnostics_layout,
    effective_checks,
    traced_references,
)
from controllers._levels import Level, Operator, level_loop
from controllers.laws import LevelTerms
from controllers.parameters import symbolic_parameters, traced_law
from controllers.projectors import ProjectorChain
from eelume.codegen import BufferedFunction, compile_functions
from eelume.errors import BackendError
from eelume.ops import CASADI
from eelume.symbolic_linalg import inv_spd, min_pivot, solve_qr

if TYPE_CHECKING:
    from controllers._step import StepOptions
    from controllers.controller import TaskPriorityController

__all__ = ["CompiledStructuredStep"]


def _two_products(X: ca.SX, Y: ca.SX, w: ca.SX) -> ca.SX:
    """X (Y w), the product with Y first."""
    return ca.mtimes(X, ca.mtimes(Y, w))


class _Product(Operator):
    """An m x m matrix known by its products only (the last level's Mbar_r and h_r): ``op @ u``
    for a column (or the columns of a matrix) u, what the law, gamma and the coupling use."""

    def __matmul__(self, u: Any) -> ca.SX:
        u = ca.SX(u)
        if u.shape[0] != self.shape[1]:
            raise BackendError(
                f"{self.name} @ u: u has {u.shape[0]} rows, the level has {self.shape[1]}"
            )
        return ca.horzcat(*[self._apply(u[:, j]) for j in range(u.shape[1])])


class _Products:
    """Products X Y of the n x n model matrices (X = M or C + D_L) with n-row SX expressions Y,
    recorded while the graph is built: each returns a fresh symbol P (n x k) that ``post`` takes
    as an input, Y is an output of ``pre``, and NumPy computes P = X Y in between."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.Y: dict[str, list[ca.SX]] = {"M": [], "CD": []}
        self.P: dict[str, list[ca.SX]] = {"M": [], "CD": []}

    def __call__(self, which: str, Y: ca.SX) -> ca.SX:
        P = ca.SX.sym(f"P_{which}_{len(self.P[which])}", self.n, Y.shape[1])
        self.Y[which].append(Y)
        self.P[which].append(P)
        return P

    def columns(self, which: str) -> int:
        return sum(int(Y.shape[1]) for Y in self.Y[which])


class CompiledStructuredStep(LazyDiagnostics):
    """tau of (19)-(20) at (t, q, v): the structured chain with its algebra, references, errors,
    law and checks compiled (module doc)."""

    def __init__(self, ctl: TaskPriorityController, options: StepOptions) -> None:
        self.ctl = ctl
        self.structured = StructuredStep(ctl)  # selector, model terms, exact Assumption 4
        self.oracle = self.structured.oracle  # the literal chain: decides flagged steps
        self.chain: ProjectorChain | None = None  # the literal chain's, after a fallback
        self.checks = effective_checks(ctl, options.checks)
        self.keep_diagnostics = bool(options.diagnostics)
        self.checks_state = False  # the controller checks the state first
        build = options.build
        self._diag: dict[str, np.ndarray] | None = {}
        self._pending: tuple[Any, ...] | None = None
        ends = [int(e) for e in np.cumsum([0, *ctl.dims])]
        self._slices = [slice(ends[k], ends[k + 1]) for k in range(ctl.r)]
        check_extensions(ctl)
        self._fix_selector()
        self._build(build)

    # ------------------------------------------------------------------ construction
    def fusion(self) -> StepFusion:
        """Not fused: LAPACK and BLAS calls run between the compiled calls."""
        why = "projectors='structured' (LAPACK and BLAS calls between two compiled calls)"
        return StepFusion(None, reason=why)

    def _fix_selector(self) -> None:
        """I_J and I_B from the last level's Jacobian, evaluated once on the stack's symbolic
        function; where its rows of J and Jdot do not depend on (q, v) (a JointTask) the
        selector is proven constant and not checked again at every step."""
        ctl = self.ctl
        f = ctl.stack.symbolic
        n, p = ctl.nv, ctl.nv - ctl.dims[-1]
        q, v = ca.SX.sym("q", f.size1_in(0)), ca.SX.sym("v", n)
        _, JT, JdT, _ = f.call([q, v])
        qv = ca.vertcat(q, v)
        self._check_selector = bool(
            ca.depends_on(ca.vec(JT[:, p:]), qv) or ca.depends_on(ca.vec(JdT[:, p:]), qv)
        )
        _, JT, JdT, _ = f(np.zeros(f.size1_in(0)), np.zeros(n))
        J = np.asarray(ca.DM(JT)).T
        Jd = np.asarray(ca.DM(JdT)).T
        self.structured._selector(J[p:], Jd[p:])
        self.iJ = [int(i) for i in self.structured._iJ]
        self.iB = [int(i) for i in self.structured._iB]

    def _build(self, build: str) -> None:
        """Trace the structured chain, the one level loop and the checks into ``pre`` and
        ``post`` (module doc) and build them with the stack's function into one library."""
        ctl = self.ctl
        s = self._inputs()
        K, K_expr, cut = self._cut(s)
        levels, prod = self._chain_levels(s, cut)
        sl = self._slices
        out = level_loop(
            CASADI,
            levels,
            self._law_terms(traced_law(ctl, s["psym"])),
            s["g"],
            [cut["x_tilde"][k] for k in sl],
            [cut["xdot_d"][k] for k in sl],
            [cut["xddot_d"][k] for k in sl],
            ctl.feedforward,
            s["tau_ext"],
            ctl.compliant,
        )
        diag = ca.vertcat(
            cut["x_d"],
            cut["x_tilde"],
            *(ca.vertcat(*x) for x in (out.x_tilde_dot, out.s, out.F, out.gamma_d)),
            *out.V,
            out.tau,
            s["g"],
            *out.tau_level,
            *out.f_ext,
        )
        checks, small = self._checks(s, cut)
        # one number that is not finite if anything is (the first of the checks)
        checks = ca.vertcat(ca.sum1(out.tau) + ca.sum1(small) + ca.sum1(K), checks)
        self._compile(build, s, K, K_expr, prod, [out.tau, diag, checks, small])

    def _inputs(self) -> dict[str, Any]:
        """The symbols of ``pre``'s and ``post``'s inputs (``inputs``, in order: t, zeta, x, g,
        KT = [A; Adot; W^T; Z^T]^T, its Gram matrix Gm, CDW = (C + D_L) W, the references
        sampled in Python, tau^_ext with Remark 4 (a), the controller's numbers p) and the
        traced references."""
        ctl = self.ctl
        n, p = ctl.nv, ctl.nv - ctl.dims[-1]
        s: dict[str, Any] = {"t": ca.SX.sym("t")}
        s.update({name: ca.SX.sym(name, n) for name in ("v", "x", "g")})
        # KT (n x 4p) and its Gram matrix Gm = KT^T KT (BLAS), (C + D_L) W (n x p, BLAS)
        s["KT"], s["Gm"] = ca.SX.sym("KT", n, 4 * p), ca.SX.sym("Gm", 4 * p, 4 * p)
        s["CDW"] = ca.SX.sym("CDW", n, p)
        inputs = [s[key] for key in ("t", "v", "x", "g", "KT", "Gm", "CDW")]
        ext = [ca.SX.sym(name, n) for name in ("x_d", "xdot_d", "xddot_d")]
        s["refs"], py_refs = traced_references(ctl, s["t"], ext, self._slices)
        self._py_refs = [(self._slices[k], ctl.references[k]) for k in py_refs]
        self._i_ext = len(inputs)
        if self._py_refs:
            inputs += ext
        # Remark 4 (a): the measured tau^_ext is one more input (controllers.force_feedback)
        s["tau_ext"] = ca.SX.sym("tau_ext_hat", n) if ctl.force_feedback is not None else None
        self._i_tau_ext = len(inputs)
        if s["tau_ext"] is not None:
            inputs.append(s["tau_ext"])
        # the controller's numbers (gains, eps, thresholds) are the last input, p
        params, s["psym"] = symbolic_parameters(ctl)
        inputs.append(params.sx)
        self.parameters = params.values
        s["inputs"] = inputs
        return s

    def _gram(self, s: dict[str, Any], a: str, b: str) -> ca.SX:
        """A p x p block of Gm, e.g. ``_gram(s, "A", "W")`` = A W = A M^-1 A^T."""
        p = self.ctl.nv - self.ctl.dims[-1]
        blk = {key: j * p for j, key in enumerate(("A", "Ad", "W", "Z"))}
        return s["Gm"][blk[a] : blk[a] + p, blk[b] : blk[b] + p]

    def _cut(self, s: dict[str, Any]) -> tuple[ca.SX, ca.SX, dict[str, ca.SX]]:
        """Phase 1 (``pre`` only): the p x p algebra of the levels k < r, B_r, R, the
        references and the task errors (10), as StructuredStep._chain; handed to ``post`` as
        one vector K (the symbol, its expression in ``pre`` and its named pieces)."""
        ctl = self.ctl
        ends = [sl.start for sl in self._slices]
        r, p = ctl.r, ctl.nv - ctl.dims[-1]
        A = s["KT"][:, :p].T
        AW = self._gram(s, "A", "W")
        G = 0.5 * (AW + AW.T)  # A M^-1 A^T
        Gd = self._gram(s, "Ad", "W") + self._gram(s, "A", "Z")
        Gd = 0.5 * (Gd + Gd.T)  # its rate
        Linv = [inv_spd(G[: ends[k + 1], : ends[k + 1]]) for k in range(r - 1)]
        T, Td, Mbd = ca.SX.eye(p), ca.SX.zeros(p, p), ca.SX.zeros(p, p)
        for k in range(r - 1):
            a, b = ends[k], ends[k + 1]
            Mbd[a:b, a:b] = Linv[k][a:b, a:b]  # Mbar_k (16)
            if k:
                Li = Linv[k - 1]
                B = ca.mtimes(G[a:b, :a], Li)  # (13)
                T[a:b, :a] = -B
                Td[a:b, :a] = -ca.mtimes(Gd[a:b, :a] - ca.mtimes(B, Gd[:a, :a]), Li)
        xd, xdd, xddd = s["refs"]
        phase1 = {
            "Gd": Gd,
            "Gi": Linv[-1],  # G^-1
            "T": T,
            "Td": Td,
            "Mbd": Mbd,
            "R": solve_qr(A[:, self.iB], A[:, self.iJ]),  # A_B^-1 A_J
            "x_d": xd,
            "xdot_d": xdd,
            "xddot_d": xddd,
        }
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # checked in check_extensions
            phase1["x_tilde"] = ca.vertcat(
                *[
                    _column(task.error(s["x"][sl], xd[sl]), task.dim, task.name)
                    for task, sl in zip(ctl.stack.tasks, self._slices, strict=True)
                ]
            )  # (10)
        K_expr = ca.densify(ca.vertcat(*[ca.vec(X) for X in phase1.values()]))
        K = ca.SX.sym("K", K_expr.shape[0])
        cut: dict[str, ca.SX] = {}
        start = 0
        for key, X in phase1.items():
            size = X.shape[0] * X.shape[1]
            cut[key] = ca.reshape(K[start : start + size], X.shape[0], X.shape[1])
            start += size
        return K, K_expr, cut

    def _chain_levels(self, s: dict[str, Any], cut: dict[str, ca.SX]) -> tuple[list, _Products]:
        """Phase 2: the levels of the structured chain for the level loop, from K, the inputs
        and the products M Y, (C + D_L) Y recorded in :class:`_Products` (module doc)."""
        prod = _Products(self.ctl.nv)
        c = prod("CD", s["v"])  # (C + D_L) zeta
        return [*self._upper_levels(s, cut, c), self._last_level(s, cut, prod, c)], prod

    def _upper_levels(self, s: dict[str, Any], cut: dict[str, ca.SX], c: ca.SX) -> list[Level]:
        """The levels k < r (p x p blocks, as StructuredStep._chain), ``c`` = (C + D_L) zeta."""
        p = self.ctl.nv - self.ctl.dims[-1]
        zeta, KT = s["v"], s["KT"]
        AT, W = KT[:, :p], KT[:, 2 * p : 3 * p]
        A, Ad = AT.T, KT[:, p : 2 * p].T
        T, Td, Mbd = cut["T"], cut["Td"], cut["Mbd"]
        Az, Adz = ca.mtimes(A, zeta), ca.mtimes(Ad, zeta)
        TM = ca.mtimes(T.T, Mbd)  # Jbar^-1_up = W TM (the higher levels' column blocks)
        # (17) of the levels k < r: Ji^T (C + D_L) Ji - Mbar Jbardot_up Ji, Jbardot_up = T Adot
        # + Tdot A, so Jbardot_up Ji = (T Adot W + Tdot A W) TM
        AW, AdW = self._gram(s, "A", "W"), self._gram(s, "Ad", "W")
        JbdJi = ca.mtimes(ca.mtimes(T, AdW) + ca.mtimes(Td, AW), TM)
        H = ca.mtimes([TM.T, ca.mtimes(W.T, s["CDW"]), TM]) - ca.mtimes(Mbd, JbdJi)
        Jbd_z = ca.mtimes(T, Adz) + ca.mtimes(Td, Az)  # Jbardot_up zeta
        coupling_up = ca.mtimes(TM.T, ca.mtimes(W.T, c)) - ca.mtimes(Mbd, Jbd_z)
        v_up = ca.mtimes(T, Az)
        G = 0.5 * (AW + AW.T)
        levels = []
        for sl in self._slices[:-1]:
            Hk, a = H[sl, sl], sl.start
            levels.append(
                Level(
                    Mbar=Mbd[sl, sl],
                    h=Hk,
                    B=-T[sl, :a],  # B_k = -T[k, <k], Bdot_k = -Tdot[k, <k]
                    Bdot=-Td[sl, :a],
                    xdot=Az[sl],
                    v=v_up[sl],
                    coupling=coupling_up[sl] - ca.mtimes(Hk, v_up[sl]),
                    # Jbar_k^T w = A^T T_k^T w (Jbar_up = T A)
                    JbarT=functools.partial(_two_products, AT, T[sl, :].T),
                    # (Jbar^-1_k)^T tau = (W TM)_k^T tau
                    Jbar_inv_T=functools.partial(_two_products, TM[:, sl].T, W.T),
                    # Mbar_k^-1 = (T G T^T)_kk (16)
                    Mbar_inv=functools.partial(ca.mtimes, [T[sl, :], G, T[sl, :].T]),
                )
            )
        return levels

    def _last_level(
        self, s: dict[str, Any], cut: dict[str, ca.SX], prod: _Products, c: ca.SX
    ) -> Level:
        """The selector level r, its Mbar_r and h_r as products (module doc)."""
        n, m = self.ctl.nv, self.ctl.dims[-1]
        p = n - m
        iJ, iB = self.iJ, self.iB
        zeta, KT = s["v"], s["KT"]
        AT, W, Z = KT[:, :p], KT[:, 2 * p : 3 * p], KT[:, 3 * p :]
        A, Ad = AT.T, KT[:, p : 2 * p].T
        Gi, Gd, R = cut["Gi"], cut["Gd"], cut["R"]
        W_J, Z_J = W[iJ, :], Z[iJ, :]
        Az, Adz = ca.mtimes(A, zeta), ca.mtimes(Ad, zeta)

        def b_r(u: ca.SX) -> ca.SX:  # B_r u = S J^{M+} u = S M^-1 A^T G^-1 u (13)
            return ca.mtimes(W_J, ca.mtimes(Gi, u))

        def bdot_r(u: ca.SX) -> ca.SX:  # Bdot_r u = (S M^-1 Z - B_r Gdot) G^-1 u
            w = ca.mtimes(Gi, u)
            return ca.mtimes(Z_J, w) - b_r(ca.mtimes(Gd, w))

        def lift(u: ca.SX) -> ca.SX:  # Q u
            y = ca.SX.zeros(n, 1)
            y[iB] = -ca.mtimes(R, u)
            y[iJ] = u
            return y

        def down(P: ca.SX) -> ca.SX:  # Q^T P
            return P[iJ] - ca.mtimes(R.T, P[iB])

        def mbar_h(u: ca.SX, w: ca.SX | None = None, extra: ca.SX | None = None) -> ca.SX:
            """Mbar_r u + h_r w (+ Q^T extra) with one product of M, one of C + D_L and one
            Q^T: (16) Mbar_r = Q^T M Q; (17) h_r = Q^T (C + D_L) Q + Mbar_r B_r (Adot Q)."""
            if w is None:
                return down(prod("M", lift(u)) + (0 if extra is None else extra))
            y = lift(w)
            P = prod("M", lift(u + b_r(ca.mtimes(Ad, y)))) + prod("CD", y)
            return down(P + (0 if extra is None else extra))

        def JbarT_r(w: ca.SX) -> ca.SX:  # Jbar_r^T w = S^T w - A^T B_r^T w
            y = -ca.mtimes(AT, ca.mtimes(Gi, ca.mtimes(W_J.T, w)))
            y[iJ] += w
            return y

        v_r = zeta[iJ] - b_r(Az)
        Jbard_z = -bdot_r(Az) - b_r(Adz)  # Jbardot_r zeta
        return Level(
            Mbar=_Product(mbar_h, (m, m), "Mbar_r"),
            h=_Product(lambda w: mbar_h(0 * w, w), (m, m), "h_r"),
            B=Operator(b_r, (m, p), "B_r"),
            Bdot=Operator(bdot_r, (m, p), "Bdot_r"),
            xdot=zeta[iJ],
            v=v_r,
            coupling=-mbar_h(Jbard_z, v_r, -c),  # Q^T c - Mbar_r Jbardot_r zeta - h_r v_r
            JbarT=JbarT_r,
            Jbar_inv_T=down,  # Jbar^-1_r = Q
            Mbar_inv=None,  # the last level's acceleration is never needed
        )

    def _law_terms(self, law: Any) -> Callable[[int, LevelTerms], tuple[Any, Any, Any]]:
        """(F_k, s_k, V_k) of the traced ``law``; BackendError naming the law and the level
        if it cannot be traced with the last level's Mbar_r and h_r as products."""
        ctl = self.ctl
        hint = "Write force() with + - * @ on terms.Mbar and terms.h, or use backend='numpy'."

        def terms(k: int, level: LevelTerms) -> tuple[Any, Any, Any]:
            what = f"law {ctl.law_name!r} at level {k + 1} ({ctl.names[k]!r})"
            F = _column(_traced(what, hint, law.force, k, level), ctl.dims[k], what)
            s = law.sliding_variable(k, level.x_tilde, level.x_tilde_dot)
            return F, s, _traced(what, hint, law.lyapunov, k, s, level.Mbar, level.x_tilde)

        return terms

    def _compile(self, build: str, s: dict, K, K_expr, prod: _Products, outputs: list) -> None:
        """``pre`` (K and the products' right-hand sides Y) and ``post`` (``outputs``: tau,
        diagnostics, checks, small) with the stack's function, built into one library, and
        their buffers (``post`` reads ``pre``'s inputs and K in place)."""
        ctl = self.ctl
        n, inputs = ctl.nv, s["inputs"]
        Y = [ca.horzcat(*prod.Y[key]) for key in ("M", "CD")]
        P = [ca.horzcat(*prod.P[key]) for key in ("M", "CD")]
        if ca.depends_on(ca.vertcat(ca.vec(Y[0]), ca.vec(Y[1])), ca.vertcat(*map(ca.vec, P))):
            raise BackendError(
                f"law {ctl.law_name!r}: projectors='structured' on the compiled backend needs "
                "the law's products with terms.Mbar and terms.h to act on vectors that do not "
                "depend on another such product; use backend='numpy'"
            )
        d = ca.densify
        Y_pre = [ca.substitute(y, K, K_expr) for y in Y]
        name = f"tpic_structured_{ctl.law_name}"
        pre = ca.Function(
            f"{name}_pre",
            inputs,
            ca.cse([d(K_expr), *(d(y) for y in Y_pre)]),
            [f"i{i}" for i in range(len(inputs))],
            ["K", "Y_M", "Y_CD"],
        )
        post = ca.Function(
            f"{name}_post",
            [*inputs, K, *P],
            ca.cse([d(o) for o in outputs]),
            [*(f"i{i}" for i in range(len(inputs))), "K", "P_M", "P_CD"],
            ["tau", "diagnostics", "checks", "small"],
        )
        # stage 0: the task stack's own symbolic function, in the same library: its outputs
        # are read in place (x is pre's input buffer), no copy and no per-task views
        qs, vs = ca.SX.sym("q", ctl.nq), ca.SX.sym("v", n)
        xs, JTs, JdTs, _ = ctl.stack.symbolic.call([qs, vs])
        tasks = ca.Function(
            f"{name}_tasks",
            [qs, vs],
            ca.cse([d(xs), d(JTs), d(JdTs)]),
            ["q", "v"],
            ["x", "J_T", "Jdot_T"],
        )
        self.symbolic = (pre, post)
        built = compile_functions([tasks, pre, post], build, what="controller (structured)")
        self.build = built.build
        self._tasks = BufferedFunction(built.functions[0])
        pre_args = [np.zeros(pre.nnz_in(i)) for i in range(pre.n_in())]
        pre_args[1], pre_args[2] = self._tasks.args[1], self._tasks.res[0]  # v, x in place
        pre_args[-1][:] = self.parameters  # the controller's numbers, written once
        self._pre = BufferedFunction(built.functions[1], pre_args)
        self._kM, self._kC = prod.columns("M"), prod.columns("CD")
        # post reads pre's inputs and its K in place, the products P_M, P_CD from NumPy
        P_bufs = [np.zeros(n * self._kM), np.zeros(n * self._kC)]
        self._post = BufferedFunction(
            built.functions[2], [*self._pre.args, self._pre.res[0], *P_bufs]
        )
        self._CD = np.empty((n, n))
        p = n - ctl.dims[-1]
        self._dims = (n, p, ctl.dims[-1])
        self._layout = diagnostics_layout(ctl)

    def _checks(self, s: dict[str, Any], cut: dict[str, ca.SX]) -> tuple[ca.SX, ca.SX]:
        """The sufficient Assumption-4 conditions (module doc; all > 0: the step passes) and
        the small matrices of the exact numbers [T | Gram_up | G^-1], from the p x p blocks of
        Gm (no n-sized product)."""
        ctl = self.ctl
        psym, m, p = s["psym"], ctl.dims[-1], ctl.nv - ctl.dims[-1]
        lim2 = SIGMA_MARGIN**2 * psym["singularity.sigma_min_squared"]
        kappa2 = 1.0 / (COND_MARGIN**2 * psym["singularity.inverse_condition_squared"])
        T, Gi, R, Mbd = cut["T"], cut["Gi"], cut["R"], cut["Mbd"]
        TM = ca.mtimes(T.T, Mbd)
        AT, W = s["KT"][:, :p], s["KT"][:, 2 * p : 3 * p]
        iB = self.iB
        AAt, AW, WtW = (self._gram(s, a, b) for a, b in (("A", "A"), ("A", "W"), ("W", "W")))
        A_B, W_B = AT[iB, :].T, W[iB, :]
        Gram = ca.mtimes([T, AAt, T.T])  # Jbar_up Jbar_up^T
        ends = np.cumsum([0, *ctl.dims])
        out = []
        for k in range(ctl.r - 1):
            a, b = int(ends[k]), int(ends[k + 1])
            out.append(min_pivot(Gram[a:b, a:b] - lim2 * ca.SX.eye(b - a)))
        R2 = ca.sumsqr(R)
        out.append(1.0 / (1.0 + R2) - lim2)  # sigma_min(Jbar_r)^2 >= 1 / (1 + |R|_F^2)
        # |Jbar_r|_F^2 = |S - B_r A|_F^2 = m - 2 tr(B_r A_J) + tr(B_r^T B_r A A^T), B_r = W_J Gi
        WJtWJ = WtW - ca.mtimes(W_B.T, W_B)
        AJWJ = AW - ca.mtimes(A_B, W_B)
        BtB = ca.mtimes([Gi, WJtWJ, Gi])
        frob_r = m - 2 * ca.trace(ca.mtimes(Gi, AJWJ)) + ca.trace(ca.mtimes(BtB, AAt))
        frob = ca.trace(Gram) + frob_r
        # |Jbar^-1|_F^2 = |W TM|_F^2 + |Q|_F^2 (Jbar^-1 = [W TM, Q])
        frob_inv = ca.trace(ca.mtimes([TM.T, WtW, TM])) + m + R2
        out.append(kappa2 - frob * frob_inv)  # cond(Jbar) <= |Jbar|_F |Jbar^-1|_F
        return ca.vertcat(*out), ca.vertcat(ca.vec(T), ca.vec(Gram), ca.vec(Gi))

    # ------------------------------------------------------------------ one step
    def command(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        ctl, st = self.ctl, self.structured
        M, C, D, g = st.model_terms(q, v)
        ctl.stack.check_unit_norms(q)  # as stack.evaluate (the rest: ctl.command)
        s0 = self._tasks
        s0.args[0][:] = q
        s0.args[1][:] = v  # also pre's zeta
        s0()  # x (pre's input), J, Jdot of the stack
        n, p, _ = self._dims
        J, Jd = s0.res[1].reshape(n, n), s0.res[2].reshape(n, n)  # row-major J = J_T
        if self._check_selector:  # a last level whose J may change: checked (StructuredStep)
            st._selector(J[p:], Jd[p:])
        A, Ad = J[:p], Jd[:p]
        # stage 1: the one Cholesky factor of M, W = M^-1 A^T, Z = M^-1 (Adot^T - Mdot W)
        cM, info = _potrf(M.T, lower=1, clean=0)  # M.T: Fortran order, no copy of M
        if info != 0:  # M not positive definite (or not finite): the literal chain says which
            return self._fallback(t, q, v)
        W, _ = _potrs(cM, A.T, lower=1)
        Z, _ = _potrs(cM, Ad.T - (C + C.T) @ W, lower=1)
        a = self._pre.args
        a[0][0] = t
        a[3][:] = g
        K1 = np.concatenate((A, Ad, W.T, Z.T), out=a[4].reshape(4 * p, n))  # KT column-major
        np.matmul(K1, K1.T, out=a[5].reshape(4 * p, 4 * p))  # Gm (the p x p products)
        np.add(C, D, out=self._CD)
        np.matmul(K1[2 * p : 3 * p], self._CD.T, out=a[6].reshape(p, n))  # ((C + D_L) W)^T
        e = self._i_ext
        for sl, ref in self._py_refs:
            sample = ref.evaluate(t)
            a[e][sl], a[e + 1][sl], a[e + 2][sl] = sample.x, sample.xdot, sample.xddot
        if ctl.force_feedback is not None:  # Remark 4 (a): tau^_ext, checked
            a[self._i_tau_ext][:] = ctl.force_feedback.measure(t, q, v, n)
        # stage 2: the small algebra, references, errors and law up to the products' vectors
        self._pre()
        _, YM, YC = self._pre.res
        # stage 3: the products M Y_M and (C + D_L) Y_C (transposed: column-major outputs)
        PM, PC = self._post.args[-2:]
        np.matmul(YM.reshape(self._kM, n), M.T, out=PM.reshape(self._kM, n))
        np.matmul(YC.reshape(self._kC, n), self._CD.T, out=PC.reshape(self._kC, n))
        # stage 4: tau, the diagnostics and the Assumption-4 conditions
        self._post()
        tau, diag, chk, small = self._post.res
        if not math.isfinite(chk[0]):  # NaN / inf anywhere: the literal chain names it
            return self._fallback(t, q, v)
        exact = None
        if self.checks == "exact" or (self.checks == "fast" and chk[1:].min() <= 0.0):
            exact = self._exact(K1, small)
            if st._flagged(*exact):
                return self._fallback(t, q, v)
        if self.keep_diagnostics:
            self._pending = (t, diag.copy(), K1.copy(), small.copy(), exact)
            self._diag = None
        else:
            self._diag = {"t": np.array(t), "tau": tau.copy()}
        return tau.copy()

    def _exact(self, K1: np.ndarray, small: np.ndarray) -> tuple[np.ndarray, float]:
        """sigma_min of every level and cond(Jbar), as the NumPy structured step computes them,
        from K1 = [A; Adot; W^T; Z^T] and ``post``'s small output [T | Gram_up | G^-1]."""
        ctl, st = self.ctl, self.structured
        p = self._dims[1]
        A, W = K1[:p], K1[2 * p : 3 * p].T
        T = small[: p * p].reshape(p, p).T
        Gram = small[p * p : 2 * p * p].reshape(p, p)
        Gi = small[2 * p * p :].reshape(p, p).T
        B = W[self.iJ] @ Gi  # B_r = S J^{M+}
        ends = np.cumsum([0, *ctl.dims])
        sig = np.empty(ctl.r)
        for k in range(ctl.r - 1):
            blk = Gram[ends[k] : ends[k + 1], ends[k] : ends[k + 1]]
            sig[k] = math.sqrt(max(_eigvalsh(np.array(blk, order="F"))[0], 0.0))
        sig[-1], cond = st._assumption4_numbers(A, A[:, st._sJ], B, T)
        return sig, cond

    @property
    def fallbacks(self) -> int:
        """Steps redone by the literal chain (counted by the NumPy structured step's)."""
        return self.structured.fallbacks

    def _fallback(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Redo the step with the literal chain (raises or warns as it does)."""
        self._pending = None
        tau = self.structured._fallback(t, q, v)
        self.chain = self.structured.chain
        diag = self.oracle.last
        self._diag = diag if self.keep_diagnostics else {"t": diag["t"], "tau": diag["tau"]}
        return tau

    # ------------------------------------------------------------------ diagnostics
    def _make_diag(self) -> dict[str, np.ndarray]:
        if self._pending is None:  # before the first step
            return {}
        t, flat, K1, small, exact = self._pending
        flat.flags.writeable = False
        diag: dict[str, np.ndarray] = {"t": np.array(t)}
        for key, a, b, shape in self._layout:
            diag[key] = flat[a:b] if shape is None else flat[a:b].reshape(shape)
        sig, cond = exact if exact is not None else self._exact(K1, small)
        for k in range(self.ctl.r):
            diag[f"sigma_min_{k + 1}"] = np.array(sig[k])
        diag["sigma_min"] = np.array(sig, dtype=float)
        diag["cond_Jbar"] = np.array(cond)
        return diag
