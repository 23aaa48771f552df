"""The docking variant of the interaction study: the end-effector is docked to
a handle (:class:`~eelume.sim.contact.DockingContact`, a 6-D spring-damper) while the robot moves
its lower tasks and, later, the vehicle is pushed by a constant disturbance wrench; each variant
(law, with or without Remark 4's external-force feedback) is one simulation.

A paper-format scenario file with ``kind = "docking"`` is a docking study
(:class:`DockingStudy`, run by ``eelume run FILE``); its ``[interaction]`` table with a ``dock``
sub-table (read by :func:`load_docking`)::

    [interaction]
    variants = ["impedance", "impedance+feedback"]
    [interaction.dock]          # the handle: the end-effector's pose at the start, latched
    preload_m = [0.02, 0.0, 0.0]         # the position reference then moves into it (world)
    preload_deg = [0.0, 0.0, 3.0]        # and the ee_orientation reference (RPY of R_ref^T R)
    preload_s = 1.5                      # along quintics of this duration
    stiffness_N_per_m = 2000.0
    damping_Ns_per_m = 200.0
    rotational_stiffness_Nm_per_rad = 50.0
    rotational_damping_Nms_per_rad = 10.0
    [interaction.disturbance]   # optional: a constant wrench on the vehicle from start_s on
    frame = "link_1"
    force_N = [0.0, 10.0, 0.0]           # world axes, at the frame's origin
    torque_Nm = [0.0, 0.0, 0.0]
    start_s = 9.0
    [interaction.sensor]        # the wrist F/T sensor of the +feedback variants (optional)

The robot starts at rest at the reference configuration, its end-effector latched to the handle
(no force); the end-effector's references move by the preload (into the handle) along quintics
and hold; the lower tasks follow the scenario's ``[trajectory]`` (the joints move to
``c_shape_joints`` between ``hold_s`` and ``hold_s + forward_s``). Phases: ``preload`` [0,
hold_s) -- the docking force settles to its prediction; ``move`` -- the lower tasks move
(strict priority: the docking wrench should not change); ``rest``; ``pushed`` [start_s, end]
-- the vehicle is pushed.

Prediction of the quasi-static docking force f (docs/control.md section 10): at rest the top
level obeys A x~_1 = F_ext,1 ((38) impedance: A = K_1; (40) sliding: A = K_1 + (D_1 +
delta_11) Lambda_1), F_ext,1 = (Jbar^-T tau_ext)_1 = f + c, c the share of the docking torque
and of the disturbance on level 1 (measured at the state); with the handle's spring f = -k (x -
p_H) this gives f = -k (A + k I)^-1 (A (x_d - p_H) + c) [N]; without torque and disturbance the
series spring f = -k (A + k I)^-1 A (x_d - p_H).

Outputs (one run directory): ``<variant>.npz``, ``metrics.json``, ``dock_wrench.png/svg``,
``lower_tasks.png/svg``, ``report.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from controllers import ExternalForceFeedback
from controllers.references import PiecewiseQuinticReference, Reference
from eelume.errors import ScenarioError
from eelume.sim.contact import ConstantWrench, Contact, DockingContact, Interaction
from eelume.sim.result import SimulationResult
from eelume.study.interaction import (
    VariantFunctions,
    VariantStudy,
    distal_load_lines,
    distal_load_metrics,
    parse_variants,
    sensor_options,
    top_frame,
    wrist_sensor,
)
from eelume.study.runner import simulator
from eelume.study.scenario import Scenario, load_scenario
from eelume.study.setup import StudySetup, build_setup
from eelume.study.study import run_study
from eelume.toml_reader import TomlReader

__all__ = ["DockingSpec", "DockingStudy", "load_docking", "run_docking"]

_DOCK_KEYS = {
    "preload_m",
    "preload_deg",
    "preload_s",
    "stiffness_N_per_m",
    "damping_Ns_per_m",
    "rotational_stiffness_Nm_per_rad",
    "rotational_damping_Nms_per_rad",
}
_DISTURBANCE_KEYS = {"frame", "force_N", "torque_Nm", "start_s"}


@dataclass(frozen=True)
class DockingSpec:
    """The ``[interaction]`` table of a docking study, validated (SI units)."""

    variants: tuple[str, ...]
    preload: np.ndarray  # (3,) [m] world: the position reference's move into the handle
    preload_rotation: np.ndarray  # (3,) [rad]: the ee_orientation reference's move (RPY)
    preload_time: float  # [s]
    stiffness: float
    damping: float
    rotational_stiffness: float
    rotational_damping: float
    disturbance_frame: str | None = None
    disturbance: np.ndarray | None = None  # (6,) [N; N m] world axes
    disturbance_start: float = 0.0
    force_std: float = 0.0
    torque_std: float = 0.0
    bandwidth: float | None = None
    seed: int = 0
    sensor_frame: str | None = None
    bias: np.ndarray | None = None
    tare_margin: None = None  # (a latched tool is never free: no tare)

    def phases(self, sc: Scenario) -> dict[str, tuple[float, float]]:
        """(start, end) [s] of preload, move, rest and (with a disturbance) pushed."""
        traj = sc.trajectory
        if traj is None:
            raise ScenarioError(f"{sc.source}: the docking study needs a [trajectory] table")
        move_end = traj.hold + traj.forward
        rest_end = (
            self.disturbance_start if self.disturbance is not None else sc.simulation.duration
        )
        out = {
            "preload": (0.0, traj.hold),
            "move": (traj.hold, move_end),
            "rest": (move_end, rest_end),
        }
        if self.disturbance is not None:
            out["pushed"] = (self.disturbance_start, sc.simulation.duration)
        return out


def load_docking(path: str | Path) -> DockingSpec | None:
    """The docking ``[interaction]`` table of the scenario file ``path`` if the file is a
    docking study (``kind = "docking"``), else None. ScenarioError naming the file and the key
    for a bad value."""
    r = TomlReader(Path(path), ScenarioError, "scenario")
    if r.doc.get("kind") != "docking":
        return None
    tbl = r.table(r.doc, "interaction")
    r.no_unknown(tbl, {"variants", "dock", "disturbance", "sensor"}, "interaction")
    variants = parse_variants(r, tbl, ("", "feedback"))
    dock = r.table(tbl, "dock", "interaction.dock")
    r.no_unknown(dock, _DOCK_KEYS, "interaction.dock")

    def number(key: str, low: float) -> float:
        return r.number(dock, key, f"interaction.dock.{key}", low=low, high=1e9)

    options: dict[str, Any] = {}
    if "disturbance" in tbl:
        dist = r.table(tbl, "disturbance", "interaction.disturbance")
        r.no_unknown(dist, _DISTURBANCE_KEYS, "interaction.disturbance")
        frame = r.get(dist, "frame", str, "interaction.disturbance.frame")
        force = r.vector(dist, "force_N", 3, "interaction.disturbance.force_N")
        torque = (
            r.vector(dist, "torque_Nm", 3, "interaction.disturbance.torque_Nm")
            if "torque_Nm" in dist
            else np.zeros(3)
        )
        start = r.number(dist, "start_s", "interaction.disturbance.start_s", low=0.0, high=1e4)
        options = {
            "disturbance_frame": frame,
            "disturbance": np.concatenate([force, torque]),
            "disturbance_start": start,
        }
    sensor = sensor_options(r, tbl)
    if sensor["tare_margin"] is not None:
        raise r.fail(
            "key 'interaction.sensor.tare_margin_m' does not apply to a docking study (the "
            "latched tool is never in free motion; tare the sensor before latching)"
        )
    return DockingSpec(
        variants=variants,
        preload=r.vector(dock, "preload_m", 3, "interaction.dock.preload_m"),
        preload_rotation=(
            np.deg2rad(r.vector(dock, "preload_deg", 3, "interaction.dock.preload_deg"))
            if "preload_deg" in dock
            else np.zeros(3)
        ),
        preload_time=r.number(dock, "preload_s", "interaction.dock.preload_s", low=1e-3, high=1e4),
        stiffness=number("stiffness_N_per_m", 1e-6),
        damping=number("damping_Ns_per_m", 0.0),
        rotational_stiffness=number("rotational_stiffness_Nm_per_rad", 0.0),
        rotational_damping=number("rotational_damping_Nms_per_rad", 0.0),
        **options,
        **sensor,
    )


def handle_pose(setup: StudySetup) -> pin.SE3:
    """The handle's pose (world): the end-effector's pose at the reference configuration."""
    return pin.SE3(setup.R_ref, setup.ee_position_ref)


def references(setup: StudySetup, spec: DockingSpec) -> dict[str, Reference]:
    """The scenario's references with the end-effector's preload moves (quintics)."""
    sc = setup.scenario
    refs = dict(setup.references)
    p, T = setup.ee_position_ref, spec.preload_time
    refs[sc.tasks.order[0]] = PiecewiseQuinticReference([0.0, T], [p, p + spec.preload])
    if np.any(spec.preload_rotation):
        if "ee_orientation" not in refs:
            raise ScenarioError(
                f"{sc.source}: key 'interaction.dock.preload_deg' needs an 'ee_orientation' task"
            )
        zero = np.zeros(3)
        refs["ee_orientation"] = PiecewiseQuinticReference([0.0, T], [zero, spec.preload_rotation])
    return refs


def _parts(setup: StudySetup, spec: DockingSpec, variant: str, backend: str = "numpy"):
    """(simulator, dock, interaction, controller) of one variant on the controller
    ``backend``, built fresh."""
    sc = setup.scenario
    law, _, extra = variant.partition("+")
    model = setup.plant.model
    frame = top_frame(setup)
    dock = DockingContact(
        model,
        frame,
        handle_pose(setup),
        spec.stiffness,
        spec.damping,
        spec.rotational_stiffness,
        spec.rotational_damping,
        name="dock",
    )
    sensor = wrist_sensor(setup, spec, frame, [dock])
    contacts: list[Contact] = [dock]
    if spec.disturbance is not None and spec.disturbance_frame is not None:
        if not model.existFrame(spec.disturbance_frame):
            raise ScenarioError(
                f"{sc.source}: key 'interaction.disturbance.frame': {model.name!r} has no frame "
                f"{spec.disturbance_frame!r}"
            )
        contacts.append(
            ConstantWrench(
                model,
                spec.disturbance_frame,
                spec.disturbance,
                start=spec.disturbance_start,
                name="push",
            )
        )
    env = Interaction(contacts, [sensor])
    options: dict[str, Any] = {}
    if extra == "feedback":
        options = {
            "feedforward": "actual",
            "force_feedback": ExternalForceFeedback(sensor.generalized_force),
        }
    controller = setup.controller(
        law, backend=backend, references=references(setup, spec), **options
    )
    # the study's simulator from every scenario field (runner.simulator), with the contacts
    sim = simulator(setup, law, plant=setup.plant, controller=controller, tau_ext=env)
    return sim, dock, env, controller


def _window(t: np.ndarray, phase: tuple[float, float], fraction: float = 0.2) -> np.ndarray:
    a, b = phase
    return (t >= b - fraction * (b - a)) & (t <= b)


def predicted_force(
    setup: StudySetup, spec: DockingSpec, variant: str, result: SimulationResult, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """(f predicted from the top level's compliance with the other loads on level 1 measured
    at sample k, the series-spring f without them) [N, world] (module docstring)."""
    sc = setup.scenario
    law = variant.partition("+")[0]
    _, dock, env, ctl = _parts(setup, spec, law)  # the NumPy oracle of the law
    t, q, v = float(result.t[k]), result.q[k], result.v[k]
    ctl.command(t, q, v)
    chain = ctl.chain
    assert chain is not None  # the NumPy step sets it
    g = sc.gains[sc.tasks.order[0]]
    A = np.diag(g.K)
    if law != "impedance":
        A = A + (np.diag(g.D) + chain.delta_block(0, 0)) * g.lam
    env.reset()
    F1 = chain.Jbar_inv_blocks[0].T @ env(t, q, v)  # F_ext,1 of the total tau_ext (25)
    f = dock.wrench(t, q, v)[0][:3]
    x_d = ctl.references[0].evaluate(t).x
    d = x_d - handle_pose(setup).translation
    S = A + spec.stiffness * np.eye(3)
    predicted = -spec.stiffness * np.linalg.solve(S, A @ d + (F1 - f))
    return predicted, -spec.stiffness * np.linalg.solve(S, A @ d)


def variant_metrics(
    result: SimulationResult, setup: StudySetup, spec: DockingSpec, variant: str
) -> dict[str, Any]:
    """Docking wrench vs its prediction per phase, the lower tasks' errors per phase."""
    sc = setup.scenario
    t = result.t
    W = result.diagnostics["contact_dock"]
    f, m = W[:, :3], W[:, 3:]
    phases = spec.phases(sc)
    out: dict[str, Any] = {"law": variant.partition("+")[0], "feedback": "+feedback" in variant}
    settled = {}
    for name in ("preload", "pushed"):
        if name not in phases:
            continue
        win = _window(t, phases[name])
        k = int(np.flatnonzero(win)[-1])
        pred, series = predicted_force(setup, spec, variant, result, k)
        f_mean = f[win].mean(axis=0)
        settled[name] = f_mean
        out[name] = {
            "force_N": f_mean.tolist(),
            "force_predicted_N": pred.tolist(),
            "force_series_spring_N": series.tolist(),
            "force_relative_error": float(np.linalg.norm(f_mean - pred) / np.linalg.norm(pred)),
            "torque_Nm": m[win].mean(axis=0).tolist(),
            "torque_norm_Nm": float(np.linalg.norm(m[win].mean(axis=0))),
        }
    move = (t >= phases["move"][0]) & (t < phases["move"][1])
    out["move"] = {
        "max_force_change_N": float(np.linalg.norm(f[move] - settled["preload"], axis=1).max()),
        "max_torque_change_Nm": float(
            np.linalg.norm(m[move] - m[_window(t, phases["preload"])].mean(axis=0), axis=1).max()
        ),
    }
    errors: dict[str, Any] = {}
    for i, task in enumerate(sc.tasks.order[1:], start=2):
        x = np.linalg.norm(result.diagnostics[f"x_tilde_{i}"], axis=1)
        entry = {f"max_{p}": float(x[(t >= a) & (t <= b)].max()) for p, (a, b) in phases.items()}
        entry.update({f"final_{p}": float(x[_window(t, ab)].mean()) for p, ab in phases.items()})
        errors[task] = entry
    out["lower_task_errors"] = errors
    flags = np.asarray(result.saturated, dtype=bool).reshape(len(t), -1)
    out["saturated_fraction"] = float(flags.any(axis=1).mean())
    (sensor,) = _parts(setup, spec, variant)[2].sensors
    out["sensor_distal_load"] = distal_load_metrics(
        result,
        sensor,
        {name: _window(t, phases[name]) for name in ("preload", "pushed") if name in phases},
    )
    out["wall_time_s"] = float(result.metadata.get("wall_time_s", 0.0))
    return out


