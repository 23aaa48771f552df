"""One study runner: a :class:`Study` says what to simulate and how to reduce it; one
:func:`run_study` owns the run directory, the executor, saving, the manifest and the replays.

A study (the paper's, a stack scenario's, the interaction and docking studies) is built from a
scenario file by its ``kind`` (:mod:`eelume.study.registry`) and provides

* ``scenario``: the parsed :class:`~eelume.study.scenario.Scenario`;
* :meth:`Study.variants`: the simulations, each a :class:`Variant` (a name, its result file, a
  relative cost, its scenario);
* :meth:`Study.simulate`: one variant's :class:`~eelume.sim.result.SimulationResult` and
  simulated wall time [s];
* :meth:`Study.metrics`, :meth:`Study.figures`, :meth:`Study.report`: ``metrics.json``, the
  figure jobs, ``report.md`` from the results.

:func:`run_study` then

1. checks the study (:meth:`Study.check`) and opens ``out`` as a
   :class:`~eelume.study.rundir.RunDirectory` (checked and locked before anything runs, every
   file staged, the manifest written last);
2. runs the variants on the executor (:func:`execute`): ``"processes"`` (worker processes,
   the costliest first, :func:`worker_count` of them), ``"serial"`` (in this process, one
   after the other) or ``"dask"`` (a local Dask cluster, or ``scheduler=``; the ``sweep``
   extra); each variant's result is saved into the run directory where it was simulated, in
   the run's ``format`` (:data:`FORMATS`: the compact ``.npz``, or ``.zarr.zip`` that zarr and
   xarray open; :func:`stored_name`); a variant that lost its top task (a
   :class:`~eelume.errors.DivergenceError`) keeps its partial result beside ``out``
   (:func:`diverged_path`);
3. reduces the results (those of a serial run in memory, unless the study reads its saved
   files, :attr:`Study.reduce_saved`; the others read back): computes the metrics, draws the
   figures (forked processes), writes
   ``metrics.json`` (with ``total_wall_time_s`` and ``phases_wall_time_s``: where the wall time
   went) and ``report.md``, with ``meshcat`` an offline HTML replay per variant, and commits.

The executor layer (:func:`execute`, :func:`dask_client`) is the one place that runs jobs in
this process, in worker processes or on Dask and hands each finished one back to the caller:
:func:`run_study` runs its variants on it, and a sweep (:mod:`eelume.study.sweep`) its samples,
each sample's row appended to a resumable table instead of one run directory replaced as a
whole (why: :mod:`eelume.study.sweep`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import multiprocessing as mp
import os
import sys
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from eelume import interrupt
from eelume import progress as display
from eelume.errors import DivergenceError, ParameterError
from eelume.progress import duration_text
from eelume.sim.result import (
    RESULT_SUFFIX,
    ZARR_SUFFIX,
    SimulationResult,
    result_stem,
    result_suffix,
)
from eelume.study.rundir import RunDirectory, kill_point
from eelume.study.scenario import Scenario
from eelume.study.setup import StudySetup

__all__ = [
    "EXECUTORS",
    "FORMATS",
    "Job",
    "Study",
    "Variant",
    "dask_client",
    "diverged_path",
    "execute",
    "load_results",
    "lpt_makespan",
    "run_study",
    "shared_makespan",
    "stored_name",
    "worker_count",
]

EXECUTORS = ("processes", "serial", "dask")
#: The result file formats of a run directory: format -> suffix. "npz" (default) is the
#: compact format of this package (read back by :meth:`SimulationResult.load`); "zarr" a Zarr
#: v3 group in one ZIP of labelled arrays that zarr and xarray open without this package
#: (:mod:`eelume.sim.result`).
FORMATS = {"npz": RESULT_SUFFIX, "zarr": ZARR_SUFFIX}


@dataclass(frozen=True)
class Variant:
    """One simulation of a study: ``name`` (a law, or a law with options such as
    ``"sliding+feedback"``) on scenario ``sc``, saved as ``file`` in the run directory;
    ``group`` tells variants of one name apart (the paper's ``"sampled"`` and
    ``"continuous"`` runs of a law)."""

    name: str
    sc: Scenario
    file: str
    group: str = ""

    @property
    def cost(self) -> float:
        """Relative cost (steps x controller evaluations per step): the longest run first."""
        return (
            self.sc.simulation.duration
            / self.sc.simulation.dt
            * (4 if self.sc.simulation.continuous else 1)
        )


class Study:
    """What a study simulates and how its results are reduced (module doc). Subclasses set
    :attr:`kind` and implement :meth:`variants`, :meth:`build_setup`, :meth:`simulate`,
    :meth:`metrics`, :meth:`figures`, :meth:`report`. A study is pickled to the worker
    processes: it holds its scenario and specs; its setup is built where it is used
    (:attr:`setup`, not pickled)."""

    kind: ClassVar[str] = ""
    #: the executor of :func:`run_study` when none is given
    default_executor: ClassVar[str] = "serial"
    #: True: the metrics and figures read the saved result files (their stored precision:
    #: float32 beyond t, q, v) whatever the executor; False: the in-memory results of runs in
    #: this process ("serial"; those of "processes" and "dask" are read from their files)
    reduce_saved: ClassVar[bool] = False

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self._setup: StudySetup | None = None

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_setup"] = None  # built again in the process that uses it
        return state

    # ------------------------------------------------------------------ to implement
    def build_setup(self) -> StudySetup:
        """Plant, controller model, task stack, references and initial state of the study."""
        raise NotImplementedError

    def variants(self) -> list[Variant]:
        """The simulations of the study, in the order of the outputs."""
        raise NotImplementedError

    def simulate(
        self, variant: Variant, backend: str, final_out: Path, **options: Any
    ) -> tuple[SimulationResult, float]:
        """One variant's result and its simulated wall time [s]; ``options``: progress and
        callback of :meth:`eelume.sim.simulator.Simulator.run`."""
        raise NotImplementedError

    def metrics(
        self,
        results: dict[str, SimulationResult],
        walls: dict[str, float],
        backend: str,
    ) -> dict[str, Any]:
        """``metrics.json`` of the results (by file name) and their wall times [s]."""
        raise NotImplementedError

    def figures(
        self, results: dict[str, SimulationResult], metrics: dict[str, Any], out: Path
    ) -> list[Callable[[], Any]]:
        """The figure jobs drawing the results into ``out`` (run in forked processes)."""
        raise NotImplementedError

    def report(self, metrics: dict[str, Any]) -> str:
        """``report.md`` from the metrics."""
        raise NotImplementedError

    # ------------------------------------------------------------------ shared
    @property
    def setup(self) -> StudySetup:
        """The study's setup, built once per process (:meth:`build_setup`)."""
        if self._setup is None:
            self._setup = self.build_setup()
        return self._setup

    def check(self) -> None:
        """Refuse a study that cannot run (before anything is written); a ScenarioError."""

    def with_scenario(self, sc: Scenario) -> Study:
        """A copy of the study on scenario ``sc`` (e.g. with command-line overrides)."""
        out = self.__class__.__new__(self.__class__)
        out.__dict__.update(self.__getstate__())
        out.scenario = sc
        return out

    def with_overrides(self, **overrides: Any) -> Study:
        """A copy with :meth:`Scenario.with_overrides` applied."""
        return self.with_scenario(self.scenario.with_overrides(**overrides))

    def inputs(self, backend: str) -> dict[str, Any]:
        """The ``inputs`` of the run directory's manifest."""
        variants = [v.file.removesuffix(RESULT_SUFFIX) for v in self.variants()]
        return self.manifest_inputs(backend, variants=variants)

    def manifest_inputs(self, backend: str, **what: Any) -> dict[str, Any]:
        """The manifest's inputs every study records: the scenario file and name, the kind,
        ``what`` runs (e.g. ``variants=[...]``), the time stepping [s] and the backend."""
        sc = self.scenario
        return {
            "scenario": str(sc.source),
            "scenario_name": sc.name,
            "kind": self.kind,
            **what,
            "duration_s": sc.simulation.duration,
            "dt_s": sc.simulation.dt,
            "backend": backend,
        }

    def replays(self) -> list[str]:
        """The result files that ``meshcat=True`` replays as HTML (default: every variant's)."""
        return [v.file for v in self.variants()]


