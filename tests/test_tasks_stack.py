"""TaskStack: Assumption 2 check, the StackState interface, input validation and backends."""

from __future__ import annotations

import logging

import numpy as np
import pinocchio as pin
import pytest
from support import load_test_models

import eelume.codegen as codegen
from eelume.errors import CodegenError, ShapeError, StateError, TaskError
from tasks import (
    CenterOfMassTask,
    FrameOrientationRPYTask,
    FramePositionTask,
    JointTask,
    StackState,
    TaskStack,
)
from tasks.finite_differences import random_configurations

EELUME_JOINTS = [f"joint_{k}" for k in range(1, 9)]


def study_tasks(R_ref=None):
    """The paper's Section VI stack: EE position (3), EE orientation RPY (3), 8 joints."""
    return [
        FramePositionTask("end_effector", name="ee_position"),
        FrameOrientationRPYTask("end_effector", R_ref=R_ref, name="ee_orientation"),
        JointTask(EELUME_JOINTS, name="joints"),
    ]


@pytest.fixture(scope="module")
def eelume() -> pin.Model:
    return load_test_models()["eelume"]


@pytest.fixture(scope="module")
def stack(eelume) -> TaskStack:
    return TaskStack(eelume, study_tasks(), build="function")


@pytest.fixture
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("EELUME_TPIC_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_interface(stack, eelume):
    assert stack.names == ["ee_position", "ee_orientation", "joints"]
    assert stack.dims == [3, 3, 8]
    assert stack.slices == [slice(0, 3), slice(3, 6), slice(6, 14)]
    assert [t.name for t in stack.tasks] == stack.names
    q = pin.integrate(eelume, pin.neutral(eelume), np.linspace(-0.5, 0.5, 14))
    v = np.linspace(1.0, -1.0, 14)
    s = stack.evaluate(q, v)
    assert isinstance(s, StackState)
    assert [a.shape for a in s.x] == [(3,), (3,), (8,)]
    assert [a.shape for a in s.J] == [(3, 14), (3, 14), (8, 14)]
    assert [a.shape for a in s.Jdot] == [(3, 14), (3, 14), (8, 14)]
    assert [a.shape for a in s.Jdot_v] == [(3,), (3,), (8,)]
    assert s.x_all.shape == (14,) and s.J_all.shape == (14, 14) and s.Jdot_all.shape == (14, 14)
    np.testing.assert_array_equal(s.J_all, np.vstack(s.J))
    np.testing.assert_array_equal(s.Jdot_all, np.vstack(s.Jdot))
    np.testing.assert_array_equal(s.x_all, np.concatenate(s.x))
    np.testing.assert_array_equal(s.Jdot_v_all, np.concatenate(s.Jdot_v))
    np.testing.assert_array_equal(s.x[2], q[7:])
    np.testing.assert_array_equal(s.J[2], np.hstack([np.zeros((8, 6)), np.eye(8)]))
    # fresh, read-only arrays: a later evaluation does not overwrite an earlier state
    x_before = s.x_all.copy()
    stack.evaluate(pin.neutral(eelume), np.zeros(14))
    np.testing.assert_array_equal(s.x_all, x_before)
    with pytest.raises(ValueError, match="read-only"):
        s.J[0][0, 0] = 1.0


def test_reference_orientation_gives_zero_at_reference_configuration(eelume):
    """docs/control.md 'Orientation task': R_ref = the tip orientation of the reference
    configuration."""
    q_ref = pin.neutral(eelume)
    for name in EELUME_JOINTS:  # the four y-joints at 45 deg, the z-joints at 0
        joint = eelume.joints[eelume.getJointId(name)]
        q_ref[joint.idx_q] = np.pi / 4 if joint.shortname() == "JointModelRY" else 0.0
    assert np.count_nonzero(q_ref[7:]) == 4
    data = eelume.createData()
    pin.framesForwardKinematics(eelume, data, q_ref)
    R_ref = data.oMf[eelume.getFrameId("end_effector")].rotation
    s = TaskStack(eelume, study_tasks(R_ref), build="function").evaluate(q_ref, np.zeros(14))
    np.testing.assert_allclose(s.x[1], 0.0, atol=1e-14)
    assert np.linalg.matrix_rank(s.J_all) == 14


def test_dimension_check_lists_every_task(eelume):
    tasks_ = [*study_tasks()[:2], JointTask(EELUME_JOINTS[:7], name="seven_joints")]
    with pytest.raises(TaskError) as info:
        TaskStack(eelume, tasks_, build="function")
    msg = str(info.value)
    assert "sum to 13" in msg and "nv = 14" in msg and "Assumption 2" in msg
    assert "ee_position (3), ee_orientation (3), seven_joints (7)" in msg
    too_many = [*study_tasks(), CenterOfMassTask()]
    with pytest.raises(TaskError, match=r"sum to 17 .* com \(3\)"):
        TaskStack(eelume, too_many, build="function")
    s = TaskStack(eelume, tasks_, require_full_rank_dims=False, build="function")
    assert s.dims == [3, 3, 7]


def test_stack_construction_errors(eelume):
    with pytest.raises(TaskError, match="task list is empty"):
        TaskStack(eelume, [])
    with pytest.raises(TaskError, match="element 1 of tasks is a str, not a Task"):
        TaskStack(eelume, [FramePositionTask("end_effector"), "joints"])
    with pytest.raises(TaskError, match=r"unique, repeated: \['a'\]"):
        TaskStack(eelume, [FramePositionTask("end_effector", name="a")] * 2, False)
    with pytest.raises(TaskError, match="pinocchio.Model, got str"):
        TaskStack("eelume", study_tasks())
    with pytest.raises(CodegenError, match="build must be one of auto, function, codegen, jit"):
        TaskStack(eelume, study_tasks(), build="llvm")


def test_evaluate_validates_inputs(stack, eelume):
    q, v = pin.neutral(eelume), np.zeros(14)
    with pytest.raises(ShapeError, match=r"q must have shape \(15,\), got \(14,\)"):
        stack.evaluate(q[:14], v)
    with pytest.raises(ShapeError, match=r"v must have shape \(14,\), got \(14, 1\)"):
        stack.evaluate(q, v[:, None])
    with pytest.raises(ShapeError, match="q must be a float array"):
        stack.evaluate(["a"] * 15, v)
    bad = q.copy()
    bad[[2, 9]] = [np.nan, np.inf]
    with pytest.raises(StateError, match=r"q has non-finite entries at \[2, 9\]"):
        stack.evaluate(bad, v)
    with pytest.raises(StateError, match=r"v has non-finite entries at \[0\]"):
        stack.evaluate(q, np.r_[-np.inf, v[1:]])
    unnormalised = q.copy()
    unnormalised[6] = 1.01
    with pytest.raises(StateError, match=r"q\[3:7\] of joint 'root_joint' must have unit norm"):
        stack.evaluate(unnormalised, v)
    lenient = TaskStack(eelume, study_tasks(), build="function", unit_norm_tol=0.1)
    assert np.all(np.isfinite(lenient.evaluate(unnormalised, v).J_all))
    with pytest.raises(TaskError, match="unit_norm_tol must be > 0"):
        TaskStack(eelume, study_tasks(), build="function", unit_norm_tol=0.0)


def test_continuous_joint_unit_norm_checked():
    blue = load_test_models()["bluevolta"]
    st = TaskStack(blue, [JointTask(["joint1"])], require_full_rank_dims=False, build="function")
    q = pin.neutral(blue)
    q[7:9] = [0.5, 0.5]
    with pytest.raises(StateError, match=r"q\[7:9\] of joint 'joint1' must have unit norm"):
        st.evaluate(q, np.zeros(blue.nv))


def test_errors_helper(stack):
    x = [np.zeros(3), np.array([3.1, 0.0, 0.0]), np.zeros(8)]
    x_d = [np.ones(3), np.array([-3.1, 0.0, 0.0]), np.ones(8)]
    e = stack.errors(x, x_d)
    np.testing.assert_allclose(e[1], [6.2 - 2 * np.pi, 0, 0])
    np.testing.assert_allclose(e[0], -np.ones(3))
    with pytest.raises(ShapeError, match="need 3 task values"):
        stack.errors(x[:2], x_d)


def _compare_backends(model, reference: TaskStack, other: TaskStack) -> None:
    rng = np.random.default_rng(3)
    for q in random_configurations(model, 20, seed=4):
        v = rng.uniform(-1, 1, model.nv)
        a, b = reference.evaluate(q, v), other.evaluate(q, v)
        for name in ("x_all", "J_all", "Jdot_all", "Jdot_v_all"):
            np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=1e-12)