def render_report(sc: Scenario, spec: DockingSpec, metrics: dict[str, Any]) -> str:
    """``report.md`` of the docking study, from its metrics."""
    phases = spec.phases(sc)
    dist = (
        f"a wrench {spec.disturbance.tolist()} [N; N m] on {spec.disturbance_frame!r} from "
        f"{spec.disturbance_start:g} s"
        if spec.disturbance is not None
        else "no disturbance"
    )
    lines = [
        f"# Interaction study: {sc.name}",
        "",
        f"{sc.description}. Robot: {Path(sc.robot).stem}; tasks {', '.join(sc.tasks.order)}. "
        f"Handle latched at the start pose; preload (the references' move into it in "
        f"{spec.preload_time:g} s) {1e3 * spec.preload} mm and "
        f"{np.rad2deg(spec.preload_rotation)} deg (RPY); k = {spec.stiffness:g} N/m, "
        f"c = {spec.damping:g} N s/m, k_r = "
        f"{spec.rotational_stiffness:g} N m/rad, c_r = {spec.rotational_damping:g} N m s/rad; "
        f"{dist}. {sc.simulation.duration:g} s at dt = {1e3 * sc.simulation.dt:g} ms; "
        f"controller model inertia x {sc.controller_model.inertia_scale:g}; "
        f"{metrics['backend']} controller backend, wall time "
        f"{metrics['total_wall_time_s']:.0f} s.",
        "",
        "Phases [s]: " + ", ".join(f"{k} {a:g}-{b:g}" for k, (a, b) in phases.items()) + ".",
        "",
        "| variant | phase | \\|f\\| [N] | predicted [N] | rel. error | series spring [N] | "
        "\\|m\\| [N m] | "
        + " | ".join(f"\\|x~_{i}\\| [end of phase]" for i in range(2, len(sc.tasks.order) + 1))
        + " |",
        "|---|---|---|---|---|---|---|" + "---|" * (len(sc.tasks.order) - 1),
    ]
    for v, m in metrics["variants"].items():
        for name in ("preload", "pushed"):
            if name not in m:
                continue
            p = m[name]
            errs = " | ".join(f"{e[f'final_{name}']:.2e}" for e in m["lower_task_errors"].values())
            lines.append(
                f"| {v} | {name} | {np.linalg.norm(p['force_N']):.3f} | "
                f"{np.linalg.norm(p['force_predicted_N']):.3f} | "
                f"{p['force_relative_error']:.1e} | "
                f"{np.linalg.norm(p['force_series_spring_N']):.3f} | {p['torque_norm_Nm']:.3f} | "
                f"{errs} |"
            )
    lines += [
        "",
        "While the lower tasks move (phase move): the largest change of the docking wrench "
        "from its preload value, and the largest lower-task errors.",
        "",
        "| variant | max \\|f - f_preload\\| [N] | max \\|m - m_preload\\| [N m] | "
        + " | ".join(f"max \\|x~_{i}\\| in the move" for i in range(2, len(sc.tasks.order) + 1))
        + " | saturated |",
        "|---|---|---|" + "---|" * (len(sc.tasks.order) - 1) + "---|",
    ]
    for v, m in metrics["variants"].items():
        errs = " | ".join(f"{e['max_move']:.2e}" for e in m["lower_task_errors"].values())
        lines.append(
            f"| {v} | {m['move']['max_force_change_N']:.3f} | "
            f"{m['move']['max_torque_change_Nm']:.3f} | {errs} | "
            f"{100 * m['saturated_fraction']:.1f} % |"
        )
    lines += [
        "",
        "Predicted force: at rest the top level obeys A x~_1 = F_ext,1 (A = K_1 for impedance "
        "(38), K_1 + (D_1 + delta_11) Lambda_1 for sliding (40)); with the handle's spring, f = "
        "-k (A + k I)^-1 (A (x_d - p_H) + c), c = F_ext,1 - f the share of the docking torque and "
        "of the disturbance on level 1 at the last sample of the phase; series spring: the same "
        "with c = 0 (docs/control.md section 10). Force and torque: the mean over the last 20 % "
        "of the phase; lower-task errors: the same mean. +feedback: Remark 4 (a) + (b) with the "
        "wrist F/T sensor (it measures the dock only, not the disturbance).",
        *distal_load_lines(metrics, [w for w in ("preload", "pushed") if w in phases]),
        "",
        "![docking wrench](dock_wrench.png)",
        "",
        "![lower-task errors](lower_tasks.png)",
        "",
    ]
    return "\n".join(lines)


