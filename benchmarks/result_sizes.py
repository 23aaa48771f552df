"""File sizes of the default study's results by format:
``python benchmarks/result_sizes.py [--duration 60] [--laws impedance sliding] [--json FILE]``.

Runs every law of the default scenario (1 ms RK4, sampled control) for ``--duration`` simulated
seconds (or, with ``--formats-of RUN``, takes the result files of a finished ``eelume paper``
run, nothing simulated: their arrays are at the stored precision already, so "full" is "npz"
there and "format-1" and "plain" store float32), writes each result

* the way format 1 did (``numpy.savez_compressed`` of the float64 arrays: the old writer),
* as the NPZ of format 2 with ``precision="full"`` (float64, predictive coding: "full"),
* as that NPZ with ``encoding="plain"`` (the default precision, float32 + deflate only),
* as that NPZ with its defaults (float32 where it suffices + predictive coding: "npz", what the
  studies write),
* as HDF5, ``SimulationResult.save("LAW.h5")`` (the default precision, shuffle + gzip: "h5"),
* as Zarr, ``SimulationResult.save("LAW.zarr.zip")`` (the default precision, pcodec: "zarr"),

and prints the sizes projected to the scenario's 60 s (a short run projects its start, the
transient; the chattering of the sliding-mode law grows later, so run the full 60 s for the real
numbers) and the Zarr file's size over the NPZ's. It also checks that the NPZ and the Zarr file
load back to the stored precision, and times saving and loading them.

``python benchmarks/result_sizes.py --run-dir results/paper`` instead lists the result files of
a finished ``eelume paper`` run -- the sampled study's ``LAW.npz`` and the continuous-time
study's ``LAW-continuous.npz`` (logged every 1 ms with interval envelopes; ``.zarr.zip`` and
``.h5`` converted ones too) -- with their sizes, rows and log periods, and the total against the
target.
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

VARIANTS = ("format-1", "full", "plain", "npz", "h5", "zarr")
SUFFIX = {"h5": ".h5", "zarr": ".zarr.zip"}
#: The variants loaded back and timed: what the studies write, and the standard compact one.
CHECKED = ("npz", "zarr")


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
    return result.save(path)  # "npz", "h5", "zarr": as the suffix says


def _check_round_trip(result: SimulationResult, path: Path) -> float:
    """Load ``path`` (a file of the default precision) and compare it to ``result`` at the
    stored precision; returns the load time [s]."""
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


def _result_files(run: Path) -> list[Path]:
    return sorted([*run.glob("*.h5"), *run.glob("*.npz"), *run.glob("*.zarr.zip")])


def measure(result: SimulationResult, law: str, tmp: Path) -> dict[str, float]:
    """Bytes and save times of ``result`` in every variant, load times of :data:`CHECKED`."""
    row: dict[str, float] = {"samples": float(len(result))}
    for variant in VARIANTS:
        start = time.perf_counter()
        path = _write(result, variant, tmp / f"{law}-{variant}{SUFFIX.get(variant, '.npz')}")
        row[f"{variant}_save_s"] = time.perf_counter() - start
        row[f"{variant}_bytes"] = float(path.stat().st_size)
        if variant in CHECKED:
            row[f"{variant}_load_s"] = _check_round_trip(result, path)
        path.unlink()
    return row


def run_dir_sizes(run: Path) -> dict[str, dict[str, float]]:
    """Bytes, rows and steps per row of every result file of an ``eelume paper`` run."""
    rows: dict[str, dict[str, float]] = {}
    for path in _result_files(run):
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
    parser.add_argument(
        "--formats-of", type=Path, help="measure the formats on the result files of this run"
    )
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds per law")
    parser.add_argument("--laws", nargs="*", help="laws (default: the scenario's)")
    parser.add_argument("--json", type=Path, help="also write the numbers to this file")
    args = parser.parse_args()
    if args.run_dir is not None:
        _print_run_dir(args.run_dir, args.json)
        return

    rows: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        if args.formats_of is not None:
            scale, duration = 1.0, None
            for path in _result_files(args.formats_of):
                name = path.name.split(".")[0]
                rows[name] = measure(SimulationResult.load(path), name, Path(tmp))
            print(f"result files of {args.formats_of} in every format [MB]")
        else:
            base = load_scenario()
            sc = base.with_overrides(duration=args.duration)
            setup = build_setup(sc)
            scale, duration = (
                base.simulation.duration / sc.simulation.duration,
                sc.simulation.duration,
            )
            for law in tuple(args.laws) if args.laws else sc.controller.laws:
                result, wall = run_law(setup, law, progress=False)
                rows[law] = {**measure(result, law, Path(tmp)), "simulate_s": wall}
            print(
                f"default scenario, dt = {sc.simulation.dt * 1e3:g} ms, "
                f"{sc.simulation.duration:g} s simulated per law; sizes projected to "
                f"{base.simulation.duration:g} s (x {scale:g}) [MB]"
            )
    head = f"{'result':<26}" + "".join(f"{v:>10}" for v in VARIANTS) + f"{'zarr/npz':>10}"
    head += "".join(f"{v + ' save/load s':>20}" for v in CHECKED)
    print(head)
    totals = dict.fromkeys(VARIANTS, 0.0)
    for name, row in rows.items():
        line = f"{name:<26}"
        for variant in VARIANTS:
            mb = row[f"{variant}_bytes"] * scale / 1e6
            totals[variant] += mb
            line += f"{mb:>10.2f}"
        line += f"{row['zarr_bytes'] / row['npz_bytes']:>10.2f}"
        for v in CHECKED:
            line += f"{row[f'{v}_save_s']:>14.2f}{row[f'{v}_load_s']:>6.2f}"
        print(line)
    line = f"{'total':<26}" + "".join(f"{totals[v]:>10.2f}" for v in VARIANTS)
    print(line + f"{totals['zarr'] / totals['npz']:>10.2f}")
    for v in CHECKED:
        verdict = "meets" if totals[v] <= TARGET_MB else "MISSES"
        print(f"{v} files together: {totals[v]:.1f} MB ({verdict} the {TARGET_MB:g} MB target)")
    if args.json:
        out = {
            "duration_s": duration,
            "projected_scale": scale,
            "results": rows,
            "projected_total_MB": totals,
        }
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
