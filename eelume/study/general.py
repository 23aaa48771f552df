"""The stack study (``kind = "stack"``, ``eelume run SCENARIO``): any robot, any task stack
declared in the file.

A *stack scenario* (``format = "eelume-scenario/1"``, ``kind = "stack"``, or ``"interaction"``
for the interaction study on its stack, :mod:`eelume.study.interaction`) holds these tables:

* ``[robot]``: ``urdf`` = a named robot (:data:`eelume.model.robots.NAMED_ROBOTS`) or a URDF path
  (relative to the file), optional ``sidecar`` (default: the shipped one or
  ``<stem>.hydro.toml`` beside the URDF);
* ``[simulation]``, ``[reference_configuration]``, ``[initial_state]``, ``[controller]``,
  ``[controller_model]``, optional ``[sensing]``: the keys of the paper format;
* ``[actuators]``: ``saturation`` only (the limits are the robot description's);
* ``[[stack.task]]``, one per priority level, highest first: ``name``; ``type`` one of
  :data:`TASK_TYPES`; ``frame`` (frame tasks) or ``joints`` (joint names; default every 1-DoF
  joint); the gains ``K``, ``D`` (diagonals), ``lambda``, ``K_S`` (docs/control.md, Tables
  I-II); the reference: the task's value at the reference configuration, held, unless
  ``times_s`` and ``offsets_m`` (position, CoM: m) or ``offsets_deg`` (orientation: RPY of
  R_ref^T R, joints) give quintic rest-to-rest moves through the reference value plus each
  offset. Orientation tasks are RPY of R_ref^T R (R_ref: the reference configuration's), so
  their reference value is 0.

The stack scenario becomes a :class:`~eelume.study.scenario.Scenario` (its paper-only tables,
``trajectory`` and the limits of ``actuators``, are None; ``tasks.order`` names the
``[[stack.task]]`` entries) and a
:class:`~eelume.study.setup.StudySetup`, so the simulation, the laws, the allocator and the
per-law metrics are those of the study (:mod:`eelume.study.runner`,
:func:`eelume.study.metrics.law_metrics`). A run writes ``<law>.npz``, ``metrics.json``,
``fig3`` (task errors), ``fig4`` (actuators) and ``report.md`` into one run directory
(:class:`StackStudy` through :func:`eelume.study.study.run_study`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from controllers.references import ConstantReference, PiecewiseQuinticReference, Reference
from eelume.errors import EelumeError, ScenarioError
from eelume.model.robots import NAMED_ROBOTS, load_vehicle
from eelume.model.vehicle import VehicleModel
from eelume.sim.result import RESULT_SUFFIX, SimulationResult
from eelume.study.metrics import law_metrics
from eelume.study.runner import run_law
from eelume.study.scenario import (
    COMMON_TABLES,
    SIMULATION_KEYS,
    LevelGainsSpec,
    Scenario,
    Tasks,
    check_format,
    parse_common,
    parse_level_gains,
)
from eelume.study.setup import StudySetup, at_rest, configuration
from eelume.study.study import Study, Variant, run_study
from eelume.toml_reader import TomlReader
from tasks import (
    BaseOrientationTask,
    BasePositionTask,
    CenterOfMassTask,
    FrameOrientationRPYTask,
    FramePositionTask,
    JointTask,
    Task,
    TaskStack,
)

__all__ = [
    "TASK_TYPES",
    "StackScenario",
    "StackStudy",
    "TaskSpec",
    "build_stack_setup",
    "load_stack_scenario",
    "run_stack",
]

TASK_TYPES = (
    "frame_position",
    "frame_orientation",
    "joints",
    "com",
    "base_position",
    "base_orientation",
)
#: the kinds of study a stack scenario file may name (its ``kind`` key)
STACK_KINDS = ("stack", "interaction")
_ANGULAR = ("frame_orientation", "base_orientation", "joints")
_TOP = COMMON_TABLES | {"stack"}
_TASK_KEYS = {"name", "type", "frame", "joints", "K", "D", "lambda", "K_S", "times_s"}


@dataclass(frozen=True)
class TaskSpec:
    """One ``[[stack.task]]``: what it controls, its gains, its reference moves (offsets in
    the task's units, m or rad, one row per time of ``times``)."""

    name: str
    type: str
    frame: str
    joints: tuple[str, ...]
    gains: LevelGainsSpec
    times: tuple[float, ...]
    offsets: np.ndarray


@dataclass(frozen=True)
class StackScenario:
    """A parsed stack scenario: the study's :class:`Scenario` fields, the robot, the stack."""

    scenario: Scenario
    robot: str
    sidecar: str | None
    tasks: tuple[TaskSpec, ...]


def load_stack_scenario(path: str | Path) -> StackScenario:
    """Read and validate a stack scenario (module doc); errors name the file and the key."""
    r = TomlReader(Path(path), ScenarioError, "scenario")
    doc = r.doc
    check_format(r, doc, _TOP, STACK_KINDS)
    robot_t = r.table(doc, "robot")
    r.no_unknown(robot_t, {"urdf", "sidecar"}, "robot")
    robot = r.get(robot_t, "urdf", str, "robot.urdf")
    if robot not in NAMED_ROBOTS:
        robot = str(r.file_path(robot_t, "urdf", "robot.urdf"))
    sidecar = None
    if "sidecar" in robot_t:
        sidecar = str(r.file_path(robot_t, "sidecar", "robot.sidecar"))

    common = parse_common(
        r, doc, simulation_keys=SIMULATION_KEYS, joint_bound_deg=360, limits=False
    )
    tasks = load_stack(r, doc)
    sc = Scenario(
        **common,
        robot=robot,
        tasks=Tasks(order=tuple(t.name for t in tasks)),
        gains={t.name: t.gains for t in tasks},
    )
    return StackScenario(sc, robot, sidecar, tasks)


def load_stack(r: TomlReader, doc: dict) -> tuple[TaskSpec, ...]:
    """The ``[[stack.task]]`` array (module doc); dimensions of the gains are checked against
    the task type here (frame and joint names: when the stack is built on the robot)."""
    stack = r.table(doc, "stack")
    r.no_unknown(stack, {"task"}, "stack")
    entries = r.get(stack, "task", list, "stack.task")
    if not entries or not all(isinstance(e, dict) for e in entries):
        raise r.fail("key 'stack.task' must be an array of tables ([[stack.task]]), one per level")
    out: list[TaskSpec] = []
    for i, e in enumerate(entries, start=1):
        where = f"stack.task[{i}]"
        kind = r.get(e, "type", str, f"{where}.type")
        if kind not in TASK_TYPES:
            raise r.fail(f"key '{where}.type' must be one of {list(TASK_TYPES)}, got {kind!r}")
        unit = "offsets_deg" if kind in _ANGULAR else "offsets_m"
        r.no_unknown(e, _TASK_KEYS | {unit}, where)
        name = r.get(e, "name", str, f"{where}.name")
        if name in {t.name for t in out}:
            raise r.fail(f"key '{where}.name': task name {name!r} is used twice")
        frame = ""
        if kind.startswith("frame_"):
            frame = r.get(e, "frame", str, f"{where}.frame")
            if not frame:
                raise r.fail(f"key '{where}.frame' must name a frame of the robot, got ''")
        elif "frame" in e:
            raise r.fail(f"key '{where}.frame': a {kind} task has no frame")
        joints: tuple[str, ...] = ()
        if "joints" in e:
            if kind != "joints":
                raise r.fail(f"key '{where}.joints': only a joints task names joints")
            joints = tuple(r.get(e, "joints", list, f"{where}.joints"))
            if not joints or not all(isinstance(j, str) for j in joints):
                raise r.fail(f"key '{where}.joints' must be a non-empty list of joint names")
        dim = len(joints) if kind == "joints" and joints else (3 if kind != "joints" else None)
        K_raw = r.get(e, "K", list, f"{where}.K")
        n = dim if dim is not None else len(K_raw)
        gains = parse_level_gains(r, e, n, where)
        times: tuple[float, ...] = ()
        offsets = np.zeros((0, n))
        if ("times_s" in e) != (unit in e):
            raise r.fail(f"{where}: give both 'times_s' and '{unit}' (or neither: hold)")
        if "times_s" in e:
            n_times = len(r.get(e, "times_s", list, f"{where}.times_s"))
            times = tuple(r.vector(e, "times_s", n_times, f"{where}.times_s"))
            if not times:
                raise r.fail(f"key '{where}.times_s' must list at least one time [s]")
            rows = r.get(e, unit, list, f"{where}.{unit}")
            if len(rows) != len(times):
                raise r.fail(f"key '{where}.{unit}' needs one row per time ({len(times)})")
            offsets = _rows(r, rows, n, f"{where}.{unit}")
            if unit == "offsets_deg":
                offsets = np.radians(offsets)
            if np.any(np.diff(times) <= 0) or times[0] < 0:
                raise r.fail(f"key '{where}.times_s' must increase from >= 0 s")
        out.append(TaskSpec(name, kind, frame, joints, gains, times, offsets))
    return tuple(out)


def _rows(r: TomlReader, rows: list, n: int, key: str) -> np.ndarray:
    try:
        arr = np.array(rows, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise r.fail(f"key '{key}' must be rows of {n} numbers ({exc})") from exc
    if arr.ndim != 2 or arr.shape[1] != n or not np.all(np.isfinite(arr)):
        raise r.fail(f"key '{key}' must be rows of {n} finite numbers, got shape {arr.shape}")
    return arr


def _task(spec: TaskSpec, model: pin.Model, data: pin.Data, q_ref: np.ndarray) -> Task:
    if spec.type == "frame_position":
        return FramePositionTask(spec.frame, name=spec.name)
    if spec.type == "frame_orientation":
        R = data.oMf[model.getFrameId(spec.frame)].rotation.copy()
        return FrameOrientationRPYTask(spec.frame, R_ref=R, name=spec.name)
    if spec.type == "joints":
        if spec.joints:
            return JointTask(spec.joints, name=spec.name)
        return JointTask.all_joints(model, name=spec.name)
    if spec.type == "com":
        return CenterOfMassTask(name=spec.name)
    if spec.type == "base_position":
        return BasePositionTask(name=spec.name)
    R_base = pin.Quaternion(q_ref[3:7]).toRotationMatrix()
    return BaseOrientationTask(R_ref=R_base, name=spec.name)


def build_stack_setup(spec: StackScenario, plant: VehicleModel | None = None) -> StudySetup:
    """Plant, controller model, task stack, references and initial state of a stack scenario."""
    sc = spec.scenario
    plant = plant if plant is not None else load_vehicle(spec.robot, spec.sidecar)
    if not plant.floating:
        raise ScenarioError(f"{sc.source}: the runner needs a floating-base vehicle")
    ref = sc.reference_configuration
    if ref.joints.shape != (plant.nv - 6,):
        raise ScenarioError(
            f"{sc.source}: key 'reference_configuration.joints_deg' gives {ref.joints.size} "
            f"joint angles, robot {plant.name!r} has {plant.nv - 6} joints"
        )
    q_ref = configuration(plant, ref.base_position, ref.base_rpy, ref.joints)
    model = plant.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q_ref)
    for t in spec.tasks:
        if t.frame and not model.existFrame(t.frame):
            raise ScenarioError(
                f"{sc.source}: task {t.name!r}: no frame {t.frame!r} in {plant.name!r}"
            )
    try:
        tasks = [_task(t, model, data, q_ref) for t in spec.tasks]
        stack = TaskStack(model, tasks)
    except EelumeError as exc:
        raise ScenarioError(f"{sc.source}: [stack]: {exc}") from exc
    dims = [task.dim for task in stack.tasks]
    if sum(dims) != plant.nv:
        raise ScenarioError(
            f"{sc.source}: [stack] dimensions {dict(zip(sc.tasks.order, dims, strict=True))} sum "
            f"to {sum(dims)}, the robot has nv = {plant.nv} (Assumption 2: sum m_i = n)"
        )
    x_ref = stack.evaluate(q_ref, np.zeros(plant.nv)).x
    references: dict[str, Reference] = {}
    for t, task, x0 in zip(spec.tasks, stack.tasks, x_ref, strict=True):
        if t.gains.K.size != task.dim:
            raise ScenarioError(
                f"{sc.source}: task {t.name!r} has dimension {task.dim}, its gains {t.gains.K.size}"
            )
        x0 = np.array(x0, dtype=float)
        if t.times:
            points = [x0] + [x0 + row for row in t.offsets]
            references[t.name] = PiecewiseQuinticReference([0.0, *t.times], points)
        else:
            references[t.name] = ConstantReference(x0)
    controller_model = plant.replace(
        inertia_scale=sc.controller_model.inertia_scale,
        nonlinear_drag=sc.controller_model.nonlinear_drag,
    )
    first_frame = next((t.frame for t in spec.tasks if t.frame), "")
    p_ref = data.oMf[model.getFrameId(first_frame)].translation.copy() if first_frame else q_ref[:3]
    R_ref = data.oMf[model.getFrameId(first_frame)].rotation.copy() if first_frame else np.eye(3)
    return at_rest(sc, plant, controller_model, stack, references, q_ref, p_ref, R_ref)


class StackStudy(Study):
    """A stack scenario's study: every law on its robot and task stack, serially; results
    ``<law>.npz``, ``metrics.json``, ``fig3`` (task errors), ``fig4`` (actuators) and
    ``report.md`` (module doc)."""

    kind = "stack"

    def __init__(self, spec: StackScenario) -> None:
        super().__init__(spec.scenario)
        self.spec = spec

    @classmethod
    def load(cls, path: str | Path) -> StackStudy:
        """The study of the stack scenario file ``path``."""
        return cls(load_stack_scenario(path))

    def with_scenario(self, sc: Scenario) -> StackStudy:
        """The same study on scenario ``sc``."""
        return StackStudy(replace(self.spec, scenario=sc))

    def build_setup(self) -> StudySetup:
        """The scenario's :class:`~eelume.study.setup.StudySetup`."""
        return build_stack_setup(replace(self.spec, scenario=self.scenario))

    def variants(self) -> list[Variant]:
        """One variant per entry of the study's list, saved as ``<variant>.npz``."""
        return [
            Variant(law, self.scenario, f"{law}{RESULT_SUFFIX}")
            for law in self.scenario.controller.laws
        ]

    def inputs(self, backend: str) -> dict[str, Any]:
        """The manifest's inputs: the scenario, the laws, the time stepping, the backend."""
        laws = list(self.scenario.controller.laws)
        return self.manifest_inputs(backend, robot=self.spec.robot, laws=laws)

    def simulate(
        self, variant: Variant, backend: str, final_out: Path, **options: Any
    ) -> tuple[SimulationResult, float]:
        """Simulate one variant on ``backend`` (module doc)."""
        return run_law(self.setup, variant.name, backend=backend, **options)

    def metrics(
        self, results: dict[str, SimulationResult], walls: dict[str, float], backend: str
    ) -> dict[str, Any]:
        """``metrics.json`` (module doc)."""
        sc, plant = self.scenario, self.setup.plant
        n_t = len(plant.thruster_names)
        B0 = plant.actuator_matrix(self.setup.q0)
        joint_limits = plant.actuator_limits[n_t:]
        return {
            "scenario": sc.name,
            "robot": plant.name,
            "duration_s": sc.simulation.duration,
            "dt_s": sc.simulation.dt,
            "motion_start_s": sc.simulation.motion_start,
            "saturation": sc.actuators.saturation,
            "tasks": [
                {"name": t.name, "type": t.type, "dim": int(t.gains.K.size)}
                for t in self.spec.tasks
            ],
            "limits": {
                "thrust_N": float(plant.actuator_limits[:n_t].max()) if n_t else None,
                "joint_torque_Nm": [
                    None if not math.isfinite(x) else float(x) for x in joint_limits
                ],
            },
            "laws": {
                v.name: law_metrics(results[v.file], sc, n_t, walls[v.file])
                for v in self.variants()
            },
            "numerics": {
                "sigma_min_B_base": float(np.linalg.svd(B0[:6, :n_t], compute_uv=False).min())
                if n_t
                else 0.0,
            },
        }

    def figures(
        self, results: dict[str, SimulationResult], metrics: dict[str, Any], out: Path
    ) -> list[Callable[[], Any]]:
        """The figure jobs (module doc)."""
        from eelume.study.figures import fig3, fig4

        plant = self.setup.plant
        n_t = len(plant.thruster_names)
        limits = plant.actuator_limits
        joint = limits[n_t:]
        plot_sc = _with_limits(
            self.scenario, float(limits[:n_t].max()) if n_t else 1.0, joint[np.isfinite(joint)]
        )
        kinds = {t.name: (t.type, t.frame) for t in self.spec.tasks}  # panels' titles, units
        by_law = {v.name: results[v.file] for v in self.variants()}
        return [
            lambda: fig3(by_law, plot_sc, out, kinds=kinds),
            lambda: fig4(by_law, plot_sc, n_t, out),
        ]

    def report(self, metrics: dict[str, Any]) -> str:
        """``report.md`` from the metrics."""
        return render_stack_report(metrics)

    def replays(self) -> list[str]:
        """None: a stack study writes no replays (``eelume run --meshcat`` refuses it)."""
        return []


def run_stack(
    spec: StackScenario, out: Path, *, backend: str = "compiled", progress: bool | None = None
) -> dict[str, Any]:
    """Run every law of a stack scenario (:class:`StackStudy`) into ``out`` with
    :func:`~eelume.study.study.run_study`; returns the metrics."""
    return run_study(StackStudy(spec), out, backend=backend, progress=progress)


def _with_limits(sc: Scenario, thrust: float, joint: np.ndarray) -> Scenario:
    """The scenario with the limits fig4 draws (the largest finite joint limit)."""
    torque = float(joint.max()) if joint.size else 1.0
    return sc.replace(actuators={"thrust_limit": thrust, "joint_torque_limit": torque})


def render_stack_report(metrics: dict[str, Any]) -> str:
    """``report.md`` of a stack run: per law and task, the errors after the transient."""
    lines = [
        f"# {metrics['scenario']} ({metrics['robot']})",
        "",
        f"{metrics['duration_s']:g} s at dt = {1e3 * metrics['dt_s']:g} ms; the transient ends "
        f"at {metrics['motion_start_s']:g} s; saturation {metrics['saturation']!r}; "
        f"sigma_min of the base thruster block at the start: "
        f"{metrics['numerics']['sigma_min_B_base']:.3g}.",
        "",
        "Task stack (priority order): "
        + ", ".join(f"{t['name']} ({t['type']}, {t['dim']})" for t in metrics["tasks"])
        + ".",
        "",
        "| law | task | max after transient | RMS after transient | final |",
        "|---|---|---|---|---|",
    ]
    for law, m in metrics["laws"].items():
        when = "" if m["transient_over"] else " (run shorter than the transient: last sample)"
        for name, t in m["tasks"].items():
            lines.append(
                f"| {law}{when} | {name} | {t['max_after_transient']:.4g} | "
                f"{t['rms_after_transient']:.4g} | {t['final']:.4g} |"
            )
    lines += [
        "",
        "| law | max thrust [N] | max joint torque [N m] | saturated |",
        "|---|---|---|---|",
    ]
    for law, m in metrics["laws"].items():
        lines.append(
            f"| {law} | {m['max_thrust_N']:.1f} | {m['max_joint_torque_Nm']:.2f} | "
            f"{100 * m['saturated_fraction']:.1f} % |"
        )
    lines += ["", "Units: m for positions, rad for orientations and joints.", ""]
    return "\n".join(lines)
