"""A user-written custom task gets exact J and Jdot (finite-difference and Pinocchio checks)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from support import load_test_models

from eelume.errors import TaskError
from tasks import CustomTask, FramePositionTask, TaskStack
from tasks.finite_differences import fd_jacobian, fd_time_derivative, random_configurations

N_CONFIGS = 50
POINT = np.array([1.5, -0.4, 0.7])  # world, m


def distance_task(frame: str) -> CustomTask:
    """Distance (m) from the origin of ``frame`` to the fixed world point POINT."""
    return CustomTask(
        "distance",
        lambda kin: ca.norm_2(kin.frame_position(frame) - ca.DM(POINT)),
        dim=1,
        units="m",
    )


@pytest.mark.parametrize(("robot", "frame"), [("eelume", "end_effector"), ("bluevolta", "link7")])
def test_custom_distance_task_derivatives(robot, frame):
    model = load_test_models()[robot]
    data = model.createData()
    fid = model.getFrameId(frame)
    stack = TaskStack(model, [distance_task(frame)], require_full_rank_dims=False, build="function")
    assert stack.tasks[0].units == ("m",)
    rng = np.random.default_rng(5)
    zero = np.zeros(model.nv)
    worst = dict(value=0.0, J_pin=0.0, J_fd=0.0, Jdot_fd=0.0)
    for q in random_configurations(model, N_CONFIGS, seed=6):
        v = rng.uniform(-1.0, 1.0, model.nv)
        s = stack.evaluate(q, v)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        d = data.oMf[fid].translation - POINT
        J_ref = (d / np.linalg.norm(d)) @ pin.getFrameJacobian(
            model, data, fid, pin.LOCAL_WORLD_ALIGNED
        )[:3]
        J_fd = fd_jacobian(lambda qq: stack.evaluate(qq, zero).x_all, model, q)
        Jdot_fd = fd_time_derivative(lambda qq: stack.evaluate(qq, zero).J_all, model, q, v)
        worst["value"] = max(worst["value"], abs(s.x_all[0] - np.linalg.norm(d)))
        worst["J_pin"] = max(worst["J_pin"], np.max(np.abs(s.J_all[0] - J_ref)))
        worst["J_fd"] = max(worst["J_fd"], np.max(np.abs(s.J_all - J_fd)))
        worst["Jdot_fd"] = max(worst["Jdot_fd"], np.max(np.abs(s.Jdot_all - Jdot_fd)))
    assert worst["value"] <= 1e-12, worst
    assert worst["J_pin"] <= 1e-9, worst
    assert worst["J_fd"] <= 1e-5, worst
    assert worst["Jdot_fd"] <= 1e-5, worst


def test_custom_task_equivalent_to_library_task():
    """A custom 'frame position' equals FramePositionTask exactly; a row result is accepted."""
    model = load_test_models()["panda"]
    tasks = [
        FramePositionTask("panda_hand", name="lib"),
        CustomTask("row", lambda kin: kin.frame_position("panda_hand").T, 3, ("m", "m", "m")),
    ]
    stack = TaskStack(model, tasks, require_full_rank_dims=False, build="function")
    for q in random_configurations(model, 5, seed=8):
        s = stack.evaluate(q, np.ones(model.nv))
        np.testing.assert_array_equal(s.x[0], s.x[1])
        np.testing.assert_array_equal(s.J[0], s.J[1])
        np.testing.assert_array_equal(s.Jdot[0], s.Jdot[1])


def _compile(task):
    return TaskStack(
        load_test_models()["eelume"], [task], require_full_rank_dims=False, build="function"
    )


@pytest.mark.parametrize(
    ("function", "dim", "match"),
    [
        (lambda kin: kin.frame_position("end_effector"), 2, r"shape \(3, 1\), expected \(2, 1\)"),
        (lambda kin: ca.SX.ones(2, 1), 2, "does not depend on q"),
        (lambda kin: np.ones(3), 3, "does not depend on q"),
        (lambda kin: ca.vertcat(kin.q[0], 1.0), 2, r"component\(s\) \[1\].*do not depend on q"),
        (lambda kin: kin.q[0] * ca.SX.sym("k"), 1, "symbols other than q: k"),
        (lambda kin: ca.MX.sym("m", 1), 1, "casadi.SX, got casadi.MX"),
        (lambda kin: "x", 1, "casadi.SX, got str"),
    ],
)
def test_custom_task_expression_errors(function, dim, match):
    with pytest.raises(TaskError, match=r"task 'custom'.*" + match):
        _compile(CustomTask("custom", function, dim))


def test_custom_task_constructor_errors():
    with pytest.raises(TaskError, match="callable"):
        CustomTask("c", "not a function", 1)
    with pytest.raises(TaskError, match="dim must be a positive integer"):
        CustomTask("c", lambda kin: kin.q[0], 0)
    with pytest.raises(TaskError, match="units must be 2 strings"):
        CustomTask("c", lambda kin: kin.q[:2], 2, units=("m",))
    with pytest.raises(TaskError, match="non-empty string"):
        CustomTask("", lambda kin: kin.q[0], 1)
    with pytest.raises(TaskError, match=r"unknown frame 'nope'.*valid frame names: universe"):
        _compile(CustomTask("c", lambda kin: kin.frame_position("nope"), 3))


def test_a_task_subclass_implements_the_public_expression():
    """The extension point of a task is ``Task.expression(kin)``: a subclass that writes it
    gets the library task's values (Pinocchio's frame position), one without it cannot be
    built, and an expression of the wrong shape is the stack's TaskError naming the task."""
    from tasks import Task

    class Height(Task):
        def __init__(self, frame: str) -> None:
            super().__init__("height", 1, "m")
            self.frame = frame

        def expression(self, kin):
            return kin.frame_position(self.frame)[2]

    class Unwritten(Task):
        pass

    class Wrong(Height):
        def expression(self, kin):
            return kin.frame_position(self.frame)  # 3 x 1 for a task of dimension 1

    model = load_test_models()["eelume"]
    data = model.createData()
    fid = model.getFrameId("end_effector")
    stack = TaskStack(
        model, [Height("end_effector")], require_full_rank_dims=False, build="function"
    )
    for q in random_configurations(model, 5, seed=8):
        pin.framesForwardKinematics(model, data, q)
        x = stack.evaluate(q, np.zeros(model.nv)).x_all
        np.testing.assert_allclose(x, data.oMf[fid].translation[2:], rtol=0, atol=1e-12)
    with pytest.raises(TypeError, match="abstract"):
        Unwritten("u", 1, "m")
    with pytest.raises(TaskError, match=r"task 'height': expression has shape \(3, 1\)"):
        TaskStack(model, [Wrong("end_effector")], require_full_rank_dims=False, build="function")
