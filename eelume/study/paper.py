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
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from eelume import progress as display
from eelume.errors import DivergenceError, ScenarioError
from eelume.progress import duration_text
from eelume.sim.result import RESULT_SUFFIX, SimulationResult
from eelume.study.continuous import continuous_scenario, law_rates, start_inertias
from eelume.study.metrics import law_metrics, sliding_mode_stiffness
from eelume.study.rundir import RunDirectory, kill_point
from eelume.study.runner import run_law
from eelume.study.scenario import Scenario
from eelume.study.setup import build_setup

__all__ = [
    "Job",
    "compute_metrics",
    "continuous_metrics",
    "load_results",
    "run_paper",
    "study_jobs",
]


def diverged_path(out: Path, law: str) -> Path:
    """Where the partial result of a diverged law is kept: beside the run directory ``out``."""
    return out.parent / f"{out.name}-{law}-diverged{RESULT_SUFFIX}"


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


@dataclass(frozen=True)
class Job:
    """One simulation of the run: ``law`` under scenario ``sc``, saved as ``file``."""

    study: str  # "sampled" | "continuous"
    law: str
    sc: Scenario
    file: str

    @property
    def cost(self) -> float:
        """Relative cost (steps x controller evaluations per step): the longest run first."""
        return self.sc.duration / self.sc.dt * (4 if self.sc.continuous else 1)


def study_jobs(sc: Scenario, *, continuous_study: bool = True) -> list[Job]:
    """The simulations of ``eelume paper`` for ``sc``: every law as written ("sampled", files
    ``LAW.npz``, :data:`~eelume.sim.result.RESULT_SUFFIX`) and, if ``sc`` has a
    ``[continuous_study]`` (and is not itself continuous), every law in continuous time
    (:mod:`eelume.study.continuous`, ``LAW-continuous.npz``)."""
    jobs = [Job("sampled", law, sc, f"{law}{RESULT_SUFFIX}") for law in sc.laws]
    if continuous_study and sc.continuous_study is not None and not sc.continuous:
        setup = build_setup(sc)
        inertias = start_inertias(setup)
        for law in sc.laws:
            rate = max(law_rates(setup, law, inertias))
            jobs.append(
                Job(
                    "continuous",
                    law,
                    continuous_scenario(sc, rate),
                    f"{law}-continuous{RESULT_SUFFIX}",
                )
            )
    return jobs


def _run_job(
    job: Job, out: Path, backend: str, final_out: Path, **options: Any
) -> dict[str, float]:
    """Simulate ``job`` and save its result into ``out``; the wall times [s] of the run's
    phases: ``build`` (setup, controller and loop), ``simulate`` and ``save``."""
    start = time.perf_counter()
    with display.phase(f"{job.file}: setting up {job.law} ({job.study})"):
        setup = build_setup(job.sc)
    result, wall = _run_one(setup, job.law, backend, final_out, **options)
    saving = time.perf_counter()
    with display.phase(f"{job.file}: saving {len(result)} samples"):
        result.save(out / job.file)
    return {
        "build": saving - start - wall,
        "simulate": wall,
        "save": time.perf_counter() - saving,
    }


def _worker(args: tuple[Job, str, Any, str, str]) -> tuple[str, dict[str, float]]:
    """One run in a worker process: its phases and simulated time go to the parent through
    ``queue`` (the parent shows them, :func:`_parallel`)."""
    job, out, queue, backend, final_out = args

    def report(t: float) -> None:
        if queue is not None:
            queue.put((job.file, "t", t))

    def event(kind: str, text: str) -> None:
        if queue is not None:
            queue.put((job.file, kind, text))

    display.set_reporter(event)
    try:
        phases = _run_job(job, Path(out), backend, Path(final_out), progress=False, callback=report)
    finally:
        display.set_reporter(None)
    return job.file, phases