def diverged_path(out: Path, name: str, suffix: str = RESULT_SUFFIX) -> Path:
    """Where the partial result of a diverged variant is kept: beside the run directory, in
    the run's format (``suffix``, :data:`FORMATS`)."""
    return out.parent / f"{out.name}-{name}-diverged{suffix}"


def stored_name(file: str, format: str) -> str:
    """The name under which a variant's result ``file`` (``<name>.npz``) is saved in the
    result ``format`` (:data:`FORMATS`: ``<name>.npz`` or ``<name>.zarr.zip``)."""
    if format not in FORMATS:
        raise ParameterError(f"format must be one of {tuple(FORMATS)}, got {format!r}")
    return result_stem(file) + FORMATS[format]


def _run_variant(
    study: Study, variant: Variant, out: Path, backend: str, final_out: Path, **options: Any
) -> tuple[dict[str, float], SimulationResult]:
    """Simulate ``variant`` and save its result into ``out``; the wall times [s] of the run's
    phases (``build``: setup, controller and loop; ``simulate``; ``save``) and the result
    (in memory, at full precision). A diverged
    variant's partial result is saved beside ``final_out`` and the error says where."""
    start = time.perf_counter()
    try:
        result, wall = study.simulate(variant, backend, final_out, **options)
    except DivergenceError as exc:
        partial = exc.result
        if not isinstance(partial, SimulationResult) or not len(partial):
            raise
        partial.metadata.update({"law": variant.name, "diverged": str(exc)})
        where = diverged_path(final_out, variant.name, result_suffix(variant.file))
        path = partial.save(where)
        raise DivergenceError(f"law {variant.name!r}: {exc}; saved to {path}", exc.result) from exc
    saving = time.perf_counter()
    with display.phase(f"{variant.file}: saving {len(result)} samples"):
        result.save(out / variant.file)
    phases = {
        "build": saving - start - wall,
        "simulate": wall,
        "save": time.perf_counter() - saving,
    }
    return phases, result


