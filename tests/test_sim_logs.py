"""The simulator's logs (eelume.sim.logs.RunLog) and a decimated run (Simulator(log_period=)).

Decimation keeps every m-th step exactly (the same floats as a full-rate log) and, per logged
interval, the exact min and max of the enveloped quantities and the exact count of saturated
steps: all compared for equality, not within a tolerance, against the full-rate log of the same
steps -- whether the steps were written one by one, in blocks of any size, or by the fused loop.
"""

from __future__ import annotations

import numpy as np
import pytest

from eelume.errors import ParameterError
from eelume.model.actuators import Allocator
from eelume.sim.logs import ENVELOPED, RunLog
from eelume.sim.result import SimulationResult
from eelume.sim.simulator import Simulator
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

BASE = {"v": ((2,), float), "u": ((3,), float), "saturated": ((3,), bool)}


def _steps(n: int, seed: int = 0) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    values = {
        "v": rng.normal(size=(n, 2)),
        "u": rng.normal(size=(n, 3)),
        "saturated": rng.random((n, 3)) < 0.2,
    }
    return values, {"mode": rng.integers(0, 3, size=(n, 1)).astype(float)}


def _expected(values, every, rows):
    starts = np.arange(0, rows, every)
    out = {k: a[:rows:every] for k, a in values.items()}
    for k in ("v", "u"):
        out[f"min/{k}"] = np.array([values[k][s : s + every].min(axis=0) for s in starts])
        out[f"max/{k}"] = np.array([values[k][s : s + every].max(axis=0) for s in starts])
    ends = np.minimum(starts + every, rows)
    out["steps"] = ends - starts
    out["saturated_steps"] = np.array(
        [values["saturated"][s:e].any(axis=1).sum() for s, e in zip(starts, ends, strict=True)]
    )
    return out


@pytest.mark.parametrize("every", [1, 3, 7, 5000])
@pytest.mark.parametrize("how", ["steps", "blocks"])
def test_decimated_log_keeps_samples_envelopes_and_counts_exactly(every, how):
    n_steps = 5000 * 7 * 3  # divisible by every m above; more steps than one stage
    rows = n_steps + 1
    values, diag = _steps(rows)
    log = RunLog(n_steps, every, BASE, lambda size: None)
    if how == "steps":
        for k in range(rows):
            log.write(k, {n: a[k] for n, a in values.items()}, {"mode": diag["mode"][k]}, 0.0)
    else:
        rng = np.random.default_rng(1)
        k = 0
        while k < rows:
            m = int(min(rows - k, rng.integers(1, 9000)))
            part = {n: a[k : k + m] for n, a in values.items()}
            log.write_block(k, part, {"mode": diag["mode"][k : k + m]}, 0.0)
            k += m
    base, logged_diag, intervals = log.arrays()
    want = _expected(values, every, rows)
    assert len(base["v"]) == n_steps // every + 1
    for k in ("v", "u", "saturated"):
        assert np.array_equal(base[k], want[k]), k
    assert np.array_equal(logged_diag["mode"], diag["mode"][::every])
    if every == 1:
        assert intervals == {}
        return
    assert set(intervals) == {"min/v", "max/v", "min/u", "max/u", "steps", "saturated_steps"}
    for k, a in intervals.items():
        assert np.array_equal(a, want[k]), k


def test_a_partial_log_ends_with_a_partial_interval():
    """A run that stops early (a divergence) keeps what it logged: the last interval has the
    steps that were written."""
    values, diag = _steps(11)
    log = RunLog(30, 3, BASE, lambda size: None)
    log.write_block(0, {n: a[:8] for n, a in values.items()}, {"mode": diag["mode"][:8]}, 0.0)
    base, _, intervals = log.arrays()
    want = _expected({n: a[:8] for n, a in values.items()}, 3, 8)
    assert len(base["u"]) == 3 and intervals["steps"].tolist() == [3, 3, 2]
    assert np.array_equal(intervals["max/u"], want["max/u"])


