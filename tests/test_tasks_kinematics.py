"""CasADi forward kinematics (tasks.kinematics) against Pinocchio, to <= 1e-12."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from support import load_test_models

from eelume.errors import TaskError
from tasks.finite_differences import (
    fd_jacobian,
    pin_random_configurations,
    random_configurations,
)
from tasks.kinematics import SUPPORTED_JOINT_TYPES, SymbolicKinematics

N_CONFIGS = 50
FK_TOL = 1e-12


@pytest.fixture(scope="module")
def models() -> dict[str, pin.Model]:
    return load_test_models()


def _fk_function(kin: SymbolicKinematics) -> ca.Function:
    """q -> [vec(R_f); p_f for every frame; com; vec(R_i); p_i for every joint]."""
    parts = [ca.vertcat(ca.vec(P.R), P.p) for P in kin.oMf]
    parts += [kin.com]
    parts += [ca.vertcat(ca.vec(P.R), P.p) for P in kin.oMi]
    return ca.Function("fk", [kin.q], [ca.densify(ca.vertcat(*parts))])


def _pin_fk(model: pin.Model, data: pin.Data, q: np.ndarray) -> np.ndarray:
    pin.framesForwardKinematics(model, data, q)
    parts = [np.concatenate([M.rotation.ravel("F"), M.translation]) for M in data.oMf]
    parts += [pin.centerOfMass(model, data, q)]
    parts += [np.concatenate([M.rotation.ravel("F"), M.translation]) for M in data.oMi]
    return np.concatenate(parts)


@pytest.mark.parametrize("robot", ["eelume", "panda", "bluevolta", "synthetic"])
def test_forward_kinematics_and_com_match_pinocchio(robot, models):
    model = models[robot]
    data = model.createData()
    kin = SymbolicKinematics(model)
    fk = _fk_function(kin)
    configs = [
        *random_configurations(model, N_CONFIGS, seed=1),
        *pin_random_configurations(model, N_CONFIGS, seed=2),
    ]
    worst = 0.0
    for q in configs:
        ours = np.asarray(fk(q)).ravel()
        worst = max(worst, float(np.max(np.abs(ours - _pin_fk(model, data, q)))))
    assert worst <= FK_TOL, f"{robot}: max |FK - pinocchio| = {worst:.3g}"


@pytest.mark.parametrize("robot", ["eelume", "bluevolta", "synthetic"])
def test_velocity_map_is_derivative_of_integrate(robot, models):
    """Q(q) = d/dv integrate(q, v) at v = 0 (central differences, h = 1e-6)."""
    model = models[robot]
    kin = SymbolicKinematics(model)
    Qf = ca.Function("Q", [kin.q], [ca.densify(kin.Q)])
    for q in random_configurations(model, 10, seed=3):
        fd = fd_jacobian(lambda qq, q=q: qq - q, model, q)
        np.testing.assert_allclose(np.asarray(Qf(q)), fd, atol=1e-8)


def test_synthetic_model_covers_every_supported_joint_type(models):
    kinds = {
        models["synthetic"].joints[j].shortname() for j in range(1, models["synthetic"].njoints)
    }
    assert kinds == set(SUPPORTED_JOINT_TYPES)


@pytest.mark.parametrize(
    "joint",
    [
        pin.JointModelSpherical(),
        pin.JointModelPlanar(),
        pin.JointModelRevoluteUnboundedUnaligned(),
        pin.JointModelTranslation(),
    ],
)
def test_unsupported_joint_type_is_named(joint):
    model = pin.Model()
    jid = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "fine_joint")
    model.addJoint(jid, joint, pin.SE3.Random(), "odd_joint")
    with pytest.raises(TaskError, match=r"'odd_joint'.*" + joint.shortname()):
        SymbolicKinematics(model)


def test_model_must_be_a_pinocchio_model():
    with pytest.raises(TaskError, match=r"pinocchio\.Model"):
        SymbolicKinematics("eelume")


@pytest.mark.parametrize("robot", ["eelume", "bluevolta", "panda", "synthetic"])
def test_root_placements_are_relative_to_the_free_flyer(robot, models):
    """root_placements(): oMi[1]^-1 oMi and oMi[1]^-1 oMf by Pinocchio (<= 1e-12), free of the
    root's pose (the same at a moved root); None without a free-flyer root (the Panda)."""
    model = models[robot]
    data = model.createData()
    kin = SymbolicKinematics(model)
    root = kin.root_placements()
    is_ff = model.njoints > 1 and model.joints[1].shortname() == "JointModelFreeFlyer"
    if not is_ff:
        assert root is None
        return
    assert root is not None
    rMi, rMf = root
    parts = [ca.vertcat(ca.vec(P.R), P.p) for P in (*rMi, *rMf)]
    f = ca.Function("root_fk", [kin.q], [ca.densify(ca.vertcat(*parts))])
    worst = 0.0
    for q in random_configurations(model, 20, seed=5):
        pin.framesForwardKinematics(model, data, q)
        inv = data.oMi[1].inverse()
        ref = [inv * M for M in (*data.oMi, *data.oMf)]
        expected = np.concatenate([np.r_[M.rotation.ravel("F"), M.translation] for M in ref])
        worst = max(worst, float(np.abs(np.asarray(f(q)).ravel() - expected).max()))
        moved = q.copy()  # another root pose, the same joint angles
        moved[:7] = pin.integrate(model, q, np.r_[np.ones(6), np.zeros(model.nv - 6)])[:7]
        if not np.allclose(moved[:7], q[:7]):
            same = np.asarray(f(moved)).ravel()[: 12 * len(rMi)]
            assert np.abs(same[12:] - np.asarray(f(q)).ravel()[12 : 12 * len(rMi)]).max() < 1e-12
    assert worst <= FK_TOL, f"{robot}: max |root FK - pinocchio| = {worst:.3g}"


@pytest.mark.parametrize("robot", ["eelume", "panda", "bluevolta", "synthetic"])
def test_frame_jacobians_match_pinocchio(robot, models):
    """SymbolicKinematics.frame_jacobians (from the common frame's columns) against Pinocchio's
    LOCAL_WORLD_ALIGNED frame Jacobian and its time variation, every frame, random states: to
    1e-10 (both are a few products of unit rotations with lever arms of a few metres)."""
    model = models[robot]
    data = model.createData()
    kin = SymbolicKinematics(model)
    frames = [f.name for f in model.frames]
    f = ca.Function(
        "frame_jacobians",
        [kin.q, kin.v],
        [ca.densify(m) for n in frames for m in kin.frame_jacobians(n)],
    )
    rng = np.random.default_rng(5)
    for q in random_configurations(model, 5, seed=6):
        v = rng.uniform(-1.0, 1.0, model.nv)
        out = f(q, v)
        pin.computeJointJacobiansTimeVariation(model, data, q, v)
        pin.updateFramePlacements(model, data)
        for k, name in enumerate(frames):
            fid = model.getFrameId(name)
            J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
            dJ = pin.getFrameJacobianTimeVariation(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
            assert np.abs(np.array(out[2 * k]) - J).max() <= 1e-10, name
            assert np.abs(np.array(out[2 * k + 1]) - dJ).max() <= 1e-10, name
