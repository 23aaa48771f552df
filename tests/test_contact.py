"""Interaction (beyond the paper): the end-effector pushing against a compliant wall.

With the impedance law (26), level 1's closed loop (38) settles at K_1 x~_1 = F_ext, so a
reference delta metres behind a wall of stiffness k gives the contact force
k K_n delta / (k + K_n) along the normal, while the lower levels still converge (strict
priority does not stop at contact)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from controllers.references import ConstantReference
from eelume.errors import ModelFileError, ParameterError
from eelume.sim.contact import PlaneContact
from eelume.sim.simulator import Simulator
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup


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
    setup.references["joints"] = ConstantReference(sc.joints)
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
