"""Actuator dynamics beyond the lag (eelume.model.actuator_dynamics): the
quadratic thrust-propeller speed map with its dead-band (the lag and the rate limit act on the
propeller speed), and the joint motors' torque-speed line up to their speed limits; their
sidecar and scenario data; and that whatever is not switched on changes nothing, bit for bit."""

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
K_T, N_0 = 0.024, 5.0  # the sidecar's propeller: N/(rev/s)^2, rev/s
T_0 = K_T * N_0**2  # 0.6 N: the thrust at the dead-band's edge


def _propeller(n: int = 3, T: float = 0.1, r: float = math.inf, joints: int = 1):
    """n mapped thrusters, then ``joints`` plain actuators (lag T / 2, no map)."""
    return ActuatorDynamics(
        np.r_[np.full(n, T), np.full(joints, T / 2)],
        np.r_[np.full(n, r), np.full(joints, math.inf)],
        thrust_coefficient=np.r_[np.full(n, K_T), np.zeros(joints)],
        dead_band=np.r_[np.full(n, N_0), np.zeros(joints)],
    )


# ------------------------------------------------------------------ the map
def test_map_and_inverse_round_trip_outside_the_dead_band():
    rng = np.random.default_rng(12)
    dyn = _propeller(n=200, joints=0)
    c = rng.choice([-1.0, 1.0], 200) * rng.uniform(T_0, 60.0, 200)
    c[:2] = [T_0, -T_0]  # the dead-band's edge itself gives n_0
    n = dyn.state_setpoint(c)
    assert np.all(np.abs(n) >= N_0) and np.array_equal(np.sign(n), np.sign(c))
    assert np.allclose(dyn.thrust(n), c, rtol=1e-12, atol=0)
    speeds = rng.choice([-1.0, 1.0], 200) * rng.uniform(N_0, 60.0, 200)
    assert np.allclose(dyn.state_setpoint(dyn.thrust(speeds)), speeds, rtol=1e-12, atol=0)
    assert dyn.thrust(np.full(200, 50.0))[0] == pytest.approx(60.0, rel=1e-15)  # 60 N, 50 rev/s


def test_dead_band_gives_zero_thrust_and_a_small_command_zero_speed():
    rng = np.random.default_rng(5)
    dyn = _propeller(n=100, joints=0)
    inside = rng.uniform(-N_0, N_0, 100)
    inside[:2] = [np.nextafter(N_0, 0.0), -np.nextafter(N_0, 0.0)]
    assert np.all(dyn.thrust(inside) == 0.0)
    small = rng.uniform(-T_0, T_0, 100)
    small[:2] = [np.nextafter(T_0, 0.0), -np.nextafter(T_0, 0.0)]
    assert np.all(dyn.state_setpoint(small) == 0.0)  # lost, not rounded up to n_0
    # an actuator without a map passes through unchanged, bit for bit
    mixed = _propeller(n=2, joints=2)
    x = np.array([1.0, 3.0, 0.1234567, -7.654321])
    assert np.array_equal(mixed.thrust(x)[2:], x[2:])
    assert np.array_equal(mixed.state_setpoint(x)[2:], x[2:])
    assert mixed.thrust(x)[0] == 0.0 and mixed.state_setpoint(x)[1] == pytest.approx(
        math.sqrt(3.0 / K_T), rel=1e-15
    )


def _sample_steps(dyn: ActuatorDynamics, c: np.ndarray, n: int):
    x, states, thrusts, means = np.zeros(dyn.n_u), [], [], []
    for _ in range(n):
        s = dyn.sample(x, c, DT)
        states.append(s.diagnostics["propeller_speed"])
        thrusts.append(s.u)
        means.append(s.u_mean)
        x = s.state_next
    return x, np.array(states), np.array(thrusts), np.array(means)


@pytest.mark.parametrize("T", [0.1, 0.3])
def test_step_response_through_the_speed_lag(T):
    dyn = _propeller(n=2, T=T, joints=0)
    c = np.array([40.0, -7.0])
    n_c = dyn.state_setpoint(c)
    x, speeds, thrusts, _ = _sample_steps(dyn, c, round(T / DT))
    frac = x / n_c  # the propeller speed at t = T: 63 % of its setpoint
    assert np.allclose(frac, 1 - math.exp(-1), rtol=0, atol=1e-12)
    # the thrust follows the map of the speed: (1 - e^-1)^2 = 40 % at T; 0 while in the dead-band
    assert np.allclose(dyn.thrust(x), (1 - math.exp(-1)) ** 2 * c, rtol=1e-12, atol=0)
    assert np.array_equal(thrusts, np.array([dyn.thrust(s) for s in speeds]))
    in_band = np.abs(speeds) < N_0
    assert in_band[1].any() and np.all(thrusts[in_band] == 0.0)


