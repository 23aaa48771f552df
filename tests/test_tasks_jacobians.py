"""Task values, J_i and Jdot_i against Pinocchio and central finite differences.

Every robot (Eelume, panda, bluevolta_bravo7_gripper, a synthetic tree with every supported joint
type) gets one stack with every library task; 50 accepted random configurations each
(configurations within 0.1 rad of gimbal lock / the log3 singularity or within 1e-3 rad of an
angle wrap-around are skipped and replaced, so FD never straddles a cut).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from support import load_test_models

from tasks import (
    BaseOrientationTask,
    BasePositionTask,
    CenterOfMassTask,
    FrameOrientationLogTask,
    FrameOrientationRPYTask,
    FramePositionTask,
    JointTask,
    TaskStack,
)
from tasks.derivatives import task_derivatives
from tasks.finite_differences import fd_jacobian, fd_time_derivative, random_configurations
from tasks.kinematics import SymbolicKinematics

N_CONFIGS = 50
VALUE_TOL = 1e-12
J_TOL = 1e-9  # against Pinocchio's analytic Jacobians
FD_TOL = 1e-5  # against central finite differences, h = 1e-6
H = 1e-6

FRAMES = {
    "eelume": "end_effector",
    "panda": "panda_hand_tcp",
    "bluevolta": "grasping_poing",
    "synthetic": "j10_PrismaticUnaligned_tool",
}
LWA = pin.LOCAL_WORLD_ALIGNED


@dataclass
class Case:
    model: pin.Model
    stack: TaskStack
    frame_id: int
    R_rpy: np.ndarray
    R_log: np.ndarray
    R_base: np.ndarray
    floating: bool
    configs: list[np.ndarray]


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    return pin.exp3(rng.uniform(-np.pi, np.pi, 3))


def _rubs(model: pin.Model) -> list[int]:
    return [
        model.joints[j].idx_q
        for j in range(1, model.njoints)
        if model.joints[j].shortname().startswith("JointModelRUB")
    ]


def _acceptable(case: Case, q: np.ndarray) -> bool:
    """Away from gimbal lock, the log3 singularity and angle wrap-around."""
    model, data = case.model, case.model.createData()
    pin.framesForwardKinematics(model, data, q)
    R = data.oMf[case.frame_id].rotation
    rotations = [(case.R_rpy.T @ R, "rpy"), (case.R_log.T @ R, "log")]
    if case.floating:
        rotations.append((case.R_base.T @ data.oMi[1].rotation, "rpy"))
    for Rrel, kind in rotations:
        if kind == "rpy":
            r, p, y = pin.rpy.matrixToRpy(Rrel)
            if abs(p) > np.pi / 2 - 0.1 or max(abs(r), abs(y)) > np.pi - 1e-3:
                return False
        elif np.linalg.norm(pin.log3(Rrel)) > np.pi - 0.1:
            return False
    return all(abs(np.arctan2(q[i + 1], q[i])) < np.pi - 1e-3 for i in _rubs(model))


def _make_case(robot: str, seed: int) -> Case:
    model = load_test_models()[robot]
    rng = np.random.default_rng(seed)
    frame = FRAMES[robot]
    floating = model.joints[1].shortname() == "JointModelFreeFlyer"
    R_rpy, R_log, R_base = (_random_rotation(rng) for _ in range(3))
    tasks = [
        FramePositionTask(frame, name="pos"),
        FrameOrientationRPYTask(frame, R_ref=R_rpy, name="rpy"),
        FrameOrientationLogTask(frame, R_ref=R_log, name="log"),
        CenterOfMassTask(),
        JointTask.all_joints(model),
    ]
    if floating:
        tasks += [BasePositionTask(), BaseOrientationTask(R_ref=R_base)]
    stack = TaskStack(model, tasks, require_full_rank_dims=False, build="function")
    case = Case(model, stack, model.getFrameId(frame), R_rpy, R_log, R_base, floating, [])
    for q in random_configurations(model, 4 * N_CONFIGS, seed=seed + 1):
        if _acceptable(case, q):
            case.configs.append(q)
        if len(case.configs) == N_CONFIGS:
            break
    assert len(case.configs) == N_CONFIGS
    return case


@pytest.fixture(scope="module", params=list(FRAMES))
def case(request) -> Case:
    return _make_case(request.param, seed=10 + list(FRAMES).index(request.param))


def _rpy_reference(Rrel, R_ref, J_ang, dJ_ang, v) -> tuple:
    """RPY of Rrel = R_ref^T R: J = E_W^-1 R_ref^T J_ang (WORLD angular Jacobian) and
    Jdot = -E_W^-1 Edot_W E_W^-1 R_ref^T J_ang + E_W^-1 R_ref^T Jdot_ang."""
    rpy = pin.rpy.matrixToRpy(Rrel)
    E_inv = pin.rpy.computeRpyJacobianInverse(rpy, pin.WORLD)
    J = E_inv @ R_ref.T @ J_ang
    E_dot = pin.rpy.computeRpyJacobianTimeDerivative(rpy, J @ v, pin.WORLD)
    dJ = -E_inv @ E_dot @ E_inv @ R_ref.T @ J_ang + E_inv @ R_ref.T @ dJ_ang
    return rpy, J, dJ


def _reference(case: Case, q: np.ndarray, v: np.ndarray) -> dict[str, tuple]:
    """Pinocchio's value, Jacobian (w.r.t. v) and, where available, Jdot / Jdot v per task."""
    model, fid = case.model, case.frame_id
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    R = data.oMf[fid].rotation
    J_lwa = pin.getFrameJacobian(model, data, fid, LWA)
    J_loc = pin.getFrameJacobian(model, data, fid, pin.LOCAL)
    pin.computeJointJacobiansTimeVariation(model, data, q, v)
    dJ_lwa = pin.getFrameJacobianTimeVariation(model, data, fid, LWA)

    ref: dict[str, tuple] = {}
    ref["pos"] = (data.oMf[fid].translation, J_lwa[:3], dJ_lwa[:3])
    ref["rpy"] = _rpy_reference(case.R_rpy.T @ R, case.R_rpy, J_lwa[3:], dJ_lwa[3:], v)
    Rrel = case.R_log.T @ R
    ref["log"] = (pin.log3(Rrel), pin.Jlog3(Rrel) @ J_loc[3:], None)
    com = pin.centerOfMass(model, data, q, v, np.zeros(model.nv))
    com_acc_drift = data.acom[0].copy()  # Jdot_com v (a = 0)
    ref["com"] = (com, pin.jacobianCenterOfMass(model, data, q), None, com_acc_drift)
    sel = np.zeros((0, model.nv))
    vals = []
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if jm.nv != 1:
            continue
        row = np.zeros((1, model.nv))
        row[0, jm.idx_v] = 1.0
        sel = np.vstack([sel, row])
        i = jm.idx_q
        vals.append(np.arctan2(q[i + 1], q[i]) if jm.nq == 2 else q[i])
    ref["joints"] = (np.array(vals), sel, np.zeros_like(sel))
    if case.floating:
        pin.framesForwardKinematics(model, data, q)
        J1 = pin.getJointJacobian(model, data, 1, LWA)
        dJ1 = pin.getJointJacobianTimeVariation(model, data, 1, LWA)
        ref["base_position"] = (data.oMi[1].translation, J1[:3], dJ1[:3])
        Rb = case.R_base.T @ data.oMi[1].rotation
        ref["base_orientation"] = _rpy_reference(Rb, case.R_base, J1[3:], dJ1[3:], v)
    return ref


