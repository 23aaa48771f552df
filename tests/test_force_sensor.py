"""The force/torque sensor: the internal wrench at its mount (the contacts beyond it plus the
distal links' weight in water, hydrodynamic and inertial loads) against an independent
Newton-Euler computation; the links' hydrodynamic wrenches against eq. (1); the refusal of a
sensor that does not carry its contact; bias, bandwidth (time constant) and seeded noise; the
sampling in a simulation (the acceleration under the held input); the measured generalized
force J_S^T W_S; bad input. On the Eelume and the BlueVolta + Bravo 7."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest

from eelume.errors import ModelFileError, ParameterError, ShapeError
from eelume.model.actuator_dynamics import ActuatorDynamicsParameters
from eelume.model.robot import EELUME_URDF
from eelume.model.vehicle import VehicleModel
from eelume.sim.contact import ConstantWrench, DockingContact, Interaction, PlaneContact
from eelume.sim.force_sensor import ForceTorqueSensor
from eelume.sim.simulator import Simulator
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup

WRENCH = np.array([3.0, -2.0, 5.0, 0.4, -0.7, 0.2])  # [N; N m], world axes


@pytest.fixture(scope="module")
def eelume():
    setup = build_setup(load_scenario())
    rng = np.random.default_rng(11)
    plant = setup.plant.replace(backend="numpy")
    q = pin.integrate(plant.model, setup.q_ref, 0.3 * rng.standard_normal(plant.nv))
    return plant, q


def _with_current(plant: VehicleModel, **changes) -> VehicleModel:
    """The plant in a current of (0.3, -0.2, 0.1) m/s (and ``changes``)."""
    assert plant.hydro is not None
    fluid = dataclasses.replace(plant.hydro.fluid, current=(0.3, -0.2, 0.1))
    return plant.replace(hydro=dataclasses.replace(plant.hydro, fluid=fluid), **changes)


def _random_state(plant: VehicleModel, rng: np.random.Generator, q0: np.ndarray):
    q = pin.integrate(plant.model, q0, 0.4 * rng.standard_normal(plant.nv))
    return q, rng.standard_normal(plant.nv), 3.0 * rng.standard_normal(plant.nv)


def _newton_euler(sensor: ForceTorqueSensor, t: float, q, v, a, u) -> np.ndarray:
    """The wrench the distal part exerts on the sensor, by vector mechanics in world axes,
    written without Pinocchio's dynamics: per distal body the rate of change of its momentum
    (Newton at the centre of mass, Euler about it, from the body's angular velocity and
    acceleration and the classical acceleration of its centre of mass) against its weight, the
    buoyancy and hydrodynamic wrenches of its links, its thrusters and the contacts on it."""
    plant, model = sensor.plant, sensor.model
    s = plant.inertia_scale
    data = model.createData()
    pin.forwardKinematics(model, data, q, v, a)
    pin.updateFramePlacements(model, data)
    p_S, R_S = data.oMf[sensor.frame_id].translation, data.oMf[sensor.frame_id].rotation
    distal = set(model.subtrees[sensor.joint])
    force, moment = np.zeros(3), np.zeros(3)

    def apply(f: np.ndarray, m: np.ndarray, point: np.ndarray) -> None:
        nonlocal force, moment
        force = force + f
        moment = moment + m + np.cross(point - p_S, f)

    g = model.gravity.linear
    for j in distal:
        body, oMi = model.inertias[j], data.oMi[j]
        R, o = oMi.rotation, oMi.translation
        omega = R @ data.v[j].angular
        alpha = R @ data.a[j].angular  # d/dt (R omega_b) = R omegadot_b
        a_o = R @ (data.a[j].linear + np.cross(data.v[j].angular, data.v[j].linear))
        r = R @ body.lever
        a_c = a_o + np.cross(alpha, r) + np.cross(omega, np.cross(omega, r))
        I_c = R @ body.inertia @ R.T  # about the centre of mass, world axes
        c = o + r
        apply(body.mass * g, np.zeros(3), c)
        apply(-s * body.mass * a_c, -s * (I_c @ alpha + np.cross(omega, I_c @ omega)), c)
    w = plant.link_wrenches(q, v, a)
    for k, f in enumerate(plant.link_frame_ids):
        if model.frames[f].parentJoint in distal:
            R = data.oMf[f].rotation
            apply(R @ w[k, :3], R @ w[k, 3:], data.oMf[f].translation)
    for k, f in enumerate(plant.thruster_frame_ids):
        if model.frames[f].parentJoint in distal and u is not None:
            apply(u[k] * data.oMf[f].rotation[:, 0], np.zeros(3), data.oMf[f].translation)
    for c in sensor.contacts:
        W, _ = c.wrench(t, q, v)
        apply(W[:3], W[3:], c.data.oMf[c.frame_id].translation)
    return np.concatenate([R_S.T @ force, R_S.T @ moment])


def test_link_wrenches_are_the_hydrodynamic_part_of_eq_1(eelume) -> None:
    """sum_k J_k^T w_k of the links' wrenches equals minus what eq. (1) holds beyond the rigid
    body: -(M a + h - M_RB a - C_RB v - g_RB), on random states and accelerations, in a current
    and with inertia_scale 1.1 (every term: added mass, its Coriolis, damping, drag, buoyancy,
    current) to 1e-10 relative (measured ~1e-14)."""
    plant, q0 = eelume
    rng = np.random.default_rng(5)
    worst = 0.0
    for model in (plant, _with_current(plant, inertia_scale=1.1)):
        pin_model, data = model.model, model.model.createData()
        for _ in range(5):
            q, v, a = _random_state(model, rng, q0)
            terms = model.terms(q, v)
            g_rb = pin.computeGeneralizedGravity(pin_model, data, q)
            hydro = terms.M @ a + terms.bias - terms.M_RB @ a - terms.C_RB @ v - g_rb
            w = model.link_wrenches(q, v, a)
            J = [
                pin.computeFrameJacobian(pin_model, data, q, f, pin.LOCAL)
                for f in model.link_frame_ids
            ]
            generalized = sum(Jk.T @ wk for Jk, wk in zip(J, w, strict=True))
            worst = max(worst, np.abs(generalized + hydro).max() / np.abs(hydro).max())
    print(f"\nlink wrenches vs eq. (1): {worst:.1e}")
    assert worst < 1e-10


@pytest.mark.parametrize("frame", ["end_effector", "link_9", "link_7"])
@pytest.mark.parametrize("touching", [False, True])
def test_reading_is_the_distal_newton_euler_plus_the_contact(eelume, frame, touching) -> None:
    """On seeded random states (q, v, a = zeta_dot) and thrusts u the reading W_S equals an
    independent Newton-Euler balance of the distal links plus the contact wrench, to 1e-9
    relative (measured ~1e-15), without contact (the wrench switched on later) and with it, in a
    current, with inertia_scale 1.1. The sensors: at the end effector and at link_9's origin
    (mount joint_8: link_9 distal) and at link_7 (mount joint_6: links 7-9 and two thrusters
    distal). The distal loads are not small: they differ from the contact alone by > 1 N."""
    plant, q0 = eelume
    plant = _with_current(plant, inertia_scale=1.1)
    model = plant.model
    load = ConstantWrench(model, "end_effector", WRENCH, start=1.0 if touching else 10.0)
    dock = DockingContact(model, "link_9", pin.SE3.Identity(), 50.0, 5.0, 2.0, 0.5)
    sensor = ForceTorqueSensor(plant, frame, [load, dock] if touching else [load])
    rng = np.random.default_rng(7)
    worst, distal = 0.0, 0.0
    for _ in range(6):
        q, v, a = _random_state(plant, rng, q0)
        u = 20.0 * rng.standard_normal(plant.n_u)
        W = sensor.wrench(2.0, q, v, a, u)
        expected = _newton_euler(sensor, 2.0, q, v, a, u)
        worst = max(worst, np.abs(W - expected).max() / np.abs(expected).max())
        distal = max(distal, np.abs(W - sensor.contact_wrench(2.0, q, v)).max())
        if not touching:
            assert not sensor.contact_wrench(2.0, q, v).any()
    print(
        f"\n{frame}, contact {touching}: reading vs Newton-Euler {worst:.1e}, distal {distal:.1f}"
    )
    assert worst < 1e-9
    assert distal > 1.0


def test_bluevolta_wrist_sensor_carries_the_fingers() -> None:
    """The BlueVolta + Bravo 7's ``force_torque_sensor`` link is on joint 6's body with the
    grasping point; the two fingers (their own joints) are distal too: the reading equals the
    Newton-Euler balance of joint 6's body and both fingers plus the contact (1e-9 relative),
    and J_S^T of the contact's part is the contact's generalized force J_c^T W."""
    from eelume.model.robots import load_vehicle

    plant = load_vehicle("bluevolta_bravo7_gripper", backend="numpy")
    model = plant.model
    load = ConstantWrench(model, "grasping_poing", WRENCH)
    sensor = ForceTorqueSensor(plant, "force_torque_sensor", [load])
    assert sensor.link == "link7" and not sensor.joints_between["wrench"]
    fingers = {model.getJointId(n) for n in ("bravo_finger1_joint", "bravo_finger2_joint")}
    assert fingers <= set(sensor.distal_joints)
    rng = np.random.default_rng(3)
    for _ in range(4):
        q, v, a = _random_state(plant, rng, pin.neutral(model))
        W = sensor.wrench(0.0, q, v, a, None)
        expected = _newton_euler(sensor, 0.0, q, v, a, None)
        assert np.abs(W - expected).max() < 1e-9 * np.abs(expected).max()
        J = sensor.jacobian(q)
        tau = load(0.0, q, v)
        assert np.abs(J.T @ sensor.contact_wrench(0.0, q, v) - tau).max() < 1e-10


def test_contact_wrench_is_the_frame_transform(eelume) -> None:
    """The contact part alone: f_S = R^T f, m_S = R^T (m + (p_c - p_S) x f) with the sensor at
    link_9's origin, 0.37 m behind the contact frame (the transport term matters)."""
    plant, q = eelume
    model = plant.model
    load = ConstantWrench(model, "end_effector", WRENCH)
    sensor = ForceTorqueSensor(plant, "link_9", [load])
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    oMs, oMc = data.oMf[model.getFrameId("link_9")], data.oMf[model.getFrameId("end_effector")]
    R, arm = oMs.rotation, oMc.translation - oMs.translation
    expected = np.concatenate([R.T @ WRENCH[:3], R.T @ (WRENCH[3:] + np.cross(arm, WRENCH[:3]))])
    measured = sensor.contact_wrench(0.0, q, np.zeros(model.nv))
    assert np.abs(measured - expected).max() < 1e-12 * np.abs(WRENCH).max()
    assert np.abs(np.cross(arm, WRENCH[:3])).max() > 0.5


