"""Sensing (eelume.sim.sensing): the controller sees the state with seeded noise on the manifold
and a delay of k control samples; the simulator logs the true state."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from eelume.errors import ParameterError
from eelume.model import VehicleModel
from eelume.sim.sensing import Sensing
from eelume.sim.simulator import Simulator


@pytest.fixture(scope="module")
def plant() -> VehicleModel:
    return VehicleModel.eelume(backend="numpy")


class Recorder:
    """A controller that records what it sees and applies a small state feedback (so that the
    motion, hence the true state, differs from sample to sample)."""

    def __init__(self, nv: int) -> None:
        self.seen: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.nv = nv

    def command(self, t, q, v):
        self.seen.append((t, q.copy(), v.copy()))
        tau = np.zeros(self.nv)
        tau[:6] = [5.0, -3.0, 2.0, 0.5, -0.4, 0.3]
        return tau - 2.0 * v


def _run(plant, sensing, duration=0.2, period=2e-3):
    ctl = Recorder(plant.nv)
    sim = Simulator(plant, ctl, dt=1e-3, control_period=period, actuation="direct", sensing=sensing)
    q0 = plant.neutral()
    q0[7:] = 0.1
    return sim.run(q0, np.zeros(plant.nv), duration), ctl


def test_ideal_sensing_is_the_true_state(plant):
    a, ca = _run(plant, None)
    b, cb = _run(plant, Sensing())
    assert np.array_equal(a.q, b.q) and np.array_equal(a.v, b.v)
    for (ta, qa, va), (t, q, v) in zip(ca.seen, cb.seen, strict=True):
        k = round(t / 1e-3)
        assert ta == t and np.array_equal(qa, q) and np.array_equal(va, v)
        assert np.array_equal(q, b.q[k]) and np.array_equal(v, b.v[k])


@pytest.mark.parametrize("delay", [1, 2])
def test_the_controller_sees_the_state_of_k_samples_ago(plant, delay):
    result, ctl = _run(plant, Sensing(delay_samples=delay))
    period_steps = 2
    for n, (t, q, v) in enumerate(ctl.seen):
        k = round(t / 1e-3)
        assert k == n * period_steps  # it is told the current time
        old = max(n - delay, 0) * period_steps  # the state of `delay` control samples ago
        assert np.array_equal(q, result.q[old]) and np.array_equal(v, result.v[old])
    assert result.metadata["sensing"]["delay_samples"] == delay
    # and the delay changes the closed loop
    ideal, _ = _run(plant, None)
    assert np.abs(ideal.q - result.q).max() > 1e-9


def test_noise_has_the_given_statistics_on_the_manifold(plant):
    s = Sensing(position_std=0.01, orientation_std=0.02, joint_std=0.005, velocity_std=0.03)
    result, ctl = _run(plant, s, duration=2.0)
    model = plant.model
    deltas, dv = [], []
    for t, q, v in ctl.seen:
        k = round(t / 1e-3)
        deltas.append(pin.difference(model, result.q[k], q))  # tangent (LOCAL) of the noise
        dv.append(v - result.v[k])
    deltas, dv = np.array(deltas), np.array(dv)
    n = len(deltas)  # 1001 samples: a std estimate is within ~5 % (3 sigma: 3 / sqrt(2 n))
    tol = 3 / np.sqrt(2 * n)
    for sl, std in ((slice(0, 3), 0.01), (slice(3, 6), 0.02), (slice(6, 14), 0.005)):
        est = deltas[:, sl].std(axis=0)
        assert np.all(np.abs(est / std - 1) < tol), (sl, est)
        assert np.all(np.abs(deltas[:, sl].mean(axis=0)) < 3 * std / np.sqrt(n))
    assert np.all(np.abs(dv.std(axis=0) / 0.03 - 1) < tol)
    # every measured quaternion is a unit quaternion (noise on the manifold)
    assert np.allclose([np.linalg.norm(q[3:7]) for _, q, _ in ctl.seen], 1.0, atol=1e-12)


def test_noise_is_seeded(plant):
    s = Sensing(position_std=0.01, velocity_std=0.01, seed=3)
    a, ca = _run(plant, s)
    b, cb = _run(plant, s)
    _, cc = _run(plant, Sensing(position_std=0.01, velocity_std=0.01, seed=4))
    assert np.array_equal(a.q, b.q) and np.array_equal(ca.seen[5][1], cb.seen[5][1])
    assert not np.array_equal(ca.seen[5][1], cc.seen[5][1])


def test_invalid_sensing(plant):
    for bad in (
        {"position_std": -1.0},
        {"joint_std": float("nan")},
        {"delay_samples": -1},
        {"delay_samples": 1.5},
        {"seed": True},
    ):
        with pytest.raises(ParameterError, match="Sensing"):
            Sensing(**bad)
    with pytest.raises(ParameterError, match="sampled controller"):
        Simulator(plant, None, continuous=True, sensing=Sensing(delay_samples=1))
    with pytest.raises(ParameterError, match="sensing must be"):
        Simulator(plant, None, sensing={"delay_samples": 1})  # type: ignore[arg-type]


def _scenario(tmp_path, table: str):
    from eelume.study.scenario import DEFAULT_SCENARIO, load_scenario

    path = tmp_path / "scenario.toml"
    path.write_text(DEFAULT_SCENARIO.read_text() + "\n" + table)
    return load_scenario(path)


def test_a_scenario_sets_the_sensing(tmp_path):
    from eelume.errors import ScenarioError
    from eelume.study.runner import run_law
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    assert load_scenario().sensing == Sensing()  # the paper's study: the true state
    table = (
        "[sensing]\nposition_std_m = 0.002\norientation_std_rad = 0.001\n"
        "joint_std_rad = 0.0005\nvelocity_std = 0.001\ndelay_samples = 2\nseed = 7\n"
    )
    sc = _scenario(tmp_path, table).with_overrides(duration=0.05, laws=("sliding",))
    assert sc.sensing == Sensing(0.002, 0.001, 0.0005, 0.001, 2, 7)
    result, _ = run_law(build_setup(sc), "sliding", progress=False)
    assert result.metadata["sensing"]["delay_samples"] == 2
    again, _ = run_law(build_setup(sc.with_overrides()), "sliding", progress=False)
    assert np.array_equal(again.q, result.q)  # seeded, and with_overrides keeps the sensing
    ideal_sc = dataclasses.replace(sc, sensing=Sensing())
    ideal, _ = run_law(build_setup(ideal_sc), "sliding", progress=False)
    assert np.abs(ideal.q - result.q).max() > 1e-9  # the sensors change the closed loop
    for bad, message in (
        ("[sensing]\ndelay = 2\n", r"unknown key\(s\) \['delay'\]"),
        ("[sensing]\ndelay_samples = -1\n", "must be an integer in"),
        ("[sensing]\nposition_std_m = -0.1\n", "sensing.position_std_m"),
    ):
        with pytest.raises(ScenarioError, match=message):
            _scenario(tmp_path, bad)
