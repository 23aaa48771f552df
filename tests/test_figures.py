"""The study's figures draw every time series through min/max envelopes: a period-2 limit cycle
(+-A every sample) shows as the band it covers, a slow signal is drawn exactly, and the figure
functions run on a small synthetic result. The meshcat replay, which shows one sample per key
frame, says on its page that it is decimated and how much the thrusts varied in between."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from matplotlib.figure import Figure

from eelume.model.vehicle import VehicleModel
from eelume.sim.result import SimulationResult
from eelume.study.figures import BINS, draw_fig2, draw_fig3, draw_fig4, envelope, figure_jobs
from eelume.study.scenario import load_scenario

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

N_THRUSTERS, N_JOINTS = 7, 8
A = 43.0  # amplitude of the period-2 limit cycle [N]


def synthetic(n: int, *, chatter: bool) -> SimulationResult:
    """A made-up study result with ``n`` samples at 1 ms: slow sines everywhere, and with
    ``chatter`` the thrusts, joint torques and task errors alternating every sample."""
    t = np.arange(n) * 1e-3
    slow = np.sin(2 * np.pi * t / max(t[-1], 1e-3) * 3)  # three periods over the run
    alt = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)  # +1, -1, +1, ... every sample
    n_u = N_THRUSTERS + N_JOINTS
    u = (A * alt if chatter else A * slow)[:, None] * np.ones(n_u)
    err = (1.0 + 0.9 * alt) if chatter else (1.5 + slow)  # > 0: a norm
    diag = {}
    for i, dim in enumerate((3, 3, 8)):
        diag[f"x_d_{i + 1}"] = 0.1 * slow[:, None] * np.arange(1, dim + 1)
        diag[f"x_tilde_{i + 1}"] = err[:, None] * np.eye(dim)[0]
    return SimulationResult(
        t=t,
        q=np.zeros((n, 15)),
        v=np.zeros((n, 14)),
        tau_cmd=np.zeros((n, 14)),
        tau_applied=np.zeros((n, 14)),
        u_cmd=u,
        u=u,
        saturated=np.zeros((n, n_u), dtype=bool),
        diagnostics=diag,
        metadata={"model": "eelume"},
    )


def lines(fig: Figure) -> list[np.ndarray]:
    """The (x, y) vertices of every data line of ``fig`` (not the limit / marker lines)."""
    out = []
    for ax in fig.axes:
        for line in ax.get_lines():
            xy = np.asarray(line.get_xydata(), dtype=float)
            if len(xy) > 2:  # axhline / axvline have 2 vertices
                out.append(xy)
    return out


def band_outlines(fig: Figure) -> list[np.ndarray]:
    """The (x, y) outline of every filled band of ``fig`` (fig4's min-to-max envelopes)."""
    return [
        np.asarray(path.vertices, dtype=float)
        for ax in fig.axes
        for band in ax.collections
        for path in band.get_paths()
    ]


def covers_band(xy: np.ndarray, lo: float, hi: float, t_end: float, windows: int = 10) -> None:
    """In every one of ``windows`` equal parts of [0, t_end] the line reaches lo and hi."""
    edges = np.linspace(0.0, t_end, windows + 1)
    for a, b in itertools.pairwise(edges):
        y = xy[(xy[:, 0] >= a) & (xy[:, 0] <= b), 1]
        assert len(y) > 0, (a, b)
        assert y.max() == pytest.approx(hi, rel=1e-12), (a, b, y.max())
        assert y.min() == pytest.approx(lo, rel=1e-12), (a, b, y.min())


@pytest.fixture(scope="module")
def scenario():
    return load_scenario()


# ----------------------------------------------------------------------------- envelope
def test_period_two_signal_is_drawn_as_its_band(scenario) -> None:
    """+-A every sample for 60 000 samples: every thrust and joint-torque line of fig4 reaches
    +A and -A in each tenth of the run (decimation by every k-th sample, k even, drew a
    constant +A), and so does the task-error line of fig3 (between 0.1 and 1.9)."""
    result = synthetic(60_000, chatter=True)
    t_end = float(result.t[-1])
    fig = draw_fig4({"sliding_mode": result}, scenario, N_THRUSTERS)
    drawn = band_outlines(fig)  # fig4: each actuator's band (its mean line on top)
    assert len(drawn) == N_THRUSTERS + N_JOINTS
    for xy in drawn:
        assert len(xy) <= 4 * BINS + 8
        covers_band(xy, -A, A, t_end)
    fig = draw_fig3({"sliding_mode": result, "impedance": result}, scenario)
    drawn = lines(fig)
    assert len(drawn) == 2 * len(scenario.tasks.order)
    for xy in drawn:
        covers_band(xy, 0.1, 1.9, t_end)


def test_a_decimated_log_draws_the_band_between_its_rows(scenario) -> None:
    """A period-2 thrust limit cycle (+-A every 0.25 ms step) logged every 4 steps (1 ms): each
    logged row is a step of even index, hence +A, so the rows alone are
    a constant; through the log's interval extremes (eelume.sim.logs, as the simulator keeps
    them) fig4 still draws the band [-A, +A] in every tenth of the run -- with more rows than
    bins and with fewer."""
    from eelume.sim.logs import RunLog

    for n_steps in (60_000 * 4, 1000 * 4):
        steps = synthetic(n_steps + 1, chatter=True)  # u = +-A every step
        base = {
            name: (getattr(steps, name).shape[1:], getattr(steps, name).dtype)
            for name in ("q", "v", "tau_cmd", "tau_applied", "u_cmd", "u", "saturated")
        }
        log = RunLog(n_steps, 4, base, lambda size: None)
        log.write_block(0, {name: getattr(steps, name) for name in base}, {}, 0.0)
        rows, _, intervals = log.arrays()
        assert np.all(rows["u"] == A)  # the rows alone: aliased into a constant
        result = SimulationResult(
            t=np.arange(len(rows["u"])) * 1e-3,
            **rows,
            diagnostics={k: a[::4] for k, a in steps.diagnostics.items()},
            metadata={"model": "eelume", "log_every": 4},
            intervals=intervals,
        )
        drawn = band_outlines(draw_fig4({"sliding_mode": result}, scenario, N_THRUSTERS))
        assert len(drawn) == N_THRUSTERS + N_JOINTS
        for xy in drawn:
            assert len(xy) <= 4 * max(BINS, len(result.t)) + 8
            covers_band(xy, -A, A, float(result.t[-1]))


def test_envelope_of_a_slow_sine_is_its_per_bin_min_and_max() -> None:
    """60 001 samples of a sine (3 periods) into 3000 bins of 21 samples: each bin is drawn as
    its min and max sample, in time order, at their own time stamps (exact samples: the sine's
    per-bin extremes to 1e-12)."""
    n, bins = 60_001, 3000
    t = np.linspace(0.0, 60.0, n)
    y = np.sin(2 * np.pi * t / 20.0)
    tx, yx = envelope(t, y, bins)
    k = -(-n // bins)
    n_bins = -(-n // k)
    assert len(tx) == len(yx) == 2 * n_bins
    for b in range(n_bins):
        seg = slice(b * k, min((b + 1) * k, n))
        pair = yx[2 * b : 2 * b + 2]
        assert pair.min() == pytest.approx(y[seg].min(), abs=1e-12)
        assert pair.max() == pytest.approx(y[seg].max(), abs=1e-12)
        assert t[seg][0] <= tx[2 * b] <= tx[2 * b + 1] <= t[seg][-1]
    np.testing.assert_allclose(yx, np.sin(2 * np.pi * tx / 20.0), atol=1e-12)  # on the sine


def test_signals_shorter_than_the_bins_are_drawn_sample_by_sample(scenario) -> None:
    """Fewer samples than bins: envelope returns the samples, and the figures draw them."""
    t = np.linspace(0.0, 1.0, 500)
    y = np.cos(7 * t)
    tx, yx = envelope(t, y, 1000)
    assert np.array_equal(tx, t) and np.array_equal(yx, y)
    result = synthetic(800, chatter=False)
    drawn = lines(draw_fig4({"impedance": result}, scenario, N_THRUSTERS))
    assert len(drawn) == N_THRUSTERS + N_JOINTS
    for k, xy in enumerate(drawn):
        assert np.array_equal(xy[:, 0], result.t)
        assert np.array_equal(xy[:, 1], result.u[:, k])
    (ee, *_rest) = lines(draw_fig2(result, scenario, np.zeros(3)))
    assert np.array_equal(ee[:, 1], result.diagnostics["x_d_1"][:, 0])


def test_envelope_keeps_nan_and_rejects_bad_input() -> None:
    y = np.arange(100.0)
    y[37] = np.nan
    _, yx = envelope(np.arange(100.0), y, 10)
    assert np.isnan(yx).sum() >= 1  # a gap in the line, not a made-up value
    with pytest.raises(ValueError, match="one shape"):
        envelope(np.arange(3.0), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="bins"):
        envelope(np.arange(3.0), np.zeros(3), 0)


# ----------------------------------------------------------------------------- the figures
def test_study_figures_from_a_small_synthetic_result(tmp_path, scenario) -> None:
    """figure_jobs writes fig2-4 as PNG and SVG, and fig4 has a row per law and a line per
    actuator. 300 samples, fewer than BINS as in any shorter run: each is drawn, and the
    sliding-mode law's chatter (a sign change at every sample) makes them a dense zigzag."""
    results = {
        law: synthetic(300, chatter=law == "sliding_mode") for law in scenario.controller.laws
    }
    jobs = figure_jobs(results, scenario, np.zeros(3), N_THRUSTERS, tmp_path)
    paths = [path for job in jobs for path in job()]
    assert sorted(p.name for p in paths) == sorted(
        f"fig{k}.{ext}" for k in (2, 3, 4) for ext in ("png", "svg")
    )
    assert all(p.stat().st_size > 5000 for p in paths)
    fig = draw_fig4(results, scenario, N_THRUSTERS)
    assert len(fig.axes) == 2 * len(scenario.controller.laws)
    assert len(lines(fig)) == len(scenario.controller.laws) * (N_THRUSTERS + N_JOINTS)


# ----------------------------------------------------------------------------- meshcat replay
def test_a_decimated_replay_says_so_on_its_page(tmp_path) -> None:
    """2 s at 1 ms replayed at 30 key frames per second: the page states the decimation and
    that the thrusts (chattering +-A every sample) varied by 2A = 86 N between key frames,
    which the arrows, showing each key frame's sample (a slow +A, -A, -A pattern), do not
    show. A replay of every sample carries no such note."""
    from eelume.viz.viewer import RobotViewer, decimation_note, replay

    model = VehicleModel.eelume()
    result = synthetic(2001, chatter=True)
    result.q[:] = model.neutral()
    result.metadata["actuator_names"] = list(model.actuator_names)
    viewer = RobotViewer(model)
    viewer.play(result)
    assert set(np.abs(result.u[viewer.played_indices, 0])) == {A}  # each arrow one sample
    note = viewer.replay_note
    assert note is not None and note.startswith("Decimated replay: 61 key frames of 2001")
    assert "varied by up to 86 N" in note
    assert 'id="eelume-note"' in viewer.html() and "varied by up to 86 N" in viewer.html()
    page = replay(result.save(tmp_path / "run.npz"), html=tmp_path / "run.html")
    assert "Decimated replay" in page.read_text()

    every = RobotViewer(model)
    every.play(result, fps=None)
    assert every.replay_note is None and 'id="eelume-note"' not in every.html()
    t = np.linspace(0.0, 1.0, 5)
    assert decimation_note(t, np.arange(5)) is None
    assert "varied" not in str(decimation_note(t, np.array([0, 4])))


def test_a_replay_of_a_decimated_log_says_so_and_counts_the_band(tmp_path) -> None:
    """A log with one row every 4 steps whose thrusts are +A at every row but covered +-A in
    between (its intervals): replayed row by row the page still says the log is decimated and
    that a thrust varied by 2A between key frames (from the intervals, not from the rows)."""
    from eelume.viz.viewer import RobotViewer, decimation_note

    model = VehicleModel.eelume()
    result = synthetic(501, chatter=False)
    result.q[:] = model.neutral()
    result.u[:] = A
    result.metadata.update({"actuator_names": list(model.actuator_names), "log_every": 4})
    result.intervals = {"min/u": result.u - 2 * A, "max/u": result.u.copy()}
    viewer = RobotViewer(model)
    viewer.play(result, fps=None)  # every row a key frame
    note = viewer.replay_note
    assert note is not None and "one sample every 4 simulated steps" in note
    assert "Decimated replay" not in note and "varied by up to 86 N" in note
    t = np.linspace(0.0, 1.0, 5)
    assert "every 3 simulated steps" in str(decimation_note(t, np.arange(5), log_every=3))
