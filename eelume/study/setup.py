"""The paper's simulation study (Section VI) built from a :class:`~eelume.study.scenario.Scenario`.

* plant: the Eelume model with full hydrodynamics (nonlinear drag included);
* controller model: the same with M and C scaled by ``inertia_scale`` (1.1) and no d_N;
* tasks in priority order: end-effector position (3, world frame, m), end-effector orientation
  (3, roll-pitch-yaw of R_ref^T R with R_ref the tip orientation of the reference configuration,
  rad; docs/control.md "Orientation task"), the joint angles (8, rad);
* references: quintic moves of the end-effector along x and of the z-joints to the C-shape;
* initial state: reference configuration + base offset and joint offset, at rest.

:func:`run_law` simulates one control law; :func:`task_errors` and :func:`law_metrics` reduce the
result to the numbers of ``metrics.json``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from controllers import TaskPriorityController
from controllers.references import ConstantReference, PiecewiseQuinticReference, Reference
from eelume.errors import ScenarioError
from eelume.model.actuators import Allocator
from eelume.model.vehicle import VehicleModel
from eelume.sim.result import SimulationResult
from eelume.sim.simulator import Simulator
from eelume.study.scenario import Scenario
from tasks import FrameOrientationRPYTask, FramePositionTask, JointTask, TaskStack

__all__ = ["StudySetup", "build_setup", "law_metrics", "run_law", "task_errors"]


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
        self, law: str, *, backend: str = "compiled", **options: Any
    ) -> TaskPriorityController:
        """The controller of ``law`` on the scenario's gains, references, feedforward and eps;
        ``backend`` and ``options`` (build, checks, diagnostics, whole_step) as
        :class:`~controllers.TaskPriorityController`."""
        sc = self.scenario
        return TaskPriorityController(
            self.controller_model,
            self.stack,
            {name: sc.gains[name].as_mapping() for name in sc.task_order},
            self.references,
            law=law,
            feedforward=sc.feedforward,
            eps=sc.sign_epsilon,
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
    """q from base position [m], base roll-pitch-yaw [rad] and joint angles [rad]."""
    if joints.shape != (model.nv - 6,):
        raise ScenarioError(
            f"the scenario gives {joints.size} joint angles, model {model.name!r} has "
            f"{model.nv - 6} joints"
        )
    q = model.neutral()
    q[:3] = position
    q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(*rpy)).coeffs()
    q[7:] = joints
    return q


def build_setup(sc: Scenario) -> StudySetup:
    """Plant, controller model, task stack, references and initial state of the study."""
    plant = _plant(sc)
    if not plant.floating:
        raise ScenarioError(f"the study needs a floating-base vehicle; {plant.name!r} is fixed")
    limits = plant.actuator_limits
    n_t = len(plant.thruster_names)
    if not (
        np.allclose(limits[:n_t], sc.thrust_limit)
        and np.allclose(limits[n_t:], sc.joint_torque_limit)
    ):
        raise ScenarioError(
            f"{sc.source}: [actuators] limits ({sc.thrust_limit} N, {sc.joint_torque_limit} N m) "
            f"disagree with the robot description ({limits.tolist()})"
        )
    controller_model = plant.replace(
        inertia_scale=sc.inertia_scale, nonlinear_drag=sc.controller_nonlinear_drag
    )
    q_ref = configuration(plant, sc.base_position, sc.base_rpy, sc.joints)
    model, data = plant.model, plant.model.createData()
    if not model.existFrame(sc.end_effector_frame):
        raise ScenarioError(
            f"{sc.source}: tasks.end_effector_frame {sc.end_effector_frame!r} is no frame of "
            f"{plant.name!r}"
        )
    pin.framesForwardKinematics(model, data, q_ref)
    tip = data.oMf[model.getFrameId(sc.end_effector_frame)]
    p_ref, R_ref = tip.translation.copy(), tip.rotation.copy()
    joint_names = [model.names[j] for j in range(2, model.njoints)]
    tasks = {
        "ee_position": FramePositionTask(sc.end_effector_frame, name="ee_position"),
        "ee_orientation": FrameOrientationRPYTask(
            sc.end_effector_frame, R_ref=R_ref, name="ee_orientation"
        ),
        "joints": JointTask(joint_names, name="joints"),
    }
    stack = TaskStack(model, [tasks[name] for name in sc.task_order])
    t1 = sc.hold
    t2 = t1 + sc.forward
    t3 = t2 + sc.back
    references: dict[str, Reference] = {
        "ee_position": PiecewiseQuinticReference(
            [0.0, t1, t2, t3], [p_ref, p_ref, p_ref + sc.ee_displacement, p_ref]
        ),
        "ee_orientation": ConstantReference(np.zeros(3)),
        "joints": PiecewiseQuinticReference(
            [0.0, t1, t2], [sc.joints, sc.joints, sc.c_shape_joints]
        ),
    }
    q0 = configuration(
        plant, sc.base_position + sc.base_position_offset, sc.base_rpy, sc.joints + sc.joint_offset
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
        ee_position_ref=p_ref,
        R_ref=R_ref,
    )


def run_law(
    setup: StudySetup,
    law: str,
    *,
    progress: bool | None = None,
    callback: Callable[[float], None] | None = None,
    fast: bool = True,
    simulator: Simulator | None = None,
) -> tuple[SimulationResult, float]:
    """Simulate the scenario under ``law``; returns the result and the wall time [s].

    ``fast`` (default): compiled controller, plant and allocation; ``fast=False``: the NumPy
    backends (the readable reference implementations).
    ``simulator``: a prebuilt one (e.g. :func:`eelume.study._fast.fast_simulator`)."""
    sc = setup.scenario
    plant = setup.plant if fast else setup.plant.replace(backend="numpy")
    sim = simulator or Simulator(
        plant,
        setup.controller(law, backend="compiled" if fast else "numpy"),
        dt=sc.dt,
        control_period=None if sc.continuous else sc.control_period,
        continuous=sc.continuous,
        allocator=Allocator(
            plant.actuator_limits,
            names=plant.actuator_names,
            saturation=sc.saturation,
            backend=plant.backend,
        ),
    )
    fast = sim.plant.backend == "compiled"
    start = time.perf_counter()
    result = sim.run(
        setup.q0, setup.v0, sc.duration, progress=progress, label=f"{law:>12}", callback=callback
    )
    wall = time.perf_counter() - start
    result.metadata.update(
        {"law": law, "scenario": sc.name, "tasks": list(sc.task_order), "fast": fast}
    )
    return result, wall


def task_errors(result: SimulationResult, task_order: tuple[str, ...]) -> dict[str, np.ndarray]:
    """||x~_i(t)|| per task [m or rad], from the controller's logged diagnostics."""
    return {
        name: np.linalg.norm(result.diagnostics[f"x_tilde_{i + 1}"], axis=1)
        for i, name in enumerate(task_order)
    }


