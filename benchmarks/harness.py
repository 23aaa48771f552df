"""``eelume bench``: benchmarks of the controller step, the plant step, the study and the scaling.

Method (benchmarks/README.md): fixed scenes (seeded states), a warm-up, then >= 2000 timed calls
(``--quick``: 300) each timed alone with ``time.perf_counter_ns``; median / p95 / p99 in us. The
fast path and the NumPy reference are timed in the same run, interleaved in blocks of 50 calls
so that both see the same machine load. Per-phase numbers are each phase timed in isolation on
the same states; the phase ``glue`` (fast path: Python around the compiled calls -- input
checks, buffer copies, finiteness and Assumption-4 pivot tests, the diagnostics views) or
``law_and_glue`` (reference) is the rest of the measured total, so the phases sum to it. In the
fast path the model terms and the tasks are also compiled alone to split the fused call:
``chain_law_references_checks`` = fused call - terms - tasks (the fused code shares some work,
so this is an estimate of the projector chain + law + compiled references + pivot tests).

BLAS runs single-threaded (``OPENBLAS_NUM_THREADS=1``; :func:`main` re-runs itself with it).

Scenes:

* ``eelume``: the paper study (scenario file), each law: controller step = ``command`` of the
  controller (model terms of the controller's model, tasks, chain, law) + allocation of its tau
  to the plant's actuators (B(q) of the plant, as the simulator passes it); timed interleaved
  three ways: the composition ``command`` -> ``Allocator.allocate`` on the compiled backends
  (the readable :class:`controllers.actuation.Actuation`, ``fused=False``, as the simulator's
  step-by-step loop runs it: ``controller_step_us``), the fused one (one compiled call, -O2:
  ``actuation_step_us``, phases ``compiled_call`` = the call with its inputs written minus the
  writes alone, ``glue`` = the step minus that: input checks and writes, the flag, the
  copy of the block, the diagnostics handed over; the three interleaved in a run of their own)
  and the NumPy reference; and, for each law,
  what ``saturation="priority"`` adds to the fused step (``priority_added_us``: on the states
  whose command saturates, "active", and on every state with the limits x 1000, "feasible");
* ``plant``: one RKMK4 step of the Eelume with full hydrodynamics, commands held;
* ``closed loop``: the study's simulator, whole runs, fused (:mod:`eelume.sim._fused`) and step
  by step, interleaved;
* ``panda``: the Panda arm (7 DoF, dry) with EE position > EE orientation > joint 3;
* ``scaling``: Eelume-like snakes with n = 8, 16, 32, 64 joints (EE position + orientation +
  joints, law ``sliding``) with the compiled backend, ``whole_step=False`` (compiled model
  terms and tasks, the reorganised chain in NumPy), the compiled backend with the structured
  chain (``projectors="structured"``, :mod:`controllers._compiled_chain`; its tau checked
  against the reference's on every state) and the reference, interleaved; the fitted slopes and
  the ratios at the largest size in ``scaling_summary``;
* ``study``: ``eelume paper --sampled-only`` (:func:`eelume.study.paper.run_paper`): the three
  laws over the full duration in worker processes, every output written (result files,
  metrics, figures, report): wall time and its phases; in a full run also the same study at a
  0.1 ms step and control period (``fine_study``).

JSON (``--json FILE``): ``actuation_step_us`` {law: {median, p95, p99}}, ``priority_added_us``
{law: {"active" | "feasible": {scale_us, priority_us, added_us, states}}}, ``controller_step_us``
{law: {median, p95, p99}}, ``reference_step_us``,
``speedup`` {law: reference / fast median}, ``plant_step_us``, ``reference_plant_step_us``,
``phases_us`` {"actuation" | "fast" | "reference": {law: {phase: us}}, "plant": ...}, ``panda``,
``closed_loop_step_us`` {law: {"fused" | "stepwise": {median, min}}} (one step of the study's
simulator, logging included: wall time of whole runs / steps), ``study_wall_s``,
``study_realtime_factor`` (simulated seconds of one law / wall seconds, the
laws running side by side), ``study`` and ``fine_study`` {wall_s, duration_s, dt_s,
realtime_factor, phases_s {runs, load, metrics, figures}, per_law {law: {build, simulate,
save}}, warm_cache_s} (``fine_study`` and ``fine_study_wall_s`` in a full run), ``scaling``
[{dof, n_joints, controller_step_us, structured_step_us, structured_max_rel_diff,
reference_step_us, backend}], ``scaling_summary`` {slope_controller_step, slope_structured_step,
slope_reference_step, ratio_controller_step, ratio_structured_step, n_joints}, ``meta``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from eelume.errors import EelumeError, OutputError, ParameterError
from eelume.outputs import check_output

__all__ = ["compare", "main", "run_benchmarks", "stats"]

LAWS = ("impedance", "sliding", "sliding_mode")


# --------------------------------------------------------------------------- timing
def stats(samples_us: np.ndarray) -> dict[str, float]:
    """median / p95 / p99 / mean [us] and the number of samples."""
    s = np.asarray(samples_us, dtype=float)
    return {
        "median": float(np.median(s)),
        "p95": float(np.percentile(s, 95)),
        "p99": float(np.percentile(s, 99)),
        "mean": float(s.mean()),
        "n": int(s.size),
    }


def time_calls(fns: dict[str, Callable[[int], object]], n: int, warmup: int, block: int = 50):
    """Per-call times [us] of each fn(i), i = 0..n-1, interleaved in blocks (A/B fairness)."""
    for fn in fns.values():
        for i in range(warmup):
            fn(i)
    out = {k: np.empty(n) for k in fns}
    clock = time.perf_counter_ns
    for start in range(0, n, block):
        for name, fn in fns.items():
            arr = out[name]
            for i in range(start, min(n, start + block)):
                t0 = clock()
                fn(i)
                arr[i] = clock() - t0
    return {k: v / 1e3 for k, v in out.items()}


# --------------------------------------------------------------------------- scenes
def _states(model: pin.Model, q0: np.ndarray, count: int, seed: int, t_max: float):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        dq = 0.05 * rng.normal(size=model.nv)
        q = pin.integrate(model, q0, dq)
        v = 0.1 * rng.normal(size=model.nv)
        out.append((float(rng.uniform(0, t_max)), q, v))
    return out


def _controller_scene(
    plant, ctrl_ref, fast, allocator, states, n, warmup, *, phases=True, actuation=None, more=None
):
    """Time fast and reference controller steps (command + allocation: the readable
    :class:`controllers.actuation.Actuation`, as the simulator's step-by-step loop runs it) on
    ``states``; the fast step allocates with ``allocator`` on the compiled backend.
    ``actuation``: also time this :class:`controllers.actuation.Actuation` (the fused step),
    interleaved with them; ``more``: {name: controller} timed as the fast step, interleaved too."""
    from controllers.actuation import Actuation

    Bs = [plant.terms(q, v).B for _, q, v in states]
    k = len(states)
    fast_allocator = allocator.replace(backend="compiled")

    def step(c, alloc):
        sample = Actuation(c, alloc, fused=False)  # the readable control sample

        def f(i):
            t, q, v = states[i % k]
            return sample.command(t, q, v, Bs[i % k])

        return f

    fns = {"fast": step(fast, fast_allocator), "reference": step(ctrl_ref, allocator)}
    for name, ctl in (more or {}).items():
        fns[name] = step(ctl, fast_allocator)
    if actuation is not None:
        fns["actuation"] = lambda i: actuation.command(*states[i % k], Bs[i % k])
    times = time_calls(fns, n, warmup)
    result = {name: stats(arr) for name, arr in times.items()}
    if not phases:
        return result, {}
    ph = _phases(plant, ctrl_ref, fast, allocator, fast_allocator, states, Bs, n, warmup, result)
    return result, ph


def _phases(plant, ref, fast, allocator, fast_allocator, states, Bs, n, warmup, totals):
    """Per-phase medians [us] of both paths, each phase timed alone (module doc)."""
    from controllers.projectors import ProjectorChain
    from eelume.codegen import BufferedFunction, compile_functions

    k = len(states)
    m = n
    model, stack = ref.model, ref.stack
    terms = [model.terms(q, v) for _, q, v in states]
    evals = [stack.evaluate(q, v) for _, q, v in states]
    taus = [ref.command(t, q, v) for t, q, v in states]

    def chain(i):
        T, S = terms[i % k], evals[i % k]
        return ProjectorChain(T.M, T.C, T.D_L, S.J, S.Jdot, states[i % k][2], policy=ref.policy)

    # compiled model terms of the controller model alone, to split the fused compiled call
    t = model.symbolic().terms
    import casadi as ca

    f_terms = ca.Function(
        "bench_terms",
        [t.q, t.v, model.symbolic().params.sx],
        [ca.densify(x) for x in (t.M, t.C, t.D_L, t.g)],
    )
    (cf,) = compile_functions([f_terms]).functions
    bt = BufferedFunction(cf)
    bt.args[2][:] = model.parameter_vector()
    fcall = fast._step._fn  # the compiled backend's one buffered call (timed alone)

    def fill_terms(i):
        _, q, v = states[i % k]
        bt.args[0][:] = q
        bt.args[1][:] = v
        bt()

    def fill_tasks(i):
        _, q, v = states[i % k]
        stack._q_in[:] = q
        stack._v_in[:] = v
        stack._call()

    def fused(i):  # the compiled call alone (references are compiled in for this stack)
        t_, q, v = states[i % k]
        a = fcall.args
        a[0][:], a[1][:] = q, v
        a[2][0] = t_
        fcall()

    fns = {
        "ref_dynamics_terms": lambda i: model.terms(states[i % k][1], states[i % k][2]),
        "ref_tasks": lambda i: stack.evaluate(states[i % k][1], states[i % k][2]),
        "ref_projector_chain": chain,
        "allocation": lambda i: allocator.allocate(Bs[i % k], taus[i % k]),
        "fast_allocation": lambda i: fast_allocator.allocate(Bs[i % k], taus[i % k]),
        "fast_dynamics_terms": fill_terms,
        "fast_tasks": fill_tasks,
        "fast_fused_call": fused,
    }
    med = {name: float(np.median(arr)) for name, arr in time_calls(fns, m, warmup // 2).items()}
    fast_ph = {
        "dynamics_terms": med["fast_dynamics_terms"],
        "tasks": med["fast_tasks"],
        "chain_law_references_checks": max(
            med["fast_fused_call"] - med["fast_dynamics_terms"] - med["fast_tasks"], 0.0
        ),
        "allocation": med["fast_allocation"],
    }
    fast_ph["glue"] = totals["fast"]["median"] - sum(fast_ph.values())
    fast_ph["total"] = totals["fast"]["median"]
    ref_ph = {
        "dynamics_terms": med["ref_dynamics_terms"],
        "tasks": med["ref_tasks"],
        "projector_chain": med["ref_projector_chain"],
        "allocation": med["allocation"],
    }
    ref_ph["law_and_glue"] = totals["reference"]["median"] - sum(ref_ph.values())
    ref_ph["total"] = totals["reference"]["median"]
    return {"fast": fast_ph, "reference": ref_ph}


def _actuation_phases(act, states, Bs, n: int, warmup: int, total: float) -> dict[str, float]:
    """The fused actuation's median split into the compiled call (inputs written, then the
    call: minus the writes alone) and the Python glue around it (``step`` - the call), the
    three timed interleaved in one run of their own (``step``: its median there; ``total``:
    the scene's)."""
    k = len(states)
    f = act._fn
    a = f.args

    def step(i):
        t, q, v = states[i % k]
        return act.command(t, q, v, Bs[i % k])

    def writes(i):
        t, q, v = states[i % k]
        a[0][:] = q
        a[1][:] = v
        a[2][0] = t
        a[3][:] = Bs[i % k].ravel()

    def call(i):
        writes(i)
        f()

    fns = {"writes": writes, "call": call, "step": step}
    med = {name: float(np.median(x)) for name, x in time_calls(fns, n, warmup // 2).items()}
    compiled = med["call"] - med["writes"]
    return {
        "compiled_call": compiled,
        "glue": med["step"] - compiled,
        "step": med["step"],
        "total": total,
    }


def _priority_added(setup, law: str, states, n: int, warmup: int, log) -> dict:
    """What ``saturation="priority"`` adds to the fused actuation of ``law``:
    medians of Actuation(priority) - Actuation(scale), interleaved, on the states whose command
    saturates at the plant's limits ("active") and on every state with limits x 1000 (the
    command feasible: "feasible")."""
    from controllers.actuation import FAST_FLAGS, Actuation
    from eelume.model.actuators import Allocator

    plant = setup.plant
    ctl = setup.controller(law)
    Bs = [plant.terms(q, v).B for _, q, v in states]
    out: dict[str, Any] = {}
    for case, factor in (("active", 1.0), ("feasible", 1e3)):
        acts = {
            mode: Actuation(
                ctl,
                Allocator(plant.actuator_limits * factor, saturation=mode),
                optimisation=FAST_FLAGS,
            )
            for mode in ("scale", "priority")
        }
        probe = acts["scale"]
        keep = []
        for (t, q, v), B in zip(states, Bs, strict=True):
            probe.command(t, q, v, B)
            if probe.allocation().any_saturated == (case == "active"):
                keep.append((t, q, v, B))
        k = len(keep)
        if k == 0:
            out[case] = {"states": 0}
            continue

        def call(act, rows=keep):
            return lambda i: act.command(*rows[i % len(rows)])

        fns = {mode: call(a) for mode, a in acts.items()}
        med = {m: stats(x)["median"] for m, x in time_calls(fns, n, warmup).items()}
        out[case] = {
            "scale_us": med["scale"],
            "priority_us": med["priority"],
            "added_us": med["priority"] - med["scale"],
            "states": k,
        }
        log(f"  {law}: priority {case} ({k} states) adds {out[case]['added_us']:.1f} us")
    return out


def _eelume_controllers(n: int, warmup: int, log) -> dict:
    from eelume.model.actuators import Allocator
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    sc = load_scenario()
    setup = build_setup(sc)
    states = _states(setup.plant.model, setup.q0, 256, 0, sc.simulation.duration)
    allocator = Allocator(
        setup.plant.actuator_limits,
        names=setup.plant.actuator_names,
        saturation=sc.actuators.saturation,
        backend="numpy",
    )
    from controllers.actuation import FAST_FLAGS, Actuation

    out: dict[str, Any] = {
        "controller": {},
        "reference": {},
        "actuation": {},
        "phases": {"fast": {}, "reference": {}, "actuation": {}},
    }
    for law in LAWS:
        ref = setup.controller(law, backend="numpy")
        t0 = time.perf_counter()
        fast = ref.replace(backend="compiled")
        act = Actuation(fast, allocator.replace(backend="compiled"), optimisation=FAST_FLAGS)
        log(f"  {law}: fast controller and actuation built in {time.perf_counter() - t0:.1f} s")
        res, ph = _controller_scene(
            setup.plant, ref, fast, allocator, states, n, warmup, actuation=act
        )
        out["controller"][law] = res["fast"]
        out["reference"][law] = res["reference"]
        out["actuation"][law] = res["actuation"]
        out["phases"]["fast"][law] = ph["fast"]
        out["phases"]["reference"][law] = ph["reference"]
        Bs = [setup.plant.terms(q, v).B for _, q, v in states]
        out["phases"]["actuation"][law] = _actuation_phases(
            act, states, Bs, n, warmup, res["actuation"]["median"]
        )
        log(
            f"  {law}: fused actuation {res['actuation']['median']:.0f} us, fast "
            f"{res['fast']['median']:.0f} us, reference {res['reference']['median']:.0f} us"
        )
    out["priority"] = {law: _priority_added(setup, law, states, n, warmup, log) for law in LAWS}
    return out


def _plant(n: int, warmup: int, log) -> dict:
    from eelume.model.actuators import Allocation
    from eelume.model.vehicle import VehicleModel
    from eelume.sim.integrator import RKMK4
    from eelume.sim.simulator import Simulator

    plant = VehicleModel.eelume(backend="numpy")
    integrator = RKMK4(plant.replace(backend="compiled"))
    sim = Simulator(plant, None)
    q0 = plant.neutral()
    q0[7:] = np.radians([0, 45, 0, 45, 0, 45, 0, 45])
    states = _states(plant.model, q0, 64, 1, 1.0)
    rng = np.random.default_rng(2)
    us = [rng.uniform(-20, 20, plant.n_u) for _ in states]
    k, dt = len(states), 1e-3

    def fast_step(i):
        _, q, v = states[i % k]
        return integrator.step(q, v, us[i % k], dt)

    def ref_step(i):  # what one step of the reference loop costs the plant
        _, q, v = states[i % k]
        terms = plant.terms(q, v)
        tau = terms.B @ us[i % k]
        held = Allocation(us[i % k], us[i % k], tau, np.zeros(plant.n_u, dtype=bool), 0.0)
        a1 = plant.forward_dynamics(q, v, tau, terms=terms)
        return sim.step(0.0, q, v, held, a1)

    m = n
    times = time_calls({"fast": fast_step, "reference": ref_step}, m, warmup // 2)
    res = {name: stats(arr) for name, arr in times.items()}
    log(f"  plant: fast {res['fast']['median']:.0f} us, reference {res['reference']['median']:.0f}")
    return res


def _panda(n: int, warmup: int, log) -> dict:
    import example_robot_data as erd

    from controllers import TaskPriorityController
    from eelume.model.actuators import Allocator
    from eelume.model.vehicle import VehicleModel
    from tasks import FrameOrientationRPYTask, FramePositionTask, JointTask, TaskStack

    full = erd.load("panda").model
    lock = [full.getJointId("panda_finger_joint1"), full.getJointId("panda_finger_joint2")]
    m = pin.buildReducedModel(full, lock, pin.neutral(full))
    vm = VehicleModel(m, None, name="panda")
    q0 = np.array([0.0, -0.4, 0.0, -2.0, 0.0, 1.6, 0.8])
    data = m.createData()
    pin.framesForwardKinematics(m, data, q0)
    tip = data.oMf[m.getFrameId("panda_hand_tcp")]
    stack = TaskStack(
        m,
        [
            FramePositionTask("panda_hand_tcp", name="ee_position"),
            FrameOrientationRPYTask("panda_hand_tcp", R_ref=tip.rotation, name="ee_orientation"),
            JointTask(["panda_joint3"], name="joints"),
        ],
    )
    gains = [
        {"K": np.full(3, 40.0), "D": np.full(3, 20.0), "lambda": 0.4, "K_S": np.full(3, 20.0)},
        {"K": np.full(3, 10.0), "D": np.full(3, 10.0), "lambda": 0.4, "K_S": np.full(3, 20.0)},
        {"K": [10.0], "D": [5.0], "lambda": 0.4, "K_S": [20.0]},
    ]
    refs = [tip.translation.copy(), np.zeros(3), q0[2:3]]
    ref = TaskPriorityController(vm, stack, gains, refs, law="sliding", backend="numpy")
    fast = ref.replace(backend="compiled")
    allocator = Allocator(np.full(vm.n_u, 1e6), names=vm.actuator_names, backend="numpy")
    states = _states(m, q0, 128, 3, 10.0)
    res, _ = _controller_scene(vm, ref, fast, allocator, states, n, warmup, phases=False)
    log(f"  panda: fast {res['fast']['median']:.0f} us, reference {res['reference']['median']:.0f}")
    return {"fast": res["fast"], "reference": res["reference"], "dof": m.nv, "law": "sliding"}


def snake_setup(
    n_joints: int, directory: Path, *, model_backend: str = "compiled", build: str = "auto"
):
    """(plant, reference controller, q0) of an Eelume-like snake with ``n_joints`` joints
    (``model_backend``: the VehicleModel backend; ``build``: how the task stack is built;
    ``model_backend="numpy", build="function"`` compile nothing, for tests)."""
    from controllers import TaskPriorityController
    from eelume.model.snake import eelume_like, write
    from eelume.model.vehicle import VehicleModel
    from tasks import FrameOrientationRPYTask, FramePositionTask, JointTask, TaskStack

    urdf, hydro = write(eelume_like(n_joints), directory)
    plant = VehicleModel.from_urdf(urdf, hydro, backend=model_backend)
    model = plant.replace(inertia_scale=1.1, nonlinear_drag=False)
    m = plant.model
    q0 = plant.neutral()
    q0[7:] = np.where(np.arange(n_joints) % 2 == 1, np.radians(20.0), 0.0)
    data = m.createData()
    pin.framesForwardKinematics(m, data, q0)
    tip = data.oMf[m.getFrameId("end_effector")]
    joints = [m.names[j] for j in range(2, m.njoints)]
    stack = TaskStack(
        m,
        [
            FramePositionTask("end_effector", name="ee_position"),
            FrameOrientationRPYTask("end_effector", R_ref=tip.rotation, name="ee_orientation"),
            JointTask(joints, name="joints"),
        ],
        build=build,
    )
    gains = [
        {"K": np.full(3, 40.0), "D": np.full(3, 20.0), "lambda": 0.4},
        {"K": np.full(3, 10.0), "D": np.full(3, 40.0), "lambda": 0.4},
        {"K": np.full(n_joints, 10.0), "D": np.full(n_joints, 5.0), "lambda": 0.4},
    ]
    refs = [tip.translation.copy(), np.zeros(3), q0[7:].copy()]
    ctrl = TaskPriorityController(model, stack, gains, refs, law="sliding", backend="numpy")
    return plant, ctrl, q0


def _scaling(sizes: tuple[int, ...], n: int, warmup: int, log) -> list[dict]:
    """Per snake size: the compiled backend with the dense chain (``whole_step=False``), with
    the structured chain (``projectors="structured"``, long snakes) and the
    NumPy reference, interleaved; tau of the structured step checked against the reference."""
    from eelume.model.actuators import Allocator

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n_joints in sizes:
            t0 = time.perf_counter()
            plant, ref, q0 = snake_setup(n_joints, Path(tmp))
            fast = ref.replace(backend="compiled", whole_step=False)
            structured = ref.replace(backend="compiled", projectors="structured")
            build = time.perf_counter() - t0
            allocator = Allocator(
                plant.actuator_limits, names=plant.actuator_names, backend="numpy"
            )
            states = _states(plant.model, q0, 64, 4, 10.0)
            worst = 0.0
            for t, q, v in states:
                a, b = ref.command(t, q, v), structured.command(t, q, v)
                worst = max(worst, float(np.abs(a - b).max() / np.abs(a).max()))
            m = n
            res, _ = _controller_scene(
                plant,
                ref,
                fast,
                allocator,
                states,
                m,
                warmup // 2,
                phases=False,
                more={"structured": structured},
            )
            rows.append(
                {
                    "dof": plant.nv,
                    "n_joints": n_joints,
                    "controller_step_us": res["fast"]["median"],
                    "controller_step_p95_us": res["fast"]["p95"],
                    "structured_step_us": res["structured"]["median"],
                    "structured_step_p95_us": res["structured"]["p95"],
                    "structured_max_rel_diff": worst,
                    "reference_step_us": res["reference"]["median"],
                    "backend": "compiled, whole_step=False",
                    "samples": m,
                    "build_s": build,
                }
            )
            log(
                f"  snake n={n_joints} (nv {plant.nv}): fast {res['fast']['median']:.0f} us, "
                f"structured {res['structured']['median']:.0f} us, "
                f"reference {res['reference']['median']:.0f} us (built in {build:.0f} s)"
            )
    return rows


def scaling_summary(rows: list[dict]) -> dict:
    """Fitted log-log slopes of the scaling rows' medians against the number of joints, and the
    reference / step ratios at the largest size (the targets: structured slope <= 2.2,
    >= 10x at 64 joints)."""
    if len(rows) < 2:
        return {}
    n = np.log([r["n_joints"] for r in rows])
    out: dict[str, Any] = {"n_joints": rows[-1]["n_joints"]}
    for key in ("controller_step_us", "structured_step_us", "reference_step_us"):
        if all(key in r for r in rows):
            name = key.removesuffix("_us")
            out[f"slope_{name}"] = float(np.polyfit(n, np.log([r[key] for r in rows]), 1)[0])
            if key != "reference_step_us":
                out[f"ratio_{name}"] = rows[-1]["reference_step_us"] / rows[-1][key]
    return out


def scaling_options(
    doc: str, *, figure: Path, sizes: tuple[int, ...], calls: int
) -> argparse.ArgumentParser:
    """The options of a benchmark against the snake's size (long_snakes.py, peers/dof.py),
    described by the first line of ``doc``: ``--json`` (write the results), ``--plot`` (only
    re-plot a saved run), ``--out`` (the figure, default ``figure``), ``--sizes``, ``--calls``
    (timed calls per subject and size) and ``--warmup``."""
    p = argparse.ArgumentParser(description=doc.split("\n")[0])
    p.add_argument("--json", type=Path, help="write the results to this JSON file")
    p.add_argument("--plot", type=Path, metavar="RESULT.json", help="only re-plot a saved run")
    p.add_argument("--out", type=Path, default=figure)
    p.add_argument("--sizes", type=int, nargs="+", default=list(sizes))
    p.add_argument("--calls", type=int, default=calls)
    p.add_argument("--warmup", type=int, default=50)
    return p


# --------------------------------------------------------------------------- study
def _closed_loop(duration: float, repeats: int, log) -> dict:
    """us per closed-loop step (controller + allocation + RKMK4 plant step + logging) of the
    study's simulator, fused and step by step, runs of ``duration`` s interleaved ``repeats``
    times per law; median and min over the repeats of (wall / steps)."""
    from eelume.study.runner import simulator
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    setup = build_setup(load_scenario())
    out: dict[str, Any] = {}
    for law in LAWS:
        sims = {loop: simulator(setup, law, loop=loop) for loop in ("fused", "stepwise")}
        sims["fused"].prepare()  # builds the fused library
        per: dict[str, list[float]] = {loop: [] for loop in sims}
        for _ in range(repeats):
            for loop, sim in sims.items():
                start = time.perf_counter()
                res = sim.run(setup.q0, setup.v0, duration, progress=False)
                per[loop].append((time.perf_counter() - start) / len(res.t) * 1e6)
        out[law] = {
            loop: {"median": float(np.median(x)), "min": float(np.min(x))}
            for loop, x in per.items()
        }
        log(
            f"  {law}: fused {out[law]['fused']['median']:.0f} us/step, step by step "
            f"{out[law]['stepwise']['median']:.0f} us/step"
        )
    return out


def study_wall(
    duration: float | None = None, dt: float | None = None, out: Path | None = None
) -> dict:
    """Wall time of ``eelume paper --sampled-only`` (:func:`eelume.study.paper.run_paper`): the
    three laws side by side in worker processes and every output written (result files,
    metrics, figures, report), on a warm compile cache; ``dt``: also the control period (the
    0.1 ms study: ``dt=1e-4``). With the run's phases (``metrics["phases_wall_time_s"]``)."""
    from eelume.study.paper import run_paper
    from eelume.study.runner import warm_cache
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    sc = load_scenario().with_overrides(duration=duration, dt=dt, control_period=dt)
    warm = warm_cache(build_setup(sc))  # compile once (a no-op on a warm cache), not timed
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        metrics = run_paper(sc, out or Path(tmp) / "paper", progress=False, continuous_study=False)
        wall = time.perf_counter() - start
    phases = metrics["phases_wall_time_s"]
    return {
        "wall_s": wall,
        "duration_s": sc.simulation.duration,
        "dt_s": sc.simulation.dt,
        "realtime_factor": sc.simulation.duration / wall,
        "phases_s": {k: v for k, v in phases.items() if k != "per_run"},
        "per_law": {Path(name).stem: ph for name, ph in phases["per_run"].items()},
        "warm_cache_s": warm,
    }


# --------------------------------------------------------------------------- driver
def run_metadata() -> dict:
    """What a recorded benchmark run says about itself (docs/performance.md shows it): the UTC
    date, the commit of the tree measured, Python, the machine and its CPU count, the load
    average at the start and the BLAS threads."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
            check=False,
        ).stdout.strip()
    except OSError:
        commit = ""
    return {
        "date": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
        "commit": commit,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "load_average_start": list(os.getloadavg()),
        "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default"),
    }


def run_benchmarks(quick: bool = False, log: Callable[[str], None] = print) -> dict:
    """Every benchmark of the module doc; returns the JSON dictionary."""
    n, warmup = (300, 50) if quick else (2000, 200)
    sizes = (8, 16) if quick else (8, 16, 32, 64)
    meta = run_metadata()
    meta.update({"quick": quick, "timed_steps": n, "warmup": warmup})
    log("Eelume study stack, controller step (command + allocation):")
    eel = _eelume_controllers(n, warmup, log)
    log("Plant RK4 step:")
    plant = _plant(n, warmup, log)
    log("Closed-loop step of the study's simulator (fused vs step by step):")
    closed = _closed_loop(1.0 if quick else 2.0, 2 if quick else 3, log)
    log("Panda:")
    panda = _panda(n, warmup, log)
    log("Scaling:")
    scaling = _scaling(sizes, n, warmup, log)
    log("Study (eelume paper --sampled-only: three laws side by side, every output):")
    study = study_wall(1.0 if quick else None)
    log(f"  {study['wall_s']:.1f} s wall for {study['duration_s']:.0f} s per law")
    fine = None
    if not quick:
        log("Study at 0.1 ms (the step and the control period):")
        fine = study_wall(dt=1e-4)
        log(f"  {fine['wall_s']:.1f} s wall for {fine['duration_s']:.0f} s per law")
    meta["load_average_end"] = list(os.getloadavg())
    speedup = {
        law: eel["reference"][law]["median"] / eel["controller"][law]["median"] for law in LAWS
    }
    return {
        "actuation_step_us": eel["actuation"],
        "priority_added_us": eel["priority"],
        "controller_step_us": eel["controller"],
        "reference_step_us": eel["reference"],
        "speedup": speedup,
        "plant_step_us": plant["fast"],
        "reference_plant_step_us": plant["reference"],
        "phases_us": {
            "actuation": eel["phases"]["actuation"],
            "fast": eel["phases"]["fast"],
            "reference": eel["phases"]["reference"],
            "plant": {"fast": plant["fast"]["median"], "reference": plant["reference"]["median"]},
        },
        "closed_loop_step_us": closed,
        "panda": panda,
        "study_wall_s": study["wall_s"],
        "study_duration_s": study["duration_s"],
        "study_realtime_factor": study["realtime_factor"],
        "study": study,
        **({"fine_study": fine, "fine_study_wall_s": fine["wall_s"]} if fine else {}),
        "scaling": scaling,
        "scaling_summary": scaling_summary(scaling),
        "meta": meta,
    }


def table(res: dict) -> str:
    """The human-readable summary of a result dictionary."""
    lines = [
        f"{'scene':34s} {'median':>9s} {'p95':>9s} {'p99':>9s}   (us)",
    ]

    def row(name, s):
        lines.append(f"{name:34s} {s['median']:9.1f} {s['p95']:9.1f} {s['p99']:9.1f}")

    for law in res["controller_step_us"]:
        if law in res.get("actuation_step_us", {}):
            row(f"eelume {law} fused actuation", res["actuation_step_us"][law])
        row(f"eelume {law} fast", res["controller_step_us"][law])
        row(f"eelume {law} reference", res["reference_step_us"][law])
        lines.append(f"{'':34s} speedup x{res['speedup'][law]:.1f}")
    row("plant RK4 step fast", res["plant_step_us"])
    row("plant RK4 step reference", res["reference_plant_step_us"])
    p = res["panda"]
    row(f"panda ({p['dof']} DoF) fast", p["fast"])
    row(f"panda ({p['dof']} DoF) reference", p["reference"])
    lines.append("")
    added = res.get("priority_added_us", {})
    if any(case in added for case in ("active", "feasible")):  # an older run: the sliding law's
        added = {"sliding": added}
    for law, cases in added.items():
        for case, r in cases.items():
            if not r.get("states"):
                continue
            lines.append(
                f"priority saturation, {law} {case}: scale {r['scale_us']:.1f}, priority "
                f"{r['priority_us']:.1f}, adds {r['added_us']:.1f} us ({r['states']} states)"
            )
    if "actuation" in res["phases_us"]:
        lines.append("phases (median us), fused actuation:")
        for law, ph in res["phases_us"]["actuation"].items():
            lines.append(f"  {law:13s} " + ", ".join(f"{k} {v:.1f}" for k, v in ph.items()))
    lines.append("phases (median us), fast path:")
    for law, ph in res["phases_us"]["fast"].items():
        lines.append(f"  {law:13s} " + ", ".join(f"{k} {v:.1f}" for k, v in ph.items()))
    lines.append("phases (median us), reference:")
    for law, ph in res["phases_us"]["reference"].items():
        lines.append(f"  {law:13s} " + ", ".join(f"{k} {v:.1f}" for k, v in ph.items()))
    lines.append("")
    lines.append(
        "scaling (law sliding, fast = compiled backend, whole_step=False; structured = compiled "
        'backend, projectors="structured"):'
    )
    lines.append(
        f"  {'n_joints':>8s} {'dof':>4s} {'fast us':>9s} {'structured us':>14s} "
        f"{'reference us':>13s}"
    )
    for r in res["scaling"]:
        st = r.get("structured_step_us", float("nan"))
        lines.append(
            f"  {r['n_joints']:8d} {r['dof']:4d} {r['controller_step_us']:9.1f} {st:14.1f} "
            f"{r['reference_step_us']:13.1f}"
        )
    summary = res.get("scaling_summary", {})
    if "slope_structured_step" in summary:
        lines.append(
            f"  slopes vs n: fast {summary['slope_controller_step']:.2f}, structured "
            f"{summary['slope_structured_step']:.2f}, reference "
            f"{summary['slope_reference_step']:.2f}; at n = {summary['n_joints']}: structured "
            f"{summary['ratio_structured_step']:.1f}x, fast "
            f"{summary['ratio_controller_step']:.1f}x the reference"
        )
    lines.append("")
    lines.append(
        f"study: {res['study_wall_s']:.1f} s wall, {res['study_duration_s']:.0f} s simulated per "
        f"law (realtime factor {res['study_realtime_factor']:.2f})"
    )
    for key in ("study", "fine_study"):
        if key in res:
            st = res[key]
            lines.append(
                f"  {key} (dt {1e3 * st['dt_s']:g} ms) phases [s]: "
                + ", ".join(f"{k} {v:.1f}" for k, v in st["phases_s"].items())
            )
            for law, ph in st["per_law"].items():
                lines.append(f"    {law:13s} " + ", ".join(f"{k} {v:.1f}" for k, v in ph.items()))
    return "\n".join(lines)


def compare(a: dict, b: dict) -> str:
    """A/B table of the medians of two saved runs (B / A ratios)."""

    def flat(res: dict) -> dict[str, float]:
        out = {}
        for law, s in res.get("actuation_step_us", {}).items():
            out[f"actuation {law}"] = s["median"]
        for law, s in res.get("controller_step_us", {}).items():
            out[f"controller {law}"] = s["median"]
        for law, s in res.get("reference_step_us", {}).items():
            out[f"reference {law}"] = s["median"]
        if "plant_step_us" in res:
            out["plant step"] = res["plant_step_us"]["median"]
        if "reference_plant_step_us" in res:
            out["reference plant step"] = res["reference_plant_step_us"]["median"]
        for r in res.get("scaling", []):
            out[f"scaling n={r['n_joints']}"] = r["controller_step_us"]
            if "structured_step_us" in r:
                out[f"structured n={r['n_joints']}"] = r["structured_step_us"]
        if "study_wall_s" in res:
            out["study wall [s]"] = res["study_wall_s"]
        if "fine_study_wall_s" in res:
            out["0.1 ms study wall [s]"] = res["fine_study_wall_s"]
        return out

    fa, fb = flat(a), flat(b)
    lines = [f"{'quantity':28s} {'A':>10s} {'B':>10s} {'B/A':>7s}"]
    for key in fa:
        if key in fb:
            ratio = fb[key] / fa[key] if fa[key] else float("nan")
            lines.append(f"{key:28s} {fa[key]:10.1f} {fb[key]:10.1f} {ratio:7.2f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``eelume bench [--json FILE] [--quick] [--compare A.json B.json]``."""
    parser = argparse.ArgumentParser(prog="eelume bench", description=__doc__.split("\n")[0])
    parser.add_argument("--json", type=Path, help="write the results to this JSON file")
    parser.add_argument("--quick", action="store_true", help="fewer steps, small snakes, 1 s study")
    parser.add_argument(
        "--compare", nargs=2, type=Path, metavar=("A", "B"), help="compare two saved runs"
    )
    args = parser.parse_args(argv)
    try:
        if args.compare:
            a, b = (_load_run(p) for p in args.compare)
            try:
                print(compare(a, b))
            except (KeyError, TypeError, ValueError) as exc:
                raise ParameterError(f"--compare: not a run of eelume bench ({exc!r})") from exc
            return 0
        if args.json:
            _check_writable(args.json)  # before minutes of benchmarks, not after
    except EelumeError as exc:
        print(f"eelume bench: error: {exc}", file=sys.stderr)
        return 2
    if os.environ.get("OPENBLAS_NUM_THREADS") != "1":
        # One BLAS thread, as the controller runs: on this shared 2-core machine a threaded
        # OpenBLAS spin-waits under load (the 38 x 38 products of the nv = 38 reference took
        # 20x longer in one measured run). The variable must be set before NumPy loads: re-run.
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        cmd = [
            sys.executable,
            str(Path(__file__).resolve()),
            *(sys.argv[1:] if argv is None else argv),
        ]
        return subprocess.run(cmd, env=env, check=False).returncode
    res = run_benchmarks(quick=args.quick, log=lambda s: print(s, file=sys.stderr, flush=True))
    print(table(res))
    if args.json:
        tmp = args.json.with_name(f".{args.json.name}.tmp")
        tmp.write_text(json.dumps(res, indent=2))
        os.replace(tmp, args.json)  # atomic: never a half-written file under the name
        print(f"wrote {args.json}", file=sys.stderr)
    return 0


def _load_run(path: Path) -> dict:
    """A saved ``--json`` run, or ParameterError naming the file."""
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise ParameterError(f"--compare {path}: cannot read it ({exc.strerror})") from exc
    except (UnicodeDecodeError, ValueError) as exc:
        raise ParameterError(f"--compare {path}: not a JSON file ({exc})") from exc
    if not isinstance(data, dict):
        raise ParameterError(f"--compare {path}: not a run of eelume bench (not an object)")
    return data


def _check_writable(path: Path) -> None:
    """OutputError unless ``path`` can be written (its directory created if need be) and lies
    outside a finished run directory (:func:`eelume.outputs.check_output`)."""
    if path.is_dir():
        raise OutputError(f"--json {path}: is a directory")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        probe = path.with_name(f".{path.name}.probe")
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise OutputError(f"--json {path}: cannot be written ({exc})") from exc
    check_output(path, option="--json")  # never into a finished run or sweep directory


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
