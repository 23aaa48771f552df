"""Scenario files (TOML, format ``eelume-scenario/1``): every number of a simulation study.

The paper's study (Section VI, docs/control.md) ships as ``eelume/study/scenarios/paper.toml``
and is the default of ``eelume paper``; users pass their own file with ``--scenario``. A file
names its study with ``kind`` (:mod:`eelume.study.kinds`): the paper format serves the kinds
:data:`PAPER_FORMAT_KINDS` (``eelume run FILE`` runs any of them). Units are
in the key names (``_s``, ``_m``, ``_deg``, ``_N``, ``_Nm``); ranges are checked so that a value in
the wrong unit (milliseconds for seconds, radians for degrees) is caught, and every error names the
file and the key.

The parsed :class:`Scenario` is nested like the file: one frozen dataclass per table
(:class:`Simulation` for ``[simulation]``, :class:`ReferenceConfiguration`,
:class:`InitialState`, :class:`Trajectory`, :class:`Tasks`, :class:`ControllerSpec`,
:class:`ControllerModelSpec`, :class:`Actuators`, ...), its fields the table's keys without
their unit suffix (``sc.simulation.dt`` is ``[simulation] dt_s``). A stack file
(:mod:`eelume.study.general`) shares the reader of the common tables and leaves the paper-only
parts None.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Set
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from eelume.errors import ScenarioError
from eelume.model.actuators import SATURATION_MODES
from eelume.sim.sensing import Sensing
from eelume.study.kinds import check_kind
from eelume.study.variations import TABLES as VARIATION_TABLES
from eelume.study.variations import (
    Disturbance,
    ModelErrors,
    PlantVariation,
    parse_disturbance,
    parse_model_errors,
    parse_plant,
)
from eelume.toml_reader import TomlReader

__all__ = [
    "DEFAULT_SCENARIO",
    "LAWS",
    "Actuators",
    "ContinuousStudy",
    "ControllerModelSpec",
    "ControllerSpec",
    "InitialState",
    "LevelGainsSpec",
    "ReferenceConfiguration",
    "Scenario",
    "Simulation",
    "Tasks",
    "Trajectory",
    "load_scenario",
    "parse_scenario",
]

FORMAT = "eelume-scenario/1"
DEFAULT_SCENARIO = Path(__file__).resolve().parent / "scenarios" / "paper.toml"
LAWS = ("impedance", "sliding", "sliding_mode")
TASKS = ("ee_position", "ee_orientation", "joints")
#: the top-level keys of every scenario format (paper and stack, eelume.study.general)
COMMON_TABLES = frozenset(
    {
        "format",
        "kind",
        "name",
        "description",
        "robot",
        "simulation",
        "reference_configuration",
        "initial_state",
        "controller",
        "controller_model",
        "actuators",
        "sensing",
        "interaction",  # the interaction studies' table (eelume.study.interaction, .docking)
    }
)
#: the paper format's own top-level keys (with the variation tables of
#: :mod:`eelume.study.variations`)
PAPER_TABLES = frozenset(
    {"trajectory", "tasks", "gains", *VARIATION_TABLES, "actuator_dynamics", "continuous_study"}
)
#: the kinds of study a paper-format file may name (its ``kind`` key, eelume.study.registry)
PAPER_FORMAT_KINDS = ("paper", "interaction", "docking")


@dataclass(frozen=True)
class LevelGainsSpec:
    """Gains of one level as written in the file (diagonals; lambda scalar)."""

    K: np.ndarray
    D: np.ndarray
    lam: float
    K_S: np.ndarray

    def as_mapping(self) -> dict[str, object]:
        """The gains by their file names (``K``, ``D``, ``lambda``, ``K_S``)."""
        return {"K": self.K, "D": self.D, "lambda": self.lam, "K_S": self.K_S}


@dataclass(frozen=True)
class ContinuousStudy:
    """The optional table ``[continuous_study]``: ``eelume paper`` also runs every law in
    continuous time -- the controller evaluated at every RK4 stage, the time of the paper's
    analysis -- with the step of each law chosen for its fastest closed-loop rate
    (:mod:`eelume.study.continuous`)."""

    #: the largest RK4 step [s]; a law's step is dt / n, n the smallest integer giving
    #: rate * dt / n <= max_rate_dt
    dt: float
    #: bound on (the law's fastest rate [1/s]) x (its step [s]); RK4 is stable on the
    #: negative real axis up to 2.785
    max_rate_dt: float
    #: logging period [s] (a multiple of every law's step: the per-interval min/max of the
    #: actuator signals are kept, eelume.sim.logs)
    log_period: float


@dataclass(frozen=True)
class Simulation:
    """The table ``[simulation]`` (times in seconds)."""

    #: ``duration_s``: simulated time [s]
    duration: float
    #: ``dt_s``: the RK4 step [s]
    dt: float
    #: ``control_period_s``: the sampled controller's period [s] (a multiple of dt)
    control_period: float
    #: ``continuous_control``: the controller evaluated at every RK4 stage
    continuous: bool
    #: ``motion_start_s``: start of the reference motion [s] (metrics are taken after it)
    motion_start: float
    #: optional ``divergence_error_m``: a run whose top-task error exceeds it [m] has lost the
    #: top task and stops with a DivergenceError (None: no such check; paper format only)
    divergence_error: float | None = None
    #: optional ``log_period_s``: the logging period [s] (None: every step; paper format only)
    log_period: float | None = None


@dataclass(frozen=True)
class ReferenceConfiguration:
    """The table ``[reference_configuration]``: the configuration the references start from."""

    #: ``base_position_m``: base position in the world frame [m]
    base_position: np.ndarray
    #: ``base_rpy_deg``: base roll, pitch, yaw [rad here, degrees in the file]
    base_rpy: np.ndarray
    #: ``joints_deg``: joint angles [rad here, degrees in the file]
    joints: np.ndarray


@dataclass(frozen=True)
class InitialState:
    """The table ``[initial_state]``: the start's offset from the reference configuration."""

    #: ``base_position_offset_m`` [m]
    base_position_offset: np.ndarray
    #: ``joint_offset_deg``: added to every joint [rad here, degrees in the file]
    joint_offset: float


