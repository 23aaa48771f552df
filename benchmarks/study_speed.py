"""The paper study's wall time, before/after in one run:
``python benchmarks/study_speed.py [--dt DT] [--json OUT] [--base BASE [--rounds R]]``.

Measured in one process: ``eelume paper --sampled-only`` as the command runs it
(:func:`eelume.study.paper.run_paper`, the three laws of the paper scenario in worker
processes, every output written: result files, metrics, figures, report) into a temporary
directory, at the scenario's step (1 ms) or at ``--dt`` (step and control period; the 0.1 ms
study: ``--dt 1e-4``), after one untimed build of every law's compiled code
(:func:`eelume.study.runner.warm_cache`, a no-op on a warm cache). Reported: ``wall_s`` and,
where the tree records them (``metrics["phases_wall_time_s"]``), its phases.

``--base BASE``: ``--rounds`` rounds alternating a process on BASE's code (an older commit,
e.g. ``git worktree add ../base <commit>``) and one on this tree's (benchmarks/_alternate.py).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _alternate import before_after_options, check_root, run_before_after


def measure(dt: float | None) -> dict:
    from eelume.study.paper import run_paper
    from eelume.study.runner import warm_cache
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    out: dict = {"root": check_root(), "load_average": os.getloadavg()[0]}
    sc = load_scenario()
    if dt is not None:
        sc = sc.with_overrides(dt=dt, control_period=dt)
    warm_cache(build_setup(sc))
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        metrics = run_paper(sc, Path(tmp) / "paper", progress=False, continuous_study=False)
        out["wall_s"] = round(time.perf_counter() - start, 3)
    out["dt_s"] = sc.simulation.dt
    phases = metrics.get("phases_wall_time_s")
    if phases:
        out["phases_s"] = {k: round(v, 3) for k, v in phases.items() if k != "per_run"}
        out["per_run"] = phases["per_run"]
    out["load_average_end"] = os.getloadavg()[0]
    return out


def summarise(runs: dict[str, list]) -> dict:
    """The before/after wall times of ``runs`` (:func:`_alternate.run_before_after`), printed."""
    res: dict = {"rounds": len(runs["this"]), "runs": runs, "median": {}}
    for label in ("base", "this"):
        walls = [r["wall_s"] for r in runs[label]]
        res["median"][label] = float(np.median(walls))
        print(f"{label:5} wall [s]: " + " / ".join(f"{w:.1f}" for w in walls))
    print(f"after / before (medians): {res['median']['this'] / res['median']['base']:.2f}")
    return res


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dt", type=float, help="step and control period [s] (default 1 ms)")
    before_after_options(parser, rounds=3)
    args = parser.parse_args()
    extra = [] if args.dt is None else ["--dt", str(args.dt)]
    run_before_after(args, __file__, extra, lambda: measure(args.dt), summarise)


if __name__ == "__main__":
    main()