# ---------------------------------------------------------------------- the executor layer
@dataclass(frozen=True)
class Job:
    """One unit of work of an executor: ``fn(*args)`` (module-level and picklable for the
    "processes" and "dask" executors), named ``key`` (unique among the jobs of one call)."""

    key: str
    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()


def _call(job: Job) -> tuple[str, Any]:
    return job.key, job.fn(*job.args)


@contextlib.contextmanager
def dask_client(workers: int, scheduler: Any = None, dashboard: str | None = None) -> Iterator[Any]:
    """A ``distributed.Client``: of ``scheduler`` (an address, or a connected client that is
    used as it is and left open), else of a local cluster of ``workers`` single-threaded
    worker processes whose scheduler and workers listen on 127.0.0.1 (``dashboard``: HOST:PORT
    of its dashboard, None for none). The clients and clusters made here are closed on exit."""
    from eelume.extras import require_extra

    require_extra("sweep", "the Dask executor", ("distributed",))
    from distributed import Client, LocalCluster

    if scheduler is not None and not isinstance(scheduler, str):
        yield scheduler
        return
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=dashboard,
        )
    client = Client(cluster if cluster is not None else scheduler)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _running(client: Any, keys: set[str]) -> int | None:
    """How many of the tasks ``keys`` a Dask worker is processing now (None if the scheduler
    does not say: the counts are for the display only)."""
    try:
        processing = client.processing()
    except Exception:  # a scheduler going away mid-run: the next result says what happened
        return None
    return sum(1 for tasks in processing.values() for key in tasks if key in keys)


#: Seconds between two looks for finished Dask jobs: a finished job's ``on_done`` (its row
#: written) follows within this, whatever the status period ``poll`` is.
DASK_LATENCY = 0.05


def execute(
    jobs: Sequence[Job],
    executor: str,
    on_done: Callable[[Job, Any], None],
    *,
    workers: int = 1,
    client: Any = None,
    on_error: Callable[[Job, Exception], Any] | None = None,
    on_wait: Callable[[int | None], None] | None = None,
    poll: float = 0.5,
) -> None:
    """Run ``jobs`` on ``executor`` (one of :data:`EXECUTORS`), in the order given.

    ``on_done(job, value)`` is called in this process as each one finishes (in the order they
    finish). The executors:

    * ``"serial"``: one after the other in this process;
    * ``"processes"``: a pool of ``workers`` forked worker processes (spawned on macOS) that
      take one job at a time; SIGTERM ends a worker at once, Ctrl-C is this process's;
    * ``"dask"``: tasks of ``client`` (:func:`dask_client`), keyed ``eelume-<run>-<key>`` (a
      scheduler outlives runs); a lost worker's task goes to another worker (Dask's
      ``allowed-failures``).

    A job that raises: ``on_error(job, exc)`` is its value if given (the run goes on), else
    the exception propagates. ``on_wait(running)`` is called every ``poll`` seconds while
    nothing finishes ("processes" and "dask"; ``running``: the jobs a worker is processing,
    None where not known)."""
    if executor not in EXECUTORS:
        raise ParameterError(f"executor must be one of {EXECUTORS}, got {executor!r}")

    def fail(job: Job, exc: Exception) -> Any:
        if on_error is None:
            raise exc
        return on_error(job, exc)

    if executor == "serial":
        _execute_serial(jobs, on_done, fail)
    elif executor == "processes":
        _execute_processes(jobs, on_done, workers, on_wait, poll)
    else:
        _execute_dask(jobs, on_done, client, fail, on_wait, poll)


