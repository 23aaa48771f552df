"""The compiled closed loop of :class:`eelume.sim.simulator.Simulator`: many periods per call.

A control period of the zero-order-hold loop is, in the step-by-step loop of the simulator,

    tau = controller.command(t_k, q_k, v_k)                       (19), the compiled SX step
    u, u_sat = allocator.allocate(B(q_k), tau)                   normal equations + saturation
    (q, v, B) <- RKMK4 step(q, v, u_sat, dt)   n_hold times      the plant's compiled step

with Python around each call (the first two lines are the simulator's control sample,
:class:`controllers.actuation.Actuation`). :class:`FusedLoop` writes exactly these three
functions -- the SAME CasADi functions the controller, the allocator and the plant compile for
themselves (``controller.fusion()`` and ``Allocator.symbolic`` composed by
:meth:`Actuation.trace <controllers.actuation.Actuation.trace>`, the plant's
``CompiledPlantStep.symbolic["step"]``) -- into one function of a control period, calls it
``chunk`` times in one function (the state and B(q) carried from period to period, the sample
times an input) and builds both into ONE shared library
(:func:`eelume.codegen.compile_functions`, the plant's ``build``). A call advances ``chunk``
periods and returns every logged quantity of every step: q, v, the applied tau, the commands,
the saturation flags and the controller's diagnostics.

The big functions the period calls -- the controller step, the allocation, the plant step (or,
in continuous time, the acceleration of eq. (1) and B(q)) -- are compiled parts
(:func:`eelume.codegen.linked_part`): each compiled once on its own and linked into every
loop that calls it, so that the sampled and the continuous loop of one controller, and the
sampled loops of all the laws on one plant, compile the controller's and the plant's code once
between them; the loop's own code is the glue around the calls (:attr:`FusedLoop.parts`
names what it links). The numbers are the same as with the functions compiled into the loop.

Same checks as the step-by-step loop, after every call, on the returned blocks: a period whose
controller pivots are not all > 0 (``checks="fast"``), whose tau is not finite, or whose
allocation the allocator would have handed to ``lstsq`` (Cholesky pivot ratio below
``MIN_PIVOT_RATIO``, or u not finite) is NOT accepted: the simulator runs that period step by step
(where the controller's NumPy fallback decides and raises or warns exactly as without fusion)
and the fused loop resumes after it. A non-finite state ends the run as in the step-by-step loop.

With ``continuous=True`` the period is one RKMK4 step whose four stages each evaluate the
controller and the allocation (the scheme traced with that acceleration), all four checked.

What cannot be fused -- actuator dynamics, an external force, sensing noise or delay, the NumPy
backend of plant, controller or allocator, Python-sampled references, ``checks="exact"``,
``saturation="priority"`` -- is reported by :func:`unfusable` (the simulator then runs step by
step, or raises for ``loop="fused"``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import casadi as ca
import numpy as np

from eelume.codegen import (
    BufferedFunction,
    Link,
    called_parts,
    compile_functions,
    default_flags,
    part_linker,
)
from eelume.library_index import stored

__all__ = ["FusedLoop", "unfusable"]

#: Control periods per compiled call: long enough that Python's share is negligible (<1 us per
#: period), short enough that a flagged period costs little to redo.
CHUNK = 100


class _Fusion(Protocol):
    """What ``controller.fusion()`` returns (:class:`controllers._compiled.StepFusion`)."""

    fusable: bool
    layout: tuple[tuple[str, int, int, tuple | None], ...]
    check_pivots: bool
    reason: str
    adopt: Any
    parameters: Any
    structure: str


@dataclass
class Block:
    """The logs of ``periods`` accepted control periods (``n_hold`` steps each)."""

    periods: int
    q: np.ndarray  # (steps, nq): the state at each step, before it is advanced
    v: np.ndarray  # (steps, nv)
    tau_applied: np.ndarray  # (steps, nv)
    tau_cmd: np.ndarray  # (steps, nv)
    u_cmd: np.ndarray  # (steps, n_u)
    u: np.ndarray  # (steps, n_u)
    saturated: np.ndarray  # (steps, n_u) bool
    diagnostics: dict[str, np.ndarray]  # (steps, *shape)
    q_next: np.ndarray  # the state after the last accepted period
    v_next: np.ndarray
    B_next: np.ndarray  # B(q_next) (nv, n_u)

    def first_step(self) -> Block:
        """The logs of this block's first step alone (the last sample of a run: its state and
        command, nothing advanced)."""
        one = slice(0, 1)
        return Block(
            periods=0,
            q=self.q[one],
            v=self.v[one],
            tau_applied=self.tau_applied[one],
            tau_cmd=self.tau_cmd[one],
            u_cmd=self.u_cmd[one],
            u=self.u[one],
            saturated=self.saturated[one],
            diagnostics={key: value[one] for key, value in self.diagnostics.items()},
            q_next=self.q[0],
            v_next=self.v[0],
            B_next=self.B_next,
        )


def unfusable(sim: Any) -> str:
    """Why the simulator ``sim`` cannot run as a fused loop ("" if it can)."""
    reasons = []
    plant = sim.plant
    if plant.backend != "compiled":
        reasons.append(f"the plant's backend is {plant.backend!r}")
    if sim.tau_ext is not None:
        reasons.append("an external force tau_ext")
    if not sim.sensing.ideal:
        reasons.append("sensing noise or delay")
    if getattr(sim, "actuator_dynamics", None) is not None:
        reasons.append("actuator dynamics (their state is advanced step by step)")
    if sim.control.trace_reason:  # the controller and the allocator (Actuation.trace)
        reasons.append(sim.control.trace_reason)
    if sim.actuation == "allocate" and sim.allocator.saturation == "priority":
        reasons.append('saturation="priority" (level scales in NumPy)')
    return "; ".join(reasons)


class FusedLoop:
    """The compiled closed loop of a simulator that :func:`unfusable` accepts (module doc).

    :attr:`parts`: the names of the compiled parts its library links (empty where the build
    is not generated C)."""

    def __init__(self, sim: Any, chunk: int = CHUNK) -> None:
        plant = sim.plant
        spec: _Fusion = sim.controller.fusion()
        if not spec.fusable:  # pragma: no cover - unfusable() is asked first
            raise ValueError(spec.reason)
        self.nq, self.nv = plant.nq, plant.nv
        self.allocate = sim.actuation == "allocate"
        self.n_u = plant.n_u if self.allocate else plant.nv
        self.n_hold, self.dt, self.chunk = sim.n_hold, sim.dt, chunk
        self.continuous = bool(sim.continuous)
        self.layout = spec.layout
        self.check_pivots = spec.check_pivots
        self.adopt = spec.adopt  # the controller's last diagnostics = the last fused command
        # the numbers of the controller and of the plant are inputs (written once)
        alloc_p = sim.allocator.parameter_vector() if self.allocate else np.zeros(0)
        #: the allocator's acceptance bound on its Cholesky pivots (Allocator.min_pivot_ratio)
        self.min_pivot_ratio = sim.allocator.min_pivot_ratio if self.allocate else 0.0
        self.parameters = (
            np.asarray(spec.parameters, dtype=float),
            plant.parameter_vector(),
            alloc_p,
        )
        key = (
            "FusedLoop",
            spec.structure,
            plant.structure(),
            plant.build,
            sim.allocator.structure() if self.allocate else None,
            self.n_hold,
            self.dt,
            chunk,
            self.continuous,
            sim.optimisation,
        )
        functions, self.build, sizes, self.parts = stored(key, lambda: self._make(sim, chunk))
        self.n_diag, self.n_piv, self.n_apiv, self.n_stages = sizes
        self._roll, self._one = (BufferedFunction(f) for f in functions)
        for f in (self._roll, self._one):
            f.args[4][:], f.args[5][:], f.args[6][:] = self.parameters

    def _make(
        self, sim: Any, chunk: int
    ) -> tuple[tuple[ca.Function, ...], str, tuple[int, int, int, int], tuple[str, ...]]:
        """The traced and compiled loop of this structure: (the chunk and the one-period
        functions, the build used, (n_diag, n_piv, n_apiv, n_stages), the compiled parts its
        library links)."""
        from eelume.sim._compiled import compiled_plant_step
        from eelume.sim.integrator import rkmk4_step

        plant = sim.plant
        nq, nv, n_hold = self.nq, self.nv, self.n_hold
        n_w = max(plant.n_u, 1)  # the plant step's actuator input (one zero without actuators)
        flags = None if sim.optimisation is None else default_flags(None, sim.optimisation)
        link = part_linker(plant.build, flags)  # the big functions: compiled once, linked
        plant_step = compiled_plant_step(plant, rkmk4_step).symbolic["step"]
        p_ctl = ca.MX.sym("p_controller", self.parameters[0].size)
        p_plant = ca.MX.sym("p_plant", self.parameters[1].size)
        p_alloc = ca.MX.sym("p_allocation", self.parameters[2].size)

        q, v, t = ca.MX.sym("q", nq), ca.MX.sym("v", nv), ca.MX.sym("t")
        B_T = ca.MX.sym("B_T", n_w * nv)  # column-major (n_w, nv) = row-major B
        zero = sim.control.zero(ca.MX)  # the one zero of the graph

        def control(ts: Any, qs: Any, vs: Any, B_Ts: Any) -> dict[str, Any]:
            """The controller and the allocation at one sample (or stage): the simulator's
            control sample, traced (:meth:`controllers.actuation.Actuation.trace`)."""
            return sim.control.trace(qs, vs, ts, B_Ts, p_ctl, p_alloc, link)

        def inputs(c: dict[str, Any]) -> tuple[Any, Any]:
            """(u, tau) of the plant: the saturated commands, or tau applied directly."""
            return (c["u_sat"], zero) if self.allocate else (ca.MX.zeros(n_w), c["tau"])

        if sim.continuous:  # the controller at every stage of the one scheme (n_hold = 1)
            stages = self._stages(plant, control, inputs, q, v, t, p_plant, link)
            q_next, v_next = stages.pop()
            first = stages[0]
            steps = [q, v, first["applied"]]
            B_next = B_T  # unused: B comes with every stage
            piv = ca.vertcat(*[c["piv"] for c in stages])
            a_piv = ca.vertcat(*[c["a_piv"] for c in stages])
            n_stages = len(stages)
        else:
            first = control(t, q, v, B_T)
            steps = []
            qj, vj, Bj = q, v, B_T
            plant_step = link(plant_step, "the plant step (RKMK4)")
            for _ in range(n_hold):
                applied = (
                    ca.mtimes(ca.reshape(Bj, n_w, nv).T, first["u_sat"])
                    if self.allocate
                    else first["tau"]
                )
                steps += [qj, vj, applied]
                qj, vj, Bj = plant_step(qj, vj, *inputs(first), self.dt, p_plant)
                Bj = ca.reshape(Bj, -1, 1)
            q_next, v_next, B_next = qj, vj, Bj
            piv, a_piv = first["piv"], first["a_piv"]
            n_stages = 1
        diag = first["diag"]
        per_period = ca.vertcat(
            first["tau"], first["u"], first["u_sat"], first["sat"], diag, piv, a_piv
        )
        period = ca.Function(
            "fused_period",
            [q, v, B_T, t, p_ctl, p_plant, p_alloc],
            [q_next, v_next, B_next, ca.vertcat(*steps), per_period],
            ["q", "v", "B_T", "t", "p_controller", "p_plant", "p_allocation"],
            ["q_next", "v_next", "B_T_next", "steps", "period"],
        )
        chunk_fn = _chunk_function(period, (q, v, B_T), (p_ctl, p_plant, p_alloc), chunk)
        built = compile_functions([chunk_fn, period], plant.build, flags, what="fused closed loop")
        sizes = (int(diag.shape[0]), int(piv.shape[0]), int(a_piv.shape[0]), n_stages)
        return built.functions, built.build, sizes, called_parts([chunk_fn])

    def _stages(
        self,
        plant: Any,
        control: Any,
        inputs: Any,
        q: Any,
        v: Any,
        t: Any,
        p_plant: Any,
        link: Link,
    ) -> list[Any]:
        """``continuous=True``: one RKMK4 step with the control sample at each of its stages
        (B(q) of each stage from the plant's actuator matrix, the acceleration of eq. (1)
        called through ``link``): the stages' samples, then (q_next, v_next) last."""
        from eelume.sim._compiled import compiled_plant_step
        from eelume.sim.integrator import rkmk4_step

        sd = plant.symbolic()
        B_fun = link(sd.functions()["actuator_matrix"], "the actuator matrix B(q)")
        step_fns = compiled_plant_step(plant, rkmk4_step).symbolic
        args = [
            ca.MX.sym("q", plant.nq),
            ca.MX.sym("v", plant.nv),
            ca.MX.sym("u", max(plant.n_u, 1)),
            ca.MX.sym("tau", plant.nv),
            ca.MX.sym("p", p_plant.shape[0]),
        ]
        zeta_dot = link(
            ca.Function("zeta_dot", args, [sd.call_zeta_dot(*args)]),
            "the plant's acceleration, eq. (1)",
        )
        stages: list[Any] = []

        def acceleration(s_: Any, qs: Any, vs: Any) -> Any:
            c = control(t + s_, qs, vs, ca.reshape(B_fun(qs), -1, 1))
            stages.append(c)
            return zeta_dot(qs, vs, *inputs(c), p_plant)

        q_next, v_next = rkmk4_step(
            lambda q0, th: step_fns["integrate"](q0, th),
            lambda q0, th, vel: step_fns["tangent_rate"](th, vel),
            acceleration,
            q,
            v,
            self.dt,
        )
        return [*stages, (q_next, v_next)]

    # ------------------------------------------------------------------ evaluation
    def advance(self, k0: int, q: np.ndarray, v: np.ndarray, B: np.ndarray, periods: int) -> Block:
        """Up to ``periods`` control periods from (q, v) at step k0 (time k0 dt, as the
        step-by-step loop computes it) with B = B(q) (nv, n_u): the accepted ones (module doc:
        every period before the first flagged one)."""
        f = self._roll if periods >= self.chunk else self._one
        m = self.chunk if f is self._roll else 1
        nq, nv, n_u, n_hold = self.nq, self.nv, self.n_u, self.n_hold
        a = f.args
        a[0][:] = q
        a[1][:] = v
        if self.allocate and not self.continuous:  # (continuous: B comes with every stage)
            a[2][:] = B.ravel()  # row-major B = column-major B_T
        else:
            a[2][:] = 0.0
        times = (k0 + n_hold * np.arange(m)) * self.dt  # t_k = k dt, bit for bit as step by step
        a[3][:] = times
        f()
        q_out, v_out, B_out, steps_flat, per_flat = f.res
        per = per_flat.reshape(m, -1)
        steps = steps_flat.reshape(m, n_hold, nq + 2 * nv)
        ok = self._accepted(per, steps, q_out.reshape(m, nq), v_out.reshape(m, nv))
        p = int(np.argmin(ok)) if not ok.all() else m  # periods accepted
        o = 0
        tau_cmd = per[:p, o : o + nv]
        o += nv
        u_cmd = per[:p, o : o + n_u]
        o += n_u
        u_sat = per[:p, o : o + n_u]
        o += n_u
        sat = per[:p, o : o + n_u] > 0.5
        o += n_u
        diag_flat = per[:p, o : o + self.n_diag]
        st = steps[:p].reshape(p * n_hold, nq + 2 * nv)

        def held(x: np.ndarray) -> np.ndarray:  # (a view when n_hold = 1, as q and v are)
            return x if n_hold == 1 else np.repeat(x, n_hold, axis=0)

        diagnostics = {"t": held(times[:p])}
        for key, lo, hi, shape in self.layout:
            col = diag_flat[:, lo:hi]
            diagnostics[key] = held(col if shape is None else col.reshape(p, *shape))
        if p:
            if self.adopt is not None:  # as if the controller had computed the last command
                self.adopt(float(times[p - 1]), diag_flat[p - 1])
            q_next = q_out.reshape(m, nq)[p - 1].copy()
            v_next = v_out.reshape(m, nv)[p - 1].copy()
            B_flat = B_out.reshape(m, -1)[p - 1]
            keep = self.continuous or not self.allocate
            B_next = B if keep else B_flat.reshape(nv, -1)[:, :n_u].copy()
        else:
            q_next, v_next, B_next = q, v, B
        return Block(
            periods=p,
            q=st[:, :nq],
            v=st[:, nq : nq + nv],
            tau_applied=st[:, nq + nv :],
            tau_cmd=held(tau_cmd),
            u_cmd=held(u_cmd) if self.allocate else held(tau_cmd),
            u=held(u_sat) if self.allocate else held(tau_cmd),
            saturated=held(sat) if self.allocate else np.zeros((p * n_hold, n_u), dtype=bool),
            diagnostics=diagnostics,
            q_next=q_next,
            v_next=v_next,
            B_next=B_next,
        )

    def _accepted(
        self, per: np.ndarray, steps: np.ndarray, q_out: np.ndarray, v_out: np.ndarray
    ) -> np.ndarray:
        """Per period: True if the step-by-step loop would have taken the same path (module
        doc); the first False and everything after it are redone step by step."""
        nv, n_u = self.nv, self.n_u
        tau = per[:, :nv]
        u = per[:, nv : nv + n_u]
        o = nv + 3 * n_u + self.n_diag
        piv = per[:, o : o + self.n_piv]
        a_piv = per[:, o + self.n_piv :]
        ok = np.isfinite(tau).all(axis=1)
        if self.check_pivots:
            ok &= piv.min(axis=1) > 0.0
        if self.allocate:  # per stage: the allocator's own test of each allocation
            ok &= np.isfinite(u).all(axis=1)
            stage = a_piv.reshape(len(a_piv), self.n_stages, -1)
            ok &= (stage.min(axis=2) > self.min_pivot_ratio * stage.max(axis=2)).all(axis=1)
        ok &= np.isfinite(steps).all(axis=(1, 2))
        ok &= np.isfinite(q_out).all(axis=1) & np.isfinite(v_out).all(axis=1)
        # a period is accepted only if every period before it is
        return np.logical_and.accumulate(ok)


def _chunk_function(
    period: ca.Function, state: tuple[Any, Any, Any], params: tuple[Any, Any, Any], chunk: int
) -> ca.Function:
    """``chunk`` calls of the one ``period`` function (one copy of its code), the state
    (q, v, B_T) passed from call to call and the parameters read in place by every call (a
    mapaccum would copy them once per period: ~5 kB each, evicting the caches)."""
    q, v, B_T = state
    ts = ca.MX.sym("t", 1, chunk)
    cols: list[list[Any]] = [[] for _ in range(5)]
    for k in range(chunk):
        outs = period(*state, ts[0, k], *params)
        state = (outs[0], outs[1], outs[2])
        for col, out in zip(cols, outs, strict=True):
            col.append(out)
    return ca.Function(
        "fused_chunk",
        [q, v, B_T, ts, *params],
        [ca.horzcat(*col) for col in cols],
        ["q", "v", "B_T", "t", "p_controller", "p_plant", "p_allocation"],
        ["q_next", "v_next", "B_T_next", "steps", "period"],
    )
