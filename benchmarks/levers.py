"""Each speed lever measured on its own, A/B in the same run (Eelume study, law sliding_mode):
``python benchmarks/levers.py [--n 2000] [--json FILE]``.

Rows (median / p95 us; "before" and "after" interleaved in blocks of 50 calls):

1. model terms: ``VehicleModel(backend="numpy").terms`` -> ``backend="compiled"``;
2. projector chain: ``ProjectorChain`` (literal docs/control.md) -> the reorganised chain in NumPy
   (controllers._compiled.chain_step) -> inside the whole compiled step;
3. controller step: reference -> ``backend="numpy"`` (compiled terms + tasks, NumPy chain) ->
   ``backend="casadi"`` (one compiled call incl. references and checks);
4. allocation: ``Allocator(backend="numpy")`` (lstsq) -> ``backend="compiled"``;
5. plant step: reference RKMK4 (Pinocchio + NumPy terms) -> same loop with compiled terms ->
   one compiled RKMK4 call;
6. simulation step (controller + allocation + plant + logging): reference -> fast plant only ->
   fast plant and fast controller (1 s simulations after a warm-up, wall time per step).
"""

from __future__ import annotations

import os

# one BLAS thread, as eelume bench (must be set before NumPy loads)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from harness import _states, stats, time_calls  # noqa: E402


def main() -> None:
    """The six rows of the module doc, measured in order on one scene.

    Over 80 lines: one script over one scene (setup, states, terms, allocator, plant) that
    every row reads; split, each row would take that scene's dozen objects as arguments."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--n", type=int, default=2000)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    n, warmup = args.n, 200

    from controllers._compiled import chain_step
    from controllers.projectors import ProjectorChain
    from eelume.model.actuators import Allocation, Allocator
    from eelume.ops import NUMPY
    from eelume.sim.integrator import RKMK4
    from eelume.sim.simulator import Simulator
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    sc = load_scenario()
    setup = build_setup(sc)
    law = "sliding_mode"
    ref = setup.controller(law, backend="numpy")
    fast = ref.replace(backend="compiled")
    fast_np = ref.replace(backend="compiled", whole_step=False)
    states = _states(setup.plant.model, setup.q0, 128, 0, sc.simulation.duration)
    k = len(states)
    cm = setup.controller_model.replace(backend="numpy")
    cm_compiled = cm.replace(backend="compiled")  # compiled terms of the controller model
    terms = [cm.terms(q, v) for _, q, v in states]
    evals = [setup.stack.evaluate(q, v) for _, q, v in states]
    zeros = [np.zeros(m) for m in ref.dims]
    rows: dict[str, dict] = {}

    def ab(label: str, fns: dict) -> None:
        res = {name: stats(a) for name, a in time_calls(fns, n, warmup).items()}
        rows[label] = res
        print(f"{label}:")
        for name, s in res.items():
            print(f"  {name:38s} median {s['median']:8.1f}  p95 {s['p95']:8.1f}")

    def S(i):
        return states[i % k]

    ab(
        "1 model terms (controller model)",
        {
            "VehicleModel.terms": lambda i: cm.terms(S(i)[1], S(i)[2]),
            "compiled SX terms": lambda i: cm_compiled.terms(S(i)[1], S(i)[2]),
        },
    )

    def literal(i):
        T, E = terms[i % k], evals[i % k]
        return ProjectorChain(T.M, T.C, T.D_L, E.J, E.Jdot, S(i)[2])

    def reorganised(i):
        T, E = terms[i % k], evals[i % k]
        return chain_step(
            NUMPY, T.M, T.C, T.D_L, T.g, E.J, E.Jdot, S(i)[2], zeros, zeros, zeros,
            ref.law, "desired",
        )  # fmt: skip

    ab(
        "2 projector chain (+ law for the reorganised one)",
        {"ProjectorChain (literal)": literal, "chain_step NumPy (reorganised)": reorganised},
    )
    ab(
        "3 controller step (compute only)",
        {
            "reference": lambda i: ref.command(*S(i)),
            "compiled, whole_step=False": lambda i: fast_np.command(*S(i)),
            "compiled": lambda i: fast.command(*S(i)),
        },
    )
    alloc = Allocator(
        setup.plant.actuator_limits,
        names=setup.plant.actuator_names,
        saturation=sc.actuators.saturation,
        backend="numpy",
    )
    falloc = alloc.replace(backend="compiled")
    Bs = [setup.plant.terms(q, v).B for _, q, v in states]
    taus = [ref.command(*s) for s in states]
    ab(
        "4 allocation",
        {
            "Allocator (lstsq)": lambda i: alloc.allocate(Bs[i % k], taus[i % k]),
            "Allocator (compiled)": lambda i: falloc.allocate(Bs[i % k], taus[i % k]),
        },
    )
    plant = setup.plant.replace(backend="numpy")
    fp = setup.plant.replace(backend="compiled")
    integrator = RKMK4(fp)
    sim_ref = Simulator(plant, None)
    sim_terms = Simulator(fp, None)
    us = [alloc.allocate(B, t).u_sat for B, t in zip(Bs, taus, strict=True)]

    def plant_step(sim, dyn):
        def f(i):
            _, q, v = S(i)
            T = dyn.terms(q, v)
            tau = T.B @ us[i % k]
            held = Allocation(us[i % k], us[i % k], tau, np.zeros(plant.n_u, bool), 0.0)
            a1 = dyn.forward_dynamics(q, v, tau, terms=T)
            return sim.step(0.0, q, v, held, a1)

        return f

    ab(
        "5 plant RKMK4 step",
        {
            "reference (Pinocchio + NumPy)": plant_step(sim_ref, plant),
            "same loop, compiled terms": plant_step(sim_terms, fp),
            "one compiled RKMK4 call": lambda i: integrator.step(S(i)[1], S(i)[2], us[i % k], 1e-3),
        },
    )
    sim_rows = {}
    for label, sim_plant, sim_alloc, ctrl in (
        ("reference", plant, alloc, ref),
        ("fast plant", fp, falloc, ref),
        ("fast plant + fast controller", fp, falloc, fast),
    ):
        sim = Simulator(sim_plant, ctrl, dt=sc.simulation.dt, allocator=sim_alloc)
        sim.run(setup.q0, setup.v0, 0.02, progress=False)  # warm-up (lazy builds)
        t0 = time.perf_counter()
        sim.run(setup.q0, setup.v0, 1.0, progress=False)
        sim_rows[label] = (time.perf_counter() - t0) / 1000 * 1e6
    rows["6 simulation step (wall per step, 1 s runs)"] = sim_rows
    print("6 simulation step (wall per step, 1 s runs):")
    for name, us_ in sim_rows.items():
        print(f"  {name:38s} {us_:8.1f}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
