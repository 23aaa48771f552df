"""The paper's simulation study (Section VI) built from a :class:`~eelume.study.scenario.Scenario`.

* plant: the Eelume model with full hydrodynamics (nonlinear drag included);
* controller model: the same with M and C scaled by ``inertia_scale`` (1.1) and no d_N;
* tasks in priority order: end-effector position (3, world frame, m), end-effector orientation
  (3, roll-pitch-yaw of R_ref^T R with R_ref the tip orientation of the reference configuration,
  rad; docs/control.md "Orientation task"), the joint angles (8, rad);
* references: quintic moves of the end-effector along x and of the z-joints to the C-shape;
* initial state: reference configuration + base offset and joint offset, at rest.

:func:`build_setup` makes a :class:`StudySetup`; :mod:`eelume.study.runner` simulates a law with
it and :mod:`eelume.study.metrics` reduces the result to the numbers of ``metrics.json``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from controllers import TaskPriorityController
from controllers.references import ConstantReference, PiecewiseQuinticReference, Reference
from eelume.errors import ScenarioError
from eelume.model.vehicle import VehicleModel
from eelume.study.scenario import Scenario
from eelume.study.variations import controller_model as _controller_model
from eelume.study.variations import plant_model
from tasks import FrameOrientationRPYTask, FramePositionTask, JointTask, TaskStack

__all__ = ["StudySetup", "at_rest", "build_setup", "configuration"]


@dataclass
class StudySetup:
    """Everything one run needs, built once from the scenario."""

    scenario: Scenario
    plant: VehicleModel
    controller_model: VehicleModel
    stack: TaskStack
    references: dict[str, Reference]
    q_ref: np.ndarray
    q0: np.ndarray
    v0: np.ndarray
    ee_position_ref: np.ndarray
    R_ref: np.ndarray

    def controller(
        self,
        law: str,
        *,
        backend: str = "compiled",
        references: dict[str, Reference] | None = None,
        feedforward: str | None = None,
        **options: Any,
    ) -> TaskPriorityController:
        """The controller of ``law`` on the scenario's gains, references, feedforward and eps;
        ``references`` and ``feedforward`` replace the setup's references and the scenario's
        feedforward when given (the interaction studies' contact motion and force feedback);
        ``backend`` and ``options`` (build, checks, diagnostics, whole_step, force_feedback)
        as :class:`~controllers.TaskPriorityController`. Its model computes on the same backend
        (so ``backend="numpy"`` is the readable implementation end to end)."""
        sc = self.scenario
        model = self.controller_model
        if model.backend != backend:
            model = model.replace(backend=backend)
        return TaskPriorityController(
            model,
            self.stack,
            {name: sc.gains[name].as_mapping() for name in sc.tasks.order},
            self.references if references is None else references,
            law=law,
            feedforward=sc.controller.feedforward if feedforward is None else feedforward,
            eps=sc.controller.sign_epsilon,
            backend=backend,
            **options,
        )


def _plant(sc: Scenario) -> VehicleModel:
    if sc.robot == "eelume":
        return VehicleModel.eelume()
    urdf = Path(sc.robot)
    hydro = urdf.with_name(urdf.stem + ".hydro.toml")
    return VehicleModel.from_urdf(urdf, hydro)


def configuration(
    model: VehicleModel, position: np.ndarray, rpy: np.ndarray, joints: np.ndarray
) -> np.ndarray:
    """q from base position [m], base roll-pitch-yaw [rad] and joint angles [rad], one angle
    per 1-DoF joint in model order (a continuous joint stores its angle as (cos, sin))."""
    if joints.shape != (model.nv - 6,):
        raise ScenarioError(
            f"the scenario gives {joints.size} joint angles, model {model.name!r} has "
            f"{model.nv - 6} joints"
        )
    pm = model.model
    q = model.neutral()
    q[:3] = position
    q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(*rpy)).coeffs()
    for j in range(2, pm.njoints):  # joint 1 is the free flyer
        joint = pm.joints[j]
        angle = float(joints[joint.idx_v - 6])
        if joint.nq == 2 and joint.nv == 1:  # continuous (RUB*): (cos, sin)
            q[joint.idx_q : joint.idx_q + 2] = np.cos(angle), np.sin(angle)
        elif joint.nq == 1 and joint.nv == 1:
            q[joint.idx_q] = angle
        else:
            raise ScenarioError(
                f"joint {pm.names[j]!r} of model {model.name!r} ({joint.shortname()}) is not a "
                "1-DoF joint: the scenario can set only 1-DoF joints"
            )
    return q


def build_setup(sc: Scenario) -> StudySetup:
    """Plant, controller model, task stack, references and initial state of the study (the
    paper format: a stack file's scenario is built by
    :func:`eelume.study.general.build_stack_setup`)."""
    traj, act, ref = sc.trajectory, sc.actuators, sc.reference_configuration
    frame = sc.tasks.end_effector_frame
    if traj is None or frame is None or act.thrust_limit is None or act.joint_torque_limit is None:
        raise ScenarioError(
            f"{sc.source}: the paper's study needs [trajectory], [tasks] end_effector_frame and "
            "the [actuators] limits (a stack scenario is built by build_stack_setup)"
        )
    nominal = _plant(sc)
    plant = plant_model(nominal, sc.plant)  # [plant]: drag error, ocean current
    if not plant.floating:
        raise ScenarioError(f"the study needs a floating-base vehicle; {plant.name!r} is fixed")
    limits = plant.actuator_limits
    n_t = len(plant.thruster_names)
    if n_t and plant.hydro is not None and not np.allclose(limits[:n_t], act.thrust_limit):
        # the scenario's thrust limit is the run's (a sweep axis; a number of the allocation)
        plant = plant.replace(
            hydro=dataclasses.replace(plant.hydro, thrust_limit=float(act.thrust_limit))
        )
        limits = plant.actuator_limits
    if not np.allclose(limits[n_t:], act.joint_torque_limit):
        raise ScenarioError(
            f"{sc.source}: [actuators] joint_torque_limit_Nm ({act.joint_torque_limit} N m) "
            f"disagrees with the robot description ({limits[n_t:].tolist()})"
        )
    controller_model = _controller_model(  # of the nominal robot: no current, nominal drag
        nominal,
        sc.controller_model.inertia_scale,
        sc.controller_model.nonlinear_drag,
        sc.model_errors,
    )
    q_ref = configuration(plant, ref.base_position, ref.base_rpy, ref.joints)
    model, data = plant.model, plant.model.createData()
    if not model.existFrame(frame):
        raise ScenarioError(
            f"{sc.source}: tasks.end_effector_frame {frame!r} is no frame of {plant.name!r}"
        )
    pin.framesForwardKinematics(model, data, q_ref)
    tip = data.oMf[model.getFrameId(frame)]
    p_ref, R_ref = tip.translation.copy(), tip.rotation.copy()
    joint_names = [model.names[j] for j in range(2, model.njoints)]
    tasks = {
        "ee_position": FramePositionTask(frame, name="ee_position"),
        "ee_orientation": FrameOrientationRPYTask(frame, R_ref=R_ref, name="ee_orientation"),
        "joints": JointTask(joint_names, name="joints"),
    }
    stack = TaskStack(model, [tasks[name] for name in sc.tasks.order])
    t1 = traj.hold
    t2 = t1 + traj.forward
    t3 = t2 + traj.back
    references: dict[str, Reference] = {
        "ee_position": PiecewiseQuinticReference(
            [0.0, t1, t2, t3], [p_ref, p_ref, p_ref + traj.ee_displacement, p_ref]
        ),
        "ee_orientation": ConstantReference(np.zeros(3)),
        "joints": PiecewiseQuinticReference(
            [0.0, t1, t2], [ref.joints, ref.joints, traj.c_shape_joints]
        ),
    }
    return at_rest(sc, plant, controller_model, stack, references, q_ref, p_ref, R_ref)


def at_rest(
    sc: Scenario,
    plant: VehicleModel,
    controller_model: VehicleModel,
    stack: TaskStack,
    references: dict[str, Reference],
    q_ref: np.ndarray,
    ee_position_ref: np.ndarray,
    R_ref: np.ndarray,
) -> StudySetup:
    """The :class:`StudySetup` of every scenario format: the parts built from the file and the
    initial state, the reference configuration with the scenario's base position offset [m]
    and joint offset [rad], at rest (v0 = 0)."""
    ref, initial = sc.reference_configuration, sc.initial_state
    q0 = configuration(
        plant,
        ref.base_position + initial.base_position_offset,
        ref.base_rpy,
        ref.joints + initial.joint_offset,
    )
    return StudySetup(
        scenario=sc,
        plant=plant,
        controller_model=controller_model,
        stack=stack,
        references=references,
        q_ref=q_ref,
        q0=q0,
        v0=np.zeros(plant.nv),
        ee_position_ref=ee_position_ref,
        R_ref=R_ref,
    )
