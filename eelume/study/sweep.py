"""Monte-Carlo sweeps of the study on Dask (``eelume sweep SPEC.toml``).

Each (sample, law) of a :class:`~eelume.study.sweep_spec.SweepSpec` is one closed-loop
simulation on the compiled backend (:func:`run_sample`), reduced to one row of parameters and
metrics (:data:`METRICS`, the study's metrics plus ``status`` ok | diverged | failed, the
``error`` message, ``success``) and Theorem 3 checked on the run per level after the transient
(:data:`THEOREM3_METRICS`, :data:`THEOREM3_FLAGS`; :func:`eelume.study.theorem3.check_theorem3`:
Assumption 5's premise, its margin, the bound on s_i and the observed s_i). The rows are
computed by the study runner's executor layer (:func:`eelume.study.study.execute`, the one
that runs the variants of :func:`~eelume.study.study.run_study`): ``"dask"`` (default) as
``dask.distributed`` tasks on a ``LocalCluster`` of one single-threaded worker process per core,
or on an existing cluster (``scheduler=`` address, started with ``dask scheduler`` and
``dask worker``); ``"processes"`` or ``"serial"`` on this machine without Dask's cluster.
Every run's setup goes through :func:`~eelume.study.setup.build_setup` and
:func:`~eelume.study.runner.simulator`, so samples that differ in numbers only share one
compiled library (the disk cache is keyed by structure).

Design: one executor layer, two directory disciplines. A study's run directory
(:class:`~eelume.study.rundir.RunDirectory`) is replaced as a whole, its manifest written last,
because its metrics, figures and report are computed from all variants together; a sweep's
directory is append-only, because its product is the row of each sample and a sweep of
thousands of samples must resume after any interruption without recomputing a finished row.
Both are locked by :class:`~eelume.study.rundir.DirectoryLock` and write every file under a
temporary name first; the sweep's manifest (the spec's hash) is written first instead of last,
so a directory never mixes the rows of two specs.

Nothing is lost (the output directory, :func:`run_sweep`):

* ``sweep.json`` -- the spec's hash and text, written first; a directory of another spec (or
  another version of it) is refused, so results of two specs never mix;
* ``parts/<sample>-<law>.parquet`` -- one file per finished row, written atomically (temporary
  file, then rename) by the driver as soon as its task finishes: a crash or Ctrl-C keeps every
  finished row, never a half-written one; together they are the results table
  (:func:`read_results`);
* ``results.parquet`` -- the whole table sorted by (sample, law), written when the sweep is
  complete;
* ``timeseries/<sample>-<law>.npz`` -- the full time series of the spec's ``timeseries``
  samples (:class:`~eelume.sim.result.SimulationResult`; written by the worker, so the workers
  of a remote cluster need the directory on a shared file system).

Re-running the same command resumes: a row whose key (spec hash, sample index, law) is present
is not recomputed; a part that does not read (truncated, garbage) is removed and computed again,
and the log says so; a part that holds another row, or a file in ``parts/`` that is no part of
this sweep, is an OutputError naming the file. The directory is locked while a sweep runs
(:class:`~eelume.study.rundir.DirectoryLock`, as ``eelume paper`` locks its run directory): a
second sweep into it is refused. The local cluster (its scheduler, workers and dashboard)
listens on 127.0.0.1 only unless ``dashboard=`` opens the dashboard. A sample that raises or
diverges is a row with its message, never dropped.
A worker that is lost takes its running task with it; the scheduler gives it to another worker
(Dask's ``allowed-failures``). Deterministic: a row depends only on the spec, the sample index
and the law (the scenario's seeds; no shared state), so 1 worker, 2 workers and an in-process
:func:`run_sample` give bit-identical metrics.
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from eelume import progress as display
from eelume.errors import (
    DivergenceError,
    OutputError,
    ParameterError,
    ScenarioError,
    ServerError,
)
from eelume.extras import require_extra
from eelume.sim.result import RESULT_SUFFIX
from eelume.study.metrics import law_metrics
from eelume.study.runner import run_law, simulator
from eelume.study.scenario import TASKS
from eelume.study.setup import build_setup
from eelume.study.study import EXECUTORS, Job, dask_client, execute
from eelume.study.sweep_spec import SweepSpec
from eelume.study.theorem3 import check_theorem3

__all__ = [
    "KEY",
    "METRICS",
    "THEOREM3_FLAGS",
    "THEOREM3_METRICS",
    "SweepSummary",
    "read_results",
    "run_sample",
    "run_sweep",
]

MANIFEST = "sweep.json"
PARTS = "parts"
RESULTS = "results.parquet"
TIMESERIES = "timeseries"
KEY = ("spec_hash", "sample", "law")
_TASK_METRICS = ("rms_after_transient", "max_after_transient", "final", "max_transient")
#: The float metrics of a row (NaN for a sample that failed or diverged); the error norms of
#: every task [m or rad], then the actuators [N, N m] (commanded, before saturation), the share
#: of saturated samples and the chattering measure of :func:`eelume.study.metrics.law_metrics`.
METRICS: tuple[str, ...] = (
    *(f"{task}.{name}" for task in TASKS for name in _TASK_METRICS),
    "max_thrust_N",
    "max_joint_torque_Nm",
    "max_thrust_after_transient_N",
    "rms_thrust_after_transient_N",
    "saturated_fraction",
    "chattering_N_per_step",
)
#: Theorem 3 on every level after the transient (:func:`eelume.study.theorem3.check_theorem3`,
#: NaN for a task the scenario does not have or a sample that failed or diverged): ``L`` the
#: largest |f_i,j| of the lumped disturbance of (46a) [N or N m], ``L_plant`` the same without
#: the actuation shortfall (model error and external force only), ``ratio`` max_j L_i,j /
#: K_S,i,j (inf for a law without K_S), ``margin`` min_j (K_S,i,j - L_i,j) [N or N m],
#: ``bound`` the ultimate bound on ||s_i|| and ``observed`` the largest ||s_i|| after the
#: transient [m/s or rad/s].
THEOREM3_METRICS: tuple[str, ...] = tuple(
    f"{task}.theorem3_{name}"
    for task in TASKS
    for name in ("L", "L_plant", "ratio", "margin", "bound", "observed")
)
#: Per level: ``premise`` (K_S,i,j > L_i,j on every axis: Assumption 5 holds with K_S),
#: ``within`` (every logged s_i after the transient inside the ultimate bound, in norm and per
#: axis) and ``within_envelope`` (inside the time-resolved bound from V_i at the end of the
#: transient); both False where the premise fails.
THEOREM3_FLAGS: tuple[str, ...] = tuple(
    f"{task}.theorem3_{name}" for task in TASKS for name in ("premise", "within", "within_envelope")
)
_FLAGS = ("transient_over", "diverged", "success", *THEOREM3_FLAGS)
#: Where the local cluster's dashboard listens: loopback only, any free port
#: (``eelume sweep --dashboard HOST:PORT`` opens it).
DASHBOARD = "127.0.0.1:0"
#: A Dask scheduler address: [PROTOCOL://]HOST[:PORT].
_ADDRESS = re.compile(
    r"(?:(?:tcp|tls|ws|wss|ucx)://)?(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+)(?::\d{1,5})?"
)
_STATUS = ("ok", "diverged", "failed")


def _row(spec: SweepSpec, index: int, law: str, error: str = "") -> dict[str, Any]:
    """A row without metrics (status "failed" if ``error`` is given, else "ok")."""
    row: dict[str, Any] = {"spec_hash": spec.hash, "sample": index, "law": law}
    row |= spec.values(index)
    row |= {name: math.nan for name in (*METRICS, *THEOREM3_METRICS)}
    row |= {name: False for name in _FLAGS}
    row |= {"status": "failed" if error else "ok", "error": error}
    return row | {"simulated_s": 0.0, "wall_time_s": 0.0, "theorem3_wall_time_s": 0.0}


def run_sample(spec: SweepSpec, index: int, law: str, out: str | None = None) -> dict[str, Any]:
    """The row of sample ``index`` under ``law``: its key, parameter values, metrics, status
    and error message (never raises for a failing simulation). ``out``: the sweep directory,
    where the time series of the spec's ``timeseries`` samples are saved."""
    row = _row(spec, index, law)
    start = time.perf_counter()
    try:
        sc = spec.scenario(index)
        setup = build_setup(sc)
        sim = simulator(setup, law, optimisation=spec.flags)
        result, wall = run_law(setup, law, progress=False, sim=sim)
        row["simulated_s"] = float(result.t[-1])
        if out is not None and index in spec.timeseries:
            result.save(Path(out) / TIMESERIES / f"{index:06d}-{law}{RESULT_SUFFIX}")
        m: dict[str, Any] = law_metrics(result, sc, len(setup.plant.thruster_names), wall)
        for task, block in m["tasks"].items():
            for name in _TASK_METRICS:
                row[f"{task}.{name}"] = float(block[name])
        for name in METRICS[len(TASKS) * len(_TASK_METRICS) :]:
            row[name] = float(m[name])
        row["transient_over"] = bool(m["transient_over"])
        row["success"] = bool(row["ee_position.max_after_transient"] < spec.tolerance)
        check_start = time.perf_counter()
        start_s = min(sc.simulation.motion_start, float(result.t[-1]))
        row |= _theorem3(result, sim, start_s, spec.flags)
        row["theorem3_wall_time_s"] = time.perf_counter() - check_start
    except DivergenceError as exc:
        row |= {"status": "diverged", "diverged": True, "error": str(exc)}
        partial: Any = exc.result
        if partial is not None and len(partial):
            row["simulated_s"] = float(partial.t[-1])
    except Exception as exc:  # recorded, never dropped: the row says what went wrong
        row |= {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
    row["wall_time_s"] = time.perf_counter() - start
    return row


def _theorem3(result: Any, sim: Any, start: float, flags: tuple[str, ...] | None) -> dict[str, Any]:
    """The THEOREM3 columns of a run from ``start`` [s] on (the end of the transient, or the
    last sample of a shorter run), its row function compiled with ``flags``."""
    checks = check_theorem3(
        result, sim.controller, sim.plant, start=start, tau_ext=sim.tau_ext, optimisation=flags
    )
    out: dict[str, Any] = {}
    for c in checks:
        out |= {
            f"{c.name}.theorem3_L": float(c.L.max()),
            f"{c.name}.theorem3_L_plant": float(c.L_plant.max()),
            f"{c.name}.theorem3_ratio": c.ratio,
            f"{c.name}.theorem3_margin": c.margin,
            f"{c.name}.theorem3_bound": c.bound,
            f"{c.name}.theorem3_observed": c.observed,
            f"{c.name}.theorem3_premise": c.premise,
            f"{c.name}.theorem3_within": c.within,
            f"{c.name}.theorem3_within_envelope": c.within_envelope,
        }
    return out


def _schema(spec: SweepSpec) -> Any:
    require_extra("sweep", "a sweep's results and cluster", ("pyarrow",))
    import pyarrow as pa

    fields = [
        pa.field("spec_hash", pa.string()),
        pa.field("sample", pa.int64()),
        pa.field("law", pa.string()),
        *(pa.field(p.path, pa.float64()) for p in spec.parameters),
        *(pa.field(name, pa.float64()) for name in (*METRICS, *THEOREM3_METRICS)),
        *(pa.field(name, pa.bool_()) for name in _FLAGS),
        pa.field("status", pa.string()),
        pa.field("error", pa.string()),
        pa.field("simulated_s", pa.float64()),
        pa.field("wall_time_s", pa.float64()),
        pa.field("theorem3_wall_time_s", pa.float64()),
    ]
    return pa.schema(fields, metadata={"eelume_sweep": spec.name, "spec_hash": spec.hash})


def _part(out: Path, index: int, law: str) -> Path:
    return out / PARTS / f"{index:06d}-{law}.parquet"


def _write_atomic(table: Any, path: Path) -> None:
    require_extra("sweep", "a sweep's results and cluster", ("pyarrow",))
    import pyarrow.parquet as pq

    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        pq.write_table(table, tmp)
        with tmp.open("rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _write_row(spec: SweepSpec, out: Path, row: dict[str, Any]) -> None:
    require_extra("sweep", "a sweep's results and cluster", ("pyarrow",))
    import pyarrow as pa

    _write_atomic(
        pa.Table.from_pylist([row], schema=_schema(spec)), _part(out, row["sample"], row["law"])
    )


def read_results(out: str | Path, *, as_: str = "arrow") -> Any:
    """The results table of a sweep directory (every finished row, sorted by sample and law),
    complete or not: ``as_="arrow"`` a ``pyarrow.Table``, ``as_="pandas"`` a
    ``pandas.DataFrame`` (one column per parameter and metric, ``sample`` and ``law`` as
    columns; needs pandas). ParameterError for another ``as_`` or pandas missing."""
    if as_ not in ("arrow", "pandas"):
        raise ParameterError(f"read_results: as_ must be 'arrow' or 'pandas', got {as_!r}")
    require_extra("sweep", "a sweep's results and cluster", ("pyarrow",))
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out)
    files = sorted((out / PARTS).glob("*.parquet"))
    if not files:
        raise OutputError(f"{out}: no finished sample (no {PARTS}/*.parquet)")
    tables = []
    for f in files:
        try:
            tables.append(pq.read_table(f))
        except (OSError, ValueError, pa.ArrowException) as exc:
            raise OutputError(f"{f}: not a readable Parquet part ({exc})") from exc
    try:
        table = pa.concat_tables(tables)
    except pa.ArrowException as exc:
        raise OutputError(f"{out}/{PARTS}: parts of different sweeps ({exc})") from exc
    table = table.sort_by([("sample", "ascending"), ("law", "ascending")])
    if as_ == "arrow":
        return table
    try:
        return table.to_pandas()
    except ImportError as exc:  # pyarrow imports pandas here
        raise ParameterError(
            "read_results(..., as_='pandas') needs pandas (pip install pandas)"
        ) from exc


def _check_part(spec: SweepSpec, path: Path, index: int, law: str) -> bool:
    """Whether the part ``path`` is the finished row (index, law) of ``spec``: False if it does
    not read (truncated, garbage: to be recomputed); OutputError naming the file if it is a
    row of another spec or of another sample (it is never silently replaced)."""
    require_extra("sweep", "a sweep's results and cluster", ("pyarrow",))
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
        rows = table.select(list(KEY)).to_pylist()
    except (OSError, ValueError, pa.ArrowException, KeyError):  # ValueError: bad UTF-8 too
        return False
    if rows != [{"spec_hash": spec.hash, "sample": index, "law": law}]:
        found = rows[0] if len(rows) == 1 else f"{len(rows)} rows"
        raise OutputError(
            f"{path}: not the row (sample {index}, {law}) of this sweep spec (hash "
            f"{spec.hash[:12]}): holds {found}; remove the file or choose another --out"
        )
    if table.schema.remove_metadata() != _schema(spec).remove_metadata():
        raise OutputError(
            f"{path}: its columns are not those of this sweep spec; remove the file or choose "
            "another --out"
        )
    return True


def _prepare(
    spec: SweepSpec, out: Path, say: Callable[[str], None] = print
) -> set[tuple[int, str]]:
    """Create or check the directory; the (sample, law) rows already finished (a part that
    does not read is removed, said, and computed again)."""
    manifest = out / MANIFEST
    if manifest.is_file():
        try:
            old = json.loads(manifest.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise OutputError(f"{manifest}: unreadable ({exc}); choose another --out") from exc
        if old.get("spec_hash") != spec.hash:
            raise OutputError(
                f"{out} holds the results of another sweep spec (hash "
                f"{str(old.get('spec_hash'))[:12]}, this one {spec.hash[:12]}): choose another "
                "--out, or delete it"
            )
    elif out.exists() and any(out.iterdir()):
        raise OutputError(
            f"{out} exists and is no sweep directory (no {MANIFEST}); choose another --out"
        )
    try:
        (out / PARTS).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"--out {out}: cannot create {out / PARTS}: {exc}") from exc
    if not manifest.is_file():
        text = json.dumps(
            {
                "format": "eelume-sweep-results/1",
                "spec_hash": spec.hash,
                "spec": spec.source,
                "spec_text": Path(spec.source).read_text(encoding="utf-8"),
                "samples": spec.samples,
                "laws": list(spec.laws),
            },
            indent=1,
        )
        tmp = manifest.with_name(f".{MANIFEST}.{os.getpid()}.tmp")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, manifest)
    for stale in (out / PARTS).glob(".*.tmp"):  # of a writer that was killed (never renamed)
        stale.unlink(missing_ok=True)
    done = set()
    for f in (out / PARTS).glob("*.parquet"):
        index, _, law = f.stem.partition("-")
        if not (index.isdigit() and law in spec.laws and int(index) < spec.samples):
            raise OutputError(
                f"{f}: not a part of this sweep (no sample {index!r} of law {law!r}); remove "
                "the file or choose another --out"
            )
        if _check_part(spec, f, int(index), law):
            done.add((int(index), law))
        else:
            say(f"eelume sweep: {f} does not read (truncated or corrupt): removed, recomputed")
            f.unlink(missing_ok=True)
    return done


