"""The interaction study: eelume/study/scenarios/wall_contact.toml, its
``[interaction]`` table, and a shortened run through ``eelume paper --scenario``'s code path."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from eelume.errors import ScenarioError
from eelume.study.interaction import ee_reference, load_interaction, run_interaction
from eelume.study.scenario import DEFAULT_SCENARIO, load_scenario
from eelume.study.setup import build_setup

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

WALL = DEFAULT_SCENARIO.parent / "wall_contact.toml"


def test_the_shipped_scenario_parses() -> None:
    sc = load_scenario(WALL)
    spec = load_interaction(WALL)
    assert spec is not None and load_interaction(DEFAULT_SCENARIO) is None
    assert spec.variants == ("impedance", "impedance+feedback", "sliding", "sliding+feedback")
    assert spec.stiffness == 2000.0 and spec.friction == 0.4 and spec.bandwidth is None
    assert spec.phases["retract"][1] <= sc.simulation.duration
    # the reference: at the wall at the end of the approach, push_m behind it after the push,
    # slid along it, back at the start
    p = build_setup(sc).ee_position_ref
    ref = ee_reference(spec, p)
    wall = p + spec.wall_offset
    ph = spec.phases
    assert np.allclose(ref.evaluate(ph["approach"][1]).x, p + np.array([0.02, 0, 0]))
    pushed = ref.evaluate(ph["hold"][1]).x
    assert float(spec.normal @ (pushed - wall)) == pytest.approx(-0.1)
    assert np.allclose(ref.evaluate(ph["slide"][1]).x - pushed, spec.slide)
    assert np.allclose(ref.evaluate(sc.simulation.duration).x, p)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (('"sliding+feedback"]', '"sliding+feedforward"]'), r"'sliding\+feedforward' is not"),
        (("friction = 0.4", "friction = -0.4"), r"interaction.wall.friction' = -0.4 is outside"),
        (("stiffness_N_per_m = 2000.0", "stiffness_N_per_m = -1.0"), "stiffness_N_per_m"),
        (("slide_m = [0.0, 0.1, 0.0]", "slide_m = [0.1, 0.0, 0.0]"), "must be tangential"),
        (("push_s = 3.0", "push_s = 3.0\nspeed = 1"), r"unknown key\(s\) \['speed'\]"),
        (("seed = 0", "seed = -2"), "seed' must be an integer >= 0"),
    ],
)
def test_bad_interaction_tables_are_named(tmp_path: Path, edit, match) -> None:
    text = WALL.read_text()
    assert edit[0] in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(edit[0], edit[1]))
    with pytest.raises(ScenarioError, match=match) as info:
        load_interaction(path)
    assert str(path) in str(info.value)


def test_a_short_run_writes_the_study(tmp_path: Path) -> None:
    """Approach, push, hold, slide, retract in 5.5 s (impedance with and without feedback):
    every output is written, the metrics are finite, the wall was touched and pushed, and with the
    feedback the joints' error in contact is smaller than without it."""
    spec = load_interaction(WALL)
    assert spec is not None
    spec = dataclasses.replace(
        spec,
        variants=("impedance", "impedance+feedback"),
        approach=1.5,
        push_time=1.5,
        hold=1.5,
        slide_time=0.5,
        retract=0.5,
    )
    sc = load_scenario(WALL).with_overrides(duration=5.5, dt=4e-3, control_period=4e-3)
    out = tmp_path / "interaction"
    metrics = run_interaction(sc, spec, out, progress=False, backend="numpy")  # no compile in CI
    names = {p.name for p in out.iterdir()}
    expected = {"impedance.npz", "impedance+feedback.npz", "metrics.json", "report.md"}
    expected |= {f"{f}.{e}" for f in ("contact_force", "lower_tasks") for e in ("png", "svg")}
    assert expected | {"manifest.json"} <= names
    assert json.loads((out / "metrics.json").read_text()) == json.loads(json.dumps(metrics))
    report = (out / "report.md").read_text()
    assert "| impedance+feedback |" in report and "![contact force](contact_force.png)" in report
    assert "mounted on joint 'joint_8'; distal: joint_8)" in report  # what the sensor carries
    m, f = metrics["variants"]["impedance"], metrics["variants"]["impedance+feedback"]
    for v in (m, f):
        assert v["max_normal_force_N"] > 1.0 and 0 < v["contact_fraction"] < 1
        # the push is not quasi-static in this short run (its compliance is tested in
        # tests/test_contact.py); the wall is pushed, with a force of the predicted order
        assert 0.2 < v["push_force_N"] / v["push_force_predicted_N"] < 1.5
        # the sensor reads link_9's loads besides the wall: a few newtons here
        distal = v["sensor_distal_load"]
        assert 0.1 < distal["max_force_N"] < 50.0 and distal["hold_force_N"] > 0.0
    assert (
        f["lower_task_errors"]["joints"]["max_in_contact"]
        < m["lower_task_errors"]["joints"]["max_in_contact"]
    )


def test_paper_options_that_do_not_apply_are_refused(tmp_path: Path, capsys) -> None:
    """``eelume paper --scenario wall_contact.toml`` is refused (its kind is 'interaction': the
    error points to ``eelume run``); ``eelume run wall_contact.toml`` takes no --laws (its
    variants are [interaction].variants) and no duration shorter than its phases: one-line
    errors, exit 2, before anything is simulated or written."""
    from eelume.cli import main

    out = tmp_path / "o"
    assert main(["paper", "--scenario", str(WALL), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "kind is 'interaction', not 'paper'" in err and f"eelume run {WALL}" in err
    assert len(err.splitlines()) == 1 and not out.exists()
    assert main(["run", str(WALL), "--laws", "impedance", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "is a study of kind 'interaction': --laws does not apply" in err
    assert len(err.splitlines()) == 1 and not out.exists()
    assert main(["run", str(WALL), "--duration", "5", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "phases end at 15 s, after the simulation (5 s" in err and not out.exists()


def test_the_bias_scenario_and_the_tare_variant(tmp_path: Path) -> None:
    """scenarios/wall_contact_bias.toml: the '+feedback+tare' variant (BiasTare with the wall
    map) and the sensor's bias, noise and tare margin; '+tare' without the feedback is refused."""
    path = DEFAULT_SCENARIO.parent / "wall_contact_bias.toml"
    spec = load_interaction(path)
    assert spec is not None
    assert spec.variants == ("impedance+feedback", "impedance+feedback+tare")
    assert spec.bias is not None and np.allclose(spec.bias, [0.5, -0.5, 0.5, 0.05, -0.05, 0.05])
    assert spec.tare_margin == 0.005 and spec.force_std == 0.1
    bad = tmp_path / "bad.toml"
    bad.write_text(path.read_text().replace('"impedance+feedback+tare"', '"impedance+tare"'))
    with pytest.raises(ScenarioError, match=r"'impedance\+tare' is not '<law>' or"):
        load_interaction(bad)