def test_a_sensor_off_the_path_is_refused_by_name(eelume) -> None:
    """A sensor at the end effector (mount joint_8, link_9) cannot carry a contact on link_7:
    refused, naming the sensor, its link and the contact's link. A sensor on link_7 does carry a
    contact at the end effector (its reading is what a sensor there measures), but joint_7 and
    joint_8 lie between: its J_S^T W_S would have no component on them, so its generalized force
    is refused, naming those joints."""
    plant, q = eelume
    model = plant.model
    on_7 = ConstantWrench(model, "link_7", WRENCH, name="bump")
    with pytest.raises(
        ParameterError,
        match=r"ForceTorqueSensor 'wrist' on link 'link_9' .* cannot measure contact 'bump' on "
        r"link 'link_7'",
    ):
        ForceTorqueSensor(plant, "end_effector", [on_7], name="wrist")
    tip = ConstantWrench(model, "end_effector", WRENCH, name="tip")
    sensor = ForceTorqueSensor(plant, "link_7", [tip], name="elbow")
    assert sensor.joints_between == {"tip": ["joint_7", "joint_8"]}
    sensor.measurement(0.0, np.zeros(6))
    with pytest.raises(ParameterError, match=r"'elbow' on link 'link_7': joints .*joint_7"):
        sensor.generalized_force(0.0, q, np.zeros(model.nv))


