"""Before/after in ONE run: seconds per simulated second of the interaction study's variants
(eelume/study/scenarios/wall_contact.toml), controller on the NumPy backend (before) vs the
compiled backend (after: Remark 4's tau^_ext is an input of the compiled step); runs
interleaved so that both see the same machine load.

    python benchmarks/interaction_backends.py [--scenario PATH] [--duration 1.0] [--repeats 2]

The simulations start at t = 0 (the approach); the contact phases cost the same per step (the
wall and the sensor are evaluated every step either way). The compiled controllers are built
first (their build time is printed: a cold cache compiles each for about a minute).
"""

from __future__ import annotations

import argparse
import json
import time

from eelume.study.interaction import _parts, load_interaction
from eelume.study.scenario import DEFAULT_SCENARIO, load_scenario
from eelume.study.setup import build_setup


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default=str(DEFAULT_SCENARIO.parent / "wall_contact.toml"))
    parser.add_argument("--duration", type=float, default=1.0)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    sc = load_scenario(args.scenario)
    spec = load_interaction(args.scenario)
    if spec is None:
        raise SystemExit(f"{args.scenario} has no [interaction] table")
    setup = build_setup(sc)
    sims, build = {}, {}
    for variant in spec.variants:
        for backend in ("numpy", "compiled"):
            start = time.perf_counter()
            sims[variant, backend] = _parts(setup, spec, variant, backend)[0]
            build[f"{variant} {backend}"] = time.perf_counter() - start
    times: dict[str, list[float]] = {f"{v} {b}": [] for v, b in sims}
    for _ in range(args.repeats):
        for (variant, backend), sim in sims.items():
            start = time.perf_counter()
            sim.run(setup.q0, setup.v0, args.duration, progress=False)
            times[f"{variant} {backend}"].append((time.perf_counter() - start) / args.duration)
    best = {k: min(v) for k, v in times.items()}
    out = {
        "duration_s": args.duration,
        "dt_s": sc.simulation.dt,
        "build_s": build,
        "s_per_sim_s": best,
    }
    out["speedup"] = {v: best[f"{v} numpy"] / best[f"{v} compiled"] for v in spec.variants}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
