"""A run directory is never half-written or mixed with an older run (eelume.study.rundir):
staged beside ``out``, a manifest written last, swapped in; interrupted runs (a real child process
killed at a chosen moment of writing) leave the previous complete run intact."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from eelume.cli import main
from eelume.errors import OutputError
from eelume.sim.result import SimulationResult
from eelume.study.rundir import KILL_POINT_VARIABLE, MANIFEST, RunDirectory, verify

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

# what is tested is how a run directory is written, not the simulation: short sampled runs on
# the NumPy backend (nothing to trace or compile in the child processes)
SHORT = ["--duration", "0.05", "--processes", "1", "--sampled-only", "--backend", "numpy"]


def _manifest(out: Path) -> dict:
    return json.loads((out / MANIFEST).read_text())


@pytest.fixture(scope="module")
def complete_run(tmp_path_factory) -> Path:
    """One complete short run of two laws (copied by each test that needs it)."""
    out = tmp_path_factory.mktemp("runs") / "paper"
    assert main(["paper", *SHORT, "--laws", "impedance,sliding", "--out", str(out)]) == 0
    return out


def _copy(run: Path, tmp_path: Path) -> Path:
    out = tmp_path / "paper"
    shutil.copytree(run, out)
    return out


def test_a_run_is_complete_and_listed(complete_run):
    assert verify(complete_run) == []
    m = _manifest(complete_run)
    assert m["complete"] is True and m["format"] == "eelume-run/1"
    names = set(m["files"])
    assert {"impedance.npz", "sliding.npz", "metrics.json", "report.md", "fig3.png"} <= names
    assert m["inputs"]["laws"] == ["impedance", "sliding"]
    assert {"eelume-tpic", "pin", "casadi", "numpy", "python"} <= set(m["versions"])
    assert not list(complete_run.parent.glob(".paper.*"))  # no staging, lock or old run left


def test_a_later_run_replaces_the_whole_directory(complete_run, tmp_path):
    out = _copy(complete_run, tmp_path)
    assert main(["paper", *SHORT, "--laws", "impedance", "--out", str(out)]) == 0
    assert not (out / "sliding.npz").exists()  # the older run's file is not mixed in
    assert verify(out) == []
    assert list(_manifest(out)["inputs"]["laws"]) == ["impedance"]


def test_verify_reports_a_changed_or_foreign_file(complete_run, tmp_path):
    out = _copy(complete_run, tmp_path)
    (out / "report.md").write_text("edited")
    (out / "notes.txt").write_text("mine")
    problems = "\n".join(verify(out))
    assert "report.md: differs from the manifest" in problems
    assert "notes.txt: not part of the run" in problems
    assert "no manifest.json" in verify(tmp_path)[0]


@pytest.mark.parametrize("point", ["results", "figures", "report", "commit"])
def test_an_interrupted_run_leaves_the_previous_run_intact(complete_run, tmp_path, point):
    """A real `eelume paper` child process SIGKILLs itself at ``point`` while writing."""
    out = _copy(complete_run, tmp_path)
    before = _manifest(out)
    env = dict(os.environ, **{KILL_POINT_VARIABLE: point})
    cmd = [sys.executable, "-m", "eelume.cli", "paper", *SHORT, "--laws", "impedance"]
    proc = subprocess.run([*cmd, "--out", str(out)], env=env, capture_output=True, check=False)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()[-2000:]
    assert verify(out) == []  # the previous complete run, exactly
    assert _manifest(out) == before
    assert list(tmp_path.glob(".paper.partial-*"))  # what the killed run left beside it
    # the next run cleans up after the killed one and completes
    assert main(["paper", *SHORT, "--laws", "sliding", "--out", str(out)]) == 0
    assert verify(out) == [] and not list(tmp_path.glob(".paper.*"))


def test_bad_output_paths_fail_before_simulating(tmp_path, capsys, monkeypatch):
    import eelume.study.study as study

    def simulate(*args, **kwargs):
        raise AssertionError("a run was simulated")

    monkeypatch.setattr(study, "_parallel", simulate)
    monkeypatch.setattr(study, "_run_variant", simulate)
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert main(["paper", *SHORT, "--out", str(a_file)]) == 2
    assert "is a file, not a directory" in capsys.readouterr().err
    assert main(["paper", *SHORT, "--out", str(a_file / "sub")]) == 2
    assert "cannot create" in capsys.readouterr().err
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("x")
    assert main(["paper", *SHORT, "--out", str(foreign)]) == 2
    assert "is no run directory of eelume paper" in capsys.readouterr().err
    assert (foreign / "thesis.tex").read_text() == "x"


def test_a_second_run_into_the_same_directory_is_refused(tmp_path):
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        (tmp_path / ".paper.lock").write_text(f"{other.pid}\n")
        with pytest.raises(OutputError, match=rf"another run \(pid {other.pid}\)"):
            RunDirectory(tmp_path / "paper").__enter__()
    finally:
        other.kill()
        other.wait()
    with RunDirectory(tmp_path / "paper") as run:  # the lock of a dead process is taken over
        run.path("a.txt").write_text("a")
        run.commit()
    assert verify(tmp_path / "paper") == []
    with pytest.raises(OutputError, match="plain file name"):
        RunDirectory(tmp_path / "x").path("../escape")


def test_replay_refuses_to_overwrite_its_input(complete_run, tmp_path, capsys):
    out = _copy(complete_run, tmp_path)
    npz = out / "impedance.npz"
    size = npz.stat().st_size
    assert main(["replay", str(npz), "--html", str(npz)]) == 2
    assert "is the input" in capsys.readouterr().err
    assert npz.stat().st_size == size


def test_a_run_killed_between_the_two_renames_is_recovered(complete_run, tmp_path):
    """Killed after ``out`` was renamed aside and before the new run was renamed in: the next
    run puts the previous one back before it starts."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    shutil.copytree(complete_run, tmp_path / f".paper.previous-{dead.pid}")
    before = _manifest(tmp_path / f".paper.previous-{dead.pid}")
    run = RunDirectory(tmp_path / "paper")
    with run:
        assert _manifest(tmp_path / "paper") == before  # restored at once
    assert verify(tmp_path / "paper") == [] and not list(tmp_path.glob(".paper.*"))


