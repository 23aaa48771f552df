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

import json
import time

from interaction_scene import interaction_scene, scene_options

from eelume.study.interaction import _parts


def main() -> None:
    parser = scene_options(__doc__, duration=1.0, repeats=2)
    args = parser.parse_args()
    sc, spec, setup = interaction_scene(args.scenario)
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
