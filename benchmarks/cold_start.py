"""`eelume paper` on an empty compile cache, before/after in one run:
``python benchmarks/cold_start.py [--json OUT] [--base BASE [--rounds R]] [--sampled-only]``.

One measurement is README's main job as a new user runs it after ``pip install .``: a fresh
process runs ``eelume paper --out <tmp>`` (the paper's study, 60 s at 1 ms, sampled and in
continuous time, figures and report) with ``$EELUME_TPIC_CACHE`` set to an empty directory, so
every library is traced and compiled; its wall time, CPU time (the process and its children:
the worker processes and the compilers), the number of compiler runs' libraries left in the
cache, and the study's own phases (``metrics.json``: runs, load, metrics, figures; per run
build, simulate, save). ``pip install .`` is not part of it (network and pip cache dependent;
docs/performance.md states it apart).

``--base BASE``: ``--rounds`` rounds alternating a process on BASE's code (an older commit,
``git worktree add ../base <commit>``) and one on this tree's (benchmarks/_alternate.py).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _alternate import before_after_options, check_root, run_before_after


def measure(sampled_only: bool) -> dict:
    """One cold `eelume paper` (module doc) in a child process on this process's tree."""
    root = check_root()
    with tempfile.TemporaryDirectory() as tmp:
        cache, out = Path(tmp) / "cache", Path(tmp) / "paper"
        env = dict(os.environ, EELUME_TPIC_CACHE=str(cache), PYTHONPATH=root)
        cmd = [sys.executable, "-c", "from eelume.cli import main; main()", "paper"]
        cmd += ["--out", str(out), *(["--sampled-only"] if sampled_only else [])]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        phases = json.loads((out / "metrics.json").read_text())["phases_wall_time_s"]
        libraries = len(list(cache.glob("*.so")))
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    commit = subprocess.run(
        ["git", "-C", root, "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    return {
        "commit": commit,
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        "libraries": libraries,
        "phases_s": phases,
        "load_average": os.getloadavg(),
    }


def summarise(runs: dict[str, list]) -> dict:
    """The before/after table of ``runs`` (:func:`_alternate.run_before_after`), printed."""
    print(f"{'cold eelume paper':20} {'before (rounds)':>30} {'after (rounds)':>30}")
    for key in ("wall_s", "cpu_s", "libraries"):
        cols = [" / ".join(f"{r[key]:.1f}" for r in runs[label]) for label in ("base", "this")]
        print(f"{key:20} {cols[0]:>30} {cols[1]:>30}")
    return {"rounds": len(runs["this"]), "runs": runs}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    before_after_options(parser, rounds=1)
    parser.add_argument("--sampled-only", action="store_true", help="skip the continuous study")
    args = parser.parse_args()
    extra = ["--sampled-only"] if args.sampled_only else []
    run_before_after(args, __file__, extra, lambda: measure(args.sampled_only), summarise)


if __name__ == "__main__":
    main()
