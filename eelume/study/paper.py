"""``eelume paper``: run the study for each law (in parallel processes), then write the
results, ``metrics.json``, the figures and ``report.md`` into one directory.

The directory is written as a whole (:class:`eelume.study.rundir.RunDirectory`): checked and
locked before anything is simulated, every file staged beside it, a ``manifest.json`` written
last, then swapped in; an interrupted run leaves the previous complete run untouched."""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from eelume.errors import DivergenceError
from eelume.sim.result import SimulationResult
from eelume.study.metrics import law_metrics, sliding_mode_stiffness
from eelume.study.rundir import RunDirectory, kill_point
from eelume.study.runner import run_law
from eelume.study.scenario import Scenario
from eelume.study.setup import build_setup

__all__ = ["compute_metrics", "run_paper"]


def diverged_path(out: Path, law: str) -> Path:
    """Where the partial result of a diverged law is kept: beside the run directory ``out``."""
    return out.parent / f"{out.name}-{law}-diverged.npz"


def _run_one(setup: Any, law: str, backend: str, final_out: Path, **options: Any) -> Any:
    """run_law; a DivergenceError's partial result is saved beside ``final_out`` and the error
    says where."""
    try:
        return run_law(setup, law, backend=backend, **options)
    except DivergenceError as exc:
        partial = exc.result
        if not isinstance(partial, SimulationResult) or not len(partial):
            raise
        partial.metadata.update({"law": law, "diverged": str(exc)})
        path = partial.save(diverged_path(final_out, law))
        raise DivergenceError(f"law {law!r}: {exc}; saved to {path}", exc.result) from exc


def _worker(args: tuple[Scenario, str, str, Any, str, str]) -> tuple[str, str, float]:
    sc, law, out, queue, backend, final_out = args
    setup = build_setup(sc)

    def report(t: float) -> None:
        if queue is not None:
            queue.put((law, t))

    result, wall = _run_one(setup, law, backend, Path(final_out), progress=False, callback=report)
    path = result.save(Path(out) / f"{law}.npz")
    return law, str(path), wall


def _worker_signals() -> None:
    """In a worker: SIGTERM kills it at once (the pool's terminate), Ctrl-C is the parent's."""
    import signal

    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _parallel(
    sc: Scenario, out: Path, processes: int, show: bool, backend: str, final_out: Path
) -> dict[str, float]:
    walls: dict[str, float] = {}
    ctx = mp.get_context("spawn" if sys.platform == "darwin" else "fork")
    manager = ctx.Manager() if show else None
    queue = manager.Queue() if manager else None
    done: dict[str, float] = dict.fromkeys(sc.laws, 0.0)
    with ctx.Pool(processes, initializer=_worker_signals) as pool:
        jobs = [(sc, law, str(out), queue, backend, str(final_out)) for law in sc.laws]
        pending = pool.map_async(_worker, jobs)
        while not pending.ready():
            pending.wait(0.5)
            if queue is not None:
                while not queue.empty():
                    law, t = queue.get()
                    done[law] = t
                status = "  ".join(
                    f"{law} {100 * t / sc.duration:5.1f}%" for law, t in done.items()
                )
                sys.stderr.write(f"\r{status}")
                sys.stderr.flush()
        for law, _path, wall in pending.get():
            walls[law] = wall
    if show:
        sys.stderr.write("\n")
    if manager is not None:
        manager.shutdown()
    return walls


def compute_metrics(
    sc: Scenario, results: dict[str, SimulationResult], walls: dict[str, float]
) -> dict[str, Any]:
    """``metrics.json``: the issue's schema plus the transient, limits and numerics."""
    setup = build_setup(sc)
    n_t = len(setup.plant.thruster_names)
    B0 = setup.plant.terms(setup.q0, setup.v0).B
    return {
        "scenario": sc.name,
        "duration_s": sc.duration,
        "dt_s": sc.dt,
        "control": "evaluated at every RK4 stage (continuous)"
        if sc.continuous
        else f"sampled every {1e3 * sc.control_period:g} ms, zero-order hold",
        "motion_start_s": sc.motion_start,
        "implementation": _implementation(results),
        "saturation": sc.saturation,
        # issue 12: the plant's actuator dynamics (None: ideal actuators, as in the paper; else
        # the values replacing the sidecar's), what the controller sees, the divergence bound
        "actuator_dynamics": sc.actuator_dynamics,
        "sensing": dataclasses.asdict(sc.sensing),
        "divergence_error_m": sc.divergence_error,
        "limits": {"thrust_N": sc.thrust_limit, "joint_torque_Nm": sc.joint_torque_limit},
        "laws": {law: law_metrics(results[law], sc, n_t, walls[law]) for law in results},
        "numerics": {
            "sigma_min_B_base": float(np.linalg.svd(B0[:6, :n_t], compute_uv=False).min()),
            "sliding_mode_rate_per_s": sliding_mode_stiffness(setup),
        },
    }


def _implementation(results: dict[str, SimulationResult]) -> str:
    """The backends that produced ``results`` (controller, plant), e.g. "compiled"."""
    used = {
        (str(b.get("controller")), str(b.get("plant")))
        for b in (r.metadata.get("backend", {}) for r in results.values())
    }
    if len(used) == 1:
        controller, plant = used.pop()
        return controller if controller == plant else f"controller {controller}, plant {plant}"
    return "mixed: " + ", ".join(sorted(f"{c}/{p}" for c, p in used))


def run_paper(
    sc: Scenario,
    out: Path,
    *,
    processes: int | None = None,
    progress: bool | None = None,
    backend: str = "compiled",
    meshcat: bool = False,
) -> dict[str, Any]:
    """Run every law of ``sc``, write all outputs into ``out``; returns the metrics.

    ``backend``: "compiled" (default) or "numpy" (the readable implementations) for the
    controller, the plant and the allocation (:mod:`eelume.study.runner`). ``meshcat``: also a
    self-contained HTML replay per law. OutputError (before simulating) if ``out`` cannot be
    written (module docstring)."""
    from eelume.study.figures import write_figures
    from eelume.study.report import render_report

    inputs = {
        "scenario": str(sc.source),
        "scenario_name": sc.name,
        "laws": list(sc.laws),
        "duration_s": sc.duration,
        "dt_s": sc.dt,
        "backend": backend,
    }
    with RunDirectory(out, inputs=inputs) as run:
        show = sys.stderr.isatty() if progress is None else progress
        n = processes or min(len(sc.laws), os.cpu_count() or 1)
        start = time.perf_counter()
        if n > 1:
            walls = _parallel(sc, run.staging, n, show, backend, run.out)
        else:
            walls = {}
            setup = build_setup(sc)
            for law in sc.laws:
                result, walls[law] = _run_one(setup, law, backend, run.out, progress=show)
                result.save(run.path(f"{law}.npz"))
        kill_point("results")
        results = {law: SimulationResult.load(run.path(f"{law}.npz")) for law in sc.laws}
        metrics = compute_metrics(sc, results, walls)
        setup = build_setup(sc)
        n_thrusters = len(setup.plant.thruster_names)
        write_figures(results, sc, setup.ee_position_ref, n_thrusters, run.staging)
        kill_point("figures")
        metrics["total_wall_time_s"] = time.perf_counter() - start
        run.path("metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        kill_point("report")
        run.path("report.md").write_text(render_report(metrics))
        if meshcat:
            from eelume.viz.viewer import replay

            for law in sc.laws:
                replay(run.path(f"{law}.npz"), html=run.path(f"{law}.html"))
        run.commit()
    return metrics