def _max_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))))


def test_values_and_jacobians_match_pinocchio(case):
    rng = np.random.default_rng(0)
    worst: dict[str, list[float]] = {n: [0.0, 0.0, 0.0] for n in case.stack.names}
    for q in case.configs:
        v = rng.uniform(-1.0, 1.0, case.model.nv)
        state = case.stack.evaluate(q, v)
        ref = _reference(case, q, v)
        for k, name in enumerate(case.stack.names):
            x_ref, J_ref, dJ_ref = ref[name][:3]
            w = worst[name]
            w[0] = max(w[0], _max_err(state.x[k], x_ref))
            w[1] = max(w[1], _max_err(state.J[k], J_ref))
            if dJ_ref is not None:
                w[2] = max(w[2], _max_err(state.Jdot[k], dJ_ref))
            if len(ref[name]) == 4:  # CoM: Jdot v = CoM acceleration at zero joint acceleration
                w[2] = max(w[2], _max_err(state.Jdot_v[k], ref[name][3]))
    for name, (ex, eJ, edJ) in worst.items():
        assert ex <= VALUE_TOL, f"{name}: value error {ex:.3g}"
        assert eJ <= J_TOL, f"{name}: Jacobian error {eJ:.3g}"
        assert edJ <= J_TOL, f"{name}: Jdot error vs Pinocchio {edJ:.3g}"


