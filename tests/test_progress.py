"""The program says what it is doing: phases and simulations as plain timed lines when stderr
is no terminal (rich live lines when it is), compiles with their size and an estimate or
"cached", the sweep's counts from its first second, and ``eelume -v`` / ``-q``."""

from __future__ import annotations

import logging
import re
import subprocess
import sys
import time
from pathlib import Path

import casadi as ca
import pytest

from eelume import codegen, progress
from eelume.cli import configure_output, main, reset_output

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def plain(monkeypatch, caplog):
    """Plain mode, INFO captured, phases announced after 50 ms and sims every call."""
    monkeypatch.setitem(progress._state, "mode", "plain")
    monkeypatch.setattr(progress, "QUIET_PHASE", 0.05)
    monkeypatch.setattr(progress, "PLAIN_INTERVAL", 0.0)
    caplog.set_level(logging.DEBUG, logger="eelume")
    return caplog


def _lines(caplog, level: int = logging.INFO) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno >= level]


def test_a_long_phase_has_a_start_and_a_timed_end_line(plain) -> None:
    with progress.phase("drawing 5 figures"):
        deadline = time.monotonic() + 30
        while not _lines(plain) and time.monotonic() < deadline:  # QUIET_PHASE: 50 ms
            time.sleep(0.01)
    got = _lines(plain)
    assert got[0] == "drawing 5 figures ..."
    assert re.fullmatch(r"drawing 5 figures: done in \d+\.\d s", got[1]) and len(got) == 2


def test_a_short_phase_says_its_end_at_debug_only(plain, monkeypatch) -> None:
    monkeypatch.setattr(progress, "QUIET_PHASE", 60.0)
    with progress.phase("loading"):
        pass
    assert _lines(plain) == []
    assert [r.getMessage() for r in plain.records] == ["loading: done in 0.0 s"]
    assert plain.records[0].levelno == logging.DEBUG


def test_a_phase_with_an_estimate_is_announced_at_once(plain) -> None:
    with progress.phase("compiling x", estimate=12.0):
        assert _lines(plain) == ["compiling x (estimate 12.0 s) ..."]


def test_an_inner_phase_never_comes_before_its_parent(plain) -> None:
    with progress.phase("building the loop"):
        with progress.phase("compiling the loop", estimate=3.0):
            pass
    got = _lines(plain)
    assert got[:2] == ["building the loop ...", "compiling the loop (estimate 3.0 s) ..."]
    assert got[2].startswith("compiling the loop: done in")
    assert got[3].startswith("building the loop: done in")


def test_a_simulation_reports_simulated_time_and_eta(plain) -> None:
    bar = progress.Progress(10.0, "   impedance", min_interval=0.0)
    for k in range(1, 6):
        time.sleep(0.01)
        bar.update(float(k))
    bar.close()
    got = _lines(plain)
    assert got[0] == "impedance: 10 s to simulate ..."
    assert re.fullmatch(
        r"impedance: 5/10 s simulated \(50 %\), elapsed \S+ s, ETA \S+ s",
        got[-2],
    )
    assert re.fullmatch(r"impedance: 10 s simulated in \S+ s \(\S+x real time\)", got[-1])


def test_off_and_disabled_say_nothing(monkeypatch, caplog) -> None:
    caplog.set_level(logging.DEBUG, logger="eelume")
    monkeypatch.setitem(progress._state, "mode", "off")
    with progress.phase("anything", estimate=1.0):
        bar = progress.Progress(1.0, "x")
        bar.update(0.5)
        bar.close()
    progress.note("cached")
    assert caplog.records == []
    monkeypatch.setitem(progress._state, "mode", "plain")
    quiet = progress.Progress(1.0, "x", enabled=False)
    quiet.update(1.0)
    quiet.close()
    assert caplog.records == []


def test_a_worker_reports_its_phases_instead_of_showing_them(plain, monkeypatch) -> None:
    monkeypatch.setattr(progress, "QUIET_PHASE", 60.0)  # "tracing" is short, whatever the load
    events: list[tuple[str, str]] = []
    progress.set_reporter(lambda kind, text: events.append((kind, text)))
    try:
        with progress.phase("compiling y", estimate=2.0):
            pass
        with progress.phase("tracing"):
            pass
        progress.note("z: cached")
    finally:
        progress.set_reporter(None)
    assert [k for k, _ in events] == ["start", "end", "quick", "note"]
    assert events[0][1] == "compiling y (estimate 2.0 s)"
    assert _lines(plain, logging.DEBUG) == []


def test_a_compile_says_what_how_big_the_estimate_then_cached(plain, monkeypatch, tmp_path):
    """A library not in the cache: a phase naming it, its kB of C, the compiler and flags, an
    estimate; the same library again: one "cached" line."""
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("EELUME_TPIC_CACHE", str(tmp_path))
    monkeypatch.setattr(codegen, "_ANNOUNCED", set())
    x = ca.SX.sym("x", 3)
    f = ca.Function("progress_probe", [x], [ca.sin(x) * ca.dot(x, x)])
    codegen.compile_functions(f, "codegen", what="probe")
    got = _lines(plain)
    assert re.fullmatch(
        r"compiling probe: \d+ kB of C, \S+ -O1 .*\(estimate \d+\.\d s\) \.\.\.", got[0]
    )
    assert re.fullmatch(r"compiled probe \(tpic_\w+\.so\): done in \d+\.\d s", got[1])
    plain.clear()
    codegen.compile_functions(f, "codegen", what="probe")
    assert _lines(plain) == [f"probe: compiled library cached ({next(tmp_path.glob('*.so')).name})"]