def _worker_signals() -> None:
    """In a worker: SIGTERM kills it at once (the pool's terminate), Ctrl-C is the parent's."""
    import signal

    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def lpt_makespan(costs: list[float], workers: int) -> float:
    """Finish time of ``costs`` on ``workers`` one-job-at-a-time workers, the costliest first
    (how :func:`_parallel`'s pool takes them)."""
    loads = [0.0] * max(workers, 1)
    for c in sorted(costs, reverse=True):
        i = loads.index(min(loads))
        loads[i] += c
    return max(loads)


def shared_makespan(costs: list[float], cores: int) -> float:
    """Finish time of ``costs`` all started at once on ``cores`` cores shared equally (each
    running job at rate min(1, cores / running))."""
    left = sorted(costs)
    t, done = 0.0, 0.0
    for k, c in enumerate(left):
        running = len(left) - k
        rate = min(1.0, cores / running)
        t += (c - done) / rate
        done = c
    return t


def worker_count(costs: list[float], cores: int) -> int:
    """Processes for the runs of ``costs`` on ``cores`` cores: one per core, the costliest run
    first (:func:`lpt_makespan`), or one per run sharing the cores when that finishes earlier
    (:func:`shared_makespan`; e.g. 3 equal runs on 2 cores: 1.5 instead of 2 runs' time)."""
    m = max(1, min(len(costs), cores))
    if len(costs) > m and shared_makespan(costs, cores) < lpt_makespan(costs, m):
        return len(costs)
    return m


def _parallel(
    jobs: list[Job], out: Path, processes: int, show: bool, backend: str, final_out: Path
) -> dict[str, dict[str, float]]:
    """Run ``jobs`` in ``processes`` worker processes, the costliest first; the phases of each
    (:func:`_run_job`) by its file name. With ``show``, a line per run (:mod:`eelume.progress`):
    its current phase (building, compiling with an estimate, simulating with ETA, saving)."""
    phases: dict[str, dict[str, float]] = {}
    ctx = mp.get_context("spawn" if sys.platform == "darwin" else "fork")
    manager = ctx.Manager() if show else None
    queue = manager.Queue() if manager else None
    order = sorted(jobs, key=lambda job: -job.cost)
    tasks = (
        {job.file: display.Task(f"{job.file}: waiting", job.sc.duration) for job in order}
        if show
        else {}
    )
    try:
        with ctx.Pool(processes, initializer=_worker_signals) as pool:
            args = [(job, str(out), queue, backend, str(final_out)) for job in order]
            pending = pool.imap_unordered(_worker, args, chunksize=1)
            while len(phases) < len(jobs):
                try:
                    name, run_phases = pending.next(timeout=0.5)
                except mp.TimeoutError:
                    pass
                else:
                    phases[name] = run_phases
                    if name in tasks:
                        _show_events(queue, tasks)
                        done = ", ".join(f"{k} {duration_text(v)}" for k, v in run_phases.items())
                        tasks.pop(name).close(f"{name}: done ({done})")
                if queue is not None:
                    _show_events(queue, tasks)
    finally:
        for name, task in tasks.items():  # an error or an interruption: not finished
            task.close(f"{name}: not finished")
        if manager is not None:
            manager.shutdown()
    return phases


def _show_events(queue: Any, tasks: dict[str, display.Task]) -> None:
    """Show what the workers reported: (file, "t", simulated time) or (file, kind, text)."""
    while not queue.empty():
        name, kind, value = queue.get()
        task = tasks.get(name)
        if task is None:
            continue
        if kind == "t":
            if task.stage != "simulating":
                task.stage = "simulating"
                task.label = f"{name}: simulating"
                task.describe(f"{name}: simulating {task.total:g} s ...")
            task.update(value, " s simulated")
            continue
        text = value if value.startswith(name) else f"{name}: {value}"
        if kind == "start":
            task.stage = kind
            task.describe(f"{text} ...")
        elif kind == "quick":
            display.log.debug("%s", text)
        elif task.mode == "plain":  # the end of a phase, a note: lines of the log
            task.describe(text)


