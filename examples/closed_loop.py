"""A 10 s closed loop of the paper's study: the Eelume, its three-level task stack and one law,
with the plot of the task errors and the thrusts saved to the file you name.

The scenario is the paper's (``eelume/study/scenarios/paper.toml``: the reference pose, the
initial offsets, the quintic moves, the gains of Tables I and II, the +10 % inertia error of the
controller's model), shortened to ``--duration`` seconds at a 5 ms step. The controller and the
plant run compiled (generated C, cached in ``~/.cache/eelume_tpic/casadi``; the first run compiles).

Run: ``python examples/closed_loop.py closed_loop.png [--law sliding] [--duration 10]``
(``EELUME_EXAMPLE_QUICK=1`` makes the default duration 1 s, as the tests run it).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no window

import matplotlib.pyplot as plt
import numpy as np

from eelume.study.runner import run_law
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup

QUICK = os.environ.get("EELUME_EXAMPLE_QUICK") == "1"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("plot", type=Path, help="the figure to write (.png, .svg, .pdf)")
    parser.add_argument("--law", default="sliding", help="impedance, sliding or sliding_mode")
    parser.add_argument(
        "--duration", type=float, default=1.0 if QUICK else 10.0, help="simulated time [s]"
    )
    args = parser.parse_args(argv)

    scenario = load_scenario().with_overrides(duration=args.duration, dt=0.005)
    setup = build_setup(scenario)
    result, wall = run_law(setup, args.law, progress=False)
    print(f"{args.law}: simulated {result.t[-1]:.1f} s in {wall:.1f} s wall time")

    names = setup.stack.names
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4), layout="constrained")
    for i, name in enumerate(names):
        error = np.linalg.norm(result.diagnostics[f"x_tilde_{i + 1}"], axis=1)
        ax1.semilogy(result.t, error + 1e-12, label=name)
        print(f"  {name:>15}: |x~| {error[0]:.3g} -> {error[-1]:.3g}")
    ax1.set(xlabel="t [s]", ylabel="|x~_i| [m | rad]", title=f"task errors ({args.law})")
    ax1.legend(loc="lower left")  # the errors start high: that corner stays empty
    n_t = len(setup.plant.thruster_names)
    thrusts = result.u[:, :n_t]
    for k in range(n_t):
        ax2.plot(result.t, thrusts[:, k], lw=0.8, label=setup.plant.thruster_names[k])
    ax2.set(xlabel="t [s]", ylabel="thrust [N]", title="applied thrusts")
    ax2.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize="small")
    args.plot.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.plot, dpi=120)
    print(f"wrote {args.plot}")
    assert np.all(np.isfinite(result.q)), "the closed loop diverged"


if __name__ == "__main__":
    main()