def test_the_compile_estimate_follows_the_measured_rate(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("EELUME_TPIC_CACHE", str(tmp_path))
    default = codegen.compile_estimate(1_000_000, ("-O1",))
    assert default == pytest.approx(1e3 * codegen.COMPILE_S_PER_KB)
    assert codegen.compile_estimate(1_000_000, ("-O2",)) == pytest.approx(5 * default)
    codegen._record_rate(2_000_000, ("-O1",), 40.0)  # 0.02 s per kB
    codegen._record_rate(10_000, ("-O1",), 40.0)  # too small to say a rate: ignored
    assert codegen.compile_estimate(1_000_000, ("-O1",)) == pytest.approx(20.0)


def test_the_sweep_shows_its_counts_before_any_row_finishes(plain) -> None:
    from eelume.study.sweep import _Bar

    bar = _Bar(6, 0, True)
    bar.status(6, 2)
    assert _lines(plain)[-1].startswith(
        "eelume sweep: 0/6 done, 2 running, 4 queued (6 submitted), elapsed"
    )
    bar.update({"sample": 3, "law": "sliding", "status": "ok", "wall_time_s": 1.25})
    assert _lines(plain)[-1] == "1/6 sample 3 sliding: ok (1.2 s)"
    bar.status(6, 2)
    assert "1/6 done, 2 running, 3 queued" in _lines(plain)[-1]
    bar.close()


def test_verbose_and_quiet(monkeypatch) -> None:
    logger = logging.getLogger("eelume")
    try:
        configure_output(verbose=True)
        assert logger.level == logging.DEBUG and progress.mode() in ("rich", "plain")
        configure_output(quiet=True)
        assert logger.level == logging.WARNING and progress.mode() == "off"
        configure_output()
        assert logger.level == logging.INFO
        assert len([h for h in logger.handlers if type(h).__name__ == "_StderrHandler"]) == 1
    finally:
        reset_output()
    assert logger.level == logging.NOTSET and progress.mode() in ("rich", "plain")
    assert not [h for h in logger.handlers if type(h).__name__ == "_StderrHandler"]
    with pytest.raises(SystemExit):
        main(["-v", "-q", "info"])


def test_the_command_leaves_no_handler_behind_and_survives_a_closed_stderr(
    monkeypatch, capsys
) -> None:
    """``main`` removes its log handler when it returns; a handler whose stderr was closed
    (a test's captured stream) writes to the current one without failing."""
    import io

    logger = logging.getLogger("eelume")
    assert main(["info"]) == 0
    assert not [h for h in logger.handlers if type(h).__name__ == "_StderrHandler"]
    closed = io.StringIO()
    monkeypatch.setattr(sys, "stderr", closed)
    configure_output()
    try:
        closed.close()
        now = io.StringIO()
        monkeypatch.setattr(sys, "stderr", now)
        progress.note("a line")
        assert now.getvalue().endswith(" a line\n")
    finally:
        reset_output()


@pytest.mark.slow
def test_the_paper_study_logs_every_phase_to_a_file(tmp_path) -> None:
    """``eelume -v paper`` with stderr redirected to a file (CI, nohup): a timed line per
    phase -- the run's setup, its simulation (simulated time, rate), saving, loading, metrics,
    figures (``-v``: the phases shorter than QUIET_PHASE too, so that the test does not depend
    on how fast they ran) -- and nothing but the first line with ``-q``. The NumPy backend:
    nothing to compile."""
    log = tmp_path / "paper.log"
    cmd = [sys.executable, "-m", "eelume.cli", "-v", "paper", "--duration", "0.1"]
    args = ["--laws", "impedance", "--sampled-only", "--backend", "numpy", "--processes", "1"]
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    with log.open("w") as fh:
        proc = subprocess.run(
            [*cmd, *args, "--out", str(tmp_path / "out")],
            stdout=fh,
            stderr=subprocess.STDOUT,
            env=env,
            check=False,
        )
    text = log.read_text()
    assert proc.returncode == 0, text
    lines = [line for line in text.splitlines() if re.match(r"\d\d:\d\d:\d\d ", line)]
    said = "\n".join(lines)
    assert "impedance: 0.1 s to simulate ..." in said
    assert re.search(r"impedance: 0.1 s simulated in \S+ s", said)
    for done in (
        "impedance.npz: setting up impedance (sampled)",
        "impedance.npz: saving 101 samples",
        "loading 1 results",
        "computing the metrics",
        "drawing 3 figures",
    ):
        assert re.search(rf"\d\d:\d\d:\d\d {re.escape(done)}: done in \S+ s", said), done
    assert "\r" not in text and "\x1b[" not in text  # no terminal control codes in a file
    quiet = subprocess.run(
        [sys.executable, "-m", "eelume.cli", "-q", *cmd[4:], *args, "--out", str(tmp_path / "q")],
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    assert quiet.returncode == 0, quiet.stderr
    assert not re.search(r"^\d\d:\d\d:\d\d ", quiet.stderr, re.M)
