"""The controller on the project's own Eelume model (eelume.model.VehicleModel: rigid body + added
mass + linear damping) and task stack (tasks.TaskStack: position, RPY orientation of R_ref^T R,
joints), i.e. the study's setup of docs/control.md with the gains of Tables I-II.

Tolerances as in test_controller_projectors.py (FD, h = 1e-5: 1e-6 relative; observed ~2e-9) and
test_controller_step.py (one-step closed loop: 1e-8 relative; observed ~1e-13).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from controllers import (
    LevelGains,
    PiecewiseQuinticReference,
    ProjectorChain,
    TaskPriorityController,
)

model_mod = pytest.importorskip("eelume.model.vehicle")
tasks_mod = pytest.importorskip("tasks")

H = 1e-5
FD_RTOL = 1e-6
RTOL = 1e-8
Y_JOINTS = np.arange(8) % 2 == 1  # joint_2, _4, _6, _8 are the y-joints


@pytest.fixture(scope="module")
def study():
    plant = model_mod.VehicleModel.eelume(nonlinear_drag=False)
    m = plant.model
    q_ref = pin.neutral(m)
    q_ref[7:] = np.where(Y_JOINTS, np.pi / 4, 0.0)
    data = m.createData()
    pin.framesForwardKinematics(m, data, q_ref)
    tip = data.oMf[m.getFrameId("end_effector")]
    stack = tasks_mod.TaskStack(
        m,
        [
            tasks_mod.FramePositionTask("end_effector"),
            tasks_mod.FrameOrientationRPYTask("end_effector", tip.rotation.copy()),
            tasks_mod.JointTask.all_joints(m),
        ],
        build="function",
    )
    gains = [
        LevelGains(K=[40, 30, 30], D=[20, 30, 30], Lambda=0.4, K_S=20.0),
        LevelGains(K=[10, 10, 15], D=[40, 40, 60], Lambda=0.4, K_S=20.0),
        LevelGains(K=10.0, D=5.0, Lambda=0.4, K_S=20.0),
    ]
    p0 = tip.translation.copy()
    p1 = p0 + np.array([1.0, 0.0, 0.0])
    y0 = q_ref[7:].copy()
    y1 = y0 + np.where(Y_JOINTS, 0.0, np.deg2rad(30.0))
    refs = [
        PiecewiseQuinticReference.from_moves(p0, [(10, p0), (20, p1), (20, p0), (10, p0)]),
        np.zeros(3),
        PiecewiseQuinticReference.from_moves(y0, [(10, y0), (20, y1), (30, y1)]),
    ]
    return plant, stack, gains, refs, q_ref


def _state(plant, q_ref, seed):
    rng = np.random.default_rng(seed)
    q = pin.integrate(plant.model, q_ref, 0.2 * rng.normal(size=plant.nv))
    return q, 0.5 * rng.normal(size=plant.nv), rng.normal(size=plant.nv)


def _chain(plant, stack, q, v):
    terms, state = plant.terms(q, v), stack.evaluate(q, v)
    return ProjectorChain(terms.M, terms.C, terms.D_L, state.J, state.Jdot, v)


def test_chain_derivatives_with_project_model(study):
    """Jbardot and Mbar_dot = mu + mu^T with the hydrodynamic M (added mass) and C_A: this also
    checks that the model's C satisfies Mdot = C + C^T, which the analytic derivatives rely on."""
    plant, stack, _, _, q_ref = study
    q, v, a = _state(plant, q_ref, 0)
    ch = _chain(plant, stack, q, v)
    plus = _chain(plant, stack, pin.integrate(plant.model, q, H * v), v + H * a)
    minus = _chain(plant, stack, pin.integrate(plant.model, q, -H * v), v - H * a)
    for name, analytic in (
        ("M", ch.C + ch.C.T),
        ("Jbar", ch.Jbardot),
        ("Mbar", ch.mu + ch.mu.T),
        ("v", ch.Jbardot @ v + ch.Jbar @ a),
    ):
        fd = (getattr(plus, name) - getattr(minus, name)) / (2 * H)
        assert np.abs(fd - analytic).max() <= FD_RTOL * np.abs(analytic).max(), name


@pytest.mark.parametrize("law", ["impedance", "sliding", "sliding_mode"])
def test_one_step_level_dynamics_with_project_model(study, law):
    """(22) with the study's gains at the study's initial state and at a random state."""
    plant, stack, gains, refs, q_ref = study
    ctl = TaskPriorityController(plant, stack, gains, refs, law=law, backend="numpy")
    q_init = q_ref.copy()
    q_init[:3] += 0.25
    q_init[7:] += np.deg2rad(1.0)
    for t, (q, v) in ((0.0, (q_init, np.zeros(plant.nv))), (17.0, _state(plant, q_ref, 1)[:2])):
        tau = ctl.command(t, q, v)
        terms = plant.terms(q, v)
        a = np.linalg.solve(terms.M, tau - terms.bias)
        ch, diag = ctl.chain, ctl.diagnostics()
        vdot = ch.Jbardot @ v + ch.Jbar @ a
        for k in range(ch.r):
            lhs = ch.Mbar_blocks[k] @ vdot[ch.slices[k]]
            lhs = lhs + (ch.mu_block(k, k) + ch.delta_block(k, k)) @ ch.v_levels[k]
            F = diag[f"F_{k + 1}"]
            assert np.linalg.norm(lhs - F) <= RTOL * max(np.linalg.norm(F), 1.0), (t, k)
    assert diag["cond_Jbar"] < 1e3 and np.all(diag["sigma_min"] > 0.1)