class DockingStudy(VariantStudy):
    """The docking study of a paper-format scenario (``kind = "docking"``): every variant of
    its ``[interaction]`` table, docked to the handle (module doc)."""

    kind = "docking"
    #: the dock, the push and the wrist sensor (:func:`_parts`); the docking wrench against
    #: its prediction per phase (:func:`variant_metrics`)
    functions = VariantFunctions(_parts, variant_metrics, render_report)
    figure = (
        "dock_wrench",
        "Docking wrench (dotted: the predicted quasi-static force of each phase)",
    )

    @classmethod
    def load(cls, path: str | Path) -> DockingStudy:
        """The study of the scenario file ``path`` (its ``[interaction]`` and ``dock`` tables)."""
        spec = load_docking(path)
        if spec is None:
            raise ScenarioError(f"{path}: a docking study needs kind = 'docking'")
        return cls(load_scenario(path), spec)

    def build_setup(self) -> StudySetup:
        """The scenario's :class:`~eelume.study.setup.StudySetup`."""
        return build_setup(self.scenario)

    def check(self) -> None:
        """Refuse a disturbance or a move that does not fit the simulated time (ScenarioError)."""
        sc, spec = self.scenario, self.spec
        assert sc.trajectory is not None  # the paper format (load_scenario) has one
        move_end, duration = sc.trajectory.hold + sc.trajectory.forward, sc.simulation.duration
        if spec.disturbance is not None and not (move_end < spec.disturbance_start < duration):
            raise ScenarioError(
                f"{sc.source}: key 'interaction.disturbance.start_s' = "
                f"{spec.disturbance_start:g} s must lie after the lower tasks' move "
                f"({move_end:g} s) and before the end ({duration:g} s)"
            )
        if not move_end < duration:
            raise ScenarioError(
                f"{sc.source}: the lower tasks' move ends at {move_end:g} s, not "
                f"before the end of the simulation ({duration:g} s)"
            )

    def phases(self) -> dict[str, tuple[float, float]]:
        """Preload, move, rest and (with a disturbance) pushed."""
        return self.spec.phases(self.scenario)

    def draw_panels(
        self, ax: Any, results: dict[str, SimulationResult], metrics: dict[str, Any]
    ) -> None:
        """The docking force and torque, each phase's predicted force dotted."""
        phases = self.phases()
        for v, r in results.items():
            W = r.diagnostics["contact_dock"]
            (line,) = ax[0].plot(r.t, np.linalg.norm(W[:, :3], axis=1), label=v, lw=0.8)
            color = line.get_color()
            ax[1].plot(r.t, np.linalg.norm(W[:, 3:], axis=1), label=v, lw=0.8, color=color)
            for name, (a, b) in phases.items():
                if name in ("preload", "pushed"):
                    pred = np.linalg.norm(metrics[v][name]["force_predicted_N"])
                    ax[0].hlines(pred, a, b, colors=color, linestyles=":", lw=1.0)
        ax[0].set_ylabel("|f| docking force [N]")
        ax[1].set_ylabel("|m| docking torque [N m]")


def run_docking(
    sc: Scenario,
    spec: DockingSpec,
    out: Path,
    *,
    progress: bool | None = None,
    backend: str = "compiled",
) -> dict[str, Any]:
    """Run every variant of the docking study ``spec`` on scenario ``sc``
    (:class:`DockingStudy`) into ``out`` with :func:`~eelume.study.study.run_study`; returns
    the metrics."""
    return run_study(DockingStudy(sc, spec), out, progress=progress, backend=backend)
