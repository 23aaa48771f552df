"""``eelume sweep`` on dask.distributed: a sweep on a LocalCluster of 2
worker processes equals the same samples run one by one in-process, bit for bit; a worker
killed mid-sweep loses nothing; an interrupted sweep resumes without recomputing or
duplicating; a failing sample is a row with its error and the exit code says so; bad specs
name the key. Short runs (0.5-1 s simulated, one law) on the shared compile cache."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")
psutil = pytest.importorskip("psutil")

from eelume import codegen  # noqa: E402
from eelume.cli import main  # noqa: E402
from eelume.errors import OutputError, ScenarioError  # noqa: E402
from eelume.study import sweep  # noqa: E402
from eelume.study.sweep_spec import load_sweep_spec  # noqa: E402

SPEC = """format = "eelume-sweep/1"
kind = "sweep"
name = "tiny"
laws = ["sliding"]
seed = 3
samples = {samples}
timeseries = [1]
[set]
"simulation.duration_s" = {duration}
[parameters."simulation.control_period_s"]
grid = [0.001, 0.002]
[parameters."initial_state.base_position_offset_m[0]"]
distribution = "uniform"
low = 0.0
high = 0.3
[parameters."initial_state.joint_offset_deg"]
distribution = "normal"
mean = 1.0
std = 0.5
"""

# Run the CLI in a child whose Ctrl-C is Python's KeyboardInterrupt even if this process
# ignores SIGINT (as background jobs do).
CHILD = (
    "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "from eelume.cli import main; sys.exit(main(sys.argv[1:]))"
)


def _spec(tmp_path: Path, samples: int = 6, duration: float = 0.5, text: str = SPEC) -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(text.format(samples=samples, duration=duration), encoding="utf-8")
    return path


def _same(a: object, b: object) -> bool:
    return a == b or (
        isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)
    )


def _rows(out: Path) -> list[dict]:
    return sweep.read_results(out).to_pylist()


def test_six_samples_on_two_workers_equal_in_process_runs(tmp_path: Path) -> None:
    spec = load_sweep_spec(_spec(tmp_path))
    out = tmp_path / "out"
    summary = sweep.run_sweep(spec, out, workers=2, progress=False)
    assert (summary.total, summary.computed, summary.ok) == (6, 6, 6)
    assert (out / sweep.RESULTS).is_file()
    rows = _rows(out)
    assert [(r["sample"], r["law"]) for r in rows] == [(i, "sliding") for i in range(6)]
    # the grid (slowest: first parameter) and the seeded draws are in the rows
    assert [r["simulation.control_period_s"] for r in rows] == [0.001, 0.002] * 3
    assert len({r["initial_state.base_position_offset_m[0]"] for r in rows}) == 6
    codegen.clear_memo()  # forgotten in this process: found again as a new worker finds it
    for r in rows:
        ref = sweep.run_sample(spec, r["sample"], r["law"])
        names = (*sweep.METRICS, *sweep.THEOREM3_METRICS, *sweep.THEOREM3_FLAGS)
        for name in (*names, "status", "error", "success", "simulated_s"):
            assert _same(r[name], ref[name]), (r["sample"], name, r[name], ref[name])
        assert r["status"] == "ok" and r["simulated_s"] == 0.5
        # Theorem 3 on the last row (the run ends before the transient): the sliding law has
        # no K_S, so the premise fails with a negative margin; s_i is observed
        for task in ("ee_position", "ee_orientation", "joints"):
            assert r[f"{task}.theorem3_L"] > 0 and r[f"{task}.theorem3_margin"] < 0
            assert not r[f"{task}.theorem3_premise"] and math.isnan(r[f"{task}.theorem3_bound"])
            assert r[f"{task}.theorem3_observed"] > 0
    # the samples differ (the offsets are drawn): the metrics do too
    assert len({r["ee_position.max_transient"] for r in rows}) == 6
    # the full time series of the sample asked for, and of no other
    from eelume.sim.result import SimulationResult

    saved = sorted(p.name for p in (out / sweep.TIMESERIES).iterdir())
    assert saved == ["000001-sliding.npz"]
    series = SimulationResult.load(out / sweep.TIMESERIES / saved[0])
    assert len(series) == 501 and series.metadata["law"] == "sliding"
    # the robustness maps and the report of the complete sweep
    from eelume.study.robustness import write_maps

    written = {p.name for p in write_maps(spec, out)}
    assert {"success.png", "metrics.png", "theorem3.png", "report.md"} <= written
    assert any(name.startswith("map_") for name in written)  # the pairs' 2-D maps
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "6 samples x 1 laws = 6 closed-loop runs" in report
    assert "The premise holds on every level in 0 of 6 runs (sliding: 0)" in report
    # the same rows on the runner's serial executor (in this process, no cluster)
    here = tmp_path / "serial"
    serial = sweep.run_sweep(spec, here, executor="serial", progress=False)
    assert (serial.computed, serial.ok) == (6, 6)
    names = (*sweep.METRICS, *sweep.THEOREM3_METRICS, *sweep.THEOREM3_FLAGS, "status")
    for a, b in zip(rows, _rows(here), strict=True):
        assert all(_same(a[k], b[k]) for k in (*sweep.KEY, *names)), a["sample"]
    with pytest.raises(ScenarioError, match="takes no scheduler"):
        sweep.run_sweep(spec, here, executor="serial", scheduler="tcp://127.0.0.1:1")
    # running again computes nothing
    again = sweep.run_sweep(spec, out, workers=2, progress=False)
    assert (again.computed, again.skipped) == (0, 6)
    # another spec is refused in this directory
    other = load_sweep_spec(_spec(tmp_path, samples=5))
    with pytest.raises(OutputError, match="another sweep spec"):
        sweep.run_sweep(other, out, progress=False)


def _start(tmp_path: Path, spec: Path, out: Path) -> tuple[subprocess.Popen, Path]:
    log = tmp_path / f"{out.name}.log"
    with log.open("w") as fh:
        proc = subprocess.Popen(
            [sys.executable, "-c", CHILD, "sweep", str(spec), "--out", str(out), "--workers", "2"],
            stdout=fh,
            stderr=subprocess.STDOUT,
        )
    return proc, log


def _wait_for_parts(proc: subprocess.Popen, out: Path, n: int, log: Path) -> None:
    deadline = time.monotonic() + 180
    while len(list((out / sweep.PARTS).glob("*.parquet"))) < n:
        assert proc.poll() is None, log.read_text()
        assert time.monotonic() < deadline, log.read_text()
        time.sleep(0.05)


def _workers(proc: subprocess.Popen) -> list[psutil.Process]:
    """The Dask worker processes of the sweep ``proc`` (spawned by its nannies)."""
    return [
        p
        for p in psutil.Process(proc.pid).children(recursive=True)
        if "spawn_main" in " ".join(p.cmdline())
    ]


def test_killed_worker_loses_no_sample(tmp_path: Path) -> None:
    spec = _spec(tmp_path, samples=8, duration=1.0)
    out = tmp_path / "killed"
    proc, log = _start(tmp_path, spec, out)
    try:
        _wait_for_parts(proc, out, 1, log)
        workers = _workers(proc)
        assert len(workers) == 2, [p.cmdline() for p in workers]
        os.kill(workers[0].pid, signal.SIGKILL)
        rc = proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = log.read_text()
    assert rc == 0, text
    rows = _rows(out)
    assert sorted(r["sample"] for r in rows) == list(range(8))
    assert all(r["status"] == "ok" for r in rows)


def test_interrupted_sweep_resumes_without_recomputing(tmp_path: Path) -> None:
    samples = 8
    spec_path = _spec(tmp_path, samples=samples, duration=1.0)
    out = tmp_path / "interrupted"
    proc, log = _start(tmp_path, spec_path, out)
    try:
        _wait_for_parts(proc, out, 1, log)
        # the workers are held while Ctrl-C reaches the sweep, so that it cannot finish all
        # samples first however fast this machine is; they go on once it has stopped writing
        workers = _workers(proc)
        for p in workers:
            p.suspend()
        proc.send_signal(signal.SIGINT)
        time.sleep(0.5)
        for p in workers:
            p.resume()
        rc = proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == 130, log.read_text()
    parts = {p.name: p.stat() for p in (out / sweep.PARTS).iterdir()}
    assert 1 <= len(parts) < samples, sorted(parts)  # interrupted, no temporary file left
    assert not (out / sweep.RESULTS).exists()
    summary = sweep.run_sweep(load_sweep_spec(spec_path), out, workers=1, progress=False)
    assert (summary.skipped, summary.computed) == (len(parts), samples - len(parts))
    for name, st in parts.items():  # finished rows untouched
        now = (out / sweep.PARTS / name).stat()
        assert (now.st_ino, now.st_mtime_ns) == (st.st_ino, st.st_mtime_ns)
    rows = _rows(out)
    assert [r["sample"] for r in rows] == list(range(samples))  # complete, no duplicate
    assert len(sweep.read_results(out)) == samples


FAILING = """format = "eelume-sweep/1"
kind = "sweep"
name = "failing"
laws = ["impedance"]
[set]
"simulation.duration_s" = 0.2
"disturbance.generalized_force" = [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1.0]
[parameters."disturbance.scale"]
grid = [0.0, 1e6]
"""


def test_failing_sample_is_a_row_and_the_exit_code_says_so(tmp_path: Path, capsys) -> None:
    """A 1e6 N m torque on the last joint: the controller's model breaks down (a raise)."""
    spec = tmp_path / "failing.toml"
    spec.write_text(FAILING, encoding="utf-8")
    out = tmp_path / "failing"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1"]) == 1
    rows = _rows(out)
    assert rows[0]["status"] == "ok"
    bad = rows[1]
    assert bad["status"] in ("failed", "diverged") and not bad["success"]
    assert bad["error"] and math.isnan(bad["ee_position.max_after_transient"])
    assert "1 ok" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("old", "new", "needle"),
    [
        (
            '[parameters."initial_state.joint_offset_deg"]',
            '[parameters."plant.current_sped_m_s"]',
            "unknown key(s) ['current_sped_m_s'] in [plant]",
        ),
        (
            '[parameters."initial_state.joint_offset_deg"]',
            '[parameters."foo.bar"]',
            "unknown key(s) ['foo'] in [top level]",
        ),
        ("low = 0.0\nhigh = 0.3", "low = 0.3\nhigh = 0.3", "an empty range: low = 0.3"),
        ("samples = {samples}", "samples = -2", "key 'samples' must be an integer in [1,"),
        ("mean = 1.0\nstd = 0.5", "low = 1.0\nhigh = 2.0", "unknown key(s) ['high', 'low']"),
        ("mean = 1.0\nstd = 0.5", "mean = 1.0\nstd = -1.0", "joint_offset_deg\".std' must be > 0"),
        ('distribution = "normal"', 'distribution = "gauss"', "must be one of"),
        ("grid = [0.001, 0.002]", "grid = []", "grid' is empty"),
        (
            "grid = [0.001, 0.002]",
            "grid = [0.0015]",
            "control_period_s' must be an integer multiple",
        ),
        (
            '"initial_state.base_position_offset_m[0]"',
            '"initial_state.base_position_offset_m[7]"',
            "index 7 outside the 3 entries",
        ),
        ("mean = 1.0", "mean = 500.0", "'initial_state.joint_offset_deg' = 4"),
    ],
)
def test_bad_specs_name_the_key(tmp_path: Path, old: str, new: str, needle: str) -> None:
    assert old in SPEC
    path = _spec(tmp_path, text=SPEC.replace(old, new))
    with pytest.raises(ScenarioError) as err:
        load_sweep_spec(path)
    assert needle in str(err.value)
    assert str(path) in str(err.value)