@dataclass
class SweepSummary:
    """What :func:`run_sweep` did: rows in the table by status, rows computed by this call."""

    total: int
    computed: int
    skipped: int
    ok: int
    diverged: int
    failed: int
    wall_time_s: float

    @property
    def complete(self) -> bool:
        return self.ok + self.diverged + self.failed == self.total


class _Bar:
    """The sweep's progress from its first second: runs done / running on a worker / queued
    (:mod:`eelume.progress`: a live bar on a terminal; otherwise a line per finished row and a
    status line every :data:`~eelume.progress.PLAIN_INTERVAL` seconds)."""

    def __init__(self, total: int, done: int, enabled: bool) -> None:
        self.total, self.done, self.before = total, done, done
        self.enabled = enabled and display.mode() != "off"
        self.submitted = self.running = 0
        self.task = display.ProgressTask("eelume sweep", total) if self.enabled else None
        self._said = time.perf_counter()
        self._text = ""

    def counts(self) -> str:
        queued = max(self.submitted - self.running - (self.done - self.before), 0)
        return (
            f"{self.done}/{self.total} done, {self.running} running, {queued} queued "
            f"({self.submitted} submitted)"
        )

    def status(self, submitted: int, running: int) -> None:
        """The runs submitted so far and those running on a worker now."""
        self.submitted, self.running = submitted, running
        if self.task is None:
            return
        text = f"eelume sweep: {self.counts()}"
        if self.task.mode == "rich":
            if text != self._text:
                self.task.describe(text)
                self._text = text
            self.task.update(self.done)
        elif time.perf_counter() - self._said >= display.PLAIN_INTERVAL or not self._text:
            self._said = time.perf_counter()
            self._text = text
            elapsed = display.duration_text(self._said - self.task.start)
            display.log.info("%s, elapsed %s", text, elapsed)

    def update(self, row: dict[str, Any]) -> None:
        """One row finished."""
        self.done += 1
        if self.task is None:
            return
        what = f"sample {row['sample']} {row['law']}: {row['status']} ({row['wall_time_s']:.1f} s)"
        if self.task.mode == "rich":
            self.task.update(self.done)
            self.task.describe(f"eelume sweep: {self.counts()}; last: {what}")
        else:
            display.log.info("%d/%d %s", self.done, self.total, what)

    def close(self) -> None:
        if self.task is not None:
            self.task.close(f"eelume sweep: {self.counts()}")