@dataclass(frozen=True)
class Trajectory:
    """The paper format's table ``[trajectory]`` (Section VI): the end effector moves by
    ``ee_displacement`` and back, the joints to the C shape (quintic rest-to-rest moves)."""

    #: ``hold_s``: rest before the motion [s]
    hold: float
    #: ``forward_s``: duration of the move out [s]
    forward: float
    #: ``back_s``: duration of the move back [s]
    back: float
    #: ``ee_displacement_m``: the end effector's displacement in the world frame [m]
    ee_displacement: np.ndarray
    #: ``c_shape_joints_deg``: the joints' target [rad here, degrees in the file]
    c_shape_joints: np.ndarray


@dataclass(frozen=True)
class Tasks:
    """The task stack's priority order, highest first: the paper format's table ``[tasks]``,
    or the names of a stack file's ``[[stack.task]]`` entries."""

    #: ``order``: the task names, highest priority first
    order: tuple[str, ...]
    #: ``end_effector_frame``: the paper's end-effector frame (None: a stack file, whose frame
    #: tasks name their own frames)
    end_effector_frame: str | None = None


@dataclass(frozen=True)
class ControllerSpec:
    """The table ``[controller]``."""

    #: ``laws``: the laws run, in order (from :data:`LAWS`)
    laws: tuple[str, ...]
    #: ``sign_epsilon``: the sgn smoothing eps of the sliding laws (docs/control.md)
    sign_epsilon: float
    #: ``feedforward``: ``"desired"`` or ``"off"``
    feedforward: str


@dataclass(frozen=True)
class ControllerModelSpec:
    """The table ``[controller_model]``: the controller's model of the vehicle."""

    #: ``inertia_scale``: factor on the controller model's inertia
    inertia_scale: float
    #: ``nonlinear_drag``: the controller model has the quadratic drag
    nonlinear_drag: bool


