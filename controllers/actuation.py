"""The control sample: the controller step WITH allocation and saturation, tau of (19)-(20),
u = B^+ tau, u_sat.

One control sample of a vehicle with actuators is

    tau = controller.command(t, q, v)                      (19)-(20)
    a = allocator.allocate(B, tau[, levels])               u = B^+ tau, saturation at the limits

and :class:`Actuation` is that composition, the one the simulator's loops (step by step and
fused, :mod:`eelume.sim.simulator`) and the benchmarks use. A controller is anything with
``command(t, q, v) -> tau`` (:class:`Controller`; ``diagnostics()`` optional); without a
controller tau = 0; without an allocator (``None``: direct actuation, ideal actuators) tau is
applied as it is. Three ways to compute it:

* the readable one (:meth:`Actuation.command` with ``fused=False``, and every step the fused
  call does not accept): exactly the two calls above (``levels`` = the controller's diagnostics
  ``tau_g``, ``tau_level_1..r`` for ``saturation="priority"``), whatever the backends; tau is
  checked for its shape (nv,) and finiteness (ShapeError / StateError naming the time);
* the traced one (:meth:`Actuation.trace`): the same two steps as CasADi expressions, the SAME
  two functions the controller and the allocator compile for themselves (``fusion().function``
  and ``Allocator.symbolic(nv)``), for a graph that holds more than one sample (the fused
  closed loop of :mod:`eelume.sim._fused` composes it with the plant's step);
* the fused one, where the controller runs on the compiled backend with a fusable step
  (:meth:`~controllers.controller.TaskPriorityController.fusion`) and the allocator on the
  compiled backend: ONE compiled call of :meth:`Actuation.trace`, whose checks are folded into one
  flag computed inside the call: q, v, t and every output finite; the unit norms of q's
  quaternions (conservatively: |norm - 1| <= tol (1 - 1e-9)); the Assumption-4 pivots all > 0
  (``checks="fast"``); the allocator's Cholesky pivot ratio above
  :attr:`~eelume.model.actuators.Allocator.min_pivot_ratio`; for
  ``"priority"`` the levels summing to tau (conservatively: within half the allocator's bound).
  A step the flag does not accept, or an argument of another type or shape, is computed by the
  readable composition, which decides and raises / warns / falls back exactly as without the
  fused call; so the two never differ by more than rounding (tests/test_actuation.py: 1e-12).
  With ``saturation="priority"`` an infeasible command adds the allocator's compiled priority
  step (:meth:`~eelume.model.actuators.Allocator.symbolic_priority`, ``factored``) from
  the same library, which reads the step's own buffers in place: B_T, the levels of the output
  block, the Cholesky factor of Bw Bw^T, an output of the step computed by the base
  allocation's own operations on the same symbols (so CSE computes it once), and the
  allocation's numbers; its result is one packed vector, copied once. A feasible command costs
  nothing more than ``"scale"``.

The numbers are inputs of the fused call (``symbolic``: (q, v, t, B_T, p, p_alloc)): ``p`` the
controller's (:attr:`StepFusion.parameters`), ``p_alloc`` the allocator's
(:meth:`~eelume.model.actuators.Allocator.parameter_vector`: W^-1/2 of the weights, then the
finite limits [N | N m]), both written once. So an allocator with another thrust limit or other
weights is the same generated code (no compiler run: the disk cache of :mod:`eelume.codegen`
has it); which limits are infinite is structure (``Allocator.structure()``). ``p_alloc`` is an
input of its own, not appended to ``p``, because it has its own owner and because the priority
step takes the same vector as its input and reads that buffer in place (as the fused closed loop
of :mod:`eelume.sim._fused` has ``p_allocation``). Its cost: the weights' and limits'
multiplications and divisions that constants would let CasADi fold (on the Eelume ~250 of the
step's ~74,000 SX operations); the shared Gram factor is computed once.

Python around the fused call: the inputs written into preallocated buffers, the flag read, the
output block copied once (so the diagnostics and the allocation of a step stay valid after later
steps) and handed to the controller as its diagnostics (read-only views, the dictionary built
when asked for); :meth:`allocation` builds the :class:`~eelume.model.actuators.Allocation` when
asked for.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from eelume.codegen import BufferedFunction, Compiled, Link, default_flags, memo
from eelume.errors import ParameterError, ShapeError, StateError
from eelume.library_index import LazyLibrary
from eelume.model.actuators import Allocation, Allocator

__all__ = ["FAST_FLAGS", "Actuation", "Controller"]

INF = float("inf")

#: -O2 for the fused actuation library (``Actuation(optimisation=FAST_FLAGS)``): measured on the
#: Eelume's controller step (one run, interleaved) 23.2 us at -O1, 17.2 us at -O2, 17.2 us at -O3.
FAST_FLAGS: tuple[str, ...] = ("-O2", "-march=native")


@runtime_checkable
class Controller(Protocol):
    """What a control sample needs of a controller: tau (nv,) [N, N m] at (t [s], q, v).

    A controller may also offer ``diagnostics() -> dict[str, np.ndarray]`` describing its
    last ``command`` (the simulator logs it at every sample; ``saturation="priority"`` reads the
    levels ``tau_g``, ``tau_level_i`` there) and ``fusion()`` (a
    :class:`~controllers._compiled.StepFusion`: its step as a CasADi function, for
    :meth:`Actuation.trace`), as :class:`~controllers.controller.TaskPriorityController` does.
    """

    def command(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Tau (nv,) at time t [s] and state (q, v = zeta)."""
        ...