def test_mean_thrust_over_a_step_is_the_integral_of_the_map():
    """Simpson's rule on the exact speed, against a fine quadrature of T(n(t)) (midpoint rule
    on 2000 exact sub-steps), in the lag and the rate-limited phase and across the knee
    between them (where Simpson is not exact): 4e-10 relative at the study's 1 ms step, 3e-5
    at 10 ms, ~100-400 times closer than the map of the mean speed (1.3e-5 and 5.8e-3)."""
    rng = np.random.default_rng(7)
    dyn = _propeller(n=40, T=0.05, r=250.0, joints=0)
    for dt, tol in ((1e-3, 1e-8), (0.01, 1e-4)):
        x0 = rng.uniform(8.0, 50.0, 40) * rng.choice([-1.0, 1.0], 40)
        c = x0 + rng.uniform(-30.0, 30.0, 40)
        c = np.where(np.abs(c) < N_0 + 1, np.sign(c) * (N_0 + 1), c)
        c = np.where(np.sign(c) != np.sign(x0), x0, c)  # no crossing of 0 or the dead-band
        mean = dyn.sample(x0, dyn.thrust(c), dt).u_mean
        naive = dyn.thrust(dyn.step(x0, c, dt)[1])  # the map of the mean speed
        n_sub, x, fine = 2000, x0, np.zeros(40)
        for _ in range(n_sub):
            mid = dyn.step(x, c, 0.5 * dt / n_sub)[0]
            fine += dyn.thrust(mid) / n_sub
            x = dyn.step(x, c, dt / n_sub)[0]
        err = np.abs(mean - fine) / np.abs(fine)
        assert err.max() < tol
        assert err.max() < 0.01 * (np.abs(naive - fine) / np.abs(fine)).max()


def test_speed_rate_limit_holds():
    r = 250.0  # rev/s^2: a reversal from -50 to +50 rev/s takes 0.4 s
    dyn = _propeller(n=1, T=0.1, r=r, joints=0)
    x, c = np.array([-50.0]), np.array([60.0])
    speeds = [x[0]]
    for _ in range(500):
        s = dyn.sample(x, c, DT)
        x = s.state_next
        speeds.append(x[0])
    rate = np.diff(speeds) / DT
    assert np.all(rate <= r * (1 + 1e-12))
    n_c = math.sqrt(60.0 / K_T)  # 50 rev/s; while |n_c - n| > r T the speed moves at r
    linear = np.abs(n_c - np.array(speeds[:-1])) > r * 0.1 * (1 + 1e-9)
    # the rate-limited phase lasts (|e_0| - r T) / r = (100 - 25) / 250 = 0.3 s
    assert linear.sum() == 300 and np.allclose(rate[linear], r, rtol=1e-9)
    # crossing the dead-band gives no thrust: |n| < 5 rev/s at -4.75, -4.5, ..., 4.75 rev/s
    n = np.array(speeds[:-1])
    thrust = np.array([dyn.thrust(np.array([x]))[0] for x in n])
    assert np.sum(np.abs(n) < N_0) == 39 and np.all(thrust[np.abs(n) < N_0] == 0.0)


def test_sample_without_map_and_limits_is_output_and_step_bit_for_bit():
    rng = np.random.default_rng(11)
    T = rng.uniform(0.0, 0.3, 15)
    T[:3] = 0.0
    r = rng.uniform(50.0, 400.0, 15)
    r[3:6] = math.inf
    dyn = ActuatorDynamics(T, r)
    for _ in range(20):
        x, c = rng.uniform(-60, 60, 15), rng.uniform(-60, 60, 15)
        s = dyn.sample(x, c, DT, speed=rng.uniform(-5, 5, 15))
        out = dyn.output(x, c)
        end, mean = dyn.step(out, c, DT)
        assert np.array_equal(s.u, out) and np.array_equal(s.u_mean, mean)
        assert np.array_equal(s.state_next, end) and s.diagnostics == {}


