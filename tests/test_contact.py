"""Interaction (the paper's future work): the end-effector against its environment.

With the impedance law (26), level 1's closed loop (38) settles at K_1 x~_1 = F_ext, so a
reference delta metres behind a wall of stiffness k gives the contact force
k K_n delta / (k + K_n) along the normal, while the lower levels still converge (strict
priority does not stop at contact). Pushed at a constant velocity, the environment feels the
apparent stiffness dF/dx~ = K_1 (impedance, (38)) and K_1 + (D_1 + delta_11) Lambda_1 (sliding,
(40)). Friction: the regularised Coulomb model sticks below mu F_n and slides at mu F_n.
The Eelume alone (the BlueVolta is shipped on another branch)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from contact_scenes import ramp, scene

from controllers.references import ConstantReference, PiecewiseQuinticReference
from eelume.errors import ModelFileError, ParameterError
from eelume.sim.contact import (
    ConstantWrench,
    DockingContact,
    Interaction,
    PlaneContact,
)
from eelume.sim.simulator import Simulator
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)


@pytest.mark.parametrize("stiffness", [200.0, 2000.0])
def test_impedance_contact_force_is_the_series_spring(stiffness: float) -> None:
    """Exact model (no d_N on either side), continuous control, ideal actuators; the wall is
    the plane x = x_ref + 2 cm, the reference 5 cm beyond the reference tip: delta = 3 cm.
    Steady state after 15 s (RK4, 4 ms): contact force within 0.5 % of k K_x delta / (k + K_x)."""
    sc = load_scenario()
    setup = build_setup(sc)
    plant = setup.plant.replace(nonlinear_drag=False)
    setup.controller_model = plant
    p_ref = setup.ee_position_ref
    setup.references = dict(setup.references)
    setup.references["ee_position"] = ConstantReference(p_ref + np.array([0.05, 0, 0]))
    setup.references["joints"] = ConstantReference(sc.reference_configuration.joints)
    wall = PlaneContact(
        plant.model,
        "end_effector",
        p_ref + np.array([0.02, 0, 0]),
        [-1, 0, 0],
        stiffness,
        damping=20.0,
    )
    controller = setup.controller("impedance")
    sim = Simulator(plant, controller, dt=4e-3, continuous=True, actuation="direct", tau_ext=wall)
    result = sim.run(setup.q_ref, np.zeros(plant.nv), 15.0)
    F, _ = wall.force(result.q[-1], result.v[-1])
    K_x = sc.gains["ee_position"].K[0]
    expected = stiffness * K_x * 0.03 / (stiffness + K_x)
    assert -F[0] == pytest.approx(expected, rel=5e-3)
    assert np.abs(F[1:]).max() == 0.0
    # the end-effector rests in the wall and the lower levels have converged meanwhile
    data = plant.model.createData()
    pin.framesForwardKinematics(plant.model, data, result.q[-1])
    tip = data.oMf[plant.model.getFrameId("end_effector")].translation
    assert tip[0] - (p_ref[0] + 0.02) == pytest.approx(expected / stiffness, rel=5e-3)
    assert np.linalg.norm(result.diagnostics["x_tilde_2"][-1]) < 1e-3
    assert np.abs(result.v[-1]).max() < 5e-3  # the slow joint level (K = 10, D = 5) still settles


def test_contact_never_pulls_and_validates() -> None:
    setup = build_setup(load_scenario())
    model = setup.plant.model
    tip = setup.ee_position_ref
    away = PlaneContact(
        model, "end_effector", tip + np.array([0.1, 0, 0]), [-1.0, 0, 0], 1000.0, 50.0
    )
    assert not away(0.0, setup.q_ref, np.zeros(14)).any()  # not touching: no force
    touching = PlaneContact(
        model, "end_effector", tip - np.array([0.01, 0, 0]), [-1.0, 0, 0], 1000.0, 1e6
    )
    v = np.zeros(14)
    v[0] = -1.0  # base (and tip, straight back here) moving out of the wall fast
    F, _ = touching.force(setup.q_ref, v)
    assert not F.any()  # damping would pull: clipped to zero
    with pytest.raises(ModelFileError, match="has no frame 'gripper'"):
        PlaneContact(model, "gripper", tip, [1, 0, 0], 1.0)
    with pytest.raises(ParameterError, match="stiffness must be > 0 N/m"):
        PlaneContact(model, "end_effector", tip, [1, 0, 0], 0.0)
    with pytest.raises(ParameterError, match="normal must be a non-zero 3-vector"):
        PlaneContact(model, "end_effector", tip, [0, 0, 0], 1.0)
    with pytest.raises(ParameterError, match="PlaneContact: stiffness must be > 0 N/m"):
        PlaneContact(model, "end_effector", tip, [1, 0, 0], -5.0)
    with pytest.raises(ParameterError, match=r"damping must be >= 0 N s/m .* got -1"):
        PlaneContact(model, "end_effector", tip, [1, 0, 0], 1.0, -1.0)
    with pytest.raises(ParameterError, match=r"friction \(Coulomb coefficient mu\) must be >= 0"):
        PlaneContact(model, "end_effector", tip, [1, 0, 0], 1.0, friction=-0.1)
    with pytest.raises(ParameterError, match="tangential_stiffness must be > 0 N/m"):
        PlaneContact(model, "end_effector", tip, [1, 0, 0], 1.0, tangential_stiffness=0.0)
    with pytest.raises(ParameterError, match="point must be 3 finite numbers"):
        PlaneContact(model, "end_effector", [0, np.nan, 0], [1, 0, 0], 1.0)
    with pytest.raises(ModelFileError, match="DockingContact: model .* has no frame 'handle'"):
        DockingContact(model, "handle", pin.SE3.Identity(), 100.0)
    with pytest.raises(ParameterError, match="rotational_stiffness must be >= 0 N m/rad"):
        DockingContact(model, "end_effector", pin.SE3.Identity(), 100.0, 1.0, -2.0)
    with pytest.raises(ParameterError, match="handle must be a pinocchio.SE3"):
        DockingContact(model, "end_effector", np.eye(4), 100.0)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="wrench must be 6 finite numbers"):
        ConstantWrench(model, "end_effector", [1.0, 2.0])
    with pytest.raises(ParameterError, match=r"distinct names, \['plane'\]"):
        Interaction([away, touching])
    with pytest.raises(ParameterError, match="at least one contact"):
        Interaction([])


def test_docking_wrench_is_the_gradient_of_its_potential() -> None:
    """At rest, tau_ext = J^T W of the 6-D docking spring is -dU/dq of its potential
    U = 1/2 k |x - p_H|^2 + 1/2 k_r |log3(R R_H^T)|^2, by central differences on the manifold
    (pin.integrate, Pinocchio's tangent = the paper's zeta); and its damping opposes the twist."""
    setup = build_setup(load_scenario())
    model = setup.plant.model
    rng = np.random.default_rng(3)
    q = pin.integrate(model, setup.q_ref, 0.2 * rng.standard_normal(model.nv))
    handle = pin.SE3(
        pin.exp3(np.array([0.3, -0.2, 0.5])), setup.ee_position_ref + np.array([0.1, 0, 0])
    )
    dock = DockingContact(model, "end_effector", handle, 300.0, 40.0, 25.0, 3.0)
    data, fid = model.createData(), model.getFrameId("end_effector")

    def U(qq: np.ndarray) -> float:
        pin.framesForwardKinematics(model, data, qq)
        pose = data.oMf[fid]
        dx = pose.translation - handle.translation
        th = pin.log3(pose.rotation @ handle.rotation.T)
        return 0.5 * 300.0 * dx @ dx + 0.5 * 25.0 * th @ th

    h = 1e-6
    grad = np.array(
        [
            (U(pin.integrate(model, q, h * e)) - U(pin.integrate(model, q, -h * e))) / (2 * h)
            for e in np.eye(model.nv)
        ]
    )
    tau = dock(0.0, q, np.zeros(model.nv))
    assert np.abs(tau + grad).max() < 1e-6 * np.abs(grad).max()
    v = rng.standard_normal(model.nv)
    W_v, J = dock.wrench(0.0, q, v)
    W_0, _ = dock.wrench(0.0, q, np.zeros(model.nv))
    twist = J @ v
    assert np.allclose(W_v - W_0, -np.concatenate([40.0 * twist[:3], 3.0 * twist[3:]]))


@pytest.mark.parametrize("law", ["impedance", "sliding"])
def test_apparent_stiffness_at_constant_push_velocity(law: str) -> None:
    """The reference moves into a frictionless wall (k = 2000 N/m, c = 200 N s/m, 1 cm ahead) at
    u = 1 cm/s. Once the contact transient has died out (t in [4, 6] s, the push is at steady
    velocity), the slope of the logged normal force over the level-1 error, dF_n / d(-x~_n),
    is the stiffness the environment feels: K_1 for impedance (38) and, for sliding (40),
    K_1 + (D_1 + delta_11) Lambda_1 reduced to the normal, 1 / (n^T A^-1 n) with
    A = K_1 + (D_1 + delta_11) Lambda_1 and delta_11 (17) at the final state. Issue: 2 %;
    measured 1e-4 and 1.2e-4. The two laws' predictions (40 vs 49.4 N/m) are 20 % apart and
    dropping delta_11 (48 N/m) would miss by 3 %."""
    sc = scene()
    p = sc.p_ref
    wall = PlaneContact(
        sc.model, "end_effector", p + np.array([0.01, 0, 0]), [-1, 0, 0], 2000.0, 200.0
    )
    env = Interaction([wall])
    ctl = sc.controller(law, ramp(p, [0.01, 0, 0]))
    result = sc.run(ctl, env, 6.0)
    F_n = -result.diagnostics["contact_plane"][:, 0]
    x_n = result.diagnostics["x_tilde_1"][:, 0]
    window = result.t >= 4.0
    assert F_n[window].min() > 0.5  # in contact throughout the window
    slope = np.polyfit(-x_n[window], F_n[window], 1)[0]
    g = sc.gains()
    K, D = np.diag(g.K), np.diag(g.D)
    oracle = ctl.replace(backend="numpy")
    oracle.command(result.t[-1], result.q[-1], result.v[-1])
    assert oracle.chain is not None
    delta11 = oracle.chain.delta_block(0, 0)
    A = K if law == "impedance" else K + (D + delta11) * g.lam
    predicted = 1.0 / np.linalg.inv(A)[0, 0]
    print(f"\n{law}: apparent stiffness {slope:.4f} N/m, predicted {predicted:.4f} N/m")
    assert slope == pytest.approx(predicted, rel=2e-3)


def _friction_scene(slide: bool):
    """Approach (quintic, 3 s) 19 cm into a wall with mu = 0.4, then a tangential reference:
    hold 5 cm sideways (stick, |K_y x~_y| = 1.5 N < mu F_n = 3 N) or move sideways at 5 cm/s
    (slip)."""
    sc = scene()
    p = sc.p_ref
    wall = PlaneContact(
        sc.model,
        "end_effector",
        p + np.array([0.01, 0, 0]),
        [-1, 0, 0],
        2000.0,
        200.0,
        friction=0.4,
    )
    approach = PiecewiseQuinticReference(
        [0.0, 3.0, 4.0], [p, p + np.array([0.2, 0, 0]), p + np.array([0.2, 0.05, 0])]
    )
    sideways = ramp(np.zeros(3), [0, 0.05, 0], 4.0)

    def reference(t: float) -> tuple:
        s = approach.evaluate(t)
        if not slide:
            return s.x, s.xdot, s.xddot
        r = sideways(t)
        return s.x + r[0], s.xdot + r[1], s.xddot

    ctl = sc.controller("impedance", reference)
    return sc, sc.run(ctl, Interaction([wall]), 9.0 if slide else 10.0)


def test_friction_sticks_below_the_coulomb_limit() -> None:
    """Below mu F_n the end-effector sticks: after the tangential move the tip is at rest on
    the wall (tangential drift <= 1e-6 m/s, issue; measured 1e-12), the logged tangential force
    stays <= mu F_n all along, and the controller's K_1 x~_1 balances the contact force (38)."""
    sc, result = _friction_scene(slide=False)
    W = result.diagnostics["contact_plane"]
    F_n, F_t = -W[:, 0], np.linalg.norm(W[:, 1:3], axis=1)
    assert np.all(F_t <= 0.4 * F_n * (1 + 1e-12) + 1e-12)
    pos, vel = sc.tip(result)
    late = result.t >= 8.0
    assert np.abs(vel[late, 1:]).max() < 1e-6
    assert np.abs(pos[late, 1:] - pos[-1, 1:]).max() < 1e-6
    K = sc.gains().K
    balance = K * result.diagnostics["x_tilde_1"][-1]
    assert np.allclose(balance, W[-1, :3], rtol=0, atol=1e-6 * np.abs(W[-1]).max())
    ratio = F_t[-1] / F_n[-1]
    print(f"\nstick: |F_t| / F_n = {ratio:.4f} < mu = 0.4")
    assert 0.1 < ratio < 0.4


def test_friction_slides_at_the_coulomb_force() -> None:
    """Above it the end-effector slides: in steady sliding (t in [8, 9] s) the tip moves with the
    reference (5 cm/s within 1 %) and the friction force the CONTROLLER balances,
    |K_t x~_t| / (K_n |x~_n|) of (38), is mu within 1 % (measured <= 1.8e-3)."""
    sc, result = _friction_scene(slide=True)
    _, vel = sc.tip(result)
    late = result.t >= 8.0
    assert vel[late, 1] == pytest.approx(0.05, rel=1e-2)
    K = sc.gains().K
    Kx = K * result.diagnostics["x_tilde_1"][late]
    ratio = np.linalg.norm(Kx[:, 1:], axis=1) / np.abs(Kx[:, 0])
    print(f"\nslip: |K_t x~_t| / |K_n x~_n| in [{ratio.min():.5f}, {ratio.max():.5f}], mu = 0.4")
    assert np.abs(ratio / 0.4 - 1).max() < 1e-2
