"""Sweep throughput: wall and CPU time per (sample, law) of the paper scenario, for samples that
differ in the initial offset only ("grid") and for samples that draw the model's numbers at
random ("model"), side by side: ``python benchmarks/sweep_rate.py [--duration 60] [--samples 3]
[--optimisation fast|default] [--log-period S] [--json FILE]``.

Runs what one Dask worker runs for each (sample, law) of a sweep (:func:`eelume.study.sweep.
run_sample`, in this process, single-threaded): build (or reuse) the plant, the controller and
the closed loop, simulate, compute the metrics, make the row. The kinds alternate sample by
sample, so a drift of the machine's load affects both alike. Since every number is an input of
the compiled code (:mod:`eelume.parameters`), a "model" sample (new controller-model inertia,
added-mass and damping errors, plant drag, current speed and heading, thrust limit) reuses the
code of the first sample of its law exactly as a "grid" sample does: the two medians should
agree. The first sample of each law in this process loads its libraries: found through the
structure index (:mod:`eelume.library_index`) without a trace where a process built them
before, traced (and on an empty cache compiled) otherwise; it is reported apart (its largest:
``first_max_s``). CPU time (``time.process_time``) is the steadier figure on
a shared machine; wall time is the target's.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

from harness import run_metadata

from eelume import codegen
from eelume.study import sweep
from eelume.study.sweep_spec import OPTIMISATIONS, load_sweep_spec

HEAD = """format = "eelume-sweep/1"
name = "rate_{kind}"
laws = ["impedance", "sliding", "sliding_mode"]
samples = {samples}
seed = 11
optimisation = "{optimisation}"
[set]
"simulation.duration_s" = {duration}
"""
GRID = """[parameters."initial_state.base_position_offset_m[0]"]
distribution = "uniform"
low = 0.2
high = 0.3
"""
MODEL = """[parameters."controller_model.inertia_scale"]
distribution = "uniform"
low = 0.8
high = 1.4
[parameters."model_errors.added_mass_scale"]
distribution = "uniform"
low = 0.7
high = 1.3
[parameters."model_errors.linear_damping_scale"]
distribution = "uniform"
low = 0.7
high = 1.3
[parameters."plant.drag_scale"]
distribution = "uniform"
low = 0.5
high = 2.0
[parameters."plant.current_speed_m_s"]
distribution = "uniform"
low = 0.01
high = 0.3
[parameters."plant.current_heading_deg"]
distribution = "uniform"
low = -180.0
high = 180.0
[parameters."actuators.thrust_limit_N"]
distribution = "uniform"
low = 40.0
high = 80.0
"""


def specs(
    samples: int,
    duration: float,
    tmp: Path,
    optimisation: str = "default",
    log_period: float | None = None,
) -> dict:
    out = {}
    for kind, body in (("grid", GRID), ("model", MODEL)):
        path = tmp / f"{kind}.toml"
        head = HEAD.format(kind=kind, samples=samples, duration=duration, optimisation=optimisation)
        if log_period is not None:
            head += f'"simulation.log_period_s" = {log_period}\n'
        path.write_text(head + body)
        out[kind] = load_sweep_spec(path)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--samples", type=int, default=3, help="per law and kind (>= 2)")
    parser.add_argument(
        "--optimisation",
        choices=sorted(OPTIMISATIONS),
        default="fast",
        help="the sweep spec's optimisation key (default: fast, as eelume/sweeps/atlas.toml)",
    )
    parser.add_argument(
        "--log-period",
        type=float,
        help="the runs' logging period [s] (default: every step; the atlas logs every 0.005 s)",
    )
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        spec = specs(args.samples, args.duration, Path(tmp), args.optimisation, args.log_period)
    report: dict[str, object] = {
        "meta": run_metadata(),
        "duration_s": args.duration,
        "optimisation": args.optimisation,
        "log_period_s": args.log_period,
        "load_average_start": os.getloadavg()[0],
    }
    later: dict[str, list[float]] = {"grid": [], "model": []}
    later_cpu: dict[str, list[float]] = {"grid": [], "model": []}
    checks: list[float] = []
    firsts: list[tuple[float, float]] = []  # (wall, CPU) of each law's first samples
    for law in spec["grid"].laws:
        for i in range(args.samples):
            for kind in ("grid", "model"):
                before = codegen.COUNTERS["compiler_runs"]
                cpu = time.process_time()
                row = sweep.run_sample(spec[kind], i, law)
                cpu = time.process_time() - cpu
                assert row["status"] == "ok", row["error"]
                runs = codegen.COUNTERS["compiler_runs"] - before
                wall = float(row["wall_time_s"])
                check = float(row["theorem3_wall_time_s"])
                first = i == 0  # the trace (and a compile on an empty cache)
                if first:
                    firsts.append((wall, cpu))
                else:
                    later[kind].append(wall)
                    later_cpu[kind].append(cpu)
                    checks.append(check)
                report[f"{law}/{kind}/{i}"] = {
                    "wall_s": wall,
                    "cpu_s": cpu,
                    "theorem3_s": check,
                    "compiler_runs": runs,
                }
                print(
                    f"{law:>13} {kind:>5} sample {i}: {wall:5.2f} s wall, {cpu:5.2f} s CPU "
                    f"({check:.2f} s Theorem 3), {runs} compiler runs"
                )
    for kind, walls in later.items():
        report[f"{kind}_median_s"] = statistics.median(walls)
        report[f"{kind}_median_cpu_s"] = statistics.median(later_cpu[kind])
    report["theorem3_median_s"] = statistics.median(checks)
    report["first_max_s"] = max(w for w, _ in firsts)
    report["first_max_cpu_s"] = max(c for _, c in firsts)
    report["load_average_end"] = os.getloadavg()[0]
    report["counters"] = dict(codegen.COUNTERS)
    print(
        f"{args.duration:g} s at 1 ms, per (sample, law): grid {report['grid_median_s']:.2f} s, "
        f"random model draws {report['model_median_s']:.2f} s (CPU: grid "
        f"{report['grid_median_cpu_s']:.2f} s, model {report['model_median_cpu_s']:.2f} s), "
        "of which the Theorem 3 check "
        f"{report['theorem3_median_s']:.2f} s (medians after each law's first sample; the "
        f"first samples: at most {report['first_max_s']:.2f} s; load "
        f"{report['load_average_start']:.1f} -> {report['load_average_end']:.1f})"
    )
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
