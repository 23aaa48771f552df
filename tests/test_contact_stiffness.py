"""The wall's apparent stiffness under the impedance law is the series stiffness of the
compliance K_1^-1 reduced to the wall normal, K_n = 1 / (n^T K_1^-1 n), not n^T K_1 n: at a
wall tilted between two axes of unequal gains the two differ, and the simulated contact force
follows the first."""

from __future__ import annotations

import numpy as np
import pytest

import eelume.sim.contact as contact
from controllers.references import ConstantReference
from eelume.sim.contact import PlaneContact
from eelume.sim.simulator import Simulator
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup


def test_the_module_doc_states_the_series_stiffness() -> None:
    doc = contact.__doc__ or ""
    assert "K_n = 1 / (n^T K_1^-1 n)" in doc
    assert "K_n = n^T K_1 n" not in doc


def test_a_tilted_wall_feels_the_series_stiffness() -> None:
    """K_1 = diag(40, 30, 30) N/m, the wall's normal at 45 deg between x and y: the series
    stiffness 34.29 N/m and n^T K_1 n = 35 N/m are 2.1 % apart; the steady contact force after
    8 s (exact model, continuous control, ideal actuators) is within 0.5 % of the first."""
    sc = load_scenario()
    setup = build_setup(sc)
    plant = setup.plant.replace(nonlinear_drag=False)
    setup.controller_model = plant
    p_ref = setup.ee_position_ref
    n = np.array([-1.0, -1.0, 0.0]) / np.sqrt(2.0)  # the wall's normal, towards the robot
    setup.references = dict(setup.references)
    setup.references["ee_position"] = ConstantReference(p_ref - 0.05 * n)  # 5 cm behind
    setup.references["joints"] = ConstantReference(sc.reference_configuration.joints)
    stiffness = 2000.0
    wall = PlaneContact(plant.model, "end_effector", p_ref - 0.02 * n, n, stiffness, damping=20.0)
    controller = setup.controller("impedance")
    sim = Simulator(plant, controller, dt=4e-3, continuous=True, actuation="direct", tau_ext=wall)
    result = sim.run(setup.q_ref, np.zeros(plant.nv), 8.0)
    F, _ = wall.force(result.q[-1], result.v[-1])
    K = np.diag(sc.gains["ee_position"].K)
    assert np.diag(K).tolist() == [40.0, 30.0, 30.0]
    series = 1.0 / float(n @ np.linalg.solve(K, n))
    naive = float(n @ K @ n)
    assert abs(naive - series) / series > 0.02
    delta = 0.03
    expected = stiffness * series * delta / (stiffness + series)
    print(f"\nnormal force {float(F[:3] @ n):.5f} N, series spring {expected:.5f} N")
    assert float(F[:3] @ n) == pytest.approx(expected, rel=5e-3)
    wrong = stiffness * naive * delta / (stiffness + naive)
    assert float(F[:3] @ n) != pytest.approx(wrong, rel=1e-2)
