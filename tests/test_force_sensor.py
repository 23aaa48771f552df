"""The force/torque sensor (issue 15, item 2): exact without noise, its bias, bandwidth (time
constant) and seeded noise; the measured generalized force J_S^T W_S; bad input. On the Eelume
(the BlueVolta's ``force_torque_sensor`` link is on another branch)."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from eelume.errors import ModelFileError, ParameterError
from eelume.sim.contact import ConstantWrench, Interaction, PlaneContact
from eelume.sim.force_sensor import ForceTorqueSensor
from eelume.sim.simulator import Simulator
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup

WRENCH = np.array([3.0, -2.0, 5.0, 0.4, -0.7, 0.2])  # [N; N m], world axes


@pytest.fixture(scope="module")
def eelume():
    setup = build_setup(load_scenario())
    rng = np.random.default_rng(11)
    q = pin.integrate(setup.plant.model, setup.q_ref, 0.3 * rng.standard_normal(setup.plant.nv))
    return setup.plant, q


@pytest.mark.parametrize("frame", ["end_effector", "link_9"])
def test_constant_wrench_is_measured_exactly(eelume, frame) -> None:
    """Without noise and bandwidth the sensor reports the applied wrench reduced to its origin in
    its LOCAL axes, f_S = R^T f, m_S = R^T (m + (p_c - p_S) x f), to rounding; J_S^T W_S is the
    contact's own J_c^T W (the sensor on the link that carries the contact frame, 0.37 m behind
    it for link_9), at every state."""
    plant, q = eelume
    model = plant.model
    load = ConstantWrench(model, "end_effector", WRENCH)
    sensor = ForceTorqueSensor(model, frame, [load], bias=np.zeros(6))
    v = np.random.default_rng(2).standard_normal(model.nv)
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    oMs, oMc = data.oMf[model.getFrameId(frame)], data.oMf[model.getFrameId("end_effector")]
    R, arm = oMs.rotation, oMc.translation - oMs.translation
    expected = np.concatenate([R.T @ WRENCH[:3], R.T @ (WRENCH[3:] + np.cross(arm, WRENCH[:3]))])
    measured = sensor.measure(0.0, q, v)
    assert np.abs(measured - expected).max() < 1e-12 * np.abs(WRENCH).max()
    assert np.abs(sensor.sample(0.0, q, v) - expected).max() < 1e-12 * np.abs(WRENCH).max()
    tau = load(0.0, q, v)
    assert np.abs(sensor.generalized_force(0.0, q, v) - tau).max() < 1e-11 * np.abs(tau).max()
    if frame == "link_9":
        assert np.abs(np.cross(arm, WRENCH[:3])).max() > 0.5  # the transport term matters


def test_bias_and_seeded_noise(eelume) -> None:
    """W_meas = W + bias + N(0, std^2), per component; the same seed gives the same samples, and
    the sample mean / standard deviation of 20000 samples are within 4 sigma / 3 % of the model."""
    plant, q = eelume
    model = plant.model
    load = ConstantWrench(model, "end_effector", WRENCH)
    bias = np.array([0.5, -0.1, 0.2, 0.01, 0.0, -0.03])
    kw = {"bias": bias, "force_std": 0.2, "torque_std": 0.01}
    sensor = ForceTorqueSensor(model, "end_effector", [load], seed=4, **kw)
    twin = ForceTorqueSensor(model, "end_effector", [load], seed=4, **kw)
    other = ForceTorqueSensor(model, "end_effector", [load], seed=5, **kw)
    v = np.zeros(model.nv)
    exact = ForceTorqueSensor(model, "end_effector", [load]).measure(0.0, q, v)
    n = 20000
    samples = np.array([sensor.sample(1e-3 * k, q, v) for k in range(n)])
    assert np.array_equal(samples[:50], [twin.sample(1e-3 * k, q, v) for k in range(50)])
    assert not np.allclose(samples[:50], [other.sample(1e-3 * k, q, v) for k in range(50)])
    std = np.array([0.2] * 3 + [0.01] * 3)
    assert np.all(np.abs(samples.mean(axis=0) - exact - bias) < 4 * std / math.sqrt(n))
    assert np.allclose(samples.std(axis=0), std, rtol=0.03)
    sensor.reset()  # a new run repeats the noise
    assert np.array_equal(sensor.sample(0.0, q, v), samples[0])
    biased = ForceTorqueSensor(model, "end_effector", [load], bias=bias)
    assert np.allclose(biased.measure(0.0, q, v), exact + bias, rtol=0, atol=1e-14)


@pytest.mark.parametrize("bandwidth", [2.0, 10.0])
def test_bandwidth_gives_the_first_order_time_constant(eelume, bandwidth) -> None:
    """A wrench switched on at t = 0.05 s, sampled every 1 ms: the reading follows
    1 - exp(-(t - t0) / T), T = 1 / (2 pi bandwidth); the time at which it crosses 1 - 1/e of
    the step (linear interpolation between samples) is T within 1 % (issue; measured 2e-4),
    and at every sample the reading equals the continuous response (exact discretisation)."""
    plant, q = eelume
    model = plant.model
    load = ConstantWrench(model, "end_effector", WRENCH, start=0.05)
    sensor = ForceTorqueSensor(model, "end_effector", [load], bandwidth=bandwidth)
    v = np.zeros(model.nv)
    final = ForceTorqueSensor(model, "end_effector", [load]).measure(1.0, q, v)
    t = np.arange(0, 0.05 + 6 / (2 * math.pi * bandwidth), 1e-3)
    y = np.array([sensor.sample(tk, q, v) for tk in t])
    frac = y[:, 2] / final[2]
    T = 1.0 / (2 * math.pi * bandwidth)
    k = int(np.argmax(frac >= 1 - math.exp(-1)))
    level = 1 - math.exp(-1)
    crossing = t[k - 1] + (level - frac[k - 1]) / (frac[k] - frac[k - 1]) * (t[k] - t[k - 1])
    print(f"\nbandwidth {bandwidth} Hz: time constant {crossing - 0.05:.6f} s, expected {T:.6f} s")
    assert crossing - 0.05 == pytest.approx(T, rel=1e-2)
    on = t >= 0.05
    continuous = 1 - np.exp(-(t[on] - 0.05) / T)
    assert np.abs(frac[on] - continuous).max() < 1e-12
    assert not y[~on].any()
    assert sensor.time_constant == pytest.approx(T, rel=1e-15)


def test_sensor_in_a_simulation_logs_its_samples(eelume) -> None:
    """In the simulator's ``tau_ext`` Interaction the sensor is sampled once per step at the true
    state and logged as ``ft_<name>``; the contact's wrench as ``contact_<name>``. The robot
    drifts under the load (no controller): every logged reading is the load in the sensor's
    axes at that logged state."""
    plant, q = eelume
    model = plant.model
    load = ConstantWrench(model, "end_effector", WRENCH, name="load")
    sensor = ForceTorqueSensor(model, "end_effector", [load], name="wrist")
    sim = Simulator(plant, None, dt=1e-2, actuation="direct", tau_ext=Interaction([load], [sensor]))
    result = sim.run(q, np.zeros(model.nv), 0.3, progress=False)
    logged = result.diagnostics["ft_wrist"]
    assert logged.shape == (31, 6)
    assert np.array_equal(result.diagnostics["contact_load"], np.tile(WRENCH, (31, 1)))
    data, fid = model.createData(), model.getFrameId("end_effector")
    for qk, W in zip(result.q, logged, strict=True):
        pin.framesForwardKinematics(model, data, qk)
        R = data.oMf[fid].rotation
        assert np.allclose(W, np.concatenate([R.T @ WRENCH[:3], R.T @ WRENCH[3:]]), atol=1e-12)
    assert np.abs(result.q[-1] - result.q[0]).max() > 1e-4  # it did move


def test_sensor_validation(eelume) -> None:
    plant, q = eelume
    model = plant.model
    load = ConstantWrench(model, "end_effector", WRENCH)
    with pytest.raises(ModelFileError, match="ForceTorqueSensor: model .* has no frame 'wrist'"):
        ForceTorqueSensor(model, "wrist", [load])
    with pytest.raises(ParameterError, match="force_std must be >= 0 N"):
        ForceTorqueSensor(model, "end_effector", [load], force_std=-1.0)
    with pytest.raises(ParameterError, match="bandwidth must be > 0 Hz"):
        ForceTorqueSensor(model, "end_effector", [load], bandwidth=0.0)
    with pytest.raises(ParameterError, match="bias must be 6 finite numbers"):
        ForceTorqueSensor(model, "end_effector", [load], bias=[1.0, 2.0])
    with pytest.raises(ParameterError, match="seed must be an integer >= 0"):
        ForceTorqueSensor(model, "end_effector", [load], seed=-3)
    with pytest.raises(ParameterError, match="contacts must be a non-empty list"):
        ForceTorqueSensor(model, "end_effector", [])
    noisy = ForceTorqueSensor(model, "end_effector", [load], force_std=0.1)
    with pytest.raises(ParameterError, match="is sampled by the simulation"):
        noisy.measure(0.0, q, np.zeros(model.nv))
    wall = PlaneContact(model, "end_effector", [0, 0, 0], [1, 0, 0], 100.0)
    with pytest.raises(ParameterError, match=r"measures contact\(s\) \['wrench'\] that are not"):
        Interaction([wall], [ForceTorqueSensor(model, "end_effector", [load])])


def test_replay_draws_the_contact_forces_as_arrows(eelume) -> None:
    """A logged contact becomes an arrow of the meshcat replay: at its point of application,
    its x axis along the force on the robot, CONTACT_ARROW_SCALE metres per newton."""
    from eelume.viz.viewer import CONTACT_ARROW_SCALE, RobotViewer, contact_forces

    plant, q = eelume
    load = ConstantWrench(plant.model, "end_effector", WRENCH, start=0.05, name="load")
    sim = Simulator(plant, None, dt=1e-2, actuation="direct", tau_ext=Interaction([load]))
    result = sim.run(q, np.zeros(plant.nv), 0.2, progress=False)
    (name,) = contact_forces(result)
    assert name == "load"
    viewer = RobotViewer(plant)
    anim = viewer.play(result, fps=None, autoplay=False)
    clip = anim.clips[viewer.vis[f"{viewer.name}/contacts/load"].path]
    scale = np.array(clip.tracks["scale"].values)
    quat = np.array(clip.tracks["quaternion"].values)
    position = np.array(clip.tracks["position"].values)
    on = result.t >= 0.05
    assert np.allclose(scale[on, 0], CONTACT_ARROW_SCALE * np.linalg.norm(WRENCH[:3]))
    assert np.abs(scale[~on, 0]).max() < 1e-5  # no force: a vanishing arrow
    for k in np.flatnonzero(on):
        x, y, z, w = quat[k]
        R = pin.Quaternion(w, x, y, z).toRotationMatrix()
        assert np.allclose(R[:, 0], WRENCH[:3] / np.linalg.norm(WRENCH[:3]))
    assert np.allclose(position, result.diagnostics["contact_load_point"])
