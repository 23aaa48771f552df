"""Before/after in ONE run: us per closed-loop step of the study's simulator, step by step vs
fused (eelume.sim._fused), with the old default build (-O1), the new one (-O1 -march=native) and
-O2 -march=native; runs interleaved so that every configuration sees the same machine load.

    python benchmarks/fused_loop.py [--law sliding_mode] [--duration 2] [--repeats 3] [--no-o2]

Each configuration gets its own plant object (so its own compiled plant step) and controller,
built with ``EELUME_TPIC_CFLAGS`` set to its flags; -O2 compiles for minutes on a cold cache.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from eelume.study.runner import simulator
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--law", default="sliding_mode")
    parser.add_argument("--duration", type=float, default=2.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-o2", action="store_true", help="skip the -O2 build")
    args = parser.parse_args()
    setup = build_setup(load_scenario())
    configs = {
        "before: step by step, -O1": ("-O1", "stepwise"),
        "step by step, -O1 -march=native": ("-O1 -march=native", "stepwise"),
        "after: fused, -O1 -march=native": ("-O1 -march=native", "fused"),
    }
    if not args.no_o2:
        configs["fused, -O2 -march=native"] = ("-O2 -march=native", "fused")
    sims = {}
    for name, (flags, loop) in configs.items():
        os.environ["EELUME_TPIC_CFLAGS"] = flags
        plant = setup.plant.replace(backend="compiled")
        start = time.perf_counter()
        sims[name] = simulator(setup, args.law, plant=plant, loop=loop).prepare()
        print(f"{name}: built in {time.perf_counter() - start:.1f} s", flush=True)
    per: dict[str, list[float]] = {name: [] for name in sims}
    for _ in range(args.repeats):
        for name, sim in sims.items():
            start = time.perf_counter()
            result = sim.run(setup.q0, setup.v0, args.duration, progress=False)
            per[name].append((time.perf_counter() - start) / len(result.t) * 1e6)
    base = float(np.median(per[next(iter(per))]))
    out = {
        name: {
            "median_us": float(np.median(x)),
            "min_us": float(np.min(x)),
            "speedup": base / float(np.median(x)),
        }
        for name, x in per.items()
    }
    print(json.dumps({"law": args.law, "load_average": os.getloadavg(), "steps": out}, indent=1))


if __name__ == "__main__":
    main()