def _execute_serial(
    jobs: Sequence[Job],
    on_done: Callable[[Job, Any], None],
    fail: Callable[[Job, Exception], Any],
) -> None:
    """:func:`execute` in this process, one job after the other."""
    for job in jobs:
        interrupt.check()
        try:
            value = job.fn(*job.args)
        except Exception as exc:
            value = fail(job, exc)
        on_done(job, value)


def _execute_processes(
    jobs: Sequence[Job],
    on_done: Callable[[Job, Any], None],
    workers: int,
    on_wait: Callable[[int | None], None] | None,
    poll: float,
) -> None:
    """:func:`execute` on a pool of ``workers`` worker processes, one job at a time each; the
    exception of a job that raises propagates from here (``on_error`` is not called)."""
    by_key = {job.key: job for job in jobs}
    ctx = mp.get_context("spawn" if sys.platform == "darwin" else "fork")
    with ctx.Pool(max(workers, 1), initializer=_worker_signals) as pool:
        pending = pool.imap_unordered(_call, jobs, chunksize=1)
        left = len(jobs)
        while left:
            interrupt.check()
            try:
                key, value = pending.next(timeout=poll)
            except mp.TimeoutError:
                if on_wait is not None:
                    on_wait(None)
                continue
            left -= 1
            on_done(by_key[key], value)


def _execute_dask(
    jobs: Sequence[Job],
    on_done: Callable[[Job, Any], None],
    client: Any,
    fail: Callable[[Job, Exception], Any],
    on_wait: Callable[[int | None], None] | None,
    poll: float,
) -> None:
    """:func:`execute` as tasks of the Dask ``client``, each finished one handed on within
    :data:`DASK_LATENCY` s."""
    from distributed import as_completed

    run = uuid.uuid4().hex[:12]
    futures = {
        client.submit(job.fn, *job.args, key=f"eelume-{run}-{job.key}", pure=False): job
        for job in jobs
    }
    keys = {future.key for future in futures}
    finished = as_completed(futures)
    waited = time.monotonic()
    while not finished.is_empty():
        interrupt.check()
        ready = finished.next_batch(block=False)
        if not ready:
            # a finished job is handed on within DASK_LATENCY s; on_wait every poll s
            if on_wait is not None and time.monotonic() - waited >= poll:
                on_wait(_running(client, keys))
                waited = time.monotonic()
            time.sleep(min(poll, DASK_LATENCY))
        for future in ready:
            job = futures[future]
            try:
                value = future.result()
            except Exception as exc:  # the job raised, or its task was lost
                value = fail(job, exc)
            keys.discard(future.key)
            future.release()
            on_done(job, value)


# ---------------------------------------------------------------------- executor: processes
def _worker(args: tuple[Study, Variant, str, Any, str, str]) -> tuple[str, dict[str, float]]:
    """One run in a worker process: its phases and simulated time go to the parent through
    ``queue`` (the parent shows them, :func:`_parallel`)."""
    study, variant, out, queue, backend, final_out = args

    def report(t: float) -> None:
        if queue is not None:
            queue.put((variant.file, "t", t))

    def event(kind: str, text: str) -> None:
        if queue is not None:
            queue.put((variant.file, kind, text))

    display.set_reporter(event)
    try:
        phases, _ = _run_variant(
            study, variant, Path(out), backend, Path(final_out), progress=False, callback=report
        )
    finally:
        display.set_reporter(None)
    return variant.file, phases


