"""Before/after in one run: alternate processes on an older tree's code and on this tree's.

``alternate(script, base, rounds, args)`` runs ``python script --json OUT *args`` ``rounds``
times for each tree, alternating (base, this, base, this, ...), each with ``PYTHONPATH`` set to
its tree and ``BENCH_ROOT`` naming it; the script calls :func:`check_root` so that a process
that imports the other tree's package fails instead of mixing them. ``base`` is a plain copy of
an older commit (``git archive <commit> | tar -x -C BASE`` or ``git worktree add BASE
<commit>``). Returns ``{"base": [run, ...], "this": [run, ...]}`` (the scripts' JSON outputs).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

THIS_TREE = Path(__file__).resolve().parent.parent


def check_root() -> str:
    """The tree this process runs on; SystemExit if it is not ``$BENCH_ROOT`` (when set)."""
    import controllers
    import eelume

    files = [Path(m.__file__ or "").resolve() for m in (eelume, controllers)]
    want = os.environ.get("BENCH_ROOT")
    if want and not all(f.is_relative_to(Path(want).resolve()) for f in files):
        raise SystemExit(f"mixed trees: {files} not all under {want}")
    return str(files[0].parent.parent)


def alternate(script: Path, base: Path, rounds: int, args: list[str]) -> dict[str, list]:
    """The module doc's alternation; one BLAS thread in every process."""
    runs: dict[str, list] = {"base": [], "this": []}
    env_blas = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            for label in ("base", "this"):
                out = Path(tmp) / f"{label}{r}.json"
                root = Path(base).resolve() if label == "base" else THIS_TREE
                env = dict(os.environ, **env_blas, PYTHONPATH=str(root), BENCH_ROOT=str(root))
                cmd = [sys.executable, str(script), "--json", str(out), *args]
                subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, cwd=tmp)
                runs[label].append(json.loads(out.read_text()))
    return runs


def write_json(path: Path, res: dict) -> None:
    """``res`` as indented JSON at ``path``, atomically (a temporary name, then renamed), with
    the run's ``meta`` (:func:`harness.run_metadata`) unless it has one."""
    from harness import run_metadata

    res = res if "meta" in res else {"meta": run_metadata(), **res}
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(res, indent=1) + "\n")
    os.replace(tmp, path)


def before_after_options(parser: argparse.ArgumentParser, rounds: int) -> None:
    """The options of a benchmark that runs here or before/after: ``--json OUT``, ``--base BASE``
    and ``--rounds R`` (default ``rounds``)."""
    parser.add_argument("--json", type=Path, help="also write the numbers to this file")
    parser.add_argument("--base", type=Path, help="a tree of an older commit (before/after)")
    parser.add_argument("--rounds", type=int, default=rounds, help="--base: alternating rounds")


def run_before_after(
    args: argparse.Namespace,
    script: str,
    extra: list[str],
    measure: Callable[[], dict],
    summarise: Callable[[dict[str, list]], dict],
) -> None:
    """What such a benchmark does (:func:`before_after_options`): with ``--base``, ``--rounds``
    rounds of ``script`` with ``extra`` alternating BASE's tree and this one (:func:`alternate`),
    then ``summarise(runs)`` prints the comparison and returns the run file's contents; without,
    ``measure()`` here, printed. Either is written to ``--json``."""
    if args.base is not None:
        res = summarise(alternate(Path(script).resolve(), args.base, args.rounds, extra))
    else:
        res = measure()
        print(json.dumps(res, indent=1))
    if args.json:
        write_json(args.json, res)
