"""Actuator dynamics (eelume.model.actuator_dynamics): the exact first-order lag
with rate limits, its sidecar data, the simulator's actuator state on both plant backends, and
that with the dynamics off the simulation is unchanged."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from eelume.errors import ModelFileError, ParameterError, ScenarioError, ShapeError
from eelume.model import VehicleModel
from eelume.model.actuator_dynamics import ActuatorDynamics, ActuatorDynamicsParameters
from eelume.model.hydro_params import load_hydro_parameters
from eelume.model.robot import EELUME_HYDRO
from eelume.sim.simulator import Simulator

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

DT = 1e-3


def _run_steps(dyn: ActuatorDynamics, u0, c, n: int, dt: float = DT) -> np.ndarray:
    out = [np.asarray(u0, dtype=float)]
    for _ in range(n):
        out.append(dyn.step(out[-1], c, dt)[0])
    return np.array(out)


# ------------------------------------------------------------------ the lag itself
@pytest.mark.parametrize("T", [0.1, 0.3])
def test_step_reaches_63_percent_at_the_time_constant(T):
    dyn = ActuatorDynamics(np.array([T, T]), np.array([math.inf, math.inf]))
    c = np.array([40.0, -7.0])
    u = _run_steps(dyn, np.zeros(2), c, round(T / DT))
    frac = u[-1] / c
    assert np.all(np.abs(frac - 0.63) <= 0.01)  # the criterion
    assert np.allclose(frac, 1 - math.exp(-1), rtol=0, atol=1e-12)  # exact discretisation
    # one step before and after T the 63 % mark is not reached / passed by 1 %
    assert np.all(u[-2] / c < 1 - math.exp(-1)) and np.all(u[-1] / c > u[-2] / c)


def test_exact_discretisation_composes():
    """Exactness: n steps of dt/n give the same end point as one step of dt, and the means
    average (a wrong closed form, e.g. forward Euler, fails this by ~dt/T)."""
    rng = np.random.default_rng(3)
    n_u = 40
    T = rng.uniform(0.0, 0.3, n_u)
    T[:8] = 0.0
    r = rng.uniform(20.0, 500.0, n_u)
    r[8:16] = math.inf
    dyn = ActuatorDynamics(T, r)
    for _ in range(20):
        u0, c = rng.uniform(-60, 60, n_u), rng.uniform(-60, 60, n_u)
        dt = float(rng.choice([1e-3, 0.01, 0.05]))
        end, mean = dyn.step(u0, c, dt)
        u, means = u0, []
        for _ in range(10):
            u, m = dyn.step(u, c, dt / 10)
            means.append(m)
        assert np.allclose(end, u, rtol=0, atol=1e-10)
        assert np.allclose(mean, np.mean(means, axis=0), rtol=0, atol=1e-10)
        # the output moves monotonically from u0 towards c: never outside [u0, c]
        assert np.all(np.minimum(u0, c) - 1e-12 <= end) and np.all(end <= np.maximum(u0, c) + 1e-12)


def test_rate_limit_holds_and_is_reached():
    T = np.array([0.0, 0.1, 0.3])
    r = np.array([100.0, 100.0, 100.0])
    dyn = ActuatorDynamics(T, r)
    c = np.array([60.0, 60.0, 60.0])
    u = _run_steps(dyn, np.array([-60.0, -60.0, -60.0]), c, 2000)
    rate = np.diff(u, axis=0) / DT
    assert np.all(np.abs(rate) <= r * (1 + 1e-9))
    # the first phase runs at exactly the rate limit: |e| = 120 N > r T (0, 10, 30 N)
    assert np.allclose(rate[:50], 100.0, rtol=1e-9)
    # no lag: reaches the setpoint at 120 N / 100 N/s = 1.2 s and stays
    assert u[1199, 0] < 60.0 - 0.09 and np.allclose(u[1200:, 0], 60.0, rtol=0, atol=1e-9)
    assert np.all(u[1201:, 0] == 60.0)  # once reached, exactly (no creeping, no overshoot)
    # with lag: linear until |e| = r T, then the exponential with T
    t1 = (120.0 - 100.0 * 0.3) / 100.0  # 0.9 s
    k = round(t1 / DT) + 300  # 0.3 s = T after the knee: e = r T exp(-1)
    assert 60.0 - u[k, 2] == pytest.approx(30.0 * math.exp(-1), rel=1e-9)


def test_instantaneous_dynamics_give_the_setpoint_bitwise():
    dyn = ActuatorDynamics(np.zeros(4), np.full(4, math.inf))
    assert dyn.instantaneous
    c = np.array([1.0 / 3.0, -2e-17, 59.99999, 0.0])
    end, mean = dyn.step(np.array([7.0, 3.0, -60.0, 1.0]), c, DT)
    assert np.array_equal(end, c) and np.array_equal(mean, c)


@pytest.mark.parametrize(
    ("T", "r", "error", "match"),
    [
        ([-0.1], [1.0], ParameterError, "time constant of actuator 'a'"),
        ([math.nan], [1.0], ParameterError, "time constant"),
        ([0.1], [0.0], ParameterError, "rate limit of actuator 'a' must be > 0"),
        ([0.1], [math.nan], ParameterError, "rate limit"),
        ([0.1, 0.2], [1.0], ShapeError, "same length"),
    ],
)
def test_bad_dynamics_are_errors(T, r, error, match):
    names = ("a",) if len(T) == 1 else ()
    with pytest.raises(error, match=match):
        ActuatorDynamics(np.array(T), np.array(r), names=names)


def test_bad_parameters_and_step_shapes_are_errors():
    with pytest.raises(ParameterError, match="thruster_time_constant"):
        ActuatorDynamicsParameters(thruster_time_constant=-1.0)
    with pytest.raises(ParameterError, match="joint_rate_limit"):
        ActuatorDynamicsParameters(joint_rate_limit=0.0)
    with pytest.raises(ParameterError, match="unknown value"):
        ActuatorDynamicsParameters().replace(thruster_lag=0.1)
    with pytest.raises(ShapeError, match="names"):
        ActuatorDynamics(np.zeros(2), np.ones(2), names=("a",))
    with pytest.raises(ShapeError, match=r"must be \(2,\)"):
        ActuatorDynamics(np.zeros(2), np.ones(2)).step(np.zeros(3), np.zeros(2), DT)


# ------------------------------------------------------------------ the sidecar
def test_sidecar_gives_the_eelume_actuator_dynamics():
    params = load_hydro_parameters(EELUME_HYDRO).actuator_dynamics
    assert params == ActuatorDynamicsParameters(
        0.2,
        300.0,
        0.02,
        200.0,
        source=str(EELUME_HYDRO),
        propeller_thrust_coefficient=0.024,
        propeller_dead_band=5.0,
        propeller_speed_rate_limit=250.0,
    )
    assert not params.propeller_map and not params.joint_speed_limits  # off unless asked for
    plant = VehicleModel.eelume(backend="numpy")
    dyn = plant.actuator_dynamics
    assert dyn is not None and dyn.names == plant.actuator_names
    n_t = len(plant.thruster_names)
    assert np.all(dyn.time_constant[:n_t] == 0.2) and np.all(dyn.time_constant[n_t:] == 0.02)
    assert np.all(dyn.rate_limit[:n_t] == 300.0) and np.all(dyn.rate_limit[n_t:] == 200.0)


def _sidecar_with(tmp_path, table: str):
    text = EELUME_HYDRO.read_text()
    start = text.index("\n[actuators.dynamics]") + 1
    end = text.index("[links.", start)
    path = tmp_path / "x.hydro.toml"
    path.write_text(text[:start] + table + "\n" + text[end:])
    return path


def test_sidecar_dynamics_are_optional_and_validated(tmp_path):
    assert load_hydro_parameters(_sidecar_with(tmp_path, "")).actuator_dynamics is None
    partial = load_hydro_parameters(
        _sidecar_with(tmp_path, "[actuators.dynamics]\nthruster_time_constant = 0.1\n")
    ).actuator_dynamics
    assert partial is not None and partial.thruster_time_constant == 0.1
    assert partial.joint_time_constant == 0.0 and math.isinf(partial.thruster_rate_limit)
    with pytest.raises(ModelFileError, match=r"x\.hydro\.toml.*thruster_lag"):
        load_hydro_parameters(_sidecar_with(tmp_path, "[actuators.dynamics]\nthruster_lag = 1\n"))
    with pytest.raises(ModelFileError, match=r"x\.hydro\.toml.*joint_time_constant"):
        load_hydro_parameters(
            _sidecar_with(tmp_path, "[actuators.dynamics]\njoint_time_constant = -0.5\n")
        )
    with pytest.raises(ModelFileError, match="thruster_rate_limit' must be a number"):
        load_hydro_parameters(
            _sidecar_with(tmp_path, '[actuators.dynamics]\nthruster_rate_limit = "fast"\n')
        )


# ------------------------------------------------------------------ in the simulator
class Feedback:
    """A constant generalized force with some damping (so the state moves)."""

    def __init__(self, nv: int, scale: float = 1.0) -> None:
        self.tau = np.zeros(nv)
        self.tau[:6] = scale * np.array([30.0, -20.0, 15.0, 2.0, -1.5, 1.0])
        self.tau[6:] = scale * 0.5

    def command(self, t, q, v):
        return self.tau - 5.0 * v


def _sim(plant, dynamics, **options):
    return Simulator(plant, Feedback(plant.nv), dt=DT, actuator_dynamics=dynamics, **options)


def _q0(plant):
    q0 = plant.neutral()
    q0[7:] = 0.2
    return q0


@pytest.fixture(scope="module", params=["numpy", "compiled"])
def plant(request) -> VehicleModel:
    return VehicleModel.eelume(backend=request.param)


def test_dynamics_off_is_bit_identical(plant):
    q0, v0 = _q0(plant), np.zeros(plant.nv)
    default = Simulator(plant, Feedback(plant.nv), dt=DT).run(q0, v0, 0.2)
    off = _sim(plant, None).run(q0, v0, 0.2)
    instant = ActuatorDynamics(np.zeros(plant.n_u), np.full(plant.n_u, math.inf))
    same = _sim(plant, instant).run(q0, v0, 0.2)
    for name in ("q", "v", "u", "u_cmd", "tau_applied", "tau_cmd", "saturated"):
        assert np.array_equal(getattr(default, name), getattr(off, name)), name
        assert np.array_equal(getattr(default, name), getattr(same, name)), name
    assert off.metadata["actuator_dynamics"] is None
    # the non-held path (an external force callback) too
    ext = lambda t, q, v: np.zeros(plant.nv)  # noqa: E731
    a = _sim(plant, None, tau_ext=ext).run(q0, v0, 0.05)
    b = _sim(plant, instant, tau_ext=ext).run(q0, v0, 0.05)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.u, b.u)


def test_actuator_state_follows_the_exact_lag_in_closed_loop(plant):
    dyn = plant.actuator_dynamics
    assert dyn is not None
    q0, v0 = _q0(plant), np.zeros(plant.nv)
    res = _sim(plant, dyn).run(q0, v0, 0.3)
    sp = res.diagnostics["u_setpoint"]
    assert res.u[0].tolist() == [0.0] * plant.n_u  # at rest at t = 0
    for k in range(res.t.size - 1):  # the logged state is the exact solution, step by step
        assert np.allclose(res.u[k + 1], dyn.step(res.u[k], sp[k], DT)[0], rtol=0, atol=1e-12)
    assert np.allclose(res.tau_applied, np.einsum("kij,kj->ki", _Bs(plant, res), res.u), atol=1e-9)
    rate = np.abs(np.diff(res.u, axis=0)) / DT
    assert np.all(rate <= dyn.rate_limit * (1 + 1e-9))
    # and the motion differs from the ideal actuators'
    ideal = _sim(plant, None).run(q0, v0, 0.3)
    assert np.abs(ideal.q - res.q).max() > 1e-4
    assert res.metadata["actuator_dynamics"]["time_constant_s"][0] == 0.2


class Constant:
    """A small constant generalized force: the robot hardly moves, the setpoints stay put."""

    def __init__(self, nv: int) -> None:
        self.tau = 0.002 * Feedback(nv).tau

    def command(self, t, q, v):
        return self.tau


@pytest.mark.parametrize("T", [0.1, 0.3])
def test_closed_loop_step_reaches_63_percent_at_the_time_constant(plant, T):
    n_t = len(plant.thruster_names)
    params = ActuatorDynamicsParameters(thruster_time_constant=T, joint_time_constant=T / 2)
    dyn = params.for_actuators(n_t, plant.actuator_names)
    q0, v0 = plant.neutral(), np.zeros(plant.nv)  # straight: no restoring moments
    res = Simulator(plant, Constant(plant.nv), dt=DT, actuator_dynamics=dyn).run(q0, v0, T)
    sp = res.diagnostics["u_setpoint"]
    assert np.abs(sp[-1] - sp[0]).max() < 1e-3 * np.abs(sp[0]).max()  # (nearly) a step
    big = np.abs(sp[-1]) > 0.05 * np.abs(sp[-1]).max()
    frac = res.u[-1] / sp[-1]  # at t = T: thrusters 63 %, joints (T/2 = half their T) 86 %
    assert np.all(np.abs(frac[:n_t][big[:n_t]] - 0.63) <= 0.01)
    assert np.all(np.abs(frac[n_t:][big[n_t:]] - (1 - math.exp(-2))) <= 0.01)


def _Bs(plant, res):
    return np.array([plant.actuator_matrix(q) for q in res.q])


def test_both_plant_backends_agree_with_dynamics():
    a = VehicleModel.eelume(backend="numpy")
    b = VehicleModel.eelume(backend="compiled")
    q0, v0 = _q0(a), np.zeros(a.nv)
    ra = _sim(a, a.actuator_dynamics).run(q0, v0, 0.1)
    rb = _sim(b, b.actuator_dynamics).run(q0, v0, 0.1)
    assert np.allclose(ra.q, rb.q, rtol=0, atol=1e-10)
    assert np.allclose(ra.u, rb.u, rtol=0, atol=1e-9)


def test_simulator_refuses_what_it_cannot_integrate():
    plant = VehicleModel.eelume(backend="numpy")
    dyn = plant.actuator_dynamics
    with pytest.raises(ParameterError, match="continuous=True"):
        _sim(plant, dyn, continuous=True)
    with pytest.raises(ParameterError, match='actuation="allocate"'):
        _sim(plant, dyn, actuation="direct")
    with pytest.raises(ShapeError, match="3 actuators"):
        _sim(plant, ActuatorDynamics(np.zeros(3), np.ones(3)))
    with pytest.raises(ParameterError, match="ActuatorDynamics"):
        _sim(plant, {"time_constant": 0.1})


# ------------------------------------------------------------------ scenarios
def test_scenario_table_switches_the_dynamics_on(tmp_path):
    from eelume.study.runner import actuator_dynamics
    from eelume.study.scenario import DEFAULT_SCENARIO, load_scenario
    from eelume.study.setup import build_setup

    paper = load_scenario()
    assert paper.actuator_dynamics is None  # the paper neglects them
    setup = build_setup(paper)
    assert actuator_dynamics(setup, setup.plant) is None
    text = DEFAULT_SCENARIO.read_text()
    path = tmp_path / "lag.toml"
    path.write_text(
        text + "\n[actuator_dynamics]\nenabled = true\nthruster_time_constant_s = 0.1\n"
    )
    sc = load_scenario(path)
    assert sc.actuator_dynamics == {"thruster_time_constant": 0.1}
    dyn = actuator_dynamics(build_setup(sc), setup.plant)
    assert dyn is not None and dyn.time_constant[0] == 0.1 and dyn.time_constant[-1] == 0.02
    path.write_text(text + "\n[actuator_dynamics]\nenabled = false\n")
    assert load_scenario(path).actuator_dynamics is None
    path.write_text(text + "\n[actuator_dynamics]\nenabled = true\nlag_s = 0.1\n")
    with pytest.raises(ScenarioError, match="lag_s"):
        load_scenario(path)
    path.write_text(
        text + "\n[actuator_dynamics]\nenabled = true\nthruster_time_constant_s = 100.0\n"
    )
    with pytest.raises(ScenarioError, match=r"thruster_time_constant_s.*outside"):
        load_scenario(path)
    # a robot without [actuators.dynamics] in its sidecar: a clear error
    bare = dataclasses.replace(setup.plant.hydro, actuator_dynamics=None)
    with pytest.raises(ScenarioError, match=r"no \[actuators.dynamics\]"):
        actuator_dynamics(build_setup(sc), setup.plant.replace(hydro=bare))


def test_held_and_staged_paths_agree_over_a_hold_period():
    """With a control period of several steps the actuators follow the SAME setpoint over the
    whole period on both integration paths: the held-input step (no tau_ext) and the stages run
    here (a tau_ext callback, here zero)."""
    plant = VehicleModel.eelume(backend="numpy")
    dyn = plant.actuator_dynamics
    q0, v0 = _q0(plant), np.zeros(plant.nv)
    zero = lambda t, q, v: np.zeros(plant.nv)  # noqa: E731
    held = _sim(plant, dyn, control_period=5 * DT).run(q0, v0, 0.05)
    staged = _sim(plant, dyn, control_period=5 * DT, tau_ext=zero).run(q0, v0, 0.05)
    assert np.allclose(held.u, staged.u, rtol=0, atol=1e-9)
    assert np.allclose(held.q, staged.q, rtol=0, atol=1e-11)