def _local_maxima(x: np.ndarray, floor: float) -> int:
    """Number of interior local maxima of x above ``floor`` (oscillations of an error norm)."""
    if x.size < 3:
        return 0
    peaks = (x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:]) & (x[1:-1] > floor)
    return int(peaks.sum())


def sliding_mode_stiffness(setup: StudySetup) -> list[float]:
    """Per level, the fastest rate [1/s] of the smoothed sliding-mode term at the start:
    max_j K_S,ij / (eps lambda_min(Mbar_i)), the slope of K_S s/(|s| + eps) at s = 0 over
    the level's smallest task-space inertia. A sampled loop is stable only if rate * dt < 2."""
    sc = setup.scenario
    controller = setup.controller("sliding_mode", backend="numpy")  # its chain is read
    controller.command(0.0, setup.q0, setup.v0)
    rates = []
    for name, Mbar in zip(sc.task_order, controller.chain.Mbar_blocks, strict=True):
        lam_min = float(np.linalg.eigvalsh(Mbar).min())
        rates.append(float(sc.gains[name].K_S.max() / (sc.sign_epsilon * lam_min)))
    return rates


def law_metrics(
    result: SimulationResult, sc: Scenario, n_thrusters: int, wall_time: float
) -> dict[str, object]:
    """The per-law block of ``metrics.json`` (see issue 5 / README)."""
    after = result.t >= sc.motion_start - 1e-12
    if not after.any():  # run shorter than the transient: report the last sample
        after[-1] = True
    errors = task_errors(result, sc.task_order)
    tasks = {}
    for name, err in errors.items():
        tail = err[after]
        head = err[~after] if (~after).any() else err[:1]
        tasks[name] = {
            "rms_after_transient": float(np.sqrt(np.mean(tail**2))),
            "max_after_transient": float(tail.max()),
            "final": float(err[-1]),
            # beyond the schema: the transient itself
            "max_transient": float(head.max()),
            "at_motion_start": float(err[np.argmax(after)]),
            "local_maxima_transient": _local_maxima(head, floor=1e-3),
        }
    return {
        "tasks": tasks,
        # commanded (allocated, before saturation): what the law asks of the actuators
        "max_thrust_N": float(np.abs(result.u_cmd[:, :n_thrusters]).max()),
        "max_joint_torque_Nm": float(np.abs(result.u_cmd[:, n_thrusters:]).max()),
        "max_thrust_after_transient_N": float(np.abs(result.u_cmd[after, :n_thrusters]).max()),
        # RMS over time of the Euclidean norm of the applied thrusts / joint torques
        "rms_thrust_after_transient_N": float(
            np.sqrt(np.mean(np.sum(result.u[after, :n_thrusters] ** 2, axis=1)))
        ),
        "rms_joint_torque_after_transient_Nm": float(
            np.sqrt(np.mean(np.sum(result.u[after, n_thrusters:] ** 2, axis=1)))
        ),
        "max_joint_torque_after_transient_Nm": float(
            np.abs(result.u_cmd[after, n_thrusters:]).max()
        ),
        "saturated_fraction": result.saturated_fraction,
        # mean over the samples after the transient of the largest change of an applied
        # thrust from one sample to the next [N]: ~0 for a smooth law, large when it chatters
        "chattering_N_per_step": float(
            np.abs(np.diff(result.u[after, :n_thrusters], axis=0)).max(axis=1).mean()
        )
        if after.sum() > 1
        else 0.0,
        "wall_time_s": wall_time,
    }