def run_sweep(
    spec: SweepSpec,
    out: str | Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
    dashboard: str = DASHBOARD,
    connect_timeout: float = 10.0,
    executor: str = "dask",
) -> SweepSummary:
    """Run every unfinished (sample, law) of ``spec`` on Dask, appending each finished row to
    ``out`` (module doc). ``scheduler``: the address of an existing cluster (default: a
    ``LocalCluster`` of ``workers`` single-threaded processes, default one per core, whose
    scheduler, workers and dashboard listen on 127.0.0.1; ``dashboard``: HOST:PORT of the
    dashboard, e.g. ``0.0.0.0:8787`` to open it to the network). ``out`` is locked while the
    sweep runs (:class:`~eelume.study.rundir.DirectoryLock`): a second sweep into it is
    refused. A scheduler that does not answer within ``connect_timeout`` seconds is a
    ServerError, raised before the directory is created. ``executor``: "dask" (default),
    "processes" (``workers`` forked processes) or "serial" (this process), the executors of
    :func:`eelume.study.study.execute`; the last two take no ``scheduler`` or
    ``dashboard``."""
    from eelume.study.rundir import DirectoryLock

    say = log or (lambda text: print(text, file=sys.stderr))
    out = Path(out)
    start = time.perf_counter()
    if workers is not None and workers < 1:
        raise ScenarioError(f"--workers must be a positive integer, got {workers}")
    if scheduler is not None and workers is not None:
        raise ScenarioError("--workers starts a local cluster: it takes no --scheduler")
    if scheduler is not None and dashboard != DASHBOARD:
        raise ScenarioError("--dashboard is the local cluster's: it takes no --scheduler")
    if executor not in EXECUTORS:
        raise ParameterError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if executor != "dask" and (scheduler is not None or dashboard != DASHBOARD):
        raise ScenarioError(f"executor {executor!r} runs here: it takes no scheduler or dashboard")
    _check_out(out)
    _check_dashboard(dashboard)
    client = None if scheduler is None else _connect(scheduler, connect_timeout)
    try:
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"--out {out}: cannot create {out.parent}: {exc}") from exc
        with DirectoryLock(out):
            done = _prepare(spec, out, say)
            todo = [
                (i, law) for i in range(spec.samples) for law in spec.laws if (i, law) not in done
            ]
            total = spec.samples * len(spec.laws)
            say(
                f"eelume sweep: {spec.name!r} ({spec.hash[:12]}), {spec.samples} samples x "
                f"{len(spec.laws)} laws = {total} runs; {len(done)} finished before, "
                f"{len(todo)} to run"
            )
            if todo:
                bar = _Bar(total, len(done), progress)
                _compute(spec, out, todo, client, workers, dashboard, bar, say, executor)
            return _finish(spec, out, total, todo, done, start)
    finally:
        if client is not None:
            client.close()