def load_results(paths: list[Path], threads: int) -> dict[str, SimulationResult]:
    """The result files ``paths`` (NPZ, or converted HDF5) by file name, read in
    up to ``threads`` threads: an NPZ file inflates and decodes in zlib and NumPy without the
    GIL (a 60 s log at 0.1 ms takes ~2 s); h5py runs one HDF5 call at a time, so HDF5 files
    read one after the other (~0.5 s for a 60 s log at 1 ms)."""
    if threads < 2 or len(paths) < 2:
        return {p.name: SimulationResult.load(p) for p in paths}
    with ThreadPoolExecutor(min(threads, len(paths))) as pool:
        return dict(
            zip((p.name for p in paths), pool.map(SimulationResult.load, paths), strict=True)
        )


_FIGURES: list[Callable[[], Any]] = []  # what the forked figure workers draw (by index)


def _draw_one(i: int) -> None:
    _FIGURES[i]()


def _draw(figures: list[Callable[[], Any]], processes: int) -> None:
    """Draw every figure job, in up to ``processes`` forked processes (matplotlib's Agg
    rendering is single-threaded and takes seconds per figure of a 60 s run); the jobs reach
    the children by fork, not by pickling the results."""
    if processes < 2 or len(figures) < 2 or "fork" not in mp.get_all_start_methods():
        for job in figures:
            job()
        return
    _FIGURES[:] = figures
    try:
        with mp.get_context("fork").Pool(
            min(processes, len(figures)), initializer=_worker_signals
        ) as pool:
            pool.map(_draw_one, range(len(figures)), chunksize=1)
    finally:
        _FIGURES.clear()


def compute_metrics(
    sc: Scenario, results: dict[str, SimulationResult], walls: dict[str, float]
) -> dict[str, Any]:
    """``metrics.json``: the issue's schema plus the transient, limits and numerics."""
    setup = build_setup(sc)
    n_t = len(setup.plant.thruster_names)
    # one evaluation: the NumPy model (building the compiled one would take seconds)
    B0 = setup.plant.replace(backend="numpy").actuator_matrix(setup.q0)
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
        # the plant's actuator dynamics (None: ideal actuators, as in the paper; else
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


def continuous_metrics(
    sc: Scenario, jobs: list[Job], results: dict[str, SimulationResult], walls: dict[str, float]
) -> dict[str, Any]:
    """``metrics.json``'s ``"continuous"`` block: the continuous-time study's per-law metrics
    (as the sampled study's ``"laws"``), each law's step, and the rates that chose it."""
    study = sc.continuous_study
    if study is None:
        raise ScenarioError(f"{sc.source}: the scenario has no [continuous_study] table")
    setup = build_setup(sc)
    inertias = start_inertias(setup)
    n_t = len(setup.plant.thruster_names)
    cont = {job.law: job for job in jobs if job.study == "continuous"}
    return {
        "control": "evaluated at every RK4 stage (continuous)",
        "implementation": _implementation({law: results[j.file] for law, j in cont.items()}),
        "dt_s": {law: j.sc.dt for law, j in cont.items()},
        "max_rate_dt": study.max_rate_dt,
        "log_period_s": study.log_period,
        "rates_per_s": {law: law_rates(setup, law, inertias) for law in cont},
        "laws": {
            law: law_metrics(results[j.file], j.sc, n_t, walls[j.file]) for law, j in cont.items()
        },
    }


