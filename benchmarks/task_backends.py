"""Benchmark of the TaskStack backends on the Eelume study stack (EE position 3 + EE
orientation RPY 3 + 8 joints = 14): ``python -m tasks.benchmark``.

Prints, per backend: build time (s; codegen both with an empty and a warm cache), the raw
compiled call (µs, input/output through preallocated buffers) and ``TaskStack.evaluate``
(µs, including input validation and the fresh StackState).
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from eelume.model.robot import load_eelume_model
from tasks.frame_tasks import FrameOrientationRPYTask, FramePositionTask
from tasks.joint_tasks import JointTask
from tasks.stack import TaskStack


def _per_call_us(f: Callable[[], object], n: int = 2000, repeat: int = 5) -> float:
    f()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def run(backends: tuple[str, ...] = ("function", "codegen", "jit")) -> list[dict[str, object]]:
    """Measure every backend in a private, empty codegen cache; return one dict per row."""
    model = load_eelume_model()
    joints = [f"joint_{k}" for k in range(1, 9)]

    def tasks() -> list:
        return [
            FramePositionTask("end_effector", name="ee_position"),
            FrameOrientationRPYTask("end_effector", name="ee_orientation"),
            JointTask(joints),
        ]

    rng = np.random.default_rng(0)
    q = pin.integrate(model, pin.neutral(model), rng.uniform(-1, 1, model.nv))
    v = rng.uniform(-1, 1, model.nv)
    rows = []
    old = os.environ.get("EELUME_TPIC_CACHE")
    with tempfile.TemporaryDirectory() as cache:
        os.environ["EELUME_TPIC_CACHE"] = cache
        try:
            for backend in backends:
                labels = [backend, f"{backend} (warm cache)"] if backend == "codegen" else [backend]
                for label in labels:
                    t0 = time.perf_counter()
                    stack = TaskStack(model, tasks(), build=backend)
                    build = time.perf_counter() - t0
                    raw = _per_call_us(stack._call) if stack._call is not None else float("nan")
                    rows.append(
                        dict(
                            backend=label,
                            used=stack.build,
                            build_s=build,
                            raw_us=raw,
                            evaluate_us=_per_call_us(lambda st=stack: st.evaluate(q, v)),
                            instructions=stack.symbolic.n_instructions(),
                        )
                    )
        finally:
            if old is None:
                os.environ.pop("EELUME_TPIC_CACHE", None)
            else:
                os.environ["EELUME_TPIC_CACHE"] = old
    return rows


def main() -> None:
    rows = run()
    print(f"Eelume study stack (3 + 3 + 8), {rows[0]['instructions']} SX instructions")
    print(f"{'backend':22s} {'build (s)':>10s} {'raw call (us)':>14s} {'evaluate (us)':>14s}")
    for r in rows:
        print(
            f"{r['backend']:22s} {r['build_s']:10.2f} {r['raw_us']:14.1f} {r['evaluate_us']:14.1f}"
        )


if __name__ == "__main__":
    main()