def test_log_refuses_changing_diagnostics_and_unknown_selections():
    log = RunLog(2, 1, {}, lambda size: None)
    log.write(0, {}, {"a": np.zeros(2), "b": np.array(1.0)}, 0.0)
    log.write(1, {}, {"a": np.ones(2), "b": np.array(2.0)}, 0.001)
    with pytest.raises(ParameterError, match=r"new \['c'\], missing \['b'\]"):
        log.write(2, {}, {"a": np.ones(2), "c": np.array(2.0)}, 0.002)
    with pytest.raises(ParameterError, match=r"'a' changed its shape at t = 0.002000 s"):
        log.write(2, {}, {"a": np.ones(3), "b": np.array(2.0)}, 0.002)
    assert log.arrays()[1]["a"].tolist() == [[0.0, 0.0], [1.0, 1.0]]
    ints = RunLog(1, 1, {}, lambda size: None)
    ints.write(0, {}, {"mode": np.array(1)}, 0.0)
    ints.write(1, {}, {"mode": np.array(0.5)}, 0.001)  # an integer first: logged as a float
    assert ints.arrays()[1]["mode"].tolist() == [1.0, 0.5]
    reserved: list[int] = []
    RunLog(9, 1, {"x": ((4,), float)}, reserved.append)
    assert reserved == [10 * 32 + 10 * 8]  # 10 samples of x and of the time stamps
    chosen = RunLog(1, 1, {}, lambda size: None, diagnostics=("b",))
    chosen.write(0, {}, {"a": np.zeros(2), "b": np.array(1.0)}, 0.0)
    assert list(chosen.arrays()[1]) == ["b"]
    wrong = RunLog(1, 1, {}, lambda size: None, diagnostics=("nope",))
    with pytest.raises(ParameterError, match=r"log_diagnostics names \['nope'\].*\['a'\]"):
        wrong.write(0, {}, {"a": np.zeros(2)}, 0.0)
    with pytest.raises(ParameterError, match="must divide the run's 10 steps"):
        RunLog(10, 3, {}, lambda size: None)


@pytest.fixture(scope="module")
def setup():
    return build_setup(load_scenario())


def _run(setup, loop, **options):
    plant = setup.plant
    sim = Simulator(
        plant,
        setup.controller("sliding_mode"),
        dt=1e-3,
        # limits 3x the paper's: the start saturates, part of the run does not
        allocator=Allocator(
            3.0 * plant.actuator_limits, names=plant.actuator_names, saturation="scale"
        ),
        loop=loop,
        **options,
    )
    return sim.run(setup.q0, setup.v0, 0.3, progress=False)


@pytest.mark.parametrize("loop", ["stepwise", "fused"])
def test_a_decimated_run_is_the_full_run_sampled_with_its_envelopes(setup, loop, tmp_path):
    """The study's sliding-mode loop, saturated and chattering from the start: logged every 4
    ms it has exactly the full run's samples, the band of every actuator signal between them,
    the same saturated fraction; saved and loaded, the intervals come back as stored."""
    full = _run(setup, loop)
    every = 4
    dec = _run(setup, loop, log_period=every * 1e-3, log_diagnostics=("x_tilde_1", "t"))
    assert dec.metadata["loop"] == full.metadata["loop"] == loop
    assert dec.metadata["log_every"] == every and full.metadata["log_every"] == 1
    assert np.array_equal(dec.t, full.t[::every])
    for name in ("q", "v", "tau_cmd", "tau_applied", "u_cmd", "u", "saturated"):
        assert np.array_equal(getattr(dec, name), getattr(full, name)[::every]), name
    assert set(dec.diagnostics) == {"x_tilde_1", "t"}
    assert np.array_equal(dec.diagnostics["x_tilde_1"], full.diagnostics["x_tilde_1"][::every])
    n = len(full.t)
    starts = np.arange(0, n, every)
    for name in ENVELOPED:
        a = getattr(full, name)
        assert np.array_equal(dec.low(name), np.minimum.reduceat(a, starts, axis=0)), name
        assert np.array_equal(dec.high(name), np.maximum.reduceat(a, starts, axis=0)), name
    assert 0.0 < full.saturated_fraction < 1.0
    assert dec.saturated_fraction == full.saturated_fraction
    assert np.array_equal(full.low("u"), full.u)  # a full-rate log is its own envelope
    loaded = SimulationResult.load(dec.save(tmp_path / "dec.npz"))
    assert loaded.intervals.keys() == dec.intervals.keys()
    for key, a in dec.intervals.items():
        stored = a.astype(np.float32) if a.dtype == float else a
        assert np.array_equal(loaded.intervals[key], stored), key
    assert loaded.saturated_fraction == dec.saturated_fraction


def test_simulator_refuses_bad_log_periods(setup):
    plant = setup.plant
    with pytest.raises(ParameterError, match=r"log_period \(0.0025 s\) must be a positive"):
        Simulator(plant, None, dt=1e-3, log_period=2.5e-3)
    with pytest.raises(ParameterError, match="collection of diagnostic names"):
        Simulator(plant, None, dt=1e-3, log_diagnostics="x_tilde_1")
    sim = Simulator(plant, None, dt=1e-3, log_period=4e-3)
    with pytest.raises(ParameterError, match="not a whole number of logging periods 0.004 s"):
        sim.run(setup.q0, setup.v0, 0.01)
