"""What priority-preserving saturation adds to a controller step on the Eelume:
``python benchmarks/priority_saturation.py [--n N] [--laws LAW ...] [--step-only] [--json OUT]
[--base SRC [--rounds R]]``.

1. ``Allocator.allocate`` alone (the allocation at the end of every controller step) in the modes
   ``"scale"`` and ``"priority"`` (with and without the null space) on both backends, at two
   commands of the paper's study:

   * active: the start state's command (sliding law; asks ~155 N of a 60 N thruster), so priority
     saturation solves the levels, the null direction and the lexicographic programme of the
     scales;
   * feasible: the same levels scaled by 0.01 (within every limit): priority returns it unchanged.

   The NumPy backend's priority path solves one HiGHS programme per level (milliseconds): it is
   timed on ``N // 50`` calls (at least 20) after 5 warm-up calls.

2. The controller step WITH the allocation (each of ``--laws``, default all three; compiled
   backends, random states around the start pose as ``eelume bench``): the composition
   ``controller.command`` -> ``Allocator.allocate`` ("composition"), and the fused
   :class:`controllers.actuation.Actuation` ("fused", -O2), in the modes ``"scale"`` and
   ``"priority"``, on the states whose command saturates ("active") and on every state with the
   limits x 1000 ("feasible"); keys ``step/<law>/<case>``. ``--step-only``: part 2 alone.

"Added" is the priority median minus the scale median of the same path and "ratio" their
quotient, i.e. what choosing ``saturation = "priority"`` instead of ``"scale"`` costs a controller
step. Medians of interleaved blocks (harness.time_calls), in microseconds. The
targets: <= 15 us added when active, <= 2 us when feasible (the compiled step).

``--base SRC``: before/after in one run: SRC is a plain export of an older commit (``git archive
<commit> | tar -x -C SRC``); this script runs ``R`` rounds alternating a process on SRC's code
(``PYTHONPATH=SRC``; what it lacks, e.g. the fused path, is left out) and one on this tree's.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
from pathlib import Path
from typing import Any

import numpy as np
from harness import _states, stats, time_calls

from controllers import LAWS
from eelume.model.actuators import Allocator
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _alternate import alternate, check_root, write_json


def _allocation_alone(setup, n: int, warmup: int) -> dict:
    plant = setup.plant
    ctl = setup.controller("sliding", backend="numpy")
    tau = ctl.command(0.0, setup.q0, setup.v0)
    diag = ctl.diagnostics()
    levels = [diag["tau_g"]] + [diag[f"tau_level_{i + 1}"] for i in range(ctl.r)]
    B = plant.terms(setup.q0, setup.v0).B
    small = [0.01 * x for x in levels]
    cases = {"active": (tau, levels), "feasible": (sum(small), small)}
    out: dict = {}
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
            slow = backend == "numpy" and case == "active"  # HiGHS: milliseconds per call
            times = time_calls(fns, max(20, n // 50), 5) if slow else time_calls(fns, n, warmup)
            med = {k: stats(v)["median"] for k, v in times.items()}
            out[f"{backend}/{case}"] = {
                **{f"{k}_us": round(v, 2) for k, v in med.items()},
                "added_us": round(med["priority"] - med["scale"], 2),
                "added_no_null_us": round(med["priority_no_null"] - med["scale"], 2),
                "ratio": round(med["priority"] / med["scale"], 3),
            }
    return out


def _controller_step(setup, n: int, warmup: int, law: str) -> dict:
    """The controller step with allocation, composition and (where this code has it) fused."""
    import controllers

    Actuation: Any = None
    # an older tree has no fused path (checked by file: an editable install of this tree would
    # otherwise lend it its own module)
    if (Path(controllers.__file__ or "").parent / "actuation.py").is_file():
        from controllers.actuation import FAST_FLAGS, Actuation
    plant = setup.plant
    ctl = setup.controller(law)
    states = _states(plant.model, setup.q0, 64, 0, setup.scenario.simulation.duration)
    Bs = [plant.terms(q, v).B for _, q, v in states]
    out: dict = {}
    for case, factor in (("active", 1.0), ("feasible", 1e3)):
        allocs = {
            m: Allocator(plant.actuator_limits * factor, saturation=m)
            for m in ("scale", "priority")
        }
        probe = allocs["scale"]
        keep = [
            (t, q, v, B)
            for (t, q, v), B in zip(states, Bs, strict=True)
            if probe.allocate(B, ctl.command(t, q, v)).any_saturated == (case == "active")
        ]
        k = len(keep)
        fns = {}
        for mode, alloc in allocs.items():

            def composition(i, alloc=alloc, mode=mode, keep=keep, k=k):
                t, q, v, B = keep[i % k]
                tau = ctl.command(t, q, v)
                if mode == "scale":
                    return alloc.allocate(B, tau)
                d = ctl.diagnostics()
                levels = [d["tau_g"]] + [d[f"tau_level_{j + 1}"] for j in range(ctl.r)]
                return alloc.allocate(B, tau, levels=levels)

            fns[f"composition/{mode}"] = composition
            if Actuation is not None:
                act = Actuation(ctl, alloc.replace(), optimisation=FAST_FLAGS)
                fns[f"fused/{mode}"] = lambda i, a=act, s=keep, k=k: a.command(*s[i % k])
        med = {name: stats(x)["median"] for name, x in time_calls(fns, n, warmup).items()}
        row: dict = {"states": k}
        for path in ("composition", "fused"):
            if f"{path}/scale" in med:
                row[f"{path}_scale_us"] = round(med[f"{path}/scale"], 2)
                row[f"{path}_priority_us"] = round(med[f"{path}/priority"], 2)
                row[f"{path}_added_us"] = round(med[f"{path}/priority"] - med[f"{path}/scale"], 2)
                row[f"{path}_ratio"] = round(med[f"{path}/priority"] / med[f"{path}/scale"], 3)
        out[f"step/{law}/{case}"] = row
    return out


def measure(
    n: int = 3000, warmup: int = 300, laws: tuple[str, ...] = LAWS, step_only: bool = False
) -> dict:
    root = check_root()
    setup = build_setup(load_scenario())
    out: dict = {"load_average": os.getloadavg()[0], "machine": platform.machine(), "root": root}
    if not step_only:
        out.update(_allocation_alone(setup, n, warmup))
    for law in laws:
        out.update(_controller_step(setup, n, warmup, law))
    out["load_average_end"] = os.getloadavg()[0]
    return out


def _print(res: dict, label: str = "") -> None:
    print(f"{label}load average {res['load_average']:.2f}")
    print(
        f"{'allocation alone':20} {'scale':>8} {'priority':>9} {'no null':>8} {'added':>7} "
        f"{'ratio':>6}  us"
    )
    for key, row in res.items():
        if isinstance(row, dict) and "scale_us" in row:
            print(
                f"{key:20} {row['scale_us']:8.1f} {row['priority_us']:9.1f} "
                f"{row['priority_no_null_us']:8.1f} {row['added_us']:7.1f} {row['ratio']:6.2f}"
            )
    print(
        f"{'controller step':28} {'path':>12} {'scale':>8} {'priority':>9} {'added':>7} "
        f"{'ratio':>6}  us"
    )
    for key, row in res.items():
        if isinstance(row, dict) and key.startswith("step/"):
            for path in ("composition", "fused"):
                if f"{path}_scale_us" in row:
                    print(
                        f"{key:20} {path:>12} {row[f'{path}_scale_us']:8.1f} "
                        f"{row[f'{path}_priority_us']:9.1f} {row[f'{path}_added_us']:7.1f} "
                        f"{row[f'{path}_ratio']:6.2f}   ({row['states']} states)"
                    )


def _before_after(base: Path, rounds: int, n: int, extra: list[str]) -> dict:
    """Alternate processes on ``base``'s code and on this tree's (module doc)."""
    runs = alternate(Path(__file__).resolve(), base, rounds, ["--n", str(n), *extra])
    summary: dict = {"rounds": rounds, "runs": runs, "median": {}}
    for label, rs in runs.items():
        keys = {  # the numeric fields (a run's meta holds text)
            (k, f)
            for r in rs
            for k, row in r.items()
            if isinstance(row, dict)
            for f, x in row.items()
            if isinstance(x, (int, float)) and not isinstance(x, bool)
        }
        summary["median"][label] = {
            f"{k}:{f}": float(np.median([r[k][f] for r in rs if f in r.get(k, {})]))
            for k, f in sorted(keys)
        }
    base_med, this_med = summary["median"]["base"], summary["median"]["this"]
    summary["this_over_base"] = {  # the ratio of the medians, per timing both trees have
        key: round(this_med[key] / value, 3)
        for key, value in base_med.items()
        if key in this_med and key.endswith("_us") and value > 0
    }
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=3000, help="timed calls per function")
    parser.add_argument("--json", type=Path, help="also write the numbers to this file")
    parser.add_argument("--base", type=Path, help="an export of an older commit (before/after)")
    parser.add_argument("--rounds", type=int, default=2, help="--base: alternating rounds")
    parser.add_argument("--laws", nargs="+", default=list(LAWS), choices=LAWS)
    parser.add_argument("--step-only", action="store_true", help="the controller step alone")
    args = parser.parse_args()
    extra = ["--laws", *args.laws] + (["--step-only"] if args.step_only else [])
    if args.base is not None:
        res = _before_after(args.base, args.rounds, args.n, extra)
        for label in ("base", "this"):
            print(f"--- {label} (median of {args.rounds} rounds)")
            for key, value in res["median"][label].items():
                print(f"  {key:45} {value:9.2f}")
        print("--- this / base (ratio of the medians)")
        for key, value in res["this_over_base"].items():
            print(f"  {key:45} {value:9.3f}")
    else:
        res = measure(args.n, laws=tuple(args.laws), step_only=args.step_only)
        _print(res)
    if args.json:
        write_json(args.json, res)


if __name__ == "__main__":
    main()