def test_jacobians_match_finite_differences(case):
    model, stack = case.model, case.stack
    worst = 0.0
    for q in case.configs:
        J = stack.evaluate(q, np.zeros(model.nv)).J_all
        fd = fd_jacobian(lambda qq: stack.evaluate(qq, np.zeros(model.nv)).x_all, model, q, H)
        worst = max(worst, _max_err(J, fd))
    assert worst <= FD_TOL, f"max |J - FD| = {worst:.3g}"


def test_jdot_matches_finite_differences_along_motion(case):
    model, stack = case.model, case.stack
    rng = np.random.default_rng(1)
    zero = np.zeros(model.nv)
    worst_dJ = worst_dJv = 0.0
    for q in case.configs:
        v = rng.uniform(-1.0, 1.0, model.nv)
        state = stack.evaluate(q, v)
        fd = fd_time_derivative(lambda qq: stack.evaluate(qq, zero).J_all, model, q, v, H)
        worst_dJ = max(worst_dJ, _max_err(state.Jdot_all, fd))
        worst_dJv = max(worst_dJv, _max_err(state.Jdot_v_all, state.Jdot_all @ v))
    assert worst_dJ <= FD_TOL, f"max |Jdot - FD| = {worst_dJ:.3g}"
    assert worst_dJv <= 1e-12, f"max |Jdot_v - Jdot v| = {worst_dJv:.3g}"


def test_log_task_is_smooth_at_identity():
    """log3 series branch: R_ref = R(q) gives x = 0 and J = angular LOCAL frame Jacobian."""
    model = load_test_models()["eelume"]
    data = model.createData()
    fid = model.getFrameId("end_effector")
    for q in random_configurations(model, 5, seed=7):
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        R = data.oMf[fid].rotation.copy()
        for offset in (np.zeros(3), np.array([1e-5, -2e-5, 3e-6]), np.array([0.3, 0.1, -0.2])):
            R_ref = R @ pin.exp3(offset)
            st = TaskStack(
                model,
                [FrameOrientationLogTask("end_effector", R_ref=R_ref, name="log")],
                require_full_rank_dims=False,
                build="function",
            )
            s = st.evaluate(q, np.zeros(model.nv))
            Rrel = R_ref.T @ R
            assert np.all(np.isfinite(s.J_all)) and np.all(np.isfinite(s.Jdot_all))
            np.testing.assert_allclose(s.x_all, pin.log3(Rrel), atol=1e-14)
            J_loc = pin.getFrameJacobian(model, data, fid, pin.LOCAL)[3:]
            np.testing.assert_allclose(s.J_all, pin.Jlog3(Rrel) @ J_loc, atol=1e-9)


@pytest.mark.parametrize("robot", ["bluevolta", "synthetic"])
def test_joint_task_selector_is_the_ad_of_its_expression(robot):
    """JointTask.derivatives (J = the joint selector, Jdot = 0 by construction) against CasADi's
    AD of the same expression (task_derivatives), continuous joints included: equal to 1e-15 at
    random configurations and velocities (the AD entry (c^2 + s^2) / (c^2 + s^2) is 1 up to one
    rounding of a quotient; its derivative vanishes up to rounding), and J, Jdot are constants
    of the SX (what selector_rows needs)."""
    model = load_test_models()[robot]
    task = JointTask.all_joints(model)
    kin = SymbolicKinematics(model)
    own, ad = task.derivatives(kin), task_derivatives(kin, task.checked_expression(kin))
    assert own.J.is_constant() and own.Jdot.is_constant()
    assert any(
        model.joints[j].shortname().startswith("JointModelRUB")
        for j in map(model.getJointId, task.joints)
    )
    assert not ad.J.is_constant()  # the AD of atan2(s, c) along (-s, c) is no structural constant
    f = ca.Function("d", [kin.q, kin.v], [ca.densify(e) for e in (*own, *ad)])
    rng = np.random.default_rng(3)
    for q in random_configurations(model, 20, seed=4):
        vals = [np.array(o) for o in f(q, rng.uniform(-1.0, 1.0, model.nv))]
        for mine, theirs in zip(vals[:4], vals[4:], strict=True):
            assert _max_err(mine, theirs) <= 1e-15