def test_a_diverging_law_keeps_its_partial_result(tmp_path, monkeypatch, capsys):
    """The CLI reports a diverged law in one line and saves its partial result beside --out;
    the output directory itself is not written (no half run)."""
    import numpy as np

    from eelume.sim.result import SimulationResult
    from eelume.study import paper
    from eelume.study.runner import simulator

    real = paper.run_law

    def diverging(setup, law, **kw):
        sim = simulator(setup, law, backend=kw.pop("backend"))
        real_command = sim.controller.command

        def command(t, q, v):
            tau = real_command(t, q, v)
            return tau * np.inf if t > 0.02 else tau

        sim.controller.command = command
        return real(setup, law, sim=sim, **kw)

    monkeypatch.setattr(paper, "run_law", diverging)
    out = tmp_path / "paper"
    assert main(["paper", *SHORT, "--laws", "impedance", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "law 'impedance'" in err and "non-finite tau" in err and "diverged.npz" in err
    saved = SimulationResult.load(paper.diverged_path(out, "impedance"))
    assert 20 <= len(saved) <= 22 and np.all(np.isfinite(saved.q))
    assert saved.metadata["law"] == "impedance"
    assert not out.exists() and not list(tmp_path.glob(".paper.*"))


def test_sigterm_ends_workers_and_leaves_no_staging(tmp_path):
    """SIGTERM to a running `eelume paper` with two worker processes: the workers end with it,
    its staging directory and lock are removed, --out is not created; exit status 130."""
    import psutil

    out = tmp_path / "paper"
    cmd = [sys.executable, "-m", "eelume.cli", "paper", "--duration", "20", "--processes", "2"]
    log = tmp_path / "child.log"
    # a child that does not end: SIGABRT makes faulthandler write its threads' stacks to log
    env = dict(os.environ, PYTHONFAULTHANDLER="1")
    with log.open("w") as fh:
        proc = subprocess.Popen(
            [*cmd, "--laws", "impedance,sliding", "--out", str(out)],
            stdout=fh,
            stderr=subprocess.STDOUT,
            env=env,
        )
    try:
        deadline = time.monotonic() + 120
        children: list = []
        # the workers and the staging directory both exist (the pool may start first)
        while time.monotonic() < deadline and (
            len(children) < 2 or not list(tmp_path.glob(".paper.partial-*"))
        ):
            time.sleep(0.2)
            children = [
                c for c in psutil.Process(proc.pid).children(recursive=True) if c.is_running()
            ]
        assert len(children) >= 2, "the workers did not start"
        assert list(tmp_path.glob(".paper.partial-*"))
        proc.send_signal(signal.SIGTERM)
        try:
            rc = proc.wait(timeout=120)  # a hang guard, not a time budget
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)
            proc.wait(timeout=30)
            pytest.fail(f"no exit 120 s after SIGTERM:\n{log.read_text()[-6000:]}")
        assert rc == 130, log.read_text()[-3000:]
    finally:
        proc.kill()
    _, alive = psutil.wait_procs(children, timeout=10)
    assert not alive, f"worker processes left running: {alive}"
    assert not out.exists() and not list(tmp_path.glob(".paper.*"))


class _SignalledInFinalizer:
    """SIGTERM to this process from a ``__del__`` method, where Python drops the exception
    that the handler raises (it prints "Exception ignored in ...")."""

    def __del__(self) -> None:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.5)  # the handler runs here, within the sleep


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_sigterm_whose_exception_python_dropped_ends_the_next_loop():
    """The SIGTERM handler of `eelume` also records the request (eelume.interrupt): where
    Python drops its KeyboardInterrupt, the executors and the simulator's loops raise it again
    before their next job or block, and the restored handler forgets it."""
    from eelume import interrupt
    from eelume.cli import _terminate_cleanly
    from eelume.study.runner import simulator
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup
    from eelume.study.study import Job, execute

    setup = build_setup(load_scenario())
    sims = [simulator(setup, "impedance", loop=loop) for loop in ("fused", "stepwise")]
    restore = _terminate_cleanly()
    try:
        _SignalledInFinalizer()  # collected at once: its __del__ runs here and raises nothing
        assert interrupt.requested()
        ran: list[int] = []
        with pytest.raises(KeyboardInterrupt, match="signal 15"):
            execute([Job("a", ran.append, (1,))], "serial", lambda job, value: None)
        assert ran == []
        for sim in sims:
            with pytest.raises(KeyboardInterrupt, match="signal 15"):
                sim.run(setup.q0, setup.v0, 0.01)
    finally:
        restore()
    assert not interrupt.requested()
    interrupt.check()  # nothing requested: returns


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_sigterm_dropped_after_the_last_loop_still_exits_130(monkeypatch, capsys):
    """A command whose SIGTERM exception Python dropped after its last loop (in a finalizer at
    the end of the command) ends with status 130, not 0."""
    import eelume.cli as cli

    def finished_command(args) -> int:
        _SignalledInFinalizer()  # the handler's KeyboardInterrupt is dropped here
        return 0

    monkeypatch.setattr(cli, "_info", finished_command)
    assert main(["info"]) == 130
    assert "eelume info: interrupted" in capsys.readouterr().err


