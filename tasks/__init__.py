"""Symbolic tasks (paper eq. (4)-(6)): CasADi kinematics from a Pinocchio model, a task library
and task stacks with automatic J_i, Jdot_i and Jdot_i zeta."""

from tasks.base import Task
from tasks.derivatives import TaskDerivatives, task_derivatives
from tasks.frame_tasks import (
    BaseOrientationTask,
    BasePositionTask,
    FrameOrientationLogTask,
    FrameOrientationRPYTask,
    FramePositionTask,
)
from tasks.joint_tasks import JointTask
from tasks.kinematics import Placement, SymbolicKinematics
from tasks.model_tasks import CenterOfMassTask, CustomTask
from tasks.stack import StackState, TaskStack

__all__ = [
    "BaseOrientationTask",
    "BasePositionTask",
    "CenterOfMassTask",
    "CustomTask",
    "FrameOrientationLogTask",
    "FrameOrientationRPYTask",
    "FramePositionTask",
    "JointTask",
    "Placement",
    "StackState",
    "SymbolicKinematics",
    "Task",
    "TaskDerivatives",
    "TaskStack",
    "task_derivatives",
]
