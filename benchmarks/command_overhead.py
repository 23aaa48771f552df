"""The Python around the controller's public call: ``TaskPriorityController.command`` against
``Actuation.command`` (the same compiled controller step AND the allocation, fused), timed in ONE
interleaved run on the paper scene's start states, medians in microseconds:
``python benchmarks/command_overhead.py [--n 5000]``.

Both run the study's sliding law on the compiled backend; ``command`` includes the state checks,
the compiled call and the diagnostics bookkeeping, ``actuation`` the fused controller + allocator
call and its bookkeeping (default -O1 for both, so the compiled code is comparable).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import _states, time_calls


def main() -> None:
    from controllers.actuation import Actuation
    from eelume.model.actuators import Allocator
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=5000, help="timed calls per function")
    args = parser.parse_args()
    sc = load_scenario()
    setup = build_setup(sc)
    states = _states(setup.plant.model, setup.q0, 256, 0, sc.simulation.duration)
    k = len(states)
    Bs = [setup.plant.terms(q, v).B for _, q, v in states]
    alloc = Allocator(
        setup.plant.actuator_limits,
        names=setup.plant.actuator_names,
        saturation=sc.actuators.saturation,
        backend="compiled",
    )
    ctl = setup.controller("sliding", backend="compiled")
    act = Actuation(setup.controller("sliding", backend="compiled"), alloc)
    fns = {
        "command": lambda i: ctl.command(*states[i % k]),
        "actuation": lambda i: act.command(*states[i % k], Bs[i % k]),
    }
    times = time_calls(fns, args.n, max(args.n // 10, 1))
    load = os.getloadavg()[0]
    parts = [f"{name} {float(np.median(x)):.2f}" for name, x in times.items()]
    print(f"medians [us]: {'; '.join(parts)} (load {load:.2f})")


if __name__ == "__main__":
    main()