def test_sigterm_on_a_serving_replay_stops_its_meshcat_server(complete_run, tmp_path):
    """`eelume replay R.npz` serves a live viewer from a meshcat server it started (loopback
    only); SIGTERM closes the viewer, which stops that server: no process is left behind."""
    import psutil

    npz = _copy(complete_run, tmp_path) / "impedance.npz"
    cmd = [sys.executable, "-m", "eelume.cli", "replay", str(npz)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 90
        servers: list = []
        while time.monotonic() < deadline and not servers:
            time.sleep(0.3)
            assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
            servers = psutil.Process(proc.pid).children(recursive=True)
        assert servers, "no meshcat server was started"
        time.sleep(1.0)  # let the replay reach serve_forever
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) in (0, 130)
    finally:
        proc.kill()
    _, alive = psutil.wait_procs(servers, timeout=10)
    assert not alive, f"meshcat server left running: {alive}"


def test_a_zarr_run_directory_opens_with_plain_zarr(complete_run, tmp_path):
    """``--format zarr``: the run's result files are .zarr.zip (the manifest says so), plain
    zarr opens them (no eelume), and the study's metrics are those of the same run in NPZ
    (the results at the same stored precision): the impedance law of ``complete_run``, the
    same sampled 0.05 s run on the NumPy backend (a law's metrics are its own run's)."""
    zarr = pytest.importorskip("zarr")
    pytest.importorskip("numcodecs")
    from zarr.storage import ZipStore

    out = tmp_path / "zarr"
    assert (
        main(["paper", *SHORT, "--laws", "impedance", "--format", "zarr", "--out", str(out)]) == 0
    )
    assert verify(out) == []
    assert sorted(p.name for p in out.glob("impedance*")) == ["impedance.zarr.zip"]
    assert _manifest(out)["inputs"]["format"] == "zarr"
    root = zarr.open_group(ZipStore(out / "impedance.zarr.zip", mode="r"), mode="r")
    t, q = root["t"][:], root["q"][:]
    saved = SimulationResult.load(out / "impedance.zarr.zip")
    assert np.array_equal(t, saved.t) and np.array_equal(q, saved.q) and t[-1] == 0.05
    npz = complete_run
    assert _manifest(npz)["inputs"]["format"] == "npz" and (npz / "impedance.npz").is_file()

    def laws(path: Path) -> dict:
        return json.loads((path / "metrics.json").read_text())["laws"]

    a, b = laws(out)["impedance"], laws(npz)["impedance"]
    a.pop("wall_time_s"), b.pop("wall_time_s")
    assert a == b
