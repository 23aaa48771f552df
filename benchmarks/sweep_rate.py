"""Sweep throughput (issue 13): samples per minute per worker for the paper scenario at 60 s,
1 ms: ``python benchmarks/sweep_rate.py [--duration 60] [--samples 2] [--json FILE]``.

Runs what one Dask worker runs for each (sample, law) of a sweep (:func:`eelume.study.sweep.
run_sample`, in this process, single-threaded) on a sweep of the paper scenario whose samples
differ in the initial base offset only (so they share one compiled plant and controller per law,
as grid samples do), and reports per law and overall:

* the wall time of the first sample (the plant and controller built, from the disk cache if
  warm, else compiled) and of the following ones (built objects shared);
* samples per minute per worker = 60 / (median wall time of the shared-build samples).

A sample whose model parameters are new also pays one compile (about 10 s per law on an idle
machine for the controller, then cached on disk for every worker).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
from pathlib import Path

from eelume.study import sweep
from eelume.study.sweep_spec import load_sweep_spec

SPEC = """format = "eelume-sweep/1"
name = "rate"
laws = ["impedance", "sliding", "sliding_mode"]
samples = {samples}
[set]
"simulation.duration_s" = {duration}
[parameters."initial_state.base_position_offset_m[0]"]
distribution = "uniform"
low = 0.2
high = 0.3
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--samples", type=int, default=2, help="per law (>= 2)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rate.toml"
        path.write_text(SPEC.format(samples=args.samples, duration=args.duration))
        spec = load_sweep_spec(path)
    report: dict[str, object] = {"duration_s": args.duration, "load_average": os.getloadavg()}
    shared_all = []
    for law in spec.laws:
        walls = []
        for i in range(spec.samples):
            row = sweep.run_sample(spec, i, law)
            assert row["status"] == "ok", row["error"]
            walls.append(row["wall_time_s"])
            print(f"{law:>13} sample {i}: {row['wall_time_s']:.1f} s", flush=True)
        shared_all += walls[1:]
        report[law] = {"first_s": walls[0], "shared_s": walls[1:]}
    rate = 60.0 / statistics.median(shared_all)
    report["samples_per_minute_per_worker"] = rate
    print(
        f"{args.duration:g} s at 1 ms: {rate:.2f} samples per minute per worker (median of "
        f"{len(shared_all)} runs with the built plant and controller shared; load average "
        f"{os.getloadavg()[0]:.1f})"
    )
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
