"""The actuator study: the scenario files eelume/study/scenarios/
paper_actuators*.toml, and the closed-loop claims at the paper's limits (60 N / 16 N m):
priority-preserving saturation keeps the top task better than scaling during the first 2 s,
and per-actuator clipping loses the top task, reported as a clear error."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from eelume.errors import DivergenceError, ParameterError, ScenarioError
from eelume.sim.result import SimulationResult
from eelume.study.actuator_report import main
from eelume.study.metrics import task_errors
from eelume.study.runner import run_law
from eelume.study.scenario import DEFAULT_SCENARIO, load_scenario
from eelume.study.setup import build_setup

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

SCENARIOS = Path(DEFAULT_SCENARIO).parent
FILES = sorted(SCENARIOS.glob("paper_actuators*.toml"))

#: what each file changes of the paper's study (every other field must be the paper's)
EXPECTED = {
    "paper_actuators_clip.toml": ("clip", None, 0),
    "paper_actuators_scale.toml": ("scale", None, 0),
    "paper_actuators_priority.toml": ("priority", None, 0),
    "paper_actuators_lag_0.1.toml": ("priority", {"thruster_time_constant": 0.1}, 0),
    "paper_actuators_lag_0.3.toml": ("priority", {"thruster_time_constant": 0.3}, 0),
    "paper_actuators_propeller.toml": (
        "priority",
        {"propeller_map": True, "thruster_time_constant": 0.1, "joint_speed_limits": True},
        0,
    ),
    "paper_actuators_sensing_delay_1.toml": ("priority", None, 1),
    "paper_actuators_sensing_delay_2.toml": ("priority", None, 2),
}


def _same(a: object, b: object) -> bool:
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and _same(dataclasses.asdict(a), dataclasses.asdict(b))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return a == b


def test_the_study_files_are_the_paper_with_only_the_stated_changes():
    assert [p.name for p in FILES] == sorted(EXPECTED)
    paper = load_scenario()
    assert paper.simulation.divergence_error is None and paper.actuator_dynamics is None
    for path in FILES:
        sc = load_scenario(path)
        saturation, dynamics, delay = EXPECTED[path.name]
        assert (sc.actuators.saturation, sc.actuator_dynamics, sc.sensing.delay_samples) == (
            saturation,
            dynamics,
            delay,
        ), path.name
        assert sc.simulation.divergence_error == 0.75
        assert sc.sensing.noisy == (delay > 0)
        assert sc.continuous_study is None  # the variants are sampled studies only
        # the paper with the stated changes: names, saturation, actuator dynamics, sensing and
        # the divergence bound (the continuous study is asserted None above)
        stated = paper.replace(
            source=sc.source,
            name=sc.name,
            description=sc.description,
            actuators={"saturation": sc.actuators.saturation},
            actuator_dynamics=sc.actuator_dynamics,
            sensing=sc.sensing,
            simulation={"divergence_error": sc.simulation.divergence_error},
            continuous_study=sc.continuous_study,
        )
        for f in dataclasses.fields(sc):
            assert _same(getattr(sc, f.name), getattr(stated, f.name)), (path.name, f.name)


def test_divergence_bound_is_validated(tmp_path):
    text = DEFAULT_SCENARIO.read_text()
    path = tmp_path / "x.toml"
    path.write_text(
        text.replace("motion_start_s = 10.0", "motion_start_s = 10.0\ndivergence_error_m = -1")
    )
    with pytest.raises(ScenarioError, match="divergence_error_m"):
        load_scenario(path)


def _first_seconds(saturation: str, law: str, duration: float = 2.0):
    sc = load_scenario(FILES[0]).replace(
        actuators={"saturation": saturation}, simulation={"duration": duration}
    )
    result, _ = run_law(build_setup(sc), law)
    return result, task_errors(result, sc.tasks.order)


@pytest.mark.parametrize("law", ["impedance", "sliding"])
def test_priority_keeps_the_top_task_better_than_scaling_in_the_first_2_s(law):
    prio, e_prio = _first_seconds("priority", law)
    scale, e_scale = _first_seconds("scale", law)
    for r in (prio, scale):  # nothing diverges, the limits hold
        assert np.all(np.isfinite(r.q)) and r.t[-1] == pytest.approx(2.0)
        lim = build_setup(load_scenario()).plant.actuator_limits
        assert np.all(np.abs(r.u) <= lim * (1 + 1e-12))
    top_p, top_s = e_prio["ee_position"], e_scale["ee_position"]
    assert top_p[0] == top_s[0]  # the same start: the initial error (0.44 m) is the max
    later = prio.t >= 0.2
    # after the first 0.2 s the top task's error is lower at every sample, so is its maximum
    assert np.all(top_p[later] < top_s[later])
    assert top_p[later].max() < top_s[later].max()
    assert top_p[-1] < 0.8 * top_s[-1]  # at 2 s: 0.074 vs 0.099 m (impedance)
    # the price is paid by the lowest level (the joint posture), not by the top task
    assert e_prio["joints"][later].max() > e_scale["joints"][later].max()


def test_clipping_loses_the_top_task_as_a_clear_error():
    sc = load_scenario(SCENARIOS / "paper_actuators_clip.toml").replace(
        simulation={"duration": 5.0}
    )
    lost = r"the loop lost its top task 'ee_position'.*'clip'"
    with pytest.raises(DivergenceError, match=lost) as info:
        run_law(build_setup(sc), "sliding")
    partial = info.value.result
    assert partial is not None and 0.3 < partial.t[-1] < 5.0  # stopped when it happened
    assert np.all(np.isfinite(partial.q))  # a clear error, not a NaN
    err = task_errors(partial, sc.tasks.order)["ee_position"]
    assert err[-1] > 0.75 - 0.2 and err.max() > 0.6


def test_the_comparison_report_is_computed_from_the_results(tmp_path):
    paths = {}
    for mode in ("scale", "priority"):
        sc = load_scenario().replace(actuators={"saturation": mode}, simulation={"duration": 0.4})
        result, _ = run_law(build_setup(sc), "sliding")
        paths[mode] = result.save(tmp_path / mode / "sliding.npz")
    out = tmp_path / "report"
    assert (
        main(
            [
                "--run",
                f"scale={paths['scale'].parent}",
                "--run",
                f"priority={paths['priority']}",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    m = json.loads((out / "metrics.json").read_text())
    for mode, path in paths.items():
        r = SimulationResult.load(path)
        e1 = np.linalg.norm(r.diagnostics["x_tilde_1"], axis=1)
        got = m["runs"][mode]["laws"]["sliding"]
        # the report uses the TRUE state's errors; with ideal sensing they are the controller's
        assert got["tasks"]["ee_position"]["max_0.2_2s"] == pytest.approx(
            e1[r.t >= 0.2].max(), rel=1e-9
        )
        assert got["saturated_fraction"] == pytest.approx(r.saturated.any(axis=1).mean())
        assert got["diverged"] is None and got["tasks"]["ee_position"]["at_2s"] is None
    assert "level_scaled_fraction" in m["runs"]["priority"]["laws"]["sliding"]
    report = (out / "report.md").read_text()
    assert report.count("| sliding") == 0 and report.count("Alt. 2") == 2
    assert (out / "saturation_task1.png").is_file() and (out / "manifest.json").is_file()
    with pytest.raises(ParameterError, match="LABEL=PATH"):
        main(["--run", "nolabel", "--out", str(out)])


def test_the_study_runs_on_run_study_with_the_reports_metrics(tmp_path):
    """The committed study file as one Study on run_study (two labels, 0.4 s, one law): its
    metrics are those of the comparison of the same result files (``--run``), the same code;
    a law that loses its top task is a result of the study, marked diverged."""
    from eelume.study.actuator_report import ActuatorStudy
    from eelume.study.registry import load_study
    from eelume.study.study import run_study

    path = Path(DEFAULT_SCENARIO).parents[1] / "studies" / "actuators.toml"
    full = load_study(path)
    assert isinstance(full, ActuatorStudy) and len(full.variants()) == 8 * 3
    assert sorted(str(sc.source) for sc in full.scenarios.values()) == [str(p) for p in FILES]
    study = ActuatorStudy(
        {label: full.scenarios[label] for label in ("scale", "priority")}, notes="notes."
    ).with_overrides(duration=0.4, laws=("sliding",))
    out = tmp_path / "actuators"
    m = run_study(study, out, executor="serial", progress=False)
    assert sorted(p.name for p in out.glob("*.npz")) == [
        "priority-sliding.npz",
        "scale-sliding.npz",
    ]
    assert (out / "saturation_task1.png").is_file() and (out / "report.md").read_text().endswith(
        "notes."
    )
    again = tmp_path / "again"
    argv = [
        "--run",
        f"scale={out / 'scale-sliding.npz'}",
        "--run",
        f"priority={out / 'priority-sliding.npz'}",
    ]
    assert main([*argv, "--out", str(again)]) == 0
    assert json.loads((again / "metrics.json").read_text())["runs"] == m["runs"]
    # a run that loses its top task is kept as the study's result, marked diverged
    clip = full.scenarios["clip"].replace(
        simulation={"duration": 5.0}, controller={"laws": ("sliding",)}
    )
    result, _ = ActuatorStudy({"clip": clip}).simulate(
        ActuatorStudy({"clip": clip}).variants()[0], "compiled", tmp_path, progress=False
    )
    assert "lost its top task" in result.metadata["diverged"] and result.t[-1] < 5.0


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ('format = "eelume-study/1"\nkind = "actuators"\n', "missing table [runs]"),
        ('format = "eelume-study/1"\nkind = "actuators"\n[runs]\n', "table [runs] is empty"),
        ('format = "eelume-study/2"\nkind = "actuators"\n[runs]\na = "x.toml"\n', "'format'"),
        ('format = "eelume-study/1"\nkind = "actuators"\nruns = 1\n', "key 'runs'"),
        ('format = "eelume-study/1"\nkind = "actuators"\nextra = 1\n[runs]\n', "['extra']"),
        ('format = "eelume-study/1"\nkind = "actuators"\n[runs]\na = "x.toml"\n', "x.toml"),
    ],
)
def test_a_bad_actuator_study_file_names_the_file_and_key(tmp_path, text, needle):
    from eelume.study.registry import load_study

    path = tmp_path / "study.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_study(path)
    assert needle in str(info.value) and str(path.parent) in str(info.value)
