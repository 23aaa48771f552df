"""The compiled calls of the study's sliding-law closed loop alone, us per call:
``python benchmarks/step_calls.py LABEL``; for before/after, run it alternately in two trees
(``PYTHONPATH=OLD_TREE python benchmarks/step_calls.py before``, then ``... after`` here).

* ``chunk`` -- the fused loop's chunk of 100 control periods (controller, allocation, RKMK4 plant
  step, no Python), per period; ``period`` -- the one-period function;
* ``controller`` -- the compiled controller step's call; ``command`` -- ``controller.command``
  (the call and its Python).

Medians (and minima) of 300 / 3,000 / 10,000 calls on the start state.
"""

from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from eelume.study.runner import simulator
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup


def _time(f, n: int) -> tuple[float, float]:
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)) * 1e6, float(min(ts)) * 1e6


def main() -> None:
    label = sys.argv[1] if len(sys.argv) > 1 else "this tree"
    setup = build_setup(load_scenario())
    sim = simulator(setup, "sliding", loop="fused").prepare()
    loop = sim._fused_loop()
    chunk, one = loop._roll, loop._one
    B = setup.plant.terms(setup.q0, setup.v0).B
    for f, m in ((chunk, chunk.args[3].size), (one, 1)):
        f.args[0][:], f.args[1][:] = setup.q0, setup.v0
        f.args[2][:] = B.ravel()
        f.args[3][:] = np.arange(m) * 1e-3
        f()
    med, low = _time(chunk, 300)
    print(f"{label}: chunk {med / 100:.2f} us per period (min {low / 100:.2f})", end="; ")
    med, low = _time(one, 3000)
    print(f"period {med:.2f} (min {low:.2f})", end="; ")
    ctl = setup.controller("sliding")
    q, v = setup.q0, setup.v0 + 0.05
    ctl.command(0.3, q, v)
    med, low = _time(ctl._step._fn, 10000)
    print(f"controller {med:.2f} (min {low:.2f})", end="; ")
    med, low = _time(lambda: ctl.command(0.3, q, v), 10000)
    print(f"command {med:.2f} (min {low:.2f}) us")


if __name__ == "__main__":
    main()