def _worker_signals() -> None:
    """In a worker: SIGTERM kills it at once (the pool's terminate), Ctrl-C is the parent's."""
    import signal

    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    interrupt.clear()  # the parent's request, if one was pending at the fork, is the parent's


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
    study: Study,
    variants: list[Variant],
    out: Path,
    processes: int,
    show: bool,
    backend: str,
    final_out: Path,
) -> dict[str, dict[str, float]]:
    """Run ``variants`` on the "processes" executor (:func:`execute`) in ``processes`` worker
    processes, the costliest first; the phases of each (:func:`_run_variant`) by its file
    name. With ``show``, a line per run (:mod:`eelume.progress`): its current phase
    (building, compiling with an estimate, simulating with ETA, saving)."""
    phases: dict[str, dict[str, float]] = {}
    ctx = mp.get_context("spawn" if sys.platform == "darwin" else "fork")
    manager = ctx.Manager() if show else None
    queue = manager.Queue() if manager else None
    order = sorted(variants, key=lambda v: -v.cost)
    tasks = (
        {
            v.file: display.ProgressTask(f"{v.file}: waiting", v.sc.simulation.duration)
            for v in order
        }
        if show
        else {}
    )

    def done(job: Job, value: tuple[str, dict[str, float]]) -> None:
        name, run_phases = value
        phases[name] = run_phases
        if name in tasks:
            _show_events(queue, tasks)
            text = ", ".join(f"{k} {duration_text(v)}" for k, v in run_phases.items())
            tasks.pop(name).close(f"{name}: done ({text})")

    def wait(running: int | None) -> None:
        if queue is not None:
            _show_events(queue, tasks)

    jobs = [
        Job(v.file, _worker, ((study, v, str(out), queue, backend, str(final_out)),)) for v in order
    ]
    try:
        execute(jobs, "processes", done, workers=processes, on_wait=wait)
    finally:
        for name, task in tasks.items():  # an error or an interruption: not finished
            task.close(f"{name}: not finished")
        if manager is not None:
            manager.shutdown()
    return phases


def _show_events(queue: Any, tasks: dict[str, display.ProgressTask]) -> None:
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


# ---------------------------------------------------------------------- executor: dask
def _dask_variant(
    study: Study, variant: Variant, out: str, backend: str, final_out: str
) -> tuple[str, dict[str, float]]:
    phases, _ = _run_variant(study, variant, Path(out), backend, Path(final_out), progress=False)
    return variant.file, phases


def _dask(
    study: Study,
    variants: list[Variant],
    out: Path,
    workers: int,
    backend: str,
    final_out: Path,
    scheduler: str | None,
) -> dict[str, dict[str, float]]:
    """Run ``variants`` on the "dask" executor (:func:`execute`): a local cluster of
    ``workers`` processes on 127.0.0.1, or the scheduler at ``scheduler`` (its workers must
    see ``out``), the costliest first."""
    phases: dict[str, dict[str, float]] = {}

    def done(job: Job, value: tuple[str, dict[str, float]]) -> None:
        phases[value[0]] = value[1]

    jobs = [
        Job(v.file, _dask_variant, (study, v, str(out), backend, str(final_out)))
        for v in sorted(variants, key=lambda v: -v.cost)
    ]
    with dask_client(workers, scheduler) as client:
        execute(jobs, "dask", done, client=client)
    return phases


# ---------------------------------------------------------------------- results, figures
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


def _draw(figures: Sequence[Callable[[], Any]], processes: int) -> None:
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