@dataclass(frozen=True)
class Actuators:
    """The table ``[actuators]``: the allocator's saturation mode and, in the paper format,
    the actuator limits the robot description must agree with (None in a stack file: the
    limits are the robot description's)."""

    #: ``saturation``: one of :data:`eelume.model.actuators.SATURATION_MODES`
    saturation: str
    #: ``thrust_limit_N`` [N]
    thrust_limit: float | None = None
    #: ``joint_torque_limit_Nm`` [N m]
    joint_torque_limit: float | None = None


@dataclass(frozen=True)
class Scenario:
    """A parsed, validated scenario; its fields mirror the file's tables (angles here are in
    radians, times in seconds). The paper-only tables (``trajectory``, the limits of
    ``actuators``) are None for a stack file (eelume.study.general)."""

    source: str
    name: str
    description: str
    #: ``[robot] urdf``: "eelume" or a URDF path
    robot: str
    simulation: Simulation
    reference_configuration: ReferenceConfiguration
    initial_state: InitialState
    tasks: Tasks
    controller: ControllerSpec
    controller_model: ControllerModelSpec
    #: per task name: its gains (``[gains.<task>]`` or a ``[[stack.task]]`` entry)
    gains: dict[str, LevelGainsSpec]
    actuators: Actuators
    #: ``[trajectory]`` (the paper format; None: a stack file)
    trajectory: Trajectory | None = None
    #: what the controller sees (optional table [sensing]; default: the true state)
    sensing: Sensing = field(default_factory=Sensing)
    #: the true plant's drag error and ocean current (optional table [plant])
    plant: PlantVariation = field(default_factory=PlantVariation)
    #: per-term errors of the controller's model (optional table [model_errors])
    model_errors: ModelErrors = field(default_factory=ModelErrors)
    #: a generalized force added in the plant (optional table [disturbance])
    disturbance: Disturbance | None = None
    #: actuator dynamics of the plant (optional table [actuator_dynamics]): None = off (the
    #: paper); else the values that replace the sidecar's [actuators.dynamics] ones (names of
    #: eelume.model.actuator_dynamics.ActuatorDynamicsParameters; {} = the sidecar's values)
    actuator_dynamics: dict[str, float | bool] | None = None
    #: optional [continuous_study]: the continuous-time study beside the sampled one (None: none)
    continuous_study: ContinuousStudy | None = None

    def replace(self, **changes: Any) -> Scenario:
        """A copy with fields replaced, not validated (:meth:`with_overrides` validates). A
        table's field given a mapping has only those of its fields replaced:
        ``sc.replace(simulation={"duration": 0.3}, actuators={"saturation": "priority"})``."""
        out: dict[str, Any] = {}
        for key, value in changes.items():
            current = getattr(self, key) if key in _FIELDS else None
            if isinstance(value, Mapping) and is_dataclass(current):
                value = dataclasses.replace(current, **value)  # type: ignore[type-var]
            out[key] = value
        return dataclasses.replace(self, **out)

    def with_overrides(
        self,
        *,
        duration: float | None = None,
        dt: float | None = None,
        laws: tuple[str, ...] | None = None,
        continuous: bool | None = None,
        control_period: float | None = None,
    ) -> Scenario:
        """A copy with command-line overrides applied and validated. A new ``dt`` keeps the
        control period if it is a multiple of it, else the controller runs every step."""
        sim = self.simulation
        changes: dict[str, Any] = {}
        if duration is not None:
            if not (math.isfinite(duration) and duration > 0):
                raise ScenarioError(f"--duration must be a positive number of seconds: {duration}")
            changes["duration"] = duration
        if dt is not None:
            if not (math.isfinite(dt) and 0 < dt <= 0.1):
                raise ScenarioError(f"--dt must be in (0, 0.1] s, got {dt}")
            changes["dt"] = dt
            if sim.control_period < dt or not _multiple(sim.control_period, dt):
                changes["control_period"] = dt
        if control_period is not None:
            step = changes.get("dt", sim.dt)
            if not (math.isfinite(control_period) and _multiple(control_period, step)):
                raise ScenarioError(
                    f"--control-period must be an integer multiple of dt = {step} s, "
                    f"got {control_period}"
                )
            changes["control_period"] = control_period
        controller = self.controller
        if laws is not None:
            bad = [law for law in laws if law not in LAWS]
            if bad or not laws:
                raise ScenarioError(f"--laws: unknown law(s) {bad}; choose from {list(LAWS)}")
            twice = sorted({law for law in laws if laws.count(law) > 1})
            if twice:
                raise ScenarioError(f"--laws: law(s) {twice} given more than once")
            controller = dataclasses.replace(controller, laws=tuple(laws))
        if continuous is not None:
            if continuous and control_period is not None:
                raise ScenarioError(
                    "--continuous evaluates the controller at every RK4 stage: it takes no "
                    "--control-period"
                )
            changes["continuous"] = continuous
        sim = dataclasses.replace(sim, **changes)
        if sim.log_period is not None and not _multiple(sim.log_period, sim.dt):
            raise ScenarioError(
                f"the scenario's log_period_s = {sim.log_period} s is not a multiple of "
                f"dt = {sim.dt} s"
            )
        if sim.log_period is not None and not _multiple(sim.duration, sim.log_period):
            raise ScenarioError(
                f"duration {sim.duration} s is not a whole number of logging periods "
                f"log_period_s = {sim.log_period} s"
            )
        steps = sim.duration / sim.dt
        if abs(steps - round(steps)) > 1e-6 * max(1.0, steps):
            raise ScenarioError(
                f"duration {sim.duration} s is not a whole number of steps dt = {sim.dt} s "
                f"({steps:.6g} steps); the run would simulate "
                f"{math.ceil(steps) * sim.dt:g} s"
            )
        if steps > MAX_STEPS:
            raise ScenarioError(
                f"duration {sim.duration} s at dt = {sim.dt} s is {steps:.3g} steps, above the "
                f"limit of {MAX_STEPS:.0e} (the logs of one law take ~0.1 MB per 100 steps)"
            )
        return dataclasses.replace(self, simulation=sim, controller=controller)


