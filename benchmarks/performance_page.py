"""Write docs/performance.md from the newest recorded benchmark runs in benchmarks/runs/.

``python benchmarks/performance_page.py [--runs DIR] [--out FILE] [--check]``

Every number of the page is read from a run file (JSON, as the benchmark scripts write it with
``--json``); for each kind of benchmark the page takes the newest file of that kind (by the date
in its ``meta``) and prints one number per row with the file it comes from, the commit measured
(or, for a file whose run did not record it, the commit that recorded the file), the machine, the
date (UTC) and the load average at the start. Nothing is measured here and nothing is typed in:
re-run a benchmark with ``--json benchmarks/runs/NAME.json``, then this script.

``--check`` compares instead of writing: exit 1 if ``--out`` differs from what the runs give.
The output is a function of the run files only (no clock, no git), so regenerating it on any
machine gives the committed file byte for byte (tests/test_performance_page.py).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RUNS = ROOT / "benchmarks" / "runs"
PAGE = ROOT / "docs" / "performance.md"
LAWS = {
    "impedance": "impedance (26)",
    "sliding": "sliding (28)",
    "sliding_mode": "sliding mode (33)",
}

Row = tuple[str, float, str]  # what, value, unit


@dataclass(frozen=True)
class Kind:
    """One kind of benchmark run: how to recognise its files, what the page prints of one."""

    title: str
    command: str
    about: str
    matches: Callable[[dict], bool]
    rows: Callable[[dict], Iterator[Row]]


def _fmt(x: float) -> str:
    """Three significant digits at most, no exponent (37.6, 837, 0.62, 1725); a count (an
    int) as it is."""
    if isinstance(x, int):
        return str(x)
    ax = abs(x)
    if ax >= 100:
        return f"{x:.0f}"
    if ax >= 10:
        return f"{x:.1f}"
    if ax >= 1:
        return f"{x:.2f}"
    return f"{x:.2g}" if ax >= 0.01 else f"{x:.3f}"


# ----------------------------------------------------------------------------- the kinds
def _bench_rows(d: dict) -> Iterator[Row]:
    for law, name in LAWS.items():
        yield f"controller step, compiled, {name}", d["controller_step_us"][law]["median"], "us"
    for law, name in LAWS.items():
        yield f"controller step, NumPy oracle, {name}", d["reference_step_us"][law]["median"], "us"
    for law, name in LAWS.items():
        if "actuation_step_us" in d:
            us = d["actuation_step_us"][law]["median"]
            yield f"controller step + allocation + saturation, one call, {name}", us, "us"
            phases = d["phases_us"]["actuation"][law]
            yield f"... of which the compiled call, {name}", phases["compiled_call"], "us"
            yield f"... of which Python, {name}", phases["glue"], "us"
    for law, name in LAWS.items():
        if "priority_added_us" in d:
            added = d["priority_added_us"][law]
            what = 'what saturation = "priority" adds'
            yield f"{what} to a saturated step, {name}", added["active"]["added_us"], "us"
            yield f"{what} to a feasible step, {name}", added["feasible"]["added_us"], "us"
    yield "plant RKMK4 step, compiled, full hydrodynamics", d["plant_step_us"]["median"], "us"
    yield "plant RKMK4 step, NumPy oracle", d["reference_plant_step_us"]["median"], "us"
    for law, name in LAWS.items():
        if "closed_loop_step_us" in d:
            loop = d["closed_loop_step_us"][law]
            yield f"one closed-loop step, fused loop, {name}", loop["fused"]["median"], "us"
            yield f"one closed-loop step, stepwise loop, {name}", loop["stepwise"]["median"], "us"
    panda = d["panda"]
    yield (
        f"Panda ({panda['dof']} DoF) controller step, compiled, {panda['law']}",
        panda["fast"]["median"],
        "us",
    )
    yield f"Panda controller step, NumPy oracle, {panda['law']}", panda["reference"]["median"], "us"
    study = d.get("study")
    if study:
        what = (
            f"the study, 3 laws x {study['duration_s']:g} s at {study['dt_s'] * 1e3:g} ms, "
            "every output written"
        )
        yield what, study["wall_s"], "s wall"


def _long_snake_rows(d: dict) -> Iterator[Row]:
    rows = sorted(d["rows"], key=lambda r: r["n_joints"])
    for r in rows:
        n = r["n_joints"]
        us = r["us"]
        yield (
            f"controller step, compiled structured, n = {n} joints",
            us["compiled_structured"]["median"],
            "us",
        )
        yield (
            f"controller step, NumPy literal chain, n = {n} joints",
            us["reference"]["median"],
            "us",
        )
    last = rows[-1]
    yield f"speed-up of the compiled structured step at n = {last['n_joints']}", last["ratio"], "x"
    slope = d["slopes"]["compiled_structured_median"]["vs_n_joints"]
    yield "fitted slope of the compiled structured step against n (log-log)", slope, ""
    slope = d["slopes"]["reference_median"]["vs_n_joints"]
    yield "fitted slope of the NumPy literal chain against n (log-log)", slope, ""


def _peer_rows(d: dict) -> Iterator[Row]:
    for name, subject in d["subjects"].items():
        what = subject.get("info", {}).get("what") or name
        yield f"{what} (`{name}`)", subject["us"]["median"], "us"


def _sweep_rows(d: dict) -> Iterator[Row]:
    duration = d["duration_s"]
    what = f"one (sample, law) of a sweep, {duration:g} s at 1 ms, everything included"
    if "optimisation" in d:  # the spec's optimisation key and the logging period
        logged = d.get("log_period_s")
        log = "every step" if logged is None else f"every {logged * 1e3:g} ms"
        what += f' (optimisation "{d["optimisation"]}", logged {log})'
    for kind, label in (("grid", "samples of a grid"), ("model", "random model draws")):
        yield f"{what}: {label}", d[f"{kind}_median_s"], "s wall"
        if f"{kind}_median_cpu_s" in d:
            yield f"{what}: {label}", d[f"{kind}_median_cpu_s"], "s CPU"
    firsts = [v["wall_s"] for k, v in d.items() if k.endswith("/0") and isinstance(v, dict)]
    if firsts:  # the first sample of each law and kind in the process, the largest
        yield f"{what}: a law's first sample in a process (largest)", max(firsts), "s wall"


def _study_speed_rows(d: dict) -> Iterator[Row]:
    dt = d["runs"]["this"][0]["dt_s"]
    what = f"`eelume paper --sampled-only` in process (run_paper), 3 laws x 60 s at {dt * 1e3:g} ms"
    yield what, d["median"]["this"], "s wall"


def _cold_start_rows(d: dict) -> Iterator[Row]:
    what = "`eelume paper` on an empty compile cache (sampled and continuous, 3 laws x 60 s)"
    runs = d["runs"] if "runs" in d else {"this": [d]}
    for label in ("base", "this"):
        for run in runs.get(label, []):
            tree = f" ({label}: {run['commit']})" if "commit" in run and "base" in runs else ""
            yield f"{what}{tree}", run["wall_s"], "s wall"
            yield f"{what}{tree}", run["cpu_s"], "s CPU (with its workers and compilers)"
            yield f"{what}{tree}: libraries compiled", int(run["libraries"]), ""


def _priority_rows(d: dict) -> Iterator[Row]:
    this = d["median"]["this"]
    for law in ("sliding", "sliding_mode"):
        for case in ("active", "feasible"):
            added = this[f"step/{law}/{case}:fused_added_us"]
            state = "saturated" if case == "active" else "feasible"
            yield f'what saturation = "priority" adds to the fused {law} step, {state}', added, "us"
    yield (
        "the compiled priority allocation alone, saturated",
        this["compiled/active:priority_us"],
        "us",
    )


def _is_cold_start(d: dict) -> bool:
    runs = d.get("runs")
    first = runs.get("this", [{}])[0] if isinstance(runs, dict) else d
    return isinstance(first, dict) and {"wall_s", "libraries", "phases_s"} <= first.keys()


def _is_study_speed(dt: float) -> Callable[[dict], bool]:
    def matches(d: dict) -> bool:
        runs = d.get("runs")
        if not (isinstance(runs, dict) and runs.get("this") and "median" in d):
            return False
        first = runs["this"][0]
        return "wall_s" in first and abs(first.get("dt_s", 0.0) - dt) < 1e-12

    return matches


KINDS = (
    Kind(
        "The controller, the plant and the study (`eelume bench`)",
        "eelume bench [--quick] --json benchmarks/runs/NAME.json",
        "Medians of the timed steps on the study's Eelume stack (one BLAS thread). The compiled "
        "rows are the fast paths; the NumPy oracle is the readable implementation the tests "
        "compare them with (tau to 1e-8, plant terms to 1e-10).",
        lambda d: "controller_step_us" in d and "panda" in d,
        _bench_rows,
    ),
    Kind(
        "Long snakes (`benchmarks/long_snakes.py`)",
        "python benchmarks/long_snakes.py --json benchmarks/runs/NAME.json",
        "The controller step on snakes of n joints (nv = n + 6), the compiled structured "
        'projectors (`backend="compiled", projectors="structured"`) against the literal chain '
        "on the NumPy backend; tau equal to ~1e-11.",
        lambda d: "rows" in d and "slopes" in d and "compiled_structured_median" in d["slopes"],
        _long_snake_rows,
    ),
    Kind(
        "Peers (`benchmarks/peers/`)",
        "bash benchmarks/peers/setup_venvs.sh && python benchmarks/peers/coordinator.py --json "
        "benchmarks/runs/NAME.json",
        "One interleaved run across virtual environments on the Eelume: this project's "
        "controller step, PlaCo's `DynamicsSolver` step (one weighted QP on the rigid-body "
        "dynamics, no hydrodynamics, no allocation) and the Pinocchio floor (M, C, J, Jdot).",
        lambda d: "subjects" in d and "ratios" in d,
        _peer_rows,
    ),
    Kind(
        "Sweeps (`benchmarks/sweep_rate.py`)",
        "python benchmarks/sweep_rate.py --json benchmarks/runs/NAME.json",
        "Per (sample, law), medians after each law's first sample, and the largest first "
        "sample (which loads the libraries: through the structure index without a trace, "
        "and on an empty cache traces and compiles).",
        lambda d: "grid_median_s" in d,
        _sweep_rows,
    ),
    Kind(
        "Cold start (`benchmarks/cold_start.py`)",
        "python benchmarks/cold_start.py --base BASE --json benchmarks/runs/NAME.json",
        "README's main job in a fresh process with an empty compile cache (every library traced "
        "and compiled), without `pip install .`; with `--base`, alternating with an older tree.",
        _is_cold_start,
        _cold_start_rows,
    ),
    Kind(
        "Priority saturation (`benchmarks/priority_saturation.py`)",
        "python benchmarks/priority_saturation.py --base BASE --json benchmarks/runs/NAME.json",
        'The exact lexicographic priority saturation against "scale" on the study\'s states '
        "(saturated: the start; feasible: a state inside every limit), alternating processes "
        "with a base tree; medians of the rounds.",
        lambda d: (
            "this_over_base" in d and "step/sliding/active:fused_added_us" in d["this_over_base"]
        ),
        _priority_rows,
    ),
    Kind(
        "The study's wall time (`benchmarks/study_speed.py`)",
        "python benchmarks/study_speed.py --json benchmarks/runs/NAME.json",
        "Warm compile cache; the three laws in worker processes, every output written.",
        _is_study_speed(1e-3),
        _study_speed_rows,
    ),
    Kind(
        "The study at 0.1 ms (`benchmarks/study_speed.py --dt 1e-4`)",
        "python benchmarks/study_speed.py --dt 1e-4 --json benchmarks/runs/NAME.json",
        "The step and the control period at 0.1 ms (the committed `docs/results/fine/`).",
        _is_study_speed(1e-4),
        _study_speed_rows,
    ),
)


# ----------------------------------------------------------------------------- the page
def _date(meta: dict) -> str:
    """The run's date as ``YYYY-MM-DD HH:MM`` (UTC); meta keys of the scripts' versions."""
    raw = meta.get("date") or meta.get("date_utc") or meta.get("started") or ""
    return str(raw).removesuffix(" UTC")[:16]


def _machine(meta: dict) -> str:
    machine = meta.get("machine")
    cpus = meta.get("cpus")
    if machine and cpus:
        return f"{machine}, {cpus} CPUs"
    return str(machine or (f"{cpus} CPUs" if cpus else "not recorded"))


def _commit(meta: dict) -> str:
    if meta.get("commit"):
        return f"`{meta['commit']}`"
    if meta.get("recorded_in"):
        return f"recorded in `{meta['recorded_in']}`"
    return "not recorded"


def _load(meta: dict, data: dict) -> str:
    load = meta.get("load_average_start", data.get("load_average_start"))
    if isinstance(load, list):
        load = load[0]
    return _fmt(float(load)) if isinstance(load, (int, float)) else "not recorded"


def newest_runs(runs: Path) -> list[tuple[Kind, Path, dict]]:
    """For each kind, its newest run file (by meta date, then name) and its contents."""
    found: dict[str, list[tuple[str, str, Path, dict]]] = {}
    for path in sorted(runs.glob("*.json")):
        data = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(data, dict) or not isinstance(data.get("meta"), dict):
            continue  # a run that does not say when it was measured is not shown
        for kind in KINDS:
            if kind.matches(data):
                found.setdefault(kind.title, []).append(
                    (_date(data["meta"]), path.name, path, data)
                )
    chosen = []
    for kind in KINDS:
        if kind.title in found:
            _, _, path, data = max(found[kind.title], key=lambda t: (t[0], t[1]))
            chosen.append((kind, path, data))
    return chosen


def render(runs: Path = RUNS) -> str:
    """The page's Markdown, from the run files in ``runs``."""
    out = [
        "# Performance",
        "",
        "<!-- Generated by benchmarks/performance_page.py from benchmarks/runs/; do not edit. -->",
        "",
        "Every number here is read from the newest recorded run of its benchmark, one number "
        "per row with the commit measured, the machine, the date (UTC) and the load average "
        "at the start. Regenerate with `python benchmarks/performance_page.py` after recording "
        "a run; how each benchmark measures: [benchmarks/README.md](../benchmarks/README.md).",
        "",
    ]
    for kind, path, data in newest_runs(runs):
        meta = data["meta"]
        source = f"`benchmarks/runs/{path.name}`"
        out += [f"## {kind.title}", "", kind.about, "", f"Re-measure: `{kind.command}`.", ""]
        if meta.get("quick"):
            out += [
                f"A quick run (`--quick`: {meta.get('timed_steps')} timed steps per number, "
                f"after {meta.get('warmup')} untimed).",
                "",
            ]
        out += [
            "| what | value | unit | run file | commit | machine | date (UTC) | load |",
            "|---|---:|---|---|---|---|---|---:|",
        ]
        cells = " | ".join((source, _commit(meta), _machine(meta), _date(meta), _load(meta, data)))
        for what, value, unit in kind.rows(data):
            out.append(f"| {what} | {_fmt(float(value))} | {unit} | {cells} |")
        out.append("")
    return "\n".join(out)


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    """The command line of the module doc; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=RUNS, help="the run files (benchmarks/runs)")
    parser.add_argument("--out", type=Path, default=PAGE, help="the page (docs/performance.md)")
    parser.add_argument("--check", action="store_true", help="compare, do not write")
    args = parser.parse_args(argv)
    text = render(args.runs)
    if args.check:
        same = args.out.is_file() and args.out.read_text(encoding="utf-8") == text
        print(f"{args.out}: {'up to date' if same else 'differs from the runs: regenerate'}")
        return 0 if same else 1
    _write(args.out, text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
