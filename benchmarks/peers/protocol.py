"""The coordinator <-> worker protocol of the peer benchmark (benchmarks/peers/README section of
benchmarks/README.md). Standard library only: this module runs in every peer's virtual
environment (PlaCo's venv has its own Pinocchio and no eelume).

One worker process per environment serves one or more *subjects* (a named timed callable
``f(i)`` that does one controller / solver step on the i-th seeded state). The coordinator
talks to it over the worker's stdin / stdout, one JSON object per line, request then reply:

* ``{"op": "hello"}`` -> ``{"ok": true, "protocol": PROTOCOL, "environment": {...}}``
* ``{"op": "setup", "subject": NAME, "kind": KIND, "scene": {...}, "options": {...}}``
  -> ``{"ok": true, "info": {...}, "probe": {...}}``: builds the subject; ``probe`` holds
  numbers the coordinator compares across environments (same model, same states);
* ``{"op": "warmup", "subject": NAME, "calls": N}`` -> ``{"ok": true}``: N untimed calls;
* ``{"op": "time", "subject": NAME, "start": I, "count": N}`` ->
  ``{"ok": true, "ns": [...], "began_ns": T0, "ended_ns": T1}``: calls I .. I+N-1, each timed
  alone with ``time.perf_counter_ns`` (nanoseconds); T0, T1: ``time.monotonic_ns`` (one clock
  for all processes of the machine) around the block, so the coordinator can show that the
  blocks ran one after the other;
* ``{"op": "quit"}`` -> ``{"ok": true}``, then the worker exits.

A failure is ``{"ok": false, "error": MESSAGE, "traceback": TEXT}``; the worker stays up.
The worker's own fd 1 is redirected to stderr before anything is imported, so a library that
prints cannot corrupt the protocol stream.
"""

from __future__ import annotations

import importlib.metadata as md
import json
import os
import platform
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any

PROTOCOL = "eelume-peers/1"

Step = Callable[[int], object]
# kind -> builder(scene, options) -> (step, info, probe)
Builder = Callable[[dict, dict], "tuple[Step, dict, dict]"]


def time_block(step: Step, start: int, count: int) -> list[int]:
    """Per-call times [ns] of step(start) .. step(start + count - 1)."""
    clock = time.perf_counter_ns
    out = [0] * count
    for k in range(count):
        t0 = clock()
        step(start + k)
        out[k] = clock() - t0
    return out


def versions(dists: Sequence[str]) -> dict[str, str]:
    """The installed version of each distribution of ``dists`` ("absent" where it is not)."""
    out = {}
    for dist in dists:
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = "absent"
    return out


def environment(versions: dict[str, str]) -> dict[str, Any]:
    return {
        "python": platform.python_version(),
        "executable": sys.executable,
        "pid": os.getpid(),
        "versions": versions,
        "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default"),
    }


def serve(builders: dict[str, Builder], dists: Sequence[str]) -> int:
    """Run the worker loop on stdin / stdout until ``quit`` or end of input; ``dists``: the
    distributions whose versions the ``hello`` reply names (:func:`versions`)."""
    out = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)  # anything printed by a library goes to stderr, not into the protocol
    sys.stdout = sys.stderr
    subjects: dict[str, Step] = {}

    def reply(obj: dict) -> None:
        out.write(json.dumps(obj) + "\n")
        out.flush()

    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            msg = json.loads(line)
            op = msg.get("op")
            if op == "hello":
                reply(
                    {"ok": True, "protocol": PROTOCOL, "environment": environment(versions(dists))}
                )
            elif op == "setup":
                kind = msg["kind"]
                if kind not in builders:
                    raise KeyError(
                        f"subject kind {kind!r} unknown to this worker (known: {sorted(builders)})"
                    )
                step, info, probe = builders[kind](msg["scene"], msg.get("options", {}))
                subjects[msg["subject"]] = step
                reply({"ok": True, "info": info, "probe": probe})
            elif op == "warmup":
                step = subjects[msg["subject"]]
                for i in range(int(msg["calls"])):
                    step(i)
                reply({"ok": True})
            elif op == "time":
                step = subjects[msg["subject"]]
                began = time.monotonic_ns()
                ns = time_block(step, int(msg["start"]), int(msg["count"]))
                reply({"ok": True, "ns": ns, "began_ns": began, "ended_ns": time.monotonic_ns()})
            elif op == "quit":
                reply({"ok": True})
                return 0
            else:
                raise KeyError(f"unknown op {op!r}")
        except Exception as exc:  # reported to the coordinator, which raises
            reply(
                {
                    "ok": False,
                    "error": f"{type(exc).__name__}: {exc}",
                    "traceback": traceback.format_exc(),
                }
            )
    return 0


def state_arrays(scene: dict, nq: int, nv: int):
    """The scene's seeded states as (t, q, v) tuples of lists, checked against the model."""
    states = []
    for k, row in enumerate(scene["states"]):
        t, q, v = row["t"], row["q"], row["v"]
        if len(q) != nq or len(v) != nv:
            raise ValueError(
                f"scene state {k}: q has {len(q)} entries and v {len(v)}, the model loaded from "
                f"{scene['urdf']} has nq = {nq}, nv = {nv}"
            )
        states.append((float(t), q, v))
    return states