def test_gains_saturation_and_sensing_are_sweepable(tmp_path: Path) -> None:
    """Existing scenario keys through the same paths: a gain on every entry, the saturation
    mode, a sensing delay (an integer key) and noise."""
    text = """format = "eelume-sweep/1"
kind = "sweep"
name = "keys"
samples = 2
[set]
"gains.ee_position.K_S[:]" = 30.0
"gains.joints.K[2]" = 12.5
"actuators.saturation" = "priority"
[parameters."sensing.delay_samples"]
grid = [0, 2]
[parameters."sensing.position_std_m"]
distribution = "log_uniform"
low = 1e-4
high = 1e-2
"""
    path = tmp_path / "keys.toml"
    path.write_text(text, encoding="utf-8")
    spec = load_sweep_spec(path)
    assert spec.samples == 2 and spec.laws == ("impedance", "sliding", "sliding_mode")
    sc = spec.scenario(1)
    assert sc.gains["ee_position"].K_S.tolist() == [30.0] * 3
    assert sc.gains["joints"].K[2] == 12.5 and sc.gains["joints"].K[1] == 10.0
    assert sc.actuators.saturation == "priority"
    assert sc.sensing.delay_samples == 2
    assert 1e-4 <= sc.sensing.position_std <= 1e-2
    assert sc.sensing.position_std == spec.values(1)["sensing.position_std_m"]
    assert spec.scenario(0).sensing.delay_samples == 0


def test_cli_reports_a_bad_spec(tmp_path: Path, capsys) -> None:
    path = _spec(tmp_path, text=SPEC.replace("samples = {samples}", "samples = 0"))
    assert main(["sweep", str(path), "--out", str(tmp_path / "x")]) == 2
    assert "key 'samples'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_cli_runs_a_sweep_on_local_processes_without_a_cluster(tmp_path: Path) -> None:
    """``--executor processes``: the study runner's process pool, the same rows as run here."""
    spec_path = _spec(tmp_path, samples=2)
    out = tmp_path / "processes"
    cmd = ["sweep", str(spec_path), "--out", str(out), "--executor", "processes"]
    assert main([*cmd, "--workers", "2"]) == 0
    spec = load_sweep_spec(spec_path)
    names = (*sweep.METRICS, *sweep.THEOREM3_METRICS, *sweep.THEOREM3_FLAGS, "status")
    for r in _rows(out):
        ref = sweep.run_sample(spec, r["sample"], r["law"])
        assert all(_same(r[k], ref[k]) for k in names), r["sample"]
    assert main([*cmd, "--scheduler", "tcp://127.0.0.1:1"]) == 2