# ------------------------------------------------------------------ the torque-speed line
def test_torque_speed_line_of_a_joint_motor():
    dyn = ActuatorDynamics(
        np.zeros(2), np.full(2, math.inf), speed_limit=np.array([2.0, math.inf]),
        stall_torque=np.array([16.0, math.inf]),
    )  # fmt: skip
    w = np.array([[0.0, 0.0], [1.0, 9.0], [2.0, 0.0], [3.0, 0.0], [-1.0, 0.0]])
    lo, hi = zip(*(dyn.torque_bounds(x) for x in w), strict=True)
    # 16 (1 - w / 2); against the motion (w < 0) beyond 16: the allocation's limit bounds it
    assert np.array_equal(np.array(hi)[:, 0], [16.0, 8.0, 0.0, -8.0, 24.0])
    assert np.array_equal(np.array(lo)[:, 0], [-16.0, -24.0, -32.0, -40.0, -8.0])
    assert np.all(np.isinf(np.array(hi)[:, 1])) and np.all(np.isinf(np.array(lo)[:, 1]))
    # beyond the no-load speed the motor brakes even at a full forward command
    s = dyn.sample(np.zeros(2), np.array([16.0, 16.0]), DT, speed=np.array([3.0, 3.0]))
    assert s.u.tolist() == [-8.0, 16.0] and s.u_mean.tolist() == [-8.0, 16.0]
    assert s.diagnostics["speed_limited"].tolist() == [True, False]
    with pytest.raises(ParameterError, match="speed"):
        dyn.sample(np.zeros(2), np.zeros(2), DT)


class _Drive:
    """16 N m on joint ``j`` (driven hard, open loop), the other joints held by a PD."""

    def __init__(self, nv: int, j: int) -> None:
        self.nv, self.j = nv, j

    def command(self, t, q, v):
        tau = np.zeros(self.nv)
        tau[6:] = -20.0 * q[7:] - 5.0 * v[6:]
        tau[6 + self.j] = 16.0
        return tau


W0 = 0.5  # rad/s: below what 16 N m reaches in 0.3 s (1.85 rad/s), so the limit must act


@pytest.fixture(scope="module")
def joints_only() -> VehicleModel:
    """The Eelume without thrusters (the joint motors alone drive the joints) in vacuum."""
    p = VehicleModel.eelume(backend="numpy")
    return p.replace(hydro=dataclasses.replace(p.hydro, thrusters=()), hydrodynamics=False)


def _joint_run(plant, limits: bool, v_joint: float = 0.0):
    params = ActuatorDynamicsParameters(joint_time_constant=0.02, joint_speed_limits=limits)
    dyn = params.for_actuators(
        0, plant.actuator_names, joint_speed_limit=np.full(8, W0),
        joint_torque_limit=np.full(8, 16.0),
    )  # fmt: skip
    v0 = np.zeros(plant.nv)
    v0[9] = v_joint
    sim = Simulator(plant, _Drive(plant.nv, 3), dt=DT, actuator_dynamics=dyn)
    return sim.run(plant.neutral(), v0, 0.3)


def test_a_joint_driven_hard_stays_below_its_speed_limit(joints_only):
    """From rest the joint's speed approaches the limit from below: at omega <= omega_0 the
    motor's bound 16 (1 - omega / omega_0) is >= 0 and shrinks to 0 at omega_0, and it is
    approached on the time scale I omega_0 / tau_s >> dt, so the sampled bound cannot overshoot;
    the tolerance is rounding (1e-12 relative). Without the limit the same drive reaches 3.7
    times the speed."""
    lim = _joint_run(joints_only, True)
    free = _joint_run(joints_only, False)
    w = lim.v[:, 9]
    assert w.max() <= W0 * (1 + 1e-12)
    assert free.v[:, 9].max() > 3 * W0
    cut = lim.diagnostics["speed_limited"][:, 3]
    assert cut.mean() > 0.5 and not lim.diagnostics["speed_limited"][:, [0, 1, 2]].any()
    # the logged torque never exceeds the torque-speed line at the sample's speed, and sits on
    # it (the motor's torque cut, exactly) in most samples
    line = 16.0 * (1.0 - w / W0)
    assert np.all(lim.u[:, 3] <= line) and np.mean(lim.u[:, 3] == line) > 0.5


def test_beyond_its_speed_limit_the_motor_brakes(joints_only):
    res = _joint_run(joints_only, True, v_joint=1.5 * W0)
    w, u = res.v[:, 9], res.u[:, 3]
    above = w > W0
    assert above[:100].all() and u[0] == pytest.approx(-8.0)  # 16 (1 - 1.5): back-EMF braking
    assert np.all(u[above] < 0) and np.all(np.diff(w[above]) < 0)