def test_codegen_backend_matches_and_is_cached(eelume, stack, private_cache):
    compiled = TaskStack(eelume, study_tasks(), build="codegen")
    assert compiled.build == "codegen" and compiled.fallback_reason == ""
    _compare_backends(eelume, stack, compiled)
    libs = sorted(private_cache.glob("*.so"))
    assert len(libs) == 1
    mtime = libs[0].stat().st_mtime_ns
    again = TaskStack(eelume, study_tasks(), build="auto")
    assert again.build == "codegen"
    assert sorted(private_cache.glob("*.so")) == libs and libs[0].stat().st_mtime_ns == mtime


def test_jit_backend_matches(eelume, stack):
    _compare_backends(eelume, stack, TaskStack(eelume, study_tasks(), build="jit"))


def test_auto_falls_back_without_compiler(eelume, monkeypatch, caplog, private_cache):
    monkeypatch.setattr(codegen, "find_compiler", lambda: None)
    with caplog.at_level(logging.WARNING, logger="eelume.codegen"):
        st = TaskStack(eelume, study_tasks())
    assert st.build == "function" and "no C compiler found" in st.fallback_reason
    assert (
        "falling back to the plain casadi.Function (virtual machine): no C compiler" in caplog.text
    )
    with pytest.raises(CodegenError, match="build 'codegen' unavailable: no C compiler"):
        TaskStack(eelume, study_tasks(), build="codegen")


def test_auto_falls_back_when_compiler_fails(eelume, monkeypatch, caplog, private_cache):
    monkeypatch.setenv("CC", "false")
    with caplog.at_level(logging.WARNING, logger="eelume.codegen"):
        st = TaskStack(eelume, study_tasks())
    assert st.build == "function" and "codegen build failed" in st.fallback_reason
    assert "codegen build failed" in caplog.text
    assert not list(private_cache.glob("*.so"))
    with pytest.raises(CodegenError, match="build 'codegen' unavailable: codegen build failed"):
        TaskStack(eelume, study_tasks(), build="codegen")