def _metrics_and_figures(
    sc: Scenario,
    jobs: list[Job],
    results: dict[str, SimulationResult],
    walls: dict[str, float],
    out: Path,
) -> tuple[dict[str, Any], list[Callable[[], Any]]]:
    """``metrics.json`` of the runs and the figure jobs that draw them into ``out``."""
    from eelume.study.figures import figure_jobs

    sampled = {job.law: results[job.file] for job in jobs if job.study == "sampled"}
    metrics = compute_metrics(
        sc, sampled, {job.law: walls[job.file] for job in jobs if job.study == "sampled"}
    )
    setup = build_setup(sc)
    n_thrusters = len(setup.plant.thruster_names)
    figures = figure_jobs(sampled, sc, setup.ee_position_ref, n_thrusters, out)
    cont = {job.law: results[job.file] for job in jobs if job.study == "continuous"}
    if cont:
        metrics["continuous"] = continuous_metrics(sc, jobs, results, walls)
        figures += figure_jobs(
            cont, sc, setup.ee_position_ref, n_thrusters, out, suffix="-continuous"
        )
    return metrics, figures


def run_paper(
    sc: Scenario,
    out: Path,
    *,
    processes: int | None = None,
    progress: bool | None = None,
    backend: str = "compiled",
    meshcat: bool = False,
    continuous_study: bool = True,
) -> dict[str, Any]:
    """Run every law of ``sc``, write all outputs into ``out``; returns the metrics.

    ``backend``: "compiled" (default) or "numpy" (the readable implementations) for the
    controller, the plant and the allocation (:mod:`eelume.study.runner`). ``meshcat``: also a
    self-contained HTML replay per law. ``continuous_study``: also run the scenario's
    ``[continuous_study]`` (if it has one; :func:`study_jobs`): results ``LAW-continuous.npz``,
    figures ``fig3-continuous`` and ``fig4-continuous``, ``metrics["continuous"]`` and its
    column in the report. OutputError (before simulating) if ``out`` cannot be written (module
    docstring)."""
    from eelume.study.report import render_report

    jobs = study_jobs(sc, continuous_study=continuous_study)
    inputs = {
        "scenario": str(sc.source),
        "scenario_name": sc.name,
        "laws": list(sc.laws),
        "duration_s": sc.duration,
        "dt_s": sc.dt,
        "backend": backend,
        "continuous_study": any(job.study == "continuous" for job in jobs),
    }
    with RunDirectory(out, inputs=inputs) as run:
        show = display.mode() != "off" if progress is None else progress
        n = processes or worker_count([job.cost for job in jobs], os.cpu_count() or 1)
        start = time.perf_counter()
        if n > 1:
            runs = _parallel(jobs, run.staging, n, show, backend, run.out)
        else:
            runs = {
                job.file: _run_job(job, run.staging, backend, run.out, progress=show)
                for job in jobs
            }
        walls = {name: phases["simulate"] for name, phases in runs.items()}
        timing = {"runs": time.perf_counter() - start}
        kill_point("results")
        with display.phase(f"loading {len(jobs)} results"):
            results = load_results([run.path(job.file) for job in jobs], n)
        timing["load"] = time.perf_counter() - start - sum(timing.values())
        with display.phase("computing the metrics"):
            metrics, figures = _metrics_and_figures(sc, jobs, results, walls, run.staging)
        timing["metrics"] = time.perf_counter() - start - sum(timing.values())
        with display.phase(f"drawing {len(figures)} figures"):
            _draw(figures, n)
        timing["figures"] = time.perf_counter() - start - sum(timing.values())
        kill_point("figures")
        metrics["total_wall_time_s"] = time.perf_counter() - start
        # where the wall time went: the worker processes (each run's build, simulation and
        # save), then, in this process, loading the results, the metrics and the figures
        metrics["phases_wall_time_s"] = {**timing, "per_run": runs}
        run.path("metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        kill_point("report")
        run.path("report.md").write_text(render_report(metrics))
        if meshcat:
            from eelume.viz.viewer import replay

            for job in jobs:
                html = job.file.removesuffix(RESULT_SUFFIX) + ".html"
                replay(run.path(job.file), html=run.path(html))
        run.commit()
    return metrics
