"""The closed loop and its parts on the Eelume, before/after in one run:
``python benchmarks/closed_loop_speed.py [--n N] [--json OUT] [--base BASE [--rounds R]]``.

Measured in one process, on the paper scenario:

* ``stepwise/<law>``: CPU us per step of the study's simulator step by step (``loop="stepwise"``:
  the readable control sample, the RKMK4 plant step, logging included), the min of three runs
  of min(``--duration``, 0.5) s each (``--stepwise-only``: only these);
* ``loop/<law>``: us per step of the study's fused simulator (``loop="fused"``: controller,
  allocation and the RKMK4 plant step, logging included), the min of three runs of
  ``--duration`` s (default 2) each, after ``prepare()``;
* ``loop_continuous/<law>``: the same in continuous time (the controller and the allocation at
  every RKMK4 stage, ``continuous=True``), at the scenario's step;
* ``rk4``: ``RKMK4.step`` of the compiled plant (Python included), 256 seeded states around the
  start pose (as ``eelume bench``);
* ``actuation/<law>``: the fused controller step with allocation and saturation
  (:class:`controllers.actuation.Actuation`, -O2 as ``eelume bench``) on the same states.

Medians of ``--n`` interleaved calls (harness.time_calls), in microseconds.
``--base BASE``: ``--rounds`` rounds alternating a process on BASE's code (an older commit,
e.g. ``git worktree add ../base <commit>``) and one on this tree's (benchmarks/_alternate.py);
the per-round numbers and their medians are printed and saved.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _alternate import alternate, check_root, write_json

LAWS = ("impedance", "sliding", "sliding_mode")


def stepwise(setup, law: str, duration: float) -> float:
    """CPU us per step of the study's simulator step by step (``loop="stepwise"``: the control
    sample's readable composition, the plant's compiled RKMK4 step, logging), the min of three
    runs of ``duration`` s."""
    from eelume.study.runner import simulator

    sim = simulator(setup, law, loop="stepwise")
    sim.run(setup.q0, setup.v0, 0.01, progress=False)  # warm: every library loaded
    per = []
    for _ in range(3):
        start = time.process_time()  # CPU time: less sensitive to the other processes' load
        res = sim.run(setup.q0, setup.v0, duration, progress=False)
        per.append((time.process_time() - start) / len(res.t) * 1e6)
    return round(min(per), 2)


def measure(n: int, duration: float, stepwise_only: bool = False) -> dict:
    from harness import _states, time_calls

    from controllers.actuation import FAST_FLAGS, Actuation
    from eelume.model.actuators import Allocator
    from eelume.sim.integrator import RKMK4
    from eelume.study.continuous import continuous_scenario
    from eelume.study.runner import simulator
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    out: dict = {"root": check_root(), "load_average": os.getloadavg()[0]}
    sc = load_scenario()
    setup = build_setup(sc)
    for law in LAWS:
        out[f"stepwise/{law}"] = stepwise(setup, law, min(duration, 0.5))
    if stepwise_only:
        return out
    continuous = build_setup(continuous_scenario(sc, 1.0))  # the controller at every stage
    for kind, where in (("loop", setup), ("loop_continuous", continuous)):
        for law in LAWS:
            sim = simulator(where, law, loop="fused")
            sim.prepare()
            per = []
            for _ in range(3):
                start = time.perf_counter()
                res = sim.run(where.q0, where.v0, duration, progress=False)
                per.append((time.perf_counter() - start) / len(res.t) * 1e6)
            out[f"{kind}/{law}"] = round(min(per), 2)
    plant = setup.plant.replace(backend="compiled")
    integ = RKMK4(plant)
    states = _states(plant.model, setup.q0, 256, 0, sc.simulation.duration)
    k = len(states)
    u = np.full(plant.n_u, 5.0)
    Bs = [setup.plant.terms(q, v).B for _, q, v in states]
    fns = {"rk4": lambda i: integ.step(states[i % k][1], states[i % k][2], u, 1e-3)}
    alloc = Allocator(
        setup.plant.actuator_limits,
        names=setup.plant.actuator_names,
        saturation=sc.actuators.saturation,
        backend="compiled",
    )
    for law in LAWS:
        act = Actuation(setup.controller(law, backend="compiled"), alloc, optimisation=FAST_FLAGS)
        fns[f"actuation/{law}"] = (lambda a: lambda i: a.command(*states[i % k], Bs[i % k]))(act)
    times = time_calls(fns, n, max(n // 10, 1))
    out.update({name: round(float(np.median(x)), 2) for name, x in times.items()})
    out["load_average_end"] = os.getloadavg()[0]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=3000, help="timed calls per function")
    parser.add_argument("--duration", type=float, default=2.0, help="closed-loop run [s]")
    parser.add_argument("--json", type=Path, help="also write the numbers to this file")
    parser.add_argument("--base", type=Path, help="a tree of an older commit (before/after)")
    parser.add_argument("--rounds", type=int, default=3, help="--base: alternating rounds")
    parser.add_argument(
        "--stepwise-only", action="store_true", help="only the step-by-step loop (stepwise/<law>)"
    )
    args = parser.parse_args()
    if args.base is not None:
        extra = ["--n", str(args.n), "--duration", str(args.duration)]
        extra += ["--stepwise-only"] if args.stepwise_only else []
        runs = alternate(Path(__file__).resolve(), args.base, args.rounds, extra)
        res: dict = {"rounds": args.rounds, "runs": runs, "median": {}}
        keys = [k for k, x in runs["this"][0].items() if isinstance(x, float) and "/" in k]
        if "actuation/impedance" in keys:
            keys.insert(keys.index("actuation/impedance"), "rk4")
        print(f"{'us':24} {'before (rounds)':>30} {'after (rounds)':>30}")
        for key in keys:
            cols = []
            for label in ("base", "this"):
                vals = [r[key] for r in runs[label] if key in r]
                res["median"].setdefault(label, {})[key] = float(np.median(vals))
                cols.append(" / ".join(f"{x:.1f}" for x in vals))
            print(f"{key:24} {cols[0]:>30} {cols[1]:>30}")
    else:
        res = measure(args.n, args.duration, args.stepwise_only)
        print(json.dumps(res, indent=1))
    if args.json:
        write_json(args.json, res)


if __name__ == "__main__":
    main()
