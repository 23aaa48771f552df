"""The interaction study: the end-effector approaches a wall, pushes into it
along a quintic, slides along it, retracts; each variant (law, with or without Remark 4's
external-force feedback) is one simulation.

A scenario file (``eelume-scenario/1``) with ``kind = "interaction"`` is an interaction study
(:class:`InteractionStudy`, run by ``eelume run FILE``); its ``[interaction]`` table (read by
:func:`load_interaction`)::

    [interaction]
    variants = ["impedance", "impedance+feedback", "sliding", "sliding+feedback"]
    # also "<law>+feedback+tare": the feedback with the sensor's bias estimated in free motion
    [interaction.wall]     # a plane, relative to the reference end-effector position
    offset_m = [0.02, 0.0, 0.0]      # a point of the wall
    normal = [-1.0, 0.0, 0.0]        # outward (towards the robot)
    stiffness_N_per_m = 2000.0
    damping_Ns_per_m = 200.0
    friction = 0.4                   # Coulomb coefficient mu
    [interaction.motion]   # the end-effector reference, quintic rest-to-rest pieces
    approach_s = 3.0                 # to the wall point
    push_m = 0.1                     # then push_m behind the wall, along -normal
    push_s = 3.0
    hold_s = 2.0                     # hold (the quasi-static force)
    slide_m = [0.0, 0.1, 0.0]        # then slide along the wall (tangential)
    slide_s = 4.0
    retract_s = 3.0                  # back to the start, and hold to the end
    [interaction.sensor]   # the wrist F/T sensor of the feedback variants (optional)
    force_std_N = 0.0
    torque_std_Nm = 0.0
    bandwidth_Hz = 0.0               # 0: unfiltered
    seed = 0

Every variant's controller runs on the compiled backend (``backend="numpy"``, ``eelume paper
--backend numpy``: the readable one; both compute Remark 4 and agree to 1e-8), with the scenario's
plant, controller model, time stepping and allocation. Outputs (one run directory,
:class:`~eelume.study.rundir.RunDirectory`): ``<variant>.npz``, ``metrics.json``,
``contact_force.png/svg``, ``lower_tasks.png/svg``, ``report.md``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from controllers import ExternalForceFeedback
from controllers.references import PiecewiseQuinticReference
from eelume.errors import ScenarioError
from eelume.sim.contact import Contact, Interaction, PlaneContact
from eelume.sim.force_sensor import BiasTare, ForceTorqueSensor, free_of_plane
from eelume.sim.result import RESULT_SUFFIX, SimulationResult
from eelume.sim.simulator import Simulator
from eelume.study.general import StackScenario, build_stack_setup, load_stack_scenario
from eelume.study.runner import simulator
from eelume.study.scenario import LAWS, Scenario, load_scenario
from eelume.study.setup import StudySetup, build_setup
from eelume.study.study import Study, Variant, run_study
from eelume.toml_reader import TomlReader

__all__ = [
    "TARE_MARGIN",
    "InteractionSpec",
    "InteractionStudy",
    "VariantFunctions",
    "VariantStudy",
    "load_interaction",
    "parse_variants",
    "run_interaction",
]

#: [m] the ``+tare`` variants estimate the sensor bias while the tool is this far in front of
#: the wall (``[interaction.sensor] tare_margin_m`` overrides it)
TARE_MARGIN = 0.005

_MOTION_KEYS = {"approach_s", "push_m", "push_s", "hold_s", "slide_m", "slide_s", "retract_s"}
_WALL_KEYS = {"offset_m", "normal", "stiffness_N_per_m", "damping_Ns_per_m", "friction"}
_SENSOR_KEYS = {
    "force_std_N",
    "torque_std_Nm",
    "bandwidth_Hz",
    "bias",
    "seed",
    "frame",
    "tare_margin_m",
}


@dataclass(frozen=True)
class InteractionSpec:
    """The ``[interaction]`` table, validated (SI units)."""

    variants: tuple[str, ...]
    wall_offset: np.ndarray
    normal: np.ndarray
    stiffness: float
    damping: float
    friction: float
    approach: float
    push: float
    push_time: float
    hold: float
    slide: np.ndarray
    slide_time: float
    retract: float
    force_std: float = 0.0
    torque_std: float = 0.0
    bandwidth: float | None = None
    seed: int = 0
    sensor_frame: str | None = None  # None: the top task's frame
    bias: np.ndarray | None = None  # (6,) [N; N m] in the sensor's axes
    tare_margin: float | None = None  # [m]: BiasTare while > this in front of the wall

    @property
    def phases(self) -> dict[str, tuple[float, float]]:
        """(start, end) [s] of approach, push, hold, slide, retract."""
        edges = np.cumsum(
            [0.0, self.approach, self.push_time, self.hold, self.slide_time, self.retract]
        )
        names = ("approach", "push", "hold", "slide", "retract")
        return {n: (float(edges[k]), float(edges[k + 1])) for k, n in enumerate(names)}


def parse_variants(r: TomlReader, tbl: dict, extras: tuple[str, ...]) -> tuple[str, ...]:
    """``[interaction] variants``: distinct ``<law>`` or ``<law>+<extra>`` names (``extras``:
    the forms after the law this study takes, "" the law alone)."""
    raw = r.get(tbl, "variants", list, "interaction.variants")
    variants = tuple(_variant(r, v, extras) for v in raw)
    if not variants or len(set(variants)) != len(variants):
        raise r.fail(f"key 'interaction.variants' must list distinct variants, got {raw!r}")
    return variants


def _variant(r: TomlReader, name: Any, extras: tuple[str, ...]) -> str:
    if not isinstance(name, str):
        raise r.fail(f"key 'interaction.variants' entries must be strings, got {name!r}")
    law, _, extra = name.partition("+")
    if law not in LAWS or extra not in extras:
        forms = " or ".join(f"'<law>+{e}'" if e else "'<law>'" for e in extras)
        raise r.fail(
            f"key 'interaction.variants': {name!r} is not {forms} with a law of {list(LAWS)}"
        )
    return name


def load_interaction(path: str | Path) -> InteractionSpec | None:
    """The ``[interaction]`` table of the scenario file ``path`` if the file is an
    interaction study (``kind = "interaction"``), else None. ScenarioError naming the file and
    the key for a bad value."""
    r = TomlReader(Path(path), ScenarioError, "scenario")
    if r.doc.get("kind") != "interaction":
        return None
    tbl = r.table(r.doc, "interaction")
    r.no_unknown(tbl, {"variants", "wall", "motion", "sensor"}, "interaction")
    variants = parse_variants(r, tbl, ("", "feedback", "feedback+tare"))
    wall = r.table(tbl, "wall", "interaction.wall")
    r.no_unknown(wall, _WALL_KEYS, "interaction.wall")
    normal = r.vector(wall, "normal", 3, "interaction.wall.normal")
    if not np.linalg.norm(normal) > 0:
        raise r.fail("key 'interaction.wall.normal' must be a non-zero 3-vector")
    motion = r.table(tbl, "motion", "interaction.motion")
    r.no_unknown(motion, _MOTION_KEYS, "interaction.motion")

    def seconds(key: str) -> float:
        return r.number(motion, key, f"interaction.motion.{key}", low=1e-3, high=1e4)

    slide = r.vector(motion, "slide_m", 3, "interaction.motion.slide_m")
    if abs(float(slide @ normal)) > 1e-9 * max(1.0, float(np.linalg.norm(slide))):
        raise r.fail("key 'interaction.motion.slide_m' must be tangential (orthogonal to normal)")
    return InteractionSpec(
        variants=variants,
        wall_offset=r.vector(wall, "offset_m", 3, "interaction.wall.offset_m"),
        normal=normal / np.linalg.norm(normal),
        stiffness=r.number(
            wall, "stiffness_N_per_m", "interaction.wall.stiffness_N_per_m", low=1e-6, high=1e9
        ),
        damping=r.number(
            wall, "damping_Ns_per_m", "interaction.wall.damping_Ns_per_m", low=0.0, high=1e9
        ),
        friction=r.number(wall, "friction", "interaction.wall.friction", low=0.0, high=10.0),
        approach=seconds("approach_s"),
        push=r.number(motion, "push_m", "interaction.motion.push_m", low=0.0, high=10.0),
        push_time=seconds("push_s"),
        hold=seconds("hold_s"),
        slide=slide,
        slide_time=seconds("slide_s"),
        retract=seconds("retract_s"),
        **sensor_options(r, tbl),
    )


def sensor_options(r: TomlReader, tbl: dict) -> dict[str, Any]:
    """The ``[interaction.sensor]`` table (optional) as keyword arguments of the specs:
    ``force_std_N``, ``torque_std_Nm``, ``bandwidth_Hz`` (0: unfiltered), ``bias`` (6 numbers,
    N and N m in the sensor's axes), ``seed``, ``frame`` (default: the top task's frame),
    ``tare_margin_m`` (the wall study's ``<law>+feedback+tare`` variants remove the bias
    estimated while the tool is more than this in front of the wall,
    :class:`~eelume.sim.force_sensor.BiasTare`; default :data:`TARE_MARGIN`)."""
    sensor = tbl.get("sensor", {})
    if not isinstance(sensor, dict):
        raise r.fail("key 'interaction.sensor' must be a table")
    r.no_unknown(sensor, _SENSOR_KEYS, "interaction.sensor")

    def opt(key: str, high: float) -> float:
        if key not in sensor:
            return 0.0
        return r.number(sensor, key, f"interaction.sensor.{key}", low=0.0, high=high)

    seed = sensor.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise r.fail(f"key 'interaction.sensor.seed' must be an integer >= 0, got {seed!r}")
    frame = sensor.get("frame")
    if frame is not None and not isinstance(frame, str):
        raise r.fail(f"key 'interaction.sensor.frame' must be a frame name, got {frame!r}")
    bandwidth = opt("bandwidth_Hz", 1e6)
    bias = r.vector(sensor, "bias", 6, "interaction.sensor.bias") if "bias" in sensor else None
    tare = (
        r.number(sensor, "tare_margin_m", "interaction.sensor.tare_margin_m", low=0.0, high=10.0)
        if "tare_margin_m" in sensor
        else None
    )
    return {
        "tare_margin": tare,
        "force_std": opt("force_std_N", 1e6),
        "torque_std": opt("torque_std_Nm", 1e6),
        "bandwidth": bandwidth if bandwidth > 0 else None,
        "seed": seed,
        "sensor_frame": frame,
        "bias": bias,
    }


def top_frame(setup: StudySetup) -> str:
    """The frame of the top task (a frame position task: the end-effector that touches)."""
    task = setup.stack.tasks[0]
    frame = getattr(task, "frame", None)
    if task.dim != 3 or not isinstance(frame, str):
        raise ScenarioError(
            f"{setup.scenario.source}: the interaction study needs a frame position task on top "
            f"(the end-effector that touches), got {task.name!r} ({type(task).__name__})"
        )
    return frame


def ee_reference(spec: InteractionSpec, p_ref: np.ndarray) -> PiecewiseQuinticReference:
    """The end-effector reference: approach, push, hold, slide, retract (quintic pieces)."""
    wall = p_ref + spec.wall_offset
    # the wall point closest to the start along the normal, then behind it, then slid
    touch = p_ref + float(spec.normal @ (wall - p_ref)) * spec.normal
    pushed = touch - spec.push * spec.normal
    slid = pushed + spec.slide
    ph = spec.phases
    times = [0.0, ph["approach"][1], ph["push"][1], ph["hold"][1], ph["slide"][1], ph["retract"][1]]
    return PiecewiseQuinticReference(times, [p_ref, touch, pushed, pushed, slid, p_ref])


def _parts(setup: StudySetup, spec: InteractionSpec, variant: str, backend: str = "numpy"):
    """(simulator, interaction, controller) of one variant on the controller ``backend``,
    built fresh."""
    sc = setup.scenario
    law, _, extra = variant.partition("+")
    plant = setup.plant
    frame = top_frame(setup)
    wall = PlaneContact(
        plant.model,
        frame,
        setup.ee_position_ref + spec.wall_offset,
        spec.normal,
        spec.stiffness,
        spec.damping,
        friction=spec.friction,
        name="wall",
    )
    sensor = wrist_sensor(setup, spec, frame, [wall])
    env = Interaction([wall], [sensor])
    references = dict(setup.references)
    references[sc.tasks.order[0]] = ee_reference(spec, setup.ee_position_ref)
    options: dict[str, Any] = {}
    if extra.startswith("feedback"):
        source = sensor.generalized_force
        if extra == "feedback+tare":  # the bias estimated in free motion, by the wall map
            margin = TARE_MARGIN if spec.tare_margin is None else spec.tare_margin
            free = free_of_plane(plant.model, frame, wall.point, spec.normal, margin)
            source = BiasTare(sensor, free).generalized_force
        options = {"feedforward": "actual", "force_feedback": ExternalForceFeedback(source)}
    controller = setup.controller(law, backend=backend, references=references, **options)
    # the study's simulator from every scenario field (runner.simulator), with the contacts
    sim = simulator(setup, law, plant=plant, controller=controller, tau_ext=env)
    return sim, env, controller


def wrist_sensor(
    setup: StudySetup, spec: Any, frame: str, contacts: Sequence[Contact]
) -> ForceTorqueSensor:
    """The wrist F/T sensor of a variant study: at ``spec.sensor_frame`` (default ``frame``,
    the top task's), measuring ``contacts``, with the noise, bias, bandwidth and seed of the
    spec's ``[interaction.sensor]`` table (:func:`sensor_options`)."""
    return ForceTorqueSensor(
        setup.plant,
        spec.sensor_frame or frame,
        list(contacts),
        bias=spec.bias,
        force_std=spec.force_std,
        torque_std=spec.torque_std,
        bandwidth=spec.bandwidth,
        seed=spec.seed,
        name="wrist",
    )


def variant_metrics(
    result: SimulationResult, setup: StudySetup, spec: InteractionSpec, variant: str
) -> dict[str, Any]:
    """Contact force vs the predicted compliance, friction, contact losses, lower-task errors."""
    sc = setup.scenario
    law = variant.partition("+")[0]
    n = spec.normal
    W = result.diagnostics["contact_wall"]
    F_n = W[:, :3] @ n
    F_t = np.linalg.norm(W[:, :3] - np.outer(F_n, n), axis=1)
    t = result.t
    ph = spec.phases
    contact = F_n > 0
    # quasi-static push: the last 20 % of the hold; predicted series spring k A_n d / (k + A_n)
    h0, h1 = ph["hold"]
    hold = (t >= h1 - 0.2 * (h1 - h0)) & (t <= h1)
    k_hold = int(np.flatnonzero(hold)[-1])
    oracle_ctl = _parts(setup, spec, law)[2]
    oracle_ctl.command(t[k_hold], result.q[k_hold], result.v[k_hold])
    chain = oracle_ctl.chain
    g = sc.gains[sc.tasks.order[0]]
    K, D = np.diag(g.K), np.diag(g.D)
    if law == "impedance":
        A = K
    else:
        assert chain is not None  # the NumPy step sets it
        A = K + (D + chain.delta_block(0, 0)) * g.lam
    A_n = 1.0 / float(n @ np.linalg.solve(A, n))
    k = spec.stiffness
    predicted = k * A_n * spec.push / (k + A_n)
    measured = float(F_n[hold].mean())
    s0, s1 = ph["slide"]
    sliding = (t >= s0 + 0.25 * (s1 - s0)) & (t <= s0 + 0.75 * (s1 - s0)) & contact
    first = int(np.argmax(contact)) if contact.any() else len(t)
    during = (t >= t[min(first, len(t) - 1)]) & (t < ph["retract"][0])
    losses = int(np.count_nonzero(np.diff(contact[during].astype(int)) < 0))
    after = t >= ph["retract"][0]
    retouch = int(np.count_nonzero(np.diff(contact[after].astype(int)) > 0))
    before = contact & (t < ph["retract"][0])
    errors = {}
    for i, task in enumerate(sc.tasks.order[1:], start=2):
        x = np.linalg.norm(result.diagnostics[f"x_tilde_{i}"], axis=1)
        errors[task] = {
            "max_in_contact": float(x[contact].max()) if contact.any() else 0.0,
            "rms_in_contact": float(np.sqrt(np.mean(x[contact] ** 2))) if contact.any() else 0.0,
            "max_in_contact_before_retract": float(x[before].max()) if before.any() else 0.0,
        }
    flags = np.asarray(result.saturated, dtype=bool).reshape(len(t), -1)
    saturated: np.ndarray = np.asarray(flags.any(axis=1), dtype=bool)
    (sensor,) = _parts(setup, spec, variant)[1].sensors
    a0, a1 = ph["approach"]
    distal = distal_load_metrics(
        result, sensor, {"approach": (t >= a0) & (t < a1) & ~contact, "hold": hold}
    )
    return {
        "law": law,
        "feedback": "+feedback" in variant,
        "push_force_N": measured,
        "push_force_predicted_N": predicted,
        "push_force_relative_error": abs(measured - predicted) / predicted,
        "apparent_stiffness_N_per_m": A_n,
        "friction_ratio_sliding": float(np.mean(F_t[sliding] / F_n[sliding]))
        if sliding.any()
        else None,
        "max_normal_force_N": float(F_n.max()),
        "contact_losses_before_retract": losses,
        "touches_during_retract": retouch,
        "saturated_fraction_before_retract": float(saturated[t < ph["retract"][0]].mean()),
        "saturated_fraction_retract": float(saturated[after].mean()),
        "contact_fraction": float(contact.mean()),
        "lower_task_errors": errors,
        "sensor_distal_load": distal,
        "wall_time_s": float(result.metadata.get("wall_time_s", 0.0)),
    }


def distal_load_metrics(
    result: SimulationResult, sensor: ForceTorqueSensor, windows: dict[str, np.ndarray]
) -> dict[str, Any]:
    """What the wrist sensor reads beyond its contacts: ``ft_<name>`` minus its bias and the
    logged contacts' wrench reduced to the sensor, i.e. its distal links' weight in water,
    hydrodynamic and inertial loads (plus the noise, if any; eelume.sim.force_sensor) -- what
    Remark 4's feedback takes for an external force although the controller's model holds it.
    ``max_force_N`` / ``max_torque_Nm`` over the run, and per window (name -> sample mask) the
    mean of |f| and |m| there; the sensor's mount."""
    d = result.diagnostics
    at_S = np.array(
        [
            sensor.at_sensor(
                q,
                [d[f"contact_{c.name}"][k] for c in sensor.contacts],
                [d[f"contact_{c.name}_point"][k] for c in sensor.contacts],
            )
            for k, q in enumerate(result.q)
        ]
    )
    distal = d[f"ft_{sensor.name}"] - sensor.bias - at_S
    f, m = np.linalg.norm(distal[:, :3], axis=1), np.linalg.norm(distal[:, 3:], axis=1)
    out: dict[str, Any] = {
        "frame": sensor.frame,
        "mount": sensor.model.names[sensor.joint],
        "distal_joints": [sensor.model.names[j] for j in sensor.distal_joints],
        "max_force_N": float(f.max()),
        "max_torque_Nm": float(m.max()),
    }
    for name, mask in windows.items():
        out[f"{name}_force_N"] = float(f[mask].mean()) if mask.any() else 0.0
        out[f"{name}_torque_Nm"] = float(m[mask].mean()) if mask.any() else 0.0
    return out


def distal_load_lines(metrics: dict[str, Any], windows: Sequence[str]) -> list[str]:
    """The report's table of :func:`distal_load_metrics` per variant (``metrics["variants"]``)."""
    first = next(iter(metrics["variants"].values()))["sensor_distal_load"]
    lines = [
        "",
        f"The wrist sensor (frame {first['frame']!r}, mounted on joint {first['mount']!r}; "
        f"distal: {', '.join(first['distal_joints'])}) reads, beyond the contact, the distal "
        "links' weight in water, hydrodynamic and inertial loads (and its noise): the reading "
        "minus its bias and the contact's wrench at the sensor. Remark 4's feedback takes it "
        "for an external force although the controller's model holds it.",
        "",
        "| variant | max \\|f\\| [N] | max \\|m\\| [N m] | "
        + " | ".join(f"mean \\|f\\| {w} [N] | mean \\|m\\| {w} [N m]" for w in windows)
        + " |",
        "|---|---|---|" + "---|---|" * len(windows),
    ]
    for v, m in metrics["variants"].items():
        s = m["sensor_distal_load"]
        lines.append(
            f"| {v} | {s['max_force_N']:.3f} | {s['max_torque_Nm']:.3f} | "
            + " | ".join(f"{s[f'{w}_force_N']:.3f} | {s[f'{w}_torque_Nm']:.3f}" for w in windows)
            + " |"
        )
    return lines


def save_figure(fig: Any, out: Path, stem: str) -> list[str]:
    """Write ``fig`` into ``out`` as ``<stem>.png`` and ``<stem>.svg`` and close it; the file
    names written."""
    import matplotlib.pyplot as plt

    names = []
    for ext in ("png", "svg"):
        fig.savefig(out / f"{stem}.{ext}", dpi=120)
        names.append(f"{stem}.{ext}")
    plt.close(fig)
    return names


def lower_task_figure(
    results: dict[str, SimulationResult], tasks: tuple[str, ...], out: Path
) -> list[str]:
    """``lower_tasks.png/svg``: |x~_i| of every level below the top (``tasks``: the priority
    order) per variant, log scale; the file names written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from eelume.study.figures import legend_beside, task_title

    lower = tasks[1:]
    fig, axes = plt.subplots(
        len(lower), 1, figsize=(9, 2 + 2 * len(lower)), sharex=True, layout="constrained"
    )
    ax = np.atleast_1d(axes)
    for v, r in results.items():
        for a, i in zip(ax, range(2, len(tasks) + 1), strict=True):
            a.semilogy(
                r.t, np.linalg.norm(r.diagnostics[f"x_tilde_{i}"], axis=1) + 1e-12, label=v, lw=0.8
            )
    for a, i, name in zip(ax, range(2, len(tasks) + 1), lower, strict=True):
        title, unit = task_title(name)
        a.set_title(f"Task {i}: {title}", fontsize=10)
        a.set_ylabel(f"$\\|\\tilde x_{i}\\|$ [{unit}]")
    legend_beside(ax[0])
    ax[-1].set_xlabel("t [s]")
    fig.suptitle("Lower-task errors (the top-down disturbance of contact)")
    return save_figure(fig, out, "lower_tasks")


def render_report(sc: Scenario, spec: InteractionSpec, metrics: dict[str, Any]) -> str:
    """``report.md`` of the interaction study, from its metrics."""
    lines = [
        f"# Interaction study: {sc.name}",
        "",
        f"{sc.description}. Robot: {Path(sc.robot).stem}; tasks {', '.join(sc.tasks.order)}. "
        f"Wall: k = {spec.stiffness:g} N/m, c = {spec.damping:g} N s/m, mu = {spec.friction:g}; "
        f"push {1e3 * spec.push:g} mm behind it, slide {1e3 * np.linalg.norm(spec.slide):g} mm. "
        f"{sc.simulation.duration:g} s at dt = {1e3 * sc.simulation.dt:g} ms, controller "
        + (
            "at every RK4 stage"
            if sc.simulation.continuous
            else f"sampled every {1e3 * sc.simulation.control_period:g} ms"
        )
        + f"; controller model inertia x {sc.controller_model.inertia_scale:g}; "
        + f"{metrics.get('backend', 'numpy')} controller backend, wall time "
        + f"{metrics.get('total_wall_time_s', 0.0):.0f} s.",
        "",
        "Phases [s]: " + ", ".join(f"{k} {a:g}-{b:g}" for k, (a, b) in spec.phases.items()) + ".",
        "",
        "| variant | push force [N] | predicted [N] | rel. error | mu_eff sliding | contact "
        "losses | max F_n [N] | "
        + "".join(f"max \\|x~_{i}\\| in contact | " for i in range(2, len(sc.tasks.order) + 1))
        + f"max \\|x~_{len(sc.tasks.order)}\\| before the retraction | touches in "
        "the retraction | saturated (before / in the retraction) |",
        "|---|---|---|---|---|---|---|" + "---|" * len(sc.tasks.order) + "---|---|",
    ]
    for v, m in metrics["variants"].items():
        e = m["lower_task_errors"]
        mu = m["friction_ratio_sliding"]
        lines.append(
            f"| {v} | {m['push_force_N']:.3f} | {m['push_force_predicted_N']:.3f} | "
            f"{m['push_force_relative_error']:.1e} | {'-' if mu is None else f'{mu:.3f}'} | "
            f"{m['contact_losses_before_retract']} | {m['max_normal_force_N']:.2f} | "
            + "".join(f"{e[name]['max_in_contact']:.2e} | " for name in sc.tasks.order[1:])
            + f"{e[sc.tasks.order[-1]]['max_in_contact_before_retract']:.2e} | "
            f"{m['touches_during_retract']} | "
            f"{100 * m['saturated_fraction_before_retract']:.1f} % / "
            f"{100 * m['saturated_fraction_retract']:.1f} % |"
        )
    lines += [
        "",
        "Predicted push force: the series spring k A_n d / (k + A_n) of the wall and the "
        "stiffness the law shows the environment at rest, A_n = K_1 (impedance, (38)) or "
        "K_1 + (D_1 + delta_11) Lambda_1 (sliding, (40)), reduced to the wall normal "
        "(docs/control.md section 10). mu_eff: |F_t| / F_n in the middle of the slide. "
        "Contact losses: the times F_n drops to zero between the first touch and the retraction "
        "(bouncing / chattering); touches in the retraction: new contacts after it starts. "
        "Saturated: the fraction of samples with a thruster or joint motor at its limit "
        "(allocation by scaling). +feedback: Remark 4 (a) + (b) with the wrist F/T sensor; "
        "+tare: its bias estimated while the tool is in front of the wall (BiasTare).",
        *distal_load_lines(metrics, ("approach", "hold")),
        "",
        "![contact force](contact_force.png)",
        "",
        "![lower-task errors](lower_tasks.png)",
        "",
    ]
    return "\n".join(lines)


@dataclass(frozen=True)
class VariantFunctions:
    """What differs between the kinds of variant study: the module functions a
    :class:`VariantStudy` calls (``spec`` is the kind's spec, e.g. :class:`InteractionSpec`)."""

    #: (setup, spec, variant, backend) -> (simulator, ...): one variant's parts, built fresh
    parts: Callable[[StudySetup, Any, str, str], tuple[Any, ...]]
    #: (result, setup, spec, variant) -> the metrics of one variant's result
    metrics: Callable[[SimulationResult, StudySetup, Any, str], dict[str, Any]]
    #: (scenario, spec, metrics) -> ``report.md``
    report: Callable[[Scenario, Any, dict[str, Any]], str]


class VariantStudy(Study):
    """A study of the variants of a scenario's ``[interaction]`` table (a law, with or without
    Remark 4's external-force feedback), each one simulation from the setup's start state,
    serially; subclasses give the phases, their kind's :attr:`functions` (the simulator of a
    variant, its metrics, the report) and the two panels of their figure
    (:meth:`draw_panels`)."""

    #: the kind's functions
    functions: ClassVar[VariantFunctions]
    #: the file stem and the title of the figure of :meth:`draw_panels`
    figure: ClassVar[tuple[str, str]]

    def __init__(self, scenario: Scenario, spec: Any) -> None:
        super().__init__(scenario)
        self.spec = spec

    def phases(self) -> dict[str, tuple[float, float]]:
        """(start, end) [s] of the study's phases."""
        raise NotImplementedError

    def draw_panels(
        self, ax: Any, results: dict[str, SimulationResult], metrics: dict[str, Any]
    ) -> None:
        """Draw the results (by variant) and their metrics (by variant) into the two panels
        ``ax`` (one time axis) of :meth:`draw`, with the panels' y labels."""
        raise NotImplementedError

    def simulator(self, variant: str, backend: str) -> Simulator:
        """The simulator of ``variant`` on the controller ``backend``, built fresh (its
        contacts and the wrist sensor: ``functions.parts``)."""
        return self.functions.parts(self.setup, self.spec, variant, backend)[0]

    def variant_metrics(self, result: SimulationResult, variant: str) -> dict[str, Any]:
        """The metrics of one variant's result (``functions.metrics``)."""
        return self.functions.metrics(result, self.setup, self.spec, variant)

    def variants(self) -> list[Variant]:
        """One variant per entry of ``[interaction] variants``, saved as ``<variant>.npz``."""
        return [Variant(v, self.scenario, f"{v}{RESULT_SUFFIX}") for v in self.spec.variants]

    def simulate(
        self, variant: Variant, backend: str, final_out: Path, **options: Any
    ) -> tuple[SimulationResult, float]:
        """Run the variant's simulator (:meth:`simulator`), :func:`simulate_variant`."""
        sim = self.simulator(variant.name, backend)
        return simulate_variant(self.setup, sim, variant.name, **options)

    def metrics(
        self, results: dict[str, SimulationResult], walls: dict[str, float], backend: str
    ) -> dict[str, Any]:
        """The header (scenario, time stepping, backend, phases) and every variant's metrics."""
        return {
            **variant_study_header(self.scenario, backend, self.phases()),
            "variants": {
                v.name: self.variant_metrics(results[v.file], v.name) for v in self.variants()
            },
        }

    def figures(
        self, results: dict[str, SimulationResult], metrics: dict[str, Any], out: Path
    ) -> list[Callable[[], Any]]:
        """One job drawing every variant (:meth:`draw`)."""
        by_variant = {v.name: results[v.file] for v in self.variants()}
        return [lambda: self.draw(by_variant, metrics["variants"], out)]

    def draw(
        self, results: dict[str, SimulationResult], metrics: dict[str, Any], out: Path
    ) -> list[str]:
        """The study's figure (:attr:`figure`: two panels of :meth:`draw_panels` over t [s], a
        grey line at the start of every phase) and ``lower_tasks`` (:func:`lower_task_figure`)
        of the results and metrics by variant into ``out`` (PNG, SVG); the file names."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from eelume.study.figures import legend_beside

        stem, title = self.figure
        fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True, layout="constrained")
        self.draw_panels(ax, results, metrics)
        ax[1].set_xlabel("t [s]")
        for a in ax:
            for t0, _ in self.phases().values():
                a.axvline(t0, color="0.8", lw=0.5)
        legend_beside(ax[0])
        ax[0].set_title(title)
        names = save_figure(fig, out, stem)
        return names + lower_task_figure(results, self.scenario.tasks.order, out)

    def report(self, metrics: dict[str, Any]) -> str:
        """``report.md`` from the metrics (``functions.report``)."""
        return self.functions.report(self.scenario, self.spec, metrics)


class InteractionStudy(VariantStudy):
    """The interaction study of a scenario (``kind = "interaction"``): every variant of its
    ``[interaction]`` table on the scenario's plant, controller model, time stepping and
    allocation, against the wall. The scenario is a paper-format file or, with a ``[stack]``
    table, a stack scenario (:mod:`eelume.study.general`): the two forms of its task stack."""

    kind = "interaction"
    #: the wall and the wrist sensor (:func:`_parts`); contact force against its prediction,
    #: friction, losses (:func:`variant_metrics`)
    functions = VariantFunctions(_parts, variant_metrics, render_report)
    figure = ("contact_force", "Contact force (dotted: predicted quasi-static push force)")

    def __init__(
        self, scenario: Scenario, spec: InteractionSpec, stack: StackScenario | None = None
    ) -> None:
        super().__init__(scenario, spec)
        self.stack = stack

    @classmethod
    def load(cls, path: str | Path) -> InteractionStudy:
        """The study of the scenario file ``path`` (its ``[interaction]`` table)."""
        r = TomlReader(Path(path), ScenarioError, "scenario")
        stack = load_stack_scenario(path) if "stack" in r.doc else None
        sc = stack.scenario if stack is not None else load_scenario(path)
        spec = load_interaction(path)
        if spec is None:
            raise r.fail("an interaction study (kind = 'interaction') needs an [interaction] table")
        return cls(sc, spec, stack)

    def build_setup(self) -> StudySetup:
        """The scenario's :class:`~eelume.study.setup.StudySetup` (of either form)."""
        if self.stack is None:
            return build_setup(self.scenario)
        return build_stack_setup(replace(self.stack, scenario=self.scenario))

    def check(self) -> None:
        """Refuse phases that do not fit the simulated time (ScenarioError)."""
        sc = self.scenario
        end = self.spec.phases["retract"][1]
        if end > sc.simulation.duration + 1e-9:
            raise ScenarioError(
                f"{sc.source}: the [interaction.motion] phases end at {end:g} s, after the "
                f"simulation ({sc.simulation.duration:g} s, simulation.duration_s or --duration)"
            )

    def phases(self) -> dict[str, tuple[float, float]]:
        """Approach, push, hold, slide, retract."""
        return self.spec.phases

    def draw_panels(
        self, ax: Any, results: dict[str, SimulationResult], metrics: dict[str, Any]
    ) -> None:
        """The normal and the tangential contact force, the predicted push force dotted."""
        n = self.spec.normal
        for v, r in results.items():
            W = r.diagnostics["contact_wall"][:, :3]
            F_n = W @ n
            ax[0].plot(r.t, F_n, label=v, lw=0.8)
            ax[1].plot(r.t, np.linalg.norm(W - np.outer(F_n, n), axis=1), label=v, lw=0.8)
        for m in metrics.values():
            ax[0].axhline(m["push_force_predicted_N"], ls=":", lw=0.8, color="k")
        ax[0].set_ylabel("normal force F_n [N]")
        ax[1].set_ylabel("tangential force |F_t| [N]")


def simulate_variant(
    setup: StudySetup, sim: Simulator, variant: str, **options: Any
) -> tuple[SimulationResult, float]:
    """Run a variant study's simulator ``sim`` from the setup's start state (``options``:
    progress, callback of :meth:`~eelume.sim.simulator.Simulator.run`); the result, its
    metadata naming the variant, the scenario and the task order, and the wall time [s]."""
    sc = setup.scenario
    start = time.perf_counter()
    result = sim.run(setup.q0, setup.v0, sc.simulation.duration, label=variant, **options)
    wall = time.perf_counter() - start
    result.metadata.update({"variant": variant, "scenario": sc.name, "tasks": list(sc.tasks.order)})
    return result, wall


def variant_study_header(sc: Scenario, backend: str, phases: Any) -> dict[str, Any]:
    """The first keys of a variant study's ``metrics.json``."""
    return {
        "scenario": sc.name,
        "duration_s": sc.simulation.duration,
        "dt_s": sc.simulation.dt,
        "backend": backend,
        "phases_s": phases,
    }


def run_interaction(
    sc: Scenario,
    spec: InteractionSpec,
    out: Path,
    *,
    progress: bool | None = None,
    meshcat: bool = False,
    backend: str = "compiled",
) -> dict[str, Any]:
    """Run every variant of ``spec`` on the paper-format scenario ``sc``
    (:class:`InteractionStudy`) into ``out`` with :func:`~eelume.study.study.run_study`
    (``meshcat``: also an offline HTML replay per variant, contact forces drawn as arrows);
    returns the metrics."""
    return run_study(
        InteractionStudy(sc, spec), out, progress=progress, meshcat=meshcat, backend=backend
    )
