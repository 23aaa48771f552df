"""Every input error of the task library: exception type and message content."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from support import load_test_models

from eelume.errors import ShapeError, TaskError
from tasks import (
    BaseOrientationTask,
    BasePositionTask,
    CenterOfMassTask,
    FrameOrientationLogTask,
    FrameOrientationRPYTask,
    FramePositionTask,
    JointTask,
    SymbolicKinematics,
    TaskStack,
)


@pytest.fixture(scope="module")
def eelume() -> pin.Model:
    return load_test_models()["eelume"]


def _compile(model, *tasks):
    return TaskStack(model, list(tasks), require_full_rank_dims=False, build="function")


@pytest.mark.parametrize(
    "task",
    [
        FramePositionTask("gripper", name="t"),
        FrameOrientationRPYTask("gripper", name="t"),
        FrameOrientationLogTask("gripper", name="t"),
    ],
)
def test_unknown_frame_lists_valid_names(eelume, task):
    with pytest.raises(TaskError) as info:
        _compile(eelume, task)
    msg = str(info.value)
    assert "task 't'" in msg and "unknown frame 'gripper'" in msg
    for name in ("end_effector", "link_1", "thruster_7", "joint_8"):
        assert name in msg


def test_unknown_joint_lists_valid_names(eelume):
    with pytest.raises(TaskError) as info:
        _compile(eelume, JointTask(["joint_1", "joint_9"], name="arm"))
    msg = str(info.value)
    assert "task 'arm'" in msg and "unknown joint 'joint_9'" in msg
    assert "valid joint names: root_joint, joint_1" in msg and "joint_8" in msg


def test_joint_task_rejects_multi_dof_joint(eelume):
    with pytest.raises(
        TaskError, match=r"joint 'root_joint' has type JointModelFreeFlyer, not a 1"
    ):
        _compile(eelume, JointTask(["root_joint"]))


def test_joint_task_constructor_errors():
    with pytest.raises(TaskError, match="at least one joint"):
        JointTask([])
    with pytest.raises(TaskError, match="sequence of joint names"):
        JointTask("joint_1")
    with pytest.raises(TaskError, match=r"duplicate joint names \['joint_2'\]"):
        JointTask(["joint_2", "joint_1", "joint_2"])
    with pytest.raises(TaskError, match="must be strings"):
        JointTask(["joint_1", 3])


def test_joint_task_units_and_wrapping():
    panda = load_test_models()["panda"]
    task = JointTask(["panda_joint1", "panda_finger_joint1"])
    _compile(panda, task)
    assert task.units == ("rad", "m")
    blue = load_test_models()["bluevolta"]
    jt = JointTask(["joint1", "joint2"])  # joint1 is continuous (RUBZ), joint2 revolute
    _compile(blue, jt)
    np.testing.assert_allclose(jt.error([3.1, 3.1], [-3.1, -3.1]), [6.2 - 2 * np.pi, 6.2])


@pytest.mark.parametrize(
    ("R", "exc", "match"),
    [
        (np.diag([1.0, 1.0, -1.0]), TaskError, r"not a rotation matrix .*det R = -1"),
        (np.eye(3) * 1.01, TaskError, r"not a rotation matrix .*max\|R\^T R - I\| = 0\.0201"),
        (np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), TaskError, "not a rot"),
        (np.full((3, 3), np.nan), TaskError, "non-finite"),
        (np.eye(4), ShapeError, r"R_ref must have shape \(3, 3\), got \(4, 4\)"),
        ("abc", TaskError, "R_ref must be a 3x3 rotation matrix"),
    ],
)
def test_reference_rotation_is_validated(R, exc, match):
    for cls in (FrameOrientationRPYTask, FrameOrientationLogTask):
        with pytest.raises(exc, match=r"task 'ori'.*" + match):
            cls("end_effector", R_ref=R, name="ori")
    with pytest.raises(exc, match=match):
        BaseOrientationTask(R_ref=R)


def test_reference_rotation_projected_onto_so3():
    R = pin.exp3(np.array([0.3, -0.2, 0.5]))
    task = FrameOrientationRPYTask("end_effector", R_ref=R + 1e-8)
    assert np.max(np.abs(task.R_ref.T @ task.R_ref - np.eye(3))) < 1e-14
    assert np.max(np.abs(task.R_ref - R)) < 1e-7
    assert np.array_equal(FrameOrientationLogTask("end_effector", R_ref=R).R_ref, R)


def test_task_constructor_errors():
    with pytest.raises(TaskError, match="frame must be a non-empty string"):
        FramePositionTask("")
    with pytest.raises(TaskError, match="frame must be a non-empty string"):
        FrameOrientationRPYTask(None)
    with pytest.raises(TaskError, match="task name must be a non-empty string"):
        CenterOfMassTask(name=" ")
    with pytest.raises(TaskError, match="representation must be 'rpy' or 'log', got 'euler'"):
        BaseOrientationTask(representation="euler")


def test_default_names_and_units():
    assert FramePositionTask("end_effector").name == "end_effector_position"
    assert FrameOrientationRPYTask("end_effector").name == "end_effector_orientation_rpy"
    assert FrameOrientationLogTask("end_effector").name == "end_effector_orientation_log"
    assert FramePositionTask("end_effector").units == ("m", "m", "m")
    assert FrameOrientationRPYTask("end_effector").units == ("rad", "rad", "rad")
    assert CenterOfMassTask().units == ("m", "m", "m")


def test_error_in_physical_units_and_shape_check():
    rpy = FrameOrientationRPYTask("end_effector", name="o")
    np.testing.assert_allclose(
        rpy.error([3.1, 0.0, -3.1], [-3.1, 0.1, 3.1]), [6.2 - 2 * np.pi, -0.1, 2 * np.pi - 6.2]
    )
    pos = FramePositionTask("end_effector", name="p")
    np.testing.assert_allclose(pos.error([1.0, 2.0, 3.0], [0.5, 0.0, 4.0]), [0.5, 2.0, -1.0])
    log = FrameOrientationLogTask("end_effector", name="l")
    np.testing.assert_allclose(log.error([3.1, 0, 0], [-3.1, 0, 0]), [6.2, 0, 0])
    with pytest.raises(ShapeError, match=r"task 'p': x_d must have shape \(3,\), got \(2,\)"):
        pos.error([1.0, 2.0, 3.0], [1.0, 2.0])


def test_base_tasks_on_fixed_base_model_are_constant():
    """panda's root joint is a revolute joint: base position is constant -> TaskError."""
    panda = load_test_models()["panda"]
    with pytest.raises(TaskError, match="task 'base_position'.*does not depend on q"):
        _compile(panda, BasePositionTask())


def test_center_of_mass_of_massless_model():
    model = pin.Model()
    model.addJoint(0, pin.JointModelRX(), pin.SE3.Identity(), "j")
    with pytest.raises(TaskError, match="task 'com'.*zero total mass"):
        _compile(model, CenterOfMassTask())


def test_kinematics_name_lookup_errors(eelume):
    kin = SymbolicKinematics(eelume)
    with pytest.raises(TaskError, match="unknown frame 3"):
        kin.frame_id(3)
    with pytest.raises(TaskError, match="unknown joint 'universe'"):
        kin.joint_id("universe")