_FIELDS = frozenset(f.name for f in fields(Scenario))


#: The most RK4 steps a run may take (1e8 steps = 28 h simulated at 1 ms; its logs would take
#: ~100 GB): a larger duration is refused before anything is allocated.
MAX_STEPS = 1e8


def _multiple(period: float, dt: float) -> bool:
    n = round(period / dt)
    return n >= 1 and abs(n * dt - period) <= 1e-9 * period


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Read and validate a scenario file (default: the paper's study)."""
    r = TomlReader(Path(path) if path is not None else DEFAULT_SCENARIO, ScenarioError, "scenario")
    return parse_scenario(r)


def parse_scenario(r: TomlReader) -> Scenario:
    """Validate the scenario document of ``r`` (a file, or a document derived from one, as a
    sweep's samples: :meth:`TomlReader.from_document`)."""
    doc = r.doc
    check_format(r, doc, COMMON_TABLES | PAPER_TABLES, PAPER_FORMAT_KINDS)

    robot_t = r.table(doc, "robot")
    r.no_unknown(robot_t, {"urdf"}, "robot")
    robot = r.get(robot_t, "urdf", str, "robot.urdf")
    if robot != "eelume":
        urdf = r.file_path(robot_t, "urdf", "robot.urdf")
        if not urdf.is_file():
            raise r.fail(f"key 'robot.urdf': no URDF file at {urdf}")
        robot = str(urdf)

    common = parse_common(
        r,
        doc,
        simulation_keys=SIMULATION_KEYS | {"divergence_error_m", "log_period_s"},
        joint_bound_deg=180,
        limits=True,
    )
    n_joints = len(common["reference_configuration"].joints)

    traj = r.table(doc, "trajectory")
    r.no_unknown(
        traj,
        {"hold_s", "forward_s", "back_s", "ee_displacement_m", "c_shape_joints_deg"},
        "trajectory",
    )
    trajectory = Trajectory(
        hold=r.number(traj, "hold_s", "trajectory.hold_s", low=0, high=1e5),
        forward=r.number(traj, "forward_s", "trajectory.forward_s", low=1e-3, high=1e5),
        back=r.number(traj, "back_s", "trajectory.back_s", low=1e-3, high=1e5),
        ee_displacement=r.vector(traj, "ee_displacement_m", 3, "trajectory.ee_displacement_m"),
        c_shape_joints=_degrees(
            r, traj, "c_shape_joints_deg", n_joints, "trajectory.c_shape_joints_deg", 180
        ),
    )

    tasks_t = r.table(doc, "tasks")
    r.no_unknown(tasks_t, {"order", "end_effector_frame"}, "tasks")
    order = tuple(r.get(tasks_t, "order", list, "tasks.order"))
    if not all(isinstance(task, str) for task in order) or sorted(order) != sorted(TASKS):
        raise r.fail(f"key 'tasks.order' must be a permutation of {list(TASKS)}, got {list(order)}")
    ee_frame = r.get(tasks_t, "end_effector_frame", str, "tasks.end_effector_frame")

    gains_t = r.table(doc, "gains")
    r.no_unknown(gains_t, set(TASKS), "gains")
    dims = {"ee_position": 3, "ee_orientation": 3, "joints": n_joints}
    gains = {}
    for task in TASKS:
        g = r.table(gains_t, task, f"gains.{task}")
        r.no_unknown(g, {"K", "D", "lambda", "K_S"}, f"gains.{task}")
        gains[task] = parse_level_gains(r, g, dims[task], f"gains.{task}")

    actuator_dynamics = _actuator_dynamics(r, doc)
    return Scenario(
        **common,
        robot=robot,
        trajectory=trajectory,
        tasks=Tasks(order=order, end_effector_frame=ee_frame),
        gains=gains,
        plant=parse_plant(r, doc),
        model_errors=parse_model_errors(r, doc),
        disturbance=parse_disturbance(r, doc, 6 + n_joints),
        actuator_dynamics=actuator_dynamics,
        continuous_study=_continuous_study(r, doc),
    )


def check_format(r: TomlReader, doc: dict, tables: Set[str], kinds: tuple[str, ...]) -> None:
    """The top level of a scenario document: no key but ``tables``, ``format`` =
    :data:`FORMAT`, a ``kind`` from ``kinds``."""
    r.no_unknown(doc, tables, "top level")
    if r.get(doc, "format", str) != FORMAT:
        raise r.fail(f"key 'format' must be {FORMAT!r}")
    check_kind(r, kinds)


def parse_common(
    r: TomlReader, doc: dict, *, simulation_keys: Set[str], joint_bound_deg: float, limits: bool
) -> dict[str, Any]:
    """The :class:`Scenario` fields every scenario format reads alike, by field name: the
    source, ``name`` and ``description``, the tables [simulation] (its keys
    ``simulation_keys``, :func:`parse_simulation`), [reference_configuration] and
    [initial_state] (:func:`parse_start`), [controller] and [controller_model]
    (:func:`parse_control`), [actuators] (with the paper format's ``limits``,
    :func:`parse_actuators`) and [sensing] (:func:`parse_sensing`)."""
    simulation = parse_simulation(r, doc, simulation_keys)
    reference, initial = parse_start(r, doc, joint_bound_deg=joint_bound_deg)
    controller, controller_model = parse_control(r, doc)
    return {
        "source": str(r.path),
        "name": r.get(doc, "name", str),
        "description": r.get(doc, "description", str),
        "simulation": simulation,
        "reference_configuration": reference,
        "initial_state": initial,
        "controller": controller,
        "controller_model": controller_model,
        "actuators": parse_actuators(r, doc, limits=limits),
        "sensing": parse_sensing(r, doc),
    }


def _continuous_study(r: TomlReader, doc: dict) -> ContinuousStudy | None:
    """The optional [continuous_study] table (None when absent or ``enabled = false``)."""
    if "continuous_study" not in doc:
        return None
    t = r.table(doc, "continuous_study")
    r.no_unknown(t, {"enabled", "dt_s", "max_rate_dt", "log_period_s"}, "continuous_study")
    if not r.get(t, "enabled", bool, "continuous_study.enabled"):
        return None
    dt = r.number(t, "dt_s", "continuous_study.dt_s", low=1e-6, high=0.1)
    log_period = r.number(t, "log_period_s", "continuous_study.log_period_s", low=1e-6, high=10)
    if not _multiple(log_period, dt):
        raise r.fail("key 'continuous_study.log_period_s' must be an integer multiple of dt_s")
    return ContinuousStudy(
        dt=dt,
        max_rate_dt=r.number(t, "max_rate_dt", "continuous_study.max_rate_dt", low=0.01, high=2.78),
        log_period=log_period,
    )


#: the [simulation] keys of every scenario format (the paper format adds divergence_error_m
#: and log_period_s)
SIMULATION_KEYS = frozenset(
    {"duration_s", "dt_s", "control_period_s", "continuous_control", "motion_start_s"}
)


def parse_simulation(r: TomlReader, doc: dict, keys: Set[str] = SIMULATION_KEYS) -> Simulation:
    """The [simulation] table with the allowed ``keys``: duration [s], RK4 step dt [s],
    control period [s] (a multiple of dt), continuous control, start of the motion [s]; the
    optional divergence bound [m] and logging period [s] (a multiple of dt) when present."""
    sim = r.table(doc, "simulation")
    r.no_unknown(sim, keys, "simulation")
    duration = r.number(sim, "duration_s", "simulation.duration_s", low=1e-6, high=1e5)
    dt = r.number(sim, "dt_s", "simulation.dt_s", low=1e-6, high=0.1)
    period = r.number(sim, "control_period_s", "simulation.control_period_s", low=1e-6, high=1.0)
    if not _multiple(period, dt):
        raise r.fail("key 'simulation.control_period_s' must be an integer multiple of dt_s")
    continuous = r.get(sim, "continuous_control", bool, "simulation.continuous_control")
    motion_start = r.number(sim, "motion_start_s", "simulation.motion_start_s", low=0, high=1e5)
    log_period = None
    if "log_period_s" in sim:
        log_period = r.number(sim, "log_period_s", "simulation.log_period_s", low=1e-6, high=10)
        if not _multiple(log_period, dt):
            raise r.fail("key 'simulation.log_period_s' must be an integer multiple of dt_s")
    divergence = (
        r.number(sim, "divergence_error_m", "simulation.divergence_error_m", low=1e-6, high=1e3)
        if "divergence_error_m" in sim
        else None
    )
    return Simulation(
        duration=duration,
        dt=dt,
        control_period=period,
        continuous=continuous,
        motion_start=motion_start,
        divergence_error=divergence,
        log_period=log_period,
    )


def parse_start(
    r: TomlReader, doc: dict, joint_bound_deg: float
) -> tuple[ReferenceConfiguration, InitialState]:
    """[reference_configuration] and [initial_state]: base position [m] and RPY [deg -> rad],
    joint angles [deg -> rad] (|angle| <= ``joint_bound_deg``), the initial offsets."""
    ref = r.table(doc, "reference_configuration")
    r.no_unknown(ref, {"base_position_m", "base_rpy_deg", "joints_deg"}, "reference_configuration")
    n_joints = len(r.get(ref, "joints_deg", list, "reference_configuration.joints_deg"))
    init = r.table(doc, "initial_state")
    r.no_unknown(init, {"base_position_offset_m", "joint_offset_deg"}, "initial_state")
    where = "reference_configuration"
    reference = ReferenceConfiguration(
        base_position=r.vector(ref, "base_position_m", 3, f"{where}.base_position_m"),
        base_rpy=_degrees(r, ref, "base_rpy_deg", 3, f"{where}.base_rpy_deg", 180),
        joints=_degrees(r, ref, "joints_deg", n_joints, f"{where}.joints_deg", joint_bound_deg),
    )
    initial = InitialState(
        base_position_offset=r.vector(
            init, "base_position_offset_m", 3, "initial_state.base_position_offset_m"
        ),
        joint_offset=math.radians(
            r.number(init, "joint_offset_deg", "initial_state.joint_offset_deg", low=-90, high=90)
        ),
    )
    return reference, initial


def parse_control(r: TomlReader, doc: dict) -> tuple[ControllerSpec, ControllerModelSpec]:
    """[controller] (laws, sgn smoothing eps, feedforward) and [controller_model] (inertia
    scale, nonlinear drag)."""
    ctrl = r.table(doc, "controller")
    r.no_unknown(ctrl, {"laws", "sign_epsilon", "feedforward"}, "controller")
    laws = tuple(r.get(ctrl, "laws", list, "controller.laws"))
    if not laws or any(not isinstance(law, str) or law not in LAWS for law in laws):
        raise r.fail(f"key 'controller.laws' must list laws from {list(LAWS)}, got {list(laws)}")
    twice = sorted({law for law in laws if laws.count(law) > 1})
    if twice:
        raise r.fail(f"key 'controller.laws': law(s) {twice} given more than once")
    feedforward = r.get(ctrl, "feedforward", str, "controller.feedforward")
    if feedforward not in ("desired", "off"):
        raise r.fail("key 'controller.feedforward' must be 'desired' or 'off'")
    cm = r.table(doc, "controller_model")
    r.no_unknown(cm, {"inertia_scale", "nonlinear_drag"}, "controller_model")
    controller = ControllerSpec(
        laws=laws,
        sign_epsilon=r.number(ctrl, "sign_epsilon", "controller.sign_epsilon", low=1e-9, high=10),
        feedforward=feedforward,
    )
    model = ControllerModelSpec(
        inertia_scale=r.number(
            cm, "inertia_scale", "controller_model.inertia_scale", low=0.1, high=10
        ),
        nonlinear_drag=r.get(cm, "nonlinear_drag", bool, "controller_model.nonlinear_drag"),
    )
    return controller, model


def parse_actuators(r: TomlReader, doc: dict, *, limits: bool) -> Actuators:
    """[actuators]: ``saturation`` and, with ``limits`` (the paper format), the thrust [N] and
    joint torque [N m] limits."""
    act = r.table(doc, "actuators")
    keys = {"thrust_limit_N", "joint_torque_limit_Nm", "saturation"} if limits else {"saturation"}
    r.no_unknown(act, keys, "actuators")
    saturation = r.get(act, "saturation", str, "actuators.saturation")
    if saturation not in SATURATION_MODES:
        raise r.fail(f"key 'actuators.saturation' must be one of {list(SATURATION_MODES)}")
    if not limits:
        return Actuators(saturation=saturation)
    return Actuators(
        saturation=saturation,
        thrust_limit=r.number(
            act, "thrust_limit_N", "actuators.thrust_limit_N", low=1e-6, high=1e6
        ),
        joint_torque_limit=r.number(
            act, "joint_torque_limit_Nm", "actuators.joint_torque_limit_Nm", low=1e-6, high=1e6
        ),
    )


def parse_level_gains(r: TomlReader, tbl: dict, n: int, where: str) -> LevelGainsSpec:
    """One level's gains ``K``, ``D``, ``K_S`` (``n`` positive numbers each: diagonals) and
    ``lambda`` (a positive scalar) from the table at ``where``."""
    return LevelGainsSpec(
        K=_positive(r, tbl, "K", n, f"{where}.K"),
        D=_positive(r, tbl, "D", n, f"{where}.D"),
        lam=r.number(tbl, "lambda", f"{where}.lambda", low=1e-9, high=1e6),
        K_S=_positive(r, tbl, "K_S", n, f"{where}.K_S"),
    )


#: Keys of the optional [sensing] table -> field of eelume.sim.sensing.Sensing (units in names).
_SENSING_KEYS = {
    "position_std_m": "position_std",
    "orientation_std_rad": "orientation_std",
    "joint_std_rad": "joint_std",
    "velocity_std": "velocity_std",
    "delay_samples": "delay_samples",
    "seed": "seed",
}


def parse_sensing(r: TomlReader, doc: dict) -> Sensing:
    """The optional [sensing] table: noise standard deviations [m, rad, m/s or rad/s] and a
    delay of whole control samples (eelume.sim.sensing)."""
    if "sensing" not in doc:
        return Sensing()
    tbl = r.table(doc, "sensing")
    r.no_unknown(tbl, set(_SENSING_KEYS), "sensing")
    values: dict[str, Any] = {}
    for key, name in _SENSING_KEYS.items():
        if key not in tbl:
            continue
        full = f"sensing.{key}"
        if name in ("delay_samples", "seed"):
            value = r.get(tbl, key, int, full)
            if isinstance(value, bool) or value < 0 or (name == "delay_samples" and value > 1000):
                raise r.fail(f"key '{full}' must be an integer in [0, 1000], got {value!r}")
            values[name] = value
        else:
            values[name] = r.number(tbl, key, full, low=0.0, high=10.0)
    return Sensing(**values)


#: Keys of the optional [actuator_dynamics] table -> ActuatorDynamicsParameters field, range.
_ACTUATOR_DYNAMICS_KEYS = {
    "thruster_time_constant_s": ("thruster_time_constant", 0.0, 10.0),
    "thruster_rate_limit_N_per_s": ("thruster_rate_limit", 1e-6, math.inf),
    "joint_time_constant_s": ("joint_time_constant", 0.0, 10.0),
    "joint_rate_limit_Nm_per_s": ("joint_rate_limit", 1e-6, math.inf),
    # the propeller map (rps: rev/s; used with propeller_map = true)
    "propeller_thrust_coefficient_N_per_rps2": ("propeller_thrust_coefficient", 1e-9, 1e6),
    "propeller_dead_band_rps": ("propeller_dead_band", 0.0, 1e4),
    "propeller_speed_rate_limit_rps_per_s": ("propeller_speed_rate_limit", 1e-6, math.inf),
}
#: Switches of the [actuator_dynamics] table -> ActuatorDynamicsParameters field.
_ACTUATOR_DYNAMICS_FLAGS = {
    "propeller_map": "propeller_map",  # thrusters: lag on the propeller speed, T = k_T |n| n
    "joint_speed_limits": "joint_speed_limits",  # joint motors: torque-speed line (URDF velocity)
}


def _actuator_dynamics(r: TomlReader, doc: dict) -> dict[str, float | bool] | None:
    """The optional [actuator_dynamics] table: ``enabled`` (required) and values replacing the
    robot sidecar's [actuators.dynamics] (time constants [s], rate limits [N/s, N m/s]; the
    propeller map's [rev/s]; switches ``propeller_map``, ``joint_speed_limits``;
    eelume.model.actuator_dynamics). None: off."""
    if "actuator_dynamics" not in doc:
        return None
    tbl = r.table(doc, "actuator_dynamics")
    keys = {"enabled", *_ACTUATOR_DYNAMICS_KEYS, *_ACTUATOR_DYNAMICS_FLAGS}
    r.no_unknown(tbl, keys, "actuator_dynamics")
    if not r.get(tbl, "enabled", bool, "actuator_dynamics.enabled"):
        return None
    values: dict[str, float | bool] = {}
    for key, (name, low, high) in _ACTUATOR_DYNAMICS_KEYS.items():
        if key in tbl:
            values[name] = r.number(tbl, key, f"actuator_dynamics.{key}", low=low, high=high)
    for key, name in _ACTUATOR_DYNAMICS_FLAGS.items():
        if key in tbl:
            values[name] = r.get(tbl, key, bool, f"actuator_dynamics.{key}")
    propeller = sorted(k for k in tbl if k.startswith("propeller_") and k != "propeller_map")
    if values.get("propeller_map"):
        if "thruster_rate_limit_N_per_s" in tbl:
            raise r.fail(
                "key 'actuator_dynamics.thruster_rate_limit_N_per_s' limits the thrust, but "
                "with propeller_map = true the rate limit acts on the propeller speed: give "
                "'actuator_dynamics.propeller_speed_rate_limit_rps_per_s' instead"
            )
    elif propeller:
        raise r.fail(
            f"key(s) {['actuator_dynamics.' + k for k in propeller]} set the propeller map, "
            "which is used only with 'actuator_dynamics.propeller_map = true'"
        )
    return values


def _degrees(r: TomlReader, tbl: dict, key: str, n: int, full: str, bound: float) -> np.ndarray:
    values = r.vector(tbl, key, n, full)
    if np.any(np.abs(values) > bound):
        raise r.fail(f"key '{full}' is in degrees and must lie within +-{bound}, got {values}")
    return np.radians(values)


def _positive(r: TomlReader, tbl: dict, key: str, n: int, full: str) -> np.ndarray:
    values = r.vector(tbl, key, n, full)
    if np.any(values <= 0):
        raise r.fail(f"key '{full}' must be {n} positive numbers (a diagonal), got {values}")
    return values
