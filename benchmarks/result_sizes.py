"""File sizes of the default study's results:
``python benchmarks/result_sizes.py [--duration 60] [--laws impedance sliding] [--json FILE]``.

Runs every law of the default scenario (1 ms RK4, sampled control) for ``--duration`` simulated
seconds, writes each result

* the way format 1 did (``numpy.savez_compressed`` of the float64 arrays: the old writer),
* as the NPZ of format 2 with ``precision="full"`` (float64, predictive coding: "full"),
* as that NPZ with ``encoding="plain"`` (the default precision, float32 + deflate only),
* as that NPZ with its defaults (float32 where it suffices + predictive coding: "npz"),
* as what the studies write, ``SimulationResult.save("LAW.h5")`` (HDF5, the default precision,
  shuffle + gzip: "default"),

and prints bytes per simulated second and the size projected to the scenario's 60 s (a short
run projects its start, the transient; the chattering of the sliding-mode law grows later, so
run the full 60 s for the real numbers). It also checks that the default file loads back to the
stored precision, and times saving and loading.

``python benchmarks/result_sizes.py --run-dir results/paper`` instead lists the result files of
a finished ``eelume paper`` run -- the sampled study's ``LAW.h5`` and the continuous-time
study's ``LAW-continuous.h5`` (logged every 1 ms with interval envelopes; ``.npz`` of earlier
runs too) -- with their sizes, rows and log periods, and the total against the target.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from eelume.sim.result import SimulationResult
from eelume.study.runner import run_law
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup

TARGET_MB = 40.0
"""The target: the default study's three files together at most this size [MB] for 60 s."""

VARIANTS = ("format-1", "full", "plain", "npz", "default")
SUFFIX = {"default": ".h5"}


def _old_writer(result: SimulationResult, path: Path) -> Path:
    """What format 1 wrote: every array as logged (float64), compressed, metadata JSON."""
    arrays = dict(result.arrays())
    arrays["metadata"] = np.array(json.dumps({"format": "eelume-result/1", **result.metadata}))
    with path.open("wb") as fh:
        np.savez_compressed(fh, **arrays)
    return path


def _write(result: SimulationResult, variant: str, path: Path) -> Path:
    if variant == "format-1":
        return _old_writer(result, path)
    if variant == "full":
        return result.save(path, precision="full")
    if variant == "plain":
        return result.save(path, encoding="plain")
    return result.save(path)  # "npz" or "default": as the suffix says


def _check_round_trip(result: SimulationResult, path: Path) -> float:
    """Load ``path`` (the default file) and compare it to ``result`` at the stored precision;
    returns the load time [s]."""
    start = time.perf_counter()
    back = SimulationResult.load(path)
    wall = time.perf_counter() - start
    for name, logged in result.arrays().items():
        with np.errstate(over="ignore"):
            stored = logged.astype(SimulationResult.stored_dtype(name, logged))
        got = back.arrays()[name]
        if got.dtype != stored.dtype or not np.array_equal(got, stored, equal_nan=True):
            raise AssertionError(f"{path}: {name} does not load back to its stored precision")
    return wall


def run_dir_sizes(run: Path) -> dict[str, dict[str, float]]:
    """Bytes, rows and steps per row of every result file of an ``eelume paper`` run."""
    rows: dict[str, dict[str, float]] = {}
    for path in sorted([*run.glob("*.h5"), *run.glob("*.npz")]):
        result = SimulationResult.load(path)
        rows[path.name] = {
            "bytes": float(path.stat().st_size),
            "rows": float(len(result)),
            "log_every": float(result.metadata.get("log_every", 1)),
            "dt_s": float(result.metadata["dt"]),
        }
    return rows


def _print_run_dir(run: Path, json_out: Path | None) -> None:
    rows = run_dir_sizes(run)
    print(f"result files of {run}")
    print(f"{'file':<30}{'MB':>8}{'rows':>9}{'step ms':>9}{'logged every':>14}")
    for name, row in rows.items():
        print(
            f"{name:<30}{row['bytes'] / 1e6:>8.2f}{row['rows']:>9.0f}{row['dt_s'] * 1e3:>9.3g}"
            f"{row['log_every']:>11.0f} st"
        )
    groups = {
        "sampled": [r for n, r in rows.items() if "-continuous." not in n],
        "continuous": [r for n, r in rows.items() if "-continuous." in n],
    }
    totals = {k: sum(r["bytes"] for r in v) / 1e6 for k, v in groups.items()}
    for k, mb in totals.items():
        print(f"{k} study: {mb:.1f} MB")
    verdict = "meets" if sum(totals.values()) <= TARGET_MB else "MISSES"
    print(f"together: {sum(totals.values()):.1f} MB, {verdict} the {TARGET_MB:g} MB target")
    if json_out:
        json_out.write_text(json.dumps({"files": rows, "total_MB": totals}, indent=2) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run-dir", type=Path, help="list the files of an eelume paper run")
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds per law")
    parser.add_argument("--laws", nargs="*", help="laws (default: the scenario's)")
    parser.add_argument("--json", type=Path, help="also write the numbers to this file")
    args = parser.parse_args()
    if args.run_dir is not None:
        _print_run_dir(args.run_dir, args.json)
        return

    base = load_scenario()
    sc = base.with_overrides(duration=args.duration)
    laws = tuple(args.laws) if args.laws else sc.laws
    setup = build_setup(sc)
    scale = base.duration / sc.duration
    rows: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for law in laws:
            result, wall = run_law(setup, law, progress=False)
            row: dict[str, float] = {"samples": float(len(result)), "simulate_s": wall}
            for variant in VARIANTS:
                start = time.perf_counter()
                name = f"{law}-{variant}{SUFFIX.get(variant, '.npz')}"
                path = _write(result, variant, Path(tmp) / name)
                row[f"{variant}_save_s"] = time.perf_counter() - start
                row[f"{variant}_bytes"] = float(path.stat().st_size)
            row["default_load_s"] = _check_round_trip(result, Path(tmp) / f"{law}-default.h5")
            rows[law] = row

    print(
        f"default scenario, dt = {sc.dt * 1e3:g} ms, {sc.duration:g} s simulated per law; "
        f"sizes projected to {base.duration:g} s (x {scale:g}) [MB]"
    )
    head = f"{'law':<14}" + "".join(f"{v:>12}" for v in VARIANTS) + f"{'kB/sim s':>11}"
    head += f"{'save s':>8}{'load s':>8}"
    print(head)
    totals = dict.fromkeys(VARIANTS, 0.0)
    for law, row in rows.items():
        line = f"{law:<14}"
        for variant in VARIANTS:
            mb = row[f"{variant}_bytes"] * scale / 1e6
            totals[variant] += mb
            line += f"{mb:>12.2f}"
        line += f"{row['default_bytes'] / sc.duration / 1e3:>11.1f}"
        line += f"{row['default_save_s']:>8.2f}{row['default_load_s']:>8.2f}"
        print(line)
    print(f"{'total':<14}" + "".join(f"{totals[v]:>12.2f}" for v in VARIANTS))
    verdict = "meets" if totals["default"] <= TARGET_MB else "MISSES"
    total = totals["default"]
    print(f"default files together: {total:.1f} MB, {verdict} the {TARGET_MB:g} MB target")
    if args.json:
        out = {
            "duration_s": sc.duration,
            "dt_s": sc.dt,
            "projected_to_s": base.duration,
            "laws": rows,
            "projected_total_MB": totals,
        }
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