# ---------------------------------------------------------------------- the runner
def run_study(
    study: Study,
    out: Path,
    *,
    executor: str | None = None,
    backend: str = "compiled",
    processes: int | None = None,
    progress: bool | None = None,
    meshcat: bool = False,
    scheduler: str | None = None,
    format: str = "npz",
) -> dict[str, Any]:
    """Run every variant of ``study`` and write all outputs into ``out`` (module doc); returns
    the metrics.

    ``executor``: "processes", "serial" or "dask" (default: the study's
    :attr:`Study.default_executor`); ``backend``: "compiled" (default) or "numpy" (the
    readable implementations) for the controller, the plant and the allocation
    (:mod:`eelume.study.runner`); ``processes``: worker processes of "processes" and "dask"
    (default :func:`worker_count`); ``meshcat``: also a self-contained HTML replay per
    variant; ``scheduler``: the address of a running Dask scheduler ("dask"); ``format``:
    the result files' format, "npz" (default) or "zarr" (:data:`FORMATS`, names by
    :func:`stored_name`; the study's metrics, figures and report see the same results by the
    variants' names whatever the format; the manifest's inputs say which). OutputError
    (before simulating) if ``out`` cannot be written."""
    executor = study.default_executor if executor is None else executor
    _check_run_options(executor, processes, format)
    study.check()
    # the variants as saved: the same variants, their files in the run's format
    names = {v.file: stored_name(v.file, format) for v in study.variants()}
    variants = [dataclasses.replace(v, file=names[v.file]) for v in study.variants()]
    inputs = {**study.inputs(backend), "format": format}
    with RunDirectory(out, inputs=inputs) as run:
        show = display.mode() != "off" if progress is None else progress
        n = processes or worker_count([v.cost for v in variants], os.cpu_count() or 1)
        watch = _Stopwatch()
        runs, kept = _simulate_variants(study, variants, run, executor, n, show, backend, scheduler)
        watch.lap("runs")
        kill_point("results")
        saved = [run.path(v.file) for v in variants if v.file not in kept]
        with display.phase(f"loading {len(saved)} results"):
            loaded = {**load_results(saved, n), **kept}
        # the study sees its variants' results and wall times by their own names
        results = {name: loaded[disk] for name, disk in names.items()}
        walls = {name: runs[disk]["simulate"] for name, disk in names.items()}
        watch.lap("load")
        with display.phase("computing the metrics"):
            metrics = study.metrics(results, walls, backend)
            figures = study.figures(results, metrics, run.staging)
        watch.lap("metrics")
        with display.phase(f"drawing {len(figures)} figures"):
            _draw(figures, n)
        watch.lap("figures")
        kill_point("figures")
        metrics["total_wall_time_s"] = watch.total()
        # where the wall time went: the runs (each one's build, simulation and save), then,
        # in this process, loading the results, the metrics and the figures
        metrics["phases_wall_time_s"] = {**watch.phases, "per_run": runs}
        run.path("metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        kill_point("report")
        run.path("report.md").write_text(study.report(metrics))
        if meshcat:
            _write_replays(study, names, run)
        run.commit()
    return metrics


def _check_run_options(executor: str, processes: int | None, format: str) -> None:
    """ParameterError for an unknown executor or format or a bad ``processes``; the zarr
    extra's error for ``format="zarr"`` without it (before anything is simulated)."""
    if executor not in EXECUTORS:
        raise ParameterError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if processes is not None and processes < 1:
        raise ParameterError(f"processes must be a positive integer, got {processes}")
    if format not in FORMATS:
        raise ParameterError(f"format must be one of {tuple(FORMATS)}, got {format!r}")
    if format == "zarr":
        from eelume.extras import require_extra

        require_extra("zarr", f"run_study(format='zarr'): {ZARR_SUFFIX} result files")


class _Stopwatch:
    """The wall time [s] of each phase of a run (:attr:`phases`, in the order they ended),
    from its creation."""

    def __init__(self) -> None:
        self.start = time.perf_counter()
        self.phases: dict[str, float] = {}

    def lap(self, phase: str) -> None:
        """End ``phase``: its time is what passed since the previous phase ended."""
        self.phases[phase] = time.perf_counter() - self.start - sum(self.phases.values())

    def total(self) -> float:
        """The wall time since the stopwatch was created."""
        return time.perf_counter() - self.start


def _simulate_variants(
    study: Study,
    variants: list[Variant],
    run: RunDirectory,
    executor: str,
    n: int,
    show: bool,
    backend: str,
    scheduler: str | None,
) -> tuple[dict[str, dict[str, float]], dict[str, SimulationResult]]:
    """Simulate ``variants`` on ``executor`` with ``n`` workers, each result saved into the
    run directory: each variant's wall times by file, and the results kept in memory (a
    serial run whose study reduces what it simulated, not its saved files)."""
    if executor == "dask":
        return _dask(study, variants, run.staging, n, backend, run.out, scheduler), {}
    if executor == "processes" and n > 1:
        return _parallel(study, variants, run.staging, n, show, backend, run.out), {}
    runs: dict[str, dict[str, float]] = {}
    kept: dict[str, SimulationResult] = {}

    def done(job: Job, value: tuple[dict[str, float], SimulationResult]) -> None:
        runs[job.key] = value[0]
        if not study.reduce_saved:
            kept[job.key] = value[1]

    # in this process: the simulator shows its own progress
    run_here = functools.partial(_run_variant, progress=show)
    jobs = [Job(v.file, run_here, (study, v, run.staging, backend, run.out)) for v in variants]
    execute(jobs, "serial", done)
    return runs, kept


def _write_replays(study: Study, names: dict[str, str], run: RunDirectory) -> None:
    """A self-contained HTML meshcat replay of each of the study's replays (by stored name)."""
    from eelume.viz.viewer import replay

    for file in study.replays():
        disk = names.get(file, file)
        replay(run.path(disk), html=run.path(result_stem(disk) + ".html"))
