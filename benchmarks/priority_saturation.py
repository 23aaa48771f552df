"""What priority-preserving saturation adds to a controller step on the Eelume (issue 12):
``python benchmarks/priority_saturation.py [--n N] [--json OUT]``.

Times ``Allocator.allocate`` (the allocation at the end of every controller step) in the modes
``"scale"`` and ``"priority"`` (with and without the null-space refinement) on both backends,
at two commands of the paper's study:

* active: the start state's command (sliding law; asks ~155 N of a 60 N thruster), so priority
  saturation solves the levels, the null direction and the scales;
* feasible: the same levels scaled by 0.01 (within every limit): priority returns it unchanged.

"Added" is the priority median minus the scale median of the same backend, i.e. what choosing
``saturation = "priority"`` instead of ``"scale"`` costs a controller step. Medians of
interleaved blocks (eelume.bench.harness.time_calls), in microseconds. The issue's targets:
<= 15 us added when active, <= 2 us when feasible.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path

from eelume.bench.harness import stats, time_calls
from eelume.model.actuators import Allocator
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup


def measure(n: int = 3000, warmup: int = 300) -> dict:
    setup = build_setup(load_scenario())
    plant = setup.plant
    ctl = setup.controller("sliding", backend="numpy")
    tau = ctl.command(0.0, setup.q0, setup.v0)
    diag = ctl.diagnostics()
    levels = [diag["tau_g"]] + [diag[f"tau_level_{i + 1}"] for i in range(ctl.r)]
    B = plant.terms(setup.q0, setup.v0).B
    small = [0.01 * x for x in levels]
    cases = {"active": (tau, levels), "feasible": (sum(small), small)}
    out: dict = {"load_average": os.getloadavg()[0], "machine": platform.machine()}
    for backend in ("compiled", "numpy"):
        alloc = {
            "scale": Allocator(plant.actuator_limits, saturation="scale", backend=backend),
            "priority": Allocator(plant.actuator_limits, saturation="priority", backend=backend),
            "priority_no_null": Allocator(
                plant.actuator_limits, saturation="priority", backend=backend, null_space=False
            ),
        }
        for case, (t, lv) in cases.items():
            fns = {
                "scale": lambda i, a=alloc["scale"], t=t: a.allocate(B, t),
                "priority": lambda i, a=alloc["priority"], t=t, lv=lv: a.allocate(B, t, levels=lv),
                "priority_no_null": lambda i, a=alloc["priority_no_null"], t=t, lv=lv: a.allocate(
                    B, t, levels=lv
                ),
            }
            times = time_calls(fns, n, warmup)
            med = {k: stats(v)["median"] for k, v in times.items()}
            out[f"{backend}/{case}"] = {
                **{f"{k}_us": round(v, 2) for k, v in med.items()},
                "added_us": round(med["priority"] - med["scale"], 2),
                "added_no_null_us": round(med["priority_no_null"] - med["scale"], 2),
            }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=3000, help="timed calls per function")
    parser.add_argument("--json", type=Path, help="also write the numbers to this file")
    args = parser.parse_args()
    res = measure(args.n)
    print(f"load average {res['load_average']:.2f}")
    print(f"{'backend/case':20} {'scale':>8} {'priority':>9} {'no null':>8} {'added':>7}  us")
    for key, row in res.items():
        if isinstance(row, dict):
            print(
                f"{key:20} {row['scale_us']:8.1f} {row['priority_us']:9.1f} "
                f"{row['priority_no_null_us']:8.1f} {row['added_us']:7.1f}"
            )
    if args.json:
        args.json.write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