def test_below_the_limit_results_are_unchanged_bit_for_bit():
    plant = VehicleModel.eelume(backend="numpy")
    q0 = plant.neutral()
    q0[7:] = 0.2
    lag = ActuatorDynamicsParameters(thruster_time_constant=0.2, joint_time_constant=0.02)
    ctl = _Feedback(plant.nv)
    base = Simulator(plant, ctl, dt=DT, actuator_dynamics=plant.actuator_dynamics_of(lag))
    a = base.run(q0, np.zeros(plant.nv), 0.1)
    fast = lag.replace(joint_speed_limits=True).for_actuators(
        len(plant.thruster_names), plant.actuator_names,
        joint_speed_limit=np.full(8, 1e3), joint_torque_limit=np.full(8, 16.0),
    )  # fmt: skip
    b = Simulator(plant, ctl, dt=DT, actuator_dynamics=fast).run(q0, np.zeros(plant.nv), 0.1)
    assert np.abs(a.v[:, 6:]).max() > 0.01  # the joints move
    for name in ("q", "v", "u", "u_cmd", "tau_applied", "saturated"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert not b.diagnostics["speed_limited"].any()
    assert b.metadata["actuator_dynamics"]["speed_limit_rad_s"][-1] == 1e3


class _Feedback:
    def __init__(self, nv: int) -> None:
        self.tau = np.zeros(nv)
        self.tau[:6] = [30.0, -20.0, 15.0, 2.0, -1.5, 1.0]
        self.tau[6:] = 0.5

    def command(self, t, q, v):
        return self.tau - 5.0 * v


# ------------------------------------------------------------------ closed loop, both backends
def _propeller_run(plant, duration=0.15):
    params = plant.hydro.actuator_dynamics.replace(
        propeller_map=True, thruster_time_constant=0.1, joint_speed_limits=True
    )
    dyn = plant.actuator_dynamics_of(params)
    q0 = plant.neutral()
    q0[7:] = 0.2
    sim = Simulator(plant, _Feedback(plant.nv), dt=DT, actuator_dynamics=dyn)
    return sim.run(q0, np.zeros(plant.nv), duration), dyn


def test_closed_loop_propeller_speed_is_the_state_on_both_backends():
    res = {}
    for backend in ("numpy", "compiled"):
        res[backend], dyn = _propeller_run(VehicleModel.eelume(backend=backend))
    r = res["numpy"]
    n_t = 7
    speed = r.diagnostics["propeller_speed"]
    assert speed.shape == (r.t.size, n_t) and np.all(speed[0] == 0.0)  # at rest at t = 0
    full = np.zeros((r.t.size, dyn.n_u))
    full[:, :n_t] = speed
    assert np.array_equal(r.u[:, :n_t], np.array([dyn.thrust(x) for x in full])[:, :n_t])
    rate = np.abs(np.diff(speed, axis=0)) / DT
    assert np.all(rate <= 250.0 * (1 + 1e-9)) and rate.max() > 100.0
    sp = r.diagnostics["u_setpoint"][:, :n_t]  # what the allocation asked
    assert np.abs(sp - r.u[:, :n_t]).max() > 1.0  # the thrust lags behind it
    assert r.metadata["actuator_dynamics"]["dead_band_rps"][0] == 5.0
    c = res["compiled"]
    assert np.allclose(r.q, c.q, rtol=0, atol=1e-10)
    assert np.allclose(r.u, c.u, rtol=0, atol=1e-8)
    assert np.array_equal(r.diagnostics["speed_limited"], c.diagnostics["speed_limited"])


# ------------------------------------------------------------------ data and validation
def _sidecar_with(tmp_path, table: str):
    text = EELUME_HYDRO.read_text()
    start = text.index("\n[actuators.dynamics.propeller]") + 1
    end = text.index("[links.", start)
    path = tmp_path / "x.hydro.toml"
    path.write_text(text[:start] + table + "\n" + text[end:])
    return path


def test_sidecar_propeller_table_is_validated(tmp_path):
    plain = load_hydro_parameters(_sidecar_with(tmp_path, "")).actuator_dynamics
    assert plain is not None and plain.propeller_thrust_coefficient == 0.0
    with pytest.raises(ParameterError, match="propeller_thrust_coefficient > 0"):
        plain.replace(propeller_map=True)
    bad = "[actuators.dynamics.propeller]\nthrust_coefficent = 0.02\n"
    with pytest.raises(ModelFileError, match=r"x\.hydro\.toml.*thrust_coefficent"):
        load_hydro_parameters(_sidecar_with(tmp_path, bad))
    bad = "[actuators.dynamics.propeller]\nthrust_coefficient = 0.02\ndead_band = -1.0\n"
    with pytest.raises(ModelFileError, match=r"x\.hydro\.toml.*propeller_dead_band"):
        load_hydro_parameters(_sidecar_with(tmp_path, bad))
    bad = '[actuators.dynamics.propeller]\nspeed_rate_limit = "fast"\n'
    with pytest.raises(ModelFileError, match=r"actuators\.dynamics\.propeller\.speed_rate_limit"):
        load_hydro_parameters(_sidecar_with(tmp_path, bad))


def test_actuator_dynamics_refuse_inconsistent_data():
    one = (np.zeros(1), np.full(1, math.inf))
    with pytest.raises(ParameterError, match="dead band of actuator 0"):
        ActuatorDynamics(*one, dead_band=np.array([1.0]))  # without a map
    with pytest.raises(ParameterError, match="thrust coefficient of actuator 'T1'"):
        ActuatorDynamics(*one, names=("T1",), thrust_coefficient=np.array([-1.0]))
    with pytest.raises(ParameterError, match="speed limit"):
        ActuatorDynamics(
            *one, thrust_coefficient=np.array([0.02]), speed_limit=np.array([2.0]),
            stall_torque=np.array([1.0]),
        )  # fmt: skip
    with pytest.raises(ParameterError, match="stall torque"):
        ActuatorDynamics(*one, speed_limit=np.array([2.0]))
    with pytest.raises(ShapeError, match="dead_band"):
        ActuatorDynamics(*one, dead_band=np.zeros(2))
    params = ActuatorDynamicsParameters(joint_speed_limits=True)
    with pytest.raises(ShapeError, match="joint_speed_limit"):
        params.for_actuators(1, ("T1", "j1"))
    with pytest.raises(ParameterError, match=r"'j1' needs a finite URDF <limit velocity>"):
        params.for_actuators(
            1, ("T1", "j1"), joint_speed_limit=np.zeros(1), joint_torque_limit=np.ones(1)
        )
    with pytest.raises(ParameterError, match="propeller_map must be true or false"):
        ActuatorDynamicsParameters(propeller_map=1)  # type: ignore[arg-type]


def test_eelume_joint_speed_limits_are_the_urdf_velocity():
    plant = VehicleModel.eelume(backend="numpy")
    params = plant.hydro.actuator_dynamics.replace(joint_speed_limits=True)
    dyn = plant.actuator_dynamics_of(params)
    assert np.all(np.isinf(dyn.speed_limit[:7])) and np.all(dyn.speed_limit[7:] == 2.0)
    assert np.all(dyn.stall_torque[7:] == 16.0)


def test_scenario_keys_switch_the_map_and_the_speed_limits(tmp_path):
    from eelume.study.runner import actuator_dynamics
    from eelume.study.scenario import DEFAULT_SCENARIO, load_scenario
    from eelume.study.setup import build_setup

    text = DEFAULT_SCENARIO.read_text() + "\n[actuator_dynamics]\nenabled = true\n"
    path = tmp_path / "p.toml"
    path.write_text(text + "propeller_map = true\npropeller_dead_band_rps = 2.0\n")
    sc = load_scenario(path)
    assert sc.actuator_dynamics == {"propeller_map": True, "propeller_dead_band": 2.0}
    setup = build_setup(sc)
    dyn = actuator_dynamics(setup, setup.plant)
    assert dyn is not None and dyn.dead_band[0] == 2.0 and dyn.rate_limit[0] == 250.0
    assert dyn.thrust_coefficient[0] == K_T and np.all(np.isinf(dyn.speed_limit))
    for extra, message in (
        ("propeller_dead_band_rps = 2.0\n", "used only with 'actuator_dynamics.propeller_map"),
        ("propeller_map = true\nthruster_rate_limit_N_per_s = 100.0\n", "propeller speed"),
        ("propeller_map = 1\n", "propeller_map"),
        ("joint_speed_limit = true\n", "joint_speed_limit"),
        ("propeller_map = true\npropeller_dead_band_rps = -1\n", "propeller_dead_band_rps"),
    ):
        path.write_text(text + extra)
        with pytest.raises(ScenarioError, match=message):
            load_scenario(path)
    path.write_text(text + "propeller_map = true\npropeller_thrust_coefficient_N_per_rps2 = 0.05\n")
    dyn = actuator_dynamics(build_setup(load_scenario(path)), setup.plant)
    assert dyn is not None and dyn.thrust_coefficient[0] == 0.05
    # a sidecar without the propeller's data: the scenario's error names the scenario file
    path.write_text(text + "propeller_map = true\n")
    bare = dataclasses.replace(
        setup.plant.hydro,
        actuator_dynamics=setup.plant.hydro.actuator_dynamics.replace(
            propeller_thrust_coefficient=0.0
        ),
    )
    with pytest.raises(ScenarioError, match=r"p\.toml.*propeller_thrust_coefficient > 0"):
        actuator_dynamics(build_setup(load_scenario(path)), setup.plant.replace(hydro=bare))