def test_bias_and_seeded_noise(eelume) -> None:
    """W_meas = W + bias + N(0, std^2), per component; the same seed gives the same samples, and
    the sample mean / standard deviation of 20000 samples are within 4 sigma / 3 % of the model."""
    plant, _ = eelume
    load = ConstantWrench(plant.model, "end_effector", WRENCH)
    bias = np.array([0.5, -0.1, 0.2, 0.01, 0.0, -0.03])
    kw = {"bias": bias, "force_std": 0.2, "torque_std": 0.01}
    sensor = ForceTorqueSensor(plant, "end_effector", [load], seed=4, **kw)
    twin = ForceTorqueSensor(plant, "end_effector", [load], seed=4, **kw)
    other = ForceTorqueSensor(plant, "end_effector", [load], seed=5, **kw)
    n = 20000
    samples = np.array([sensor.measurement(1e-3 * k, WRENCH) for k in range(n)])
    assert np.array_equal(samples[:50], [twin.measurement(1e-3 * k, WRENCH) for k in range(50)])
    assert not np.allclose(samples[:50], [other.measurement(1e-3 * k, WRENCH) for k in range(50)])
    std = np.array([0.2] * 3 + [0.01] * 3)
    assert np.all(np.abs(samples.mean(axis=0) - WRENCH - bias) < 4 * std / math.sqrt(n))
    assert np.allclose(samples.std(axis=0), std, rtol=0.03)
    sensor.reset()  # a new run repeats the noise
    assert np.array_equal(sensor.measurement(0.0, WRENCH), samples[0])
    biased = ForceTorqueSensor(plant, "end_effector", [load], bias=bias)
    assert np.allclose(biased.measurement(0.0, WRENCH), WRENCH + bias, rtol=0, atol=1e-14)