def _sum_abs(x: ca.SX) -> ca.SX:
    """sum |x_i| (inf or NaN if any entry is not finite)."""
    return ca.sum1(ca.fabs(ca.vec(x)))


class Actuation:
    """The control sample: controller step + allocation + saturation (module doc).

    Args:
        controller: a :class:`Controller`, e.g. a
            :class:`~controllers.controller.TaskPriorityController` (its own model gives tau;
            ``B`` is the plant's, passed at every call), or None: tau = 0.
        allocator: an :class:`~eelume.model.actuators.Allocator`, or None: tau applied
            directly (ideal actuators, no limits).
        nv: the DoF of tau; default the controller's ``nv`` (needed for a controller without
            one, and without a controller).
        fused: ``None`` (default): the fused compiled call where possible, else the readable
            composition (:attr:`reason` says why); ``True``: ParameterError with the reason if it
            cannot be fused; ``False``: the readable composition.
        build: how the fused call is built (:func:`eelume.codegen.compile_functions`); default
            the controller's.
        optimisation: the C compiler's optimisation flags for this one library, e.g.
            :data:`FAST_FLAGS` (-O2: the call ~25 % faster than the default -O1, measured on
            the Eelume, but ~50 s instead of ~10 s to build on a cold cache); default the
            project's (``$EELUME_TPIC_CFLAGS`` or -O1, :mod:`eelume.codegen`).

    Not re-entrant (preallocated buffers, as the controller and the allocator): one per thread.
    ParameterError with ``fused=True`` where it cannot fuse (:attr:`reason`).
    """

    def __init__(
        self,
        controller: Controller | None,
        allocator: Allocator | None,
        *,
        nv: int | None = None,
        fused: bool | None = None,
        build: str | None = None,
        optimisation: tuple[str, ...] | None = None,
    ) -> None:
        if allocator is not None and not isinstance(allocator, Allocator):
            raise ParameterError(f"allocator must be an eelume.model.Allocator, got {allocator!r}")
        nv = nv if nv is not None else getattr(controller, "nv", None)
        if nv is None:
            raise ParameterError(
                "Actuation needs nv (the DoF of tau) without a controller that has one, got "
                f"controller {controller!r}"
            )
        # (Any: callers that built it from a TaskPriorityController use its whole interface)
        self.controller: Any = controller
        self.allocator: Any = allocator
        self.nv = int(nv)
        #: the controller's configuration size (q), None for a controller without ``nq``
        self.nq: Any = getattr(controller, "nq", None)
        self.n_u = self.nv if allocator is None else allocator.n_u
        self.priority = allocator is not None and allocator.saturation == "priority"
        #: why :meth:`trace` cannot compose this controller and allocator ("" if it can)
        self.trace_reason = "; ".join(self._untraceable())
        #: why the readable composition runs ("" when fused)
        self.reason = "fused=False" if fused is False else self._unfusable()
        if fused is True and self.reason:
            raise ParameterError(f"Actuation(fused=True) cannot fuse this step: {self.reason}")
        self.fused = not self.reason
        self.fallbacks = 0  # fused steps the flag handed to the readable composition
        self._allocation: Allocation | None = None
        self._last: tuple[Any, ...] | None = None
        self._tau = np.zeros(self.nv)  # the readable composition's last tau
        self._zeros: dict[Any, Any] = {}
        self._own_trace: dict[str, Any] | None = None
        self._trace_key: tuple[Any, ...] | None = None  # the memo key of the trace (_build)
        if self.fused:
            ctl: Any = controller
            self._build(build or ctl.build_option, optimisation)

    # ------------------------------------------------------------------ construction
    def _untraceable(self) -> list[str]:
        """Why the controller and the allocator have no CasADi form (module doc)."""
        reasons = []
        ctl, alloc = self.controller, self.allocator
        if ctl is None:
            reasons.append("no controller")
        elif not callable(getattr(ctl, "fusion", None)):
            reasons.append(f"the controller ({type(ctl).__name__}) offers no fusion()")
        else:
            spec = ctl.fusion()  # type: ignore[attr-defined]
            if not spec.fusable:
                reasons.append(f"the controller: {spec.reason}")
        if alloc is not None and alloc.backend != "compiled":
            reasons.append(f"the allocator's backend is {alloc.backend!r}")
        return reasons

    def _unfusable(self) -> str:
        reasons = [self.trace_reason] if self.trace_reason else []
        if self.allocator is None:
            reasons.append("direct actuation (no allocator)")
        elif self.n_u < self.nv:
            reasons.append(f"{self.n_u} actuators for {self.nv} DoF (the allocator uses lstsq)")
        return "; ".join(reasons)

    def trace(
        self,
        q: Any,
        v: Any,
        t: Any,
        B_T: Any,
        p: Any,
        p_alloc: Any,
        link: Link | None = None,
    ) -> dict[str, Any]:
        """The sample as CasADi expressions of the symbols (SX or MX) q (nq), v (nv), t,
        B_T (n_u x nv: B transposed), the controller's numbers p
        (:attr:`StepFusion.parameters`) and the allocator's ``p_alloc``
        (:meth:`~eelume.model.actuators.Allocator.parameter_vector`; unused without an
        allocator): ``tau``, ``diag`` (the controller's diagnostics block), ``piv`` (its
        Assumption-4 pivots), ``u``, ``u_sat``, ``applied`` (B u_sat), ``sat`` (1.0 where
        saturated), ``residual`` and ``a_piv`` (the allocator's Cholesky pivots); without an
        allocator u = u_sat = applied = tau, sat = 0, residual = 0, a_piv = 1. For
        ``"priority"`` the ``"scale"`` allocation its priority step starts from.
        ParameterError where :attr:`trace_reason` says it cannot. With MX symbols the graph
        may hold several samples, e.g. the four stages of an RKMK4 step. ``link``: what the
        controller step and the allocation are called through (MX symbols only), e.g.
        :func:`eelume.codegen.part_linker`'s compiled parts; default themselves.
        """
        if self.trace_reason:
            raise ParameterError(f"Actuation.trace: {self.trace_reason}")
        sym = ca.MX if isinstance(q, ca.MX) else ca.SX
        zero = self.zero(sym)
        step_fn = self.controller.fusion().function  # type: ignore[union-attr]
        if link is not None:
            step_fn = link(step_fn, f"the controller step ({step_fn.name()})")
        tau, diag, _, piv = step_fn(q, v, t, zero, zero, zero, p)
        out = {"tau": tau, "diag": diag, "piv": piv}
        if self.allocator is None:
            none = {"u": tau, "u_sat": tau, "applied": tau, "sat": sym.zeros(self.nv)}
            return {**out, **none, "residual": sym.zeros(1), "a_piv": sym.ones(1)}
        f_alloc = self.allocator.symbolic(self.nv, base=self.priority)
        if link is not None:
            f_alloc = link(f_alloc, "the allocation")
        B_T = ca.reshape(B_T, self.n_u, self.nv)  # (a column of its n_u nv entries too)
        u, u_sat, applied, sat, residual, a_piv = f_alloc(B_T, tau, p_alloc)
        return {
            **out,
            "u": u,
            "u_sat": u_sat,
            "applied": applied,
            "sat": sat,
            "residual": residual,
            "a_piv": a_piv,
        }

    def zero(self, sym: Any) -> Any:
        """The zero (nv,) that :meth:`trace` passes as the step's x_d inputs (its references
        are traced inside the step), one node per symbol type ``ca.SX`` | ``ca.MX``, so that a
        graph reusing it for other zero inputs holds one constant."""
        if sym not in self._zeros:
            self._zeros[sym] = sym.zeros(self.nv)
        return self._zeros[sym]

    #: The conditions of the fused call's flag, in the order of :attr:`checks`' output.
    CHECK_NAMES: tuple[str, ...] = ("finite", "allocation", "assumption4", "unit_norm")

    def _build(self, build: str, optimisation: tuple[str, ...] | None) -> None:
        """The fused call and for "priority" the allocator's priority step, in one library
        (module doc), found by its structure (:func:`eelume.library_index.stored`: traced and
        compiled once per structure; a new process loads it without tracing)."""
        ctl: Any = self.controller
        alloc = self.allocator
        assert alloc is not None  # checked by _unfusable
        spec = ctl.fusion()
        nv, n_u, r = self.nv, self.n_u, ctl.r
        self.n_levels = r + 1  # [tau_g, tau_1, .., tau_r]
        n = nv
        self._o_diag = o = 2 * nv + 3 * n_u + 1  # the block: [tau|u|u_sat|applied|sat|res|diag]
        self._levels = lev = slice(o + 7 * n + r, o + (8 + r) * n + r)  # diag: tau_g, levels
        blocks = getattr(ctl.stack, "unit_norm_blocks", None)
        self._python_norms = blocks is None  # a stack without them: checked in Python
        tol = float(getattr(ctl.stack, "unit_norm_tol", 0.0))
        #: what the generated code depends on besides its numbers (p, p_alloc)
        self.structure = (
            "Actuation",
            spec.structure,
            spec.check_pivots,
            ctl.law_name,
            ctl.nq,
            alloc.structure(),
            alloc.min_pivot_ratio,
            tuple(tuple(b[:2]) for b in blocks or ()),
            tol,
            build,
            optimisation,
        )
        cflags = None if optimisation is None else default_flags(None, optimisation)
        # a controller whose fusion() names no structure is traced and built for itself
        key = self.structure if spec.structure else None
        self._trace_key = None if key is None else ("Actuation trace", *key[1:])
        library = LazyLibrary(
            lambda link: self._functions(), build, cflags, what="Actuation", key=key
        )
        self._load(library.get(), spec.parameters, lev)

    def _functions(self) -> list[ca.Function]:
        """The functions of the fused library: the call, and for "priority" the allocator's
        priority step."""
        traced = self._traced()
        return [traced["symbolic"]] + ([traced["priority_step"]] if self.priority else [])

    @property
    def symbolic(self) -> ca.Function:
        """The fused call as one SX function (q, v, t, B_T, p, p_alloc) -> (flags, block[,
        factor]) (traced on first use, once per structure): ``flags`` = (1.0 where every check
        holds, 1.0 where saturated), ``block`` = [tau | u | u_sat | applied | sat | residual |
        diagnostics] (:attr:`block_layout`), for "priority" the Cholesky factor its priority
        step reads."""
        return self._traced()["symbolic"]

    @property
    def checks(self) -> ca.Function:
        """The conditions of the flag one by one (:attr:`CHECK_NAMES`), each 1.0 when it holds,
        as a function of :attr:`symbolic`'s inputs (for a caller that reports which failed,
        e.g. an exported library; not compiled here): ``finite`` (inputs and outputs),
        ``allocation`` (the allocator's pivot ratio, and for "priority" the levels summing to
        tau), ``assumption4`` (the fast pivots > 0; 1.0 where not checked), ``unit_norm``."""
        return self._traced()["checks"]

    @property
    def check_names(self) -> tuple[str, ...]:
        """The names of :attr:`checks`' entries, in order."""
        return self.CHECK_NAMES

    @property
    def priority_step(self) -> ca.Function | None:
        """The allocator's priority step (B_T, levels, factor, p_alloc) -> packed for
        "priority", else None (module doc)."""
        return self._traced()["priority_step"] if self.priority else None

    def _traced(self) -> dict[str, Any]:
        if self._trace_key is not None:  # once per structure
            return memo(self._trace_key, self._trace)
        if self._own_trace is None:  # no structure named: this object's own trace
            self._own_trace = self._trace()
        return self._own_trace

    def _trace(self) -> dict[str, Any]:
        """:meth:`trace` on SX symbols, its flag, and for "priority" the allocator's priority
        step: the graph of :attr:`symbolic`, :attr:`checks` and :attr:`priority_step`.

        Over 80 lines: one graph, its checks and the layout of its outputs, which only make
        sense together.
        """
        ctl: Any = self.controller
        alloc = self.allocator
        assert alloc is not None  # checked by _unfusable
        spec = ctl.fusion()
        nq, nv, n_u = ctl.nq, self.nv, self.n_u
        q, v, t = ca.SX.sym("q", nq), ca.SX.sym("v", nv), ca.SX.sym("t")
        B_T = ca.SX.sym("B_T", n_u, nv)  # column-major buffer = row-major B
        p = ca.SX.sym("p", spec.parameters.size)  # the controller's numbers
        # the allocator's numbers (W^-1/2, the finite limits): an input of their own, as they
        # have their own owner (Allocator.parameter_vector) and the priority step reads the
        # same buffer in place
        p_alloc = ca.SX.sym("p_alloc", alloc.parameter_vector().size)
        c = self.trace(q, v, t, B_T, p, p_alloc)
        tau, diag, piv, u, u_sat = c["tau"], c["diag"], c["piv"], c["u"], c["u_sat"]
        applied, sat, residual, a_piv = c["applied"], c["sat"], c["residual"], c["a_piv"]
        # the flag: every check of the readable composition, conservatively (module doc)
        finite = _sum_abs(q) + _sum_abs(v) + ca.fabs(t) + _sum_abs(diag) + _sum_abs(u)
        finite = finite + _sum_abs(u_sat) + _sum_abs(applied) + _sum_abs(piv) + _sum_abs(a_piv)
        pivot_ratio = ca.mmin(a_piv) > alloc.min_pivot_ratio * ca.mmax(a_piv)
        conditions = [finite < INF, pivot_ratio]
        checks = {"finite": conditions[0], "allocation": conditions[1]}
        checks["assumption4"] = ca.mmin(piv) > 0.0 if spec.check_pivots else ca.SX(1.0)
        if spec.check_pivots:
            conditions.append(checks["assumption4"])
        unit = ca.SX(1.0)
        blocks = getattr(ctl.stack, "unit_norm_blocks", None)
        tol = float(getattr(ctl.stack, "unit_norm_tol", 0.0))
        for lo, hi, _name in blocks or ():
            norm = ca.sqrt(ca.sumsqr(q[lo:hi]))
            conditions.append(ca.fabs(norm - 1.0) <= tol * (1 - 1e-9))
            unit = ca.logic_and(unit, conditions[-1])
        checks["unit_norm"] = unit
        lev = self._levels
        block = ca.vertcat(tau, u, u_sat, applied, sat, residual, diag)
        if self.priority:
            T = ca.reshape(block[lev], nv, self.n_levels)
            gap = ca.mmax(ca.fabs(ca.sum2(T) - tau))
            conditions.append(gap <= 0.5e-8)  # the allocator's bound is >= 1e-8
            checks["allocation"] = ca.logic_and(checks["allocation"], conditions[-1])
            # the Cholesky factor of Bw Bw^T for the priority step: the base allocation's own
            # operations on the same symbols p_alloc, so CSE computes it once for both (an
            # output, read in place)
            factor_fn, prio_step = alloc.symbolic_priority(nv, self.n_levels, factored=True)
            extra, extra_names = [factor_fn(B_T, p_alloc)[0]], ["factor"]
        else:
            extra, extra_names, prio_step = [], [], None
        ok = conditions[0]
        for cond in conditions[1:]:
            ok = ca.logic_and(ok, cond)
        flags = ca.vertcat(ok, ca.mmax(sat))
        names = ["q", "v", "t", "B_T", "p", "p_alloc"]
        f = ca.Function(
            f"actuation_{ctl.law_name}",
            [q, v, t, B_T, p, p_alloc],
            ca.cse([ca.densify(flags), ca.densify(block), *extra]),
            names,
            ["flags", "block", *extra_names],
        )
        checks_fn = ca.Function(
            f"actuation_checks_{ctl.law_name}",
            [q, v, t, B_T, p, p_alloc],
            [ca.densify(ca.vertcat(*checks.values()))],
            names,
            ["checks"],
        )
        if tuple(checks) != self.CHECK_NAMES:  # pragma: no cover - the order above
            raise ParameterError(f"Actuation: checks {tuple(checks)} != {self.CHECK_NAMES}")
        return {"symbolic": f, "checks": checks_fn, "priority_step": prio_step}

    def _load(self, built: Compiled, parameters: np.ndarray, lev: slice) -> None:
        """Lay out the buffers of the fused call (and the priority step) of ``built``."""
        alloc: Any = self.allocator
        ctl: Any = self.controller
        nq, nv, n_u = ctl.nq, self.nv, self.n_u
        self.build = built.build
        self._fn = BufferedFunction(built.functions[0])
        self._fn.args[4][:] = parameters  # written once
        self._fn.args[5][:] = alloc.parameter_vector()  # written once
        self._flags, self._block = self._fn.res[:2]
        self._prio = None
        if self.priority:  # it reads B_T, the levels, the factor and p_alloc in place
            reads = [self._fn.args[3], self._block[lev], self._fn.res[2], self._fn.args[5]]
            self._prio = BufferedFunction(built.functions[1], args=reads)
        self._call = self._fn
        self._args = tuple(self._fn.args)
        self._B_in = self._fn.args[3].reshape(nv, n_u)  # a view: row-major B = B_T's buffer
        step: Any = ctl._step  # the compiled step: the diagnostics are its own
        self._adopt = step.adopt_view if step.keep_diagnostics else step.adopt
        self._shapes = ((nq,), (nv,), (nv, n_u))
        s = np.cumsum([0, nv, n_u, n_u, nv, n_u, 1])  # tau, u, u_sat, applied, sat, residual
        self._slices = [slice(int(s[k]), int(s[k + 1])) for k in range(6)]
        self._u_sat = self._slices[2]
        #: where each part of ``symbolic``'s output ``block`` lies: tau, u, u_sat, tau_applied,
        #: saturated, residual, diagnostics (the controller's, :attr:`StepFusion.layout`) and
        #: levels ([tau_g, tau_level_1 .. r] inside the diagnostics)
        names = ("tau", "u", "u_sat", "tau_applied", "saturated", "residual")
        self.block_layout: dict[str, slice] = dict(zip(names, self._slices, strict=True))
        self.block_layout["diagnostics"] = slice(self._o_diag, self._block.size)
        self.block_layout["levels"] = lev

    # ------------------------------------------------------------------ evaluation
    def command(self, t: float, q: np.ndarray, v: np.ndarray, B: np.ndarray) -> np.ndarray:
        """The saturated actuator commands u_sat (n_u,) [N | N m] (without an allocator: tau
        (nv,) [N, N m], applied as it is) for the state (q, v = zeta) at time t [s] with the
        plant's actuator matrix B (nv, n_u); afterwards :meth:`allocation`, :attr:`tau` and
        :meth:`diagnostics` describe this step."""
        if not self.fused:
            return self._readable(t, q, v, B)
        if (
            type(q) is not np.ndarray
            or type(v) is not np.ndarray
            or type(B) is not np.ndarray
            or (q.shape, v.shape, B.shape) != self._shapes
        ):
            return self._readable(t, q, v, B)  # it coerces, or raises naming the argument
        a_q, a_v, a_t = self._args[:3]
        try:
            a_t[0] = t
        except (TypeError, ValueError):
            return self._readable(t, q, v, B)
        a_q[:] = q
        a_v[:] = v
        self._B_in[:] = B
        if self._python_norms:
            self.controller.stack.check_unit_norms(q)  # type: ignore[union-attr]
        self._call()
        flags = self._flags
        if flags[0] != 1.0:
            self.fallbacks += 1
            return self._readable(t, q, v, B)
        block = self._block.copy()
        diag = block[self._o_diag :]
        diag.flags.writeable = False  # the controller's diagnostics: read-only views
        self._adopt(t, diag)
        if self.priority and flags[1] > 0.5:
            return self._priority(t, q, v, B, block)
        self._last = (block, None)
        self._allocation = None
        return block[self._u_sat]

    def _priority(
        self, t: float, q: np.ndarray, v: np.ndarray, B: np.ndarray, block: np.ndarray
    ) -> np.ndarray:
        """An infeasible command: the allocator's compiled priority call on this block."""
        f = self._prio
        assert f is not None  # built with the step for "priority"
        f()  # on the B_T, levels and factor buffers of the step just computed
        packed = f.res[0]
        if packed[-1] != 1.0:  # u_sat not finite: the allocator's own path (NumPy) decides
            tau = block[self._slices[0]]
            levels = list(block[self._levels].reshape(self.n_levels, self.nv))
            alloc: Any = self.allocator
            self._allocation = alloc.allocate(B, tau, levels=levels)
            self._last = None
            self._tau = tau
            return self._allocation.u_sat
        packed = packed.copy()
        self._last = (block, packed)
        self._allocation = None
        return packed[: self.n_u]

    def _readable(self, t: float, q: Any, v: Any, B: Any) -> np.ndarray:
        """The readable composition: controller.command, then allocator.allocate."""
        ctl = self.controller
        if ctl is None:
            tau = np.zeros(self.nv)
        else:
            tau = np.asarray(ctl.command(t, q, v), dtype=float)
            if tau.shape != (self.nv,):
                raise ShapeError(
                    f"controller returned tau of shape {tau.shape}, expected ({self.nv},)"
                )
            if not np.isfinite(tau).all():
                raise StateError(f"controller returned non-finite tau at t = {t:.6f} s: {tau}")
        if type(B) is not np.ndarray or B.dtype != float:
            B = np.asarray(B, dtype=float)
        if self.allocator is None:  # direct: tau applied as it is
            n_u = B.shape[1]
            a = Allocation(tau, np.zeros(n_u), tau, np.zeros(n_u, dtype=bool), 0.0)
            self._allocation, self._last, self._tau = a, None, tau
            return tau
        if self.priority:
            a = self.allocator.allocate(B, tau, levels=self._level_list(tau))
        else:
            a = self.allocator.allocate(B, tau)
        self._allocation, self._last, self._tau = a, None, tau
        return a.u_sat

    def _level_list(self, tau: np.ndarray) -> list[np.ndarray]:
        """[tau_g, tau_level_1, ..., tau_level_r] of the controller's last command (its
        diagnostics), for ``Allocator(saturation="priority")``; [tau] without a controller."""
        if self.controller is None:
            return [tau]
        diag = self._controller_diagnostics()
        r = 0
        while f"tau_level_{r + 1}" in diag:
            r += 1
        lacking = [key for key in ("tau_g", "tau_level_1") if key not in diag]
        if lacking:
            raise ParameterError(
                'saturation="priority" needs the priority levels of the command in the '
                f"controller's diagnostics(): missing {lacking} (tau = tau_g + sum_i tau_level_i; "
                "a TaskPriorityController gives them, except with diagnostics=False)"
            )
        return [np.asarray(diag["tau_g"], dtype=float)] + [
            np.asarray(diag[f"tau_level_{i + 1}"], dtype=float) for i in range(r)
        ]

    def _controller_diagnostics(self) -> dict[str, np.ndarray]:
        get = getattr(self.controller, "diagnostics", None)
        return dict(get()) if callable(get) else {}

    def diagnostics(self) -> dict[str, np.ndarray]:
        """The last :meth:`command`'s diagnostics: the controller's (``diagnostics()``, if it
        has one) and, for ``"priority"``, the allocation's ``level_scale`` (r + 1,) (1.0 = the
        level kept whole), ``null_shift`` (1,) and ``at_limit`` (n_u,)."""
        diag = self._controller_diagnostics()
        if self.priority:
            a = self.allocation()
            if a.level_scale is not None:  # which levels were scaled
                diag["level_scale"] = a.level_scale
                diag["null_shift"] = np.array([a.null_shift])
                if a.at_limit is not None:
                    diag["at_limit"] = a.at_limit
        return diag

    def allocation(self) -> Allocation:
        """The :class:`~eelume.model.actuators.Allocation` of the last :meth:`command` (built
        when asked for; its arrays are never changed by later steps)."""
        if self._allocation is None:
            if self._last is None:
                raise ParameterError("Actuation.allocation(): no command has been computed yet")
            block, prio = self._last
            _, u, u_sat, applied, sat, res = (block[s] for s in self._slices)
            saturated = sat > 0.5
            if not self.priority:
                self._allocation = Allocation(u, u_sat, applied, saturated, float(res[0]))
            elif prio is None:  # feasible: unchanged, as by every mode
                ones = np.ones(self.n_levels)
                self._allocation = Allocation(
                    u, u_sat, applied, saturated, float(res[0]), ones, at_limit=saturated
                )
            else:
                alloc: Any = self.allocator
                unpacked = alloc.unpack_priority(prio, self.nv, self.n_levels)
                p_sat, p_applied, scales, fallback, z, at_limit = unpacked
                self._allocation = Allocation(
                    u=u,
                    u_sat=p_sat,
                    tau_applied=p_applied,
                    saturated=saturated,
                    residual=float(res[0]),
                    level_scale=scales,
                    priority_fallback=bool(fallback),
                    null_shift=float(z),
                    at_limit=at_limit,
                )
        return self._allocation

    @property
    def tau(self) -> np.ndarray:
        """tau (nv,) [N, N m] of the last command (the controller's; zeros without one)."""
        if self._last is not None:
            return self._last[0][self._slices[0]]
        return self._tau