def _check_out(out: Path) -> None:
    """OutputError if ``out`` is a file or lies under one."""
    ancestor = out.absolute()
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        what = "is a file" if ancestor == out.absolute() else f"lies under the file {ancestor}"
        raise OutputError(f"--out {out}: {what}, not a directory")


def _check_dashboard(address: str) -> None:
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or int(port) > 65535 or any(c.isspace() for c in host):
        raise ScenarioError(
            f"--dashboard must be HOST:PORT (e.g. 127.0.0.1:8787, or 0.0.0.0:8787 to open it "
            f"to the network; port 0: any free port), got {address!r}"
        )


def _connect(scheduler: str, timeout: float) -> Any:
    """A client of the Dask scheduler at ``scheduler`` (ServerError: not an address, or no
    answer within ``timeout`` seconds)."""
    if not _ADDRESS.fullmatch(scheduler):
        raise ServerError(
            f"--scheduler must be a Dask scheduler address such as tcp://HOST:8786, got "
            f"{scheduler!r}"
        )
    require_extra("sweep", "a sweep's results and cluster", ("distributed",))
    from distributed import Client

    try:
        return Client(scheduler, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ServerError(
            f"--scheduler {scheduler}: no Dask scheduler answers there within {timeout:g} s "
            f"({type(exc).__name__}: {exc})"
        ) from exc


def _finish(
    spec: SweepSpec,
    out: Path,
    total: int,
    todo: list[tuple[int, str]],
    done: set[tuple[int, str]],
    start: float,
) -> SweepSummary:
    table = read_results(out)
    status = table.column("status").to_pylist()
    summary = SweepSummary(
        total=total,
        computed=len(todo),
        skipped=len(done),
        ok=status.count("ok"),
        diverged=status.count("diverged"),
        failed=status.count("failed"),
        wall_time_s=time.perf_counter() - start,
    )
    keys = list(
        zip(table.column("sample").to_pylist(), table.column("law").to_pylist(), strict=True)
    )
    if len(set(keys)) != len(keys) or set(table.column("spec_hash").to_pylist()) != {spec.hash}:
        raise OutputError(f"{out}/{PARTS}: duplicate rows or rows of another spec")
    if summary.complete:
        _write_atomic(table, out / RESULTS)
    return summary


#: Seconds between two looks at the cluster while no row finishes (the progress counts).
STATUS_PERIOD = 1.0


def _compute(
    spec: SweepSpec,
    out: Path,
    todo: list[tuple[int, str]],
    remote: Any,
    workers: int | None,
    dashboard: str,
    bar: _Bar,
    say: Callable[[str], None],
    executor: str = "dask",
) -> None:
    """Compute the rows ``todo`` on the study runner's ``executor``
    (:func:`eelume.study.study.execute`) and write each one as it finishes."""
    n = workers or os.cpu_count() or 1
    where = str(out.resolve())
    jobs = [
        Job(f"sweep-{spec.hash[:12]}-{i}-{law}", run_sample, (spec, i, law, where))
        for i, law in todo
    ]

    def done(job: Job, row: dict[str, Any]) -> None:
        _write_row(spec, out, row)
        bar.update(row)

    def lost(job: Job, exc: Exception) -> dict[str, Any]:
        # the task itself was lost, e.g. it crashed its workers more often than Dask allows
        # (run_sample never raises): a row too
        _, i, law, _ = job.args
        return _row(spec, i, law, f"{type(exc).__name__}: {exc}")

    def wait(running: int | None) -> None:
        bar.status(len(jobs), running or 0)

    try:
        if executor != "dask":
            say(
                f"eelume sweep: {executor} executor"
                + (f", {n} processes" if executor == "processes" else "")
            )
            bar.status(len(jobs), 0)
            execute(
                jobs, executor, done, workers=n, on_error=lost, on_wait=wait, poll=STATUS_PERIOD
            )
            return
        with dask_client(n, remote, dashboard) as client:
            say(
                f"eelume sweep: local cluster of {n} worker processes"
                if remote is None
                else f"eelume sweep: cluster at {client.scheduler.address}"
            )
            link = (
                client.dashboard_link
                if "dashboard" in client.scheduler_info().get("services", {})
                else None
            )
            say(
                f"eelume sweep: Dask dashboard {link}"
                if link
                else "eelume sweep: no Dask dashboard (pip install bokeh)"
            )
            bar.status(len(jobs), 0)
            execute(
                jobs, "dask", done, client=client, on_error=lost, on_wait=wait, poll=STATUS_PERIOD
            )
    finally:
        bar.close()