@pytest.mark.parametrize("bandwidth", [2.0, 10.0])
def test_bandwidth_gives_the_first_order_time_constant(eelume, bandwidth) -> None:
    """A wrench switched on at t = 0.05 s, sampled every 1 ms: the reading follows
    1 - exp(-(t - t0) / T), T = 1 / (2 pi bandwidth); the time at which it crosses 1 - 1/e of
    the step (linear interpolation between samples) is T within 1 % (measured 2e-4), and at
    every sample the reading equals the continuous response (exact discretisation)."""
    plant, _ = eelume
    load = ConstantWrench(plant.model, "end_effector", WRENCH)
    sensor = ForceTorqueSensor(plant, "end_effector", [load], bandwidth=bandwidth)
    t = np.arange(0, 0.05 + 6 / (2 * math.pi * bandwidth), 1e-3)
    y = np.array([sensor.measurement(tk, WRENCH * (tk >= 0.05)) for tk in t])
    frac = y[:, 2] / WRENCH[2]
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


class _Constant:
    """A controller commanding a constant generalized force (nv,)."""

    def __init__(self, tau: np.ndarray) -> None:
        self.tau = tau

    def command(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return self.tau


@pytest.mark.parametrize("actuation", ["allocate", "direct", "lag"])
def test_sensor_in_a_simulation_sees_the_held_input(eelume, actuation) -> None:
    """In the simulator's ``tau_ext`` Interaction the sensor is sampled once per step at the true
    state, before the controller, and logged as ``ft_<name>``: each logged reading at t_k is
    :meth:`wrench` at the plant's acceleration under the input held until t_k (the commands
    logged at t_{k-1}; at t = 0 zero acceleration) and the whole tau_ext (the load on the tip
    and a push on the vehicle, which the sensor does not carry), to 1e-12. A constant command
    drives the vehicle and the joints; the sensor at link_7 carries two thrusters. With
    actuator lags ("lag": allocated, 50 ms thrusters, 20 ms joints) the input at t_k is the
    actuators' output then (logged u at t_k; at rest at t = 0)."""
    plant, q = eelume
    model = plant.model
    load = ConstantWrench(model, "end_effector", WRENCH, name="load")
    push = ConstantWrench(model, "link_1", [0.0, 5.0, 0.0, 0.0, 0.0, 1.0], name="push")
    sensor = ForceTorqueSensor(plant, "link_7", [load], name="elbow")
    env = Interaction([load, push], [sensor])
    tau = np.random.default_rng(8).standard_normal(model.nv) * 5.0
    lag = plant.actuator_dynamics_of(
        ActuatorDynamicsParameters(thruster_time_constant=0.05, joint_time_constant=0.02)
    )
    sim = Simulator(
        plant,
        _Constant(tau),
        dt=1e-2,
        actuation="allocate" if actuation == "lag" else actuation,
        tau_ext=env,
        actuator_dynamics=lag if actuation == "lag" else None,
    )
    result = sim.run(q, np.zeros(model.nv), 0.2, progress=False)
    logged = result.diagnostics["ft_elbow"]
    assert logged.shape == (21, 6)
    worst = 0.0
    for k, (tk, qk, vk) in enumerate(zip(result.t, result.q, result.v, strict=True)):
        u = result.u[k - 1] if k and actuation == "allocate" else None
        if actuation == "lag":  # the actuators' output at t_k
            u = result.u[k]
            a = plant.zeta_dot(qk, vk, u, env(tk, qk, vk))
        elif k == 0:  # no input before t = 0: zero acceleration
            a = np.zeros(model.nv)
        elif actuation == "allocate":
            a = plant.zeta_dot(qk, vk, u, env(tk, qk, vk))
        else:
            a = plant.forward_dynamics(qk, vk, result.tau_applied[k - 1], env(tk, qk, vk))
        expected = sensor.wrench(tk, qk, vk, a, u)
        worst = max(worst, np.abs(logged[k] - expected).max() / np.abs(expected).max())
    print(f"\n{actuation}: logged reading vs the held input's {worst:.1e}")
    assert worst < 1e-12
    assert np.abs(result.q[-1] - result.q[0]).max() > 1e-3  # it did move
    if actuation != "direct":
        assert np.abs(result.u[:, :7]).max() > 1.0  # the thrusters pushed
    if actuation == "lag":
        assert not result.u[0].any()  # at rest at t = 0


def test_sensor_validation(eelume) -> None:
    plant, q = eelume
    model = plant.model
    load = ConstantWrench(model, "end_effector", WRENCH)
    with pytest.raises(ModelFileError, match="ForceTorqueSensor: model .* has no frame 'wrist'"):
        ForceTorqueSensor(plant, "wrist", [load])
    with pytest.raises(ParameterError, match="plant must be an eelume.model.vehicle.VehicleModel"):
        ForceTorqueSensor(model, "end_effector", [load])  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="force_std must be >= 0 N"):
        ForceTorqueSensor(plant, "end_effector", [load], force_std=-1.0)
    with pytest.raises(ParameterError, match="bandwidth must be > 0 Hz"):
        ForceTorqueSensor(plant, "end_effector", [load], bandwidth=0.0)
    with pytest.raises(ParameterError, match="bias must be 6 finite numbers"):
        ForceTorqueSensor(plant, "end_effector", [load], bias=[1.0, 2.0])
    with pytest.raises(ParameterError, match="seed must be an integer >= 0"):
        ForceTorqueSensor(plant, "end_effector", [load], seed=-3)
    with pytest.raises(ParameterError, match="contacts must be a non-empty list"):
        ForceTorqueSensor(plant, "end_effector", [])
    sensor = ForceTorqueSensor(plant, "end_effector", [load], force_std=0.1, name="wrist")
    with pytest.raises(ParameterError, match="'wrist' has not been sampled"):
        sensor.measure(0.0, q, np.zeros(model.nv))
    with pytest.raises(ShapeError, match=r"acceleration a of shape \(3,\), expected \(14,\)"):
        sensor.wrench(0.0, q, np.zeros(model.nv), np.zeros(3))
    fixed = VehicleModel.from_urdf(EELUME_URDF, None, floating=False, backend="numpy")
    with pytest.raises(ParameterError, match="frame 'link_1' is fixed to the world"):
        ForceTorqueSensor(fixed, "link_1", [ConstantWrench(fixed.model, "end_effector", WRENCH)])
    elbow = ForceTorqueSensor(plant, "link_7", [load])
    with pytest.raises(ShapeError, match=r"actuator commands u of shape \(2,\), expected \(15,\)"):
        elbow.wrench(0.0, q, np.zeros(model.nv), np.zeros(model.nv), np.zeros(2))
    wall = PlaneContact(model, "end_effector", [0, 0, 0], [1, 0, 0], 100.0)
    with pytest.raises(ParameterError, match=r"measures contact\(s\) \['wrench'\] that are not"):
        Interaction([wall], [ForceTorqueSensor(plant, "end_effector", [load])])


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
