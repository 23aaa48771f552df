"""eelume run: the general runner. A paper-format scenario runs exactly as eelume paper (same
metrics); the BlueVolta intervention keeps its end effector within 1 cm after the transient;
stack declarations are validated with the file and the key named."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from eelume.cli import main
from eelume.errors import EelumeError, ScenarioError
from eelume.study.general import build_stack_setup, load_stack_scenario
from eelume.study.kinds import read_kind
from eelume.study.scenario import DEFAULT_SCENARIO

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

SCENARIOS = DEFAULT_SCENARIO.parent
BLUEVOLTA = SCENARIOS / "bluevolta_intervention.toml"


def _without_wall_times(value):
    if isinstance(value, dict):
        return {k: _without_wall_times(v) for k, v in value.items() if "wall_time" not in k}
    return value


def test_run_on_the_paper_scenario_gives_the_metrics_of_eelume_paper(tmp_path: Path) -> None:
    common = ["--duration", "0.05", "--laws", "impedance", "--processes", "1"]
    assert main(["paper", *common, "--out", str(tmp_path / "paper")]) == 0
    assert main(["run", str(DEFAULT_SCENARIO), *common, "--out", str(tmp_path / "run")]) == 0
    paper = json.loads((tmp_path / "paper" / "metrics.json").read_text())
    run = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert _without_wall_times(run) == _without_wall_times(paper)
    assert run["laws"]["impedance"]["tasks"]["ee_position"]["final"] > 0


def test_bluevolta_intervention_holds_the_end_effector_within_1_cm(tmp_path: Path) -> None:
    out = tmp_path / "bv"
    assert (
        main(["run", str(BLUEVOLTA), "--duration", "5", "--laws", "impedance", "--out", str(out)])
        == 0
    )
    metrics = json.loads((out / "metrics.json").read_text())
    m = metrics["laws"]["impedance"]
    assert m["transient_over"]
    ee = m["tasks"]["ee_position"]
    assert ee["max_after_transient"] < 0.01  # m
    assert ee["max_transient"] > 0.03  # it did start away (the 5 cm base offset)
    assert m["tasks"]["vehicle_attitude"]["max_after_transient"] < 0.01  # rad
    assert m["saturated_fraction"] == 0.0
    assert [t["name"] for t in metrics["tasks"]] == [
        "ee_position",
        "ee_orientation",
        "vehicle_attitude",
        "arm_posture",
    ]
    for name in ("report.md", "fig3.png", "fig4.png", "impedance.npz", "manifest.json"):
        assert (out / name).is_file()
    assert "| impedance | ee_position |" in (out / "report.md").read_text()


def test_the_stack_scenario_declares_a_full_rank_stack() -> None:
    assert read_kind(BLUEVOLTA) == "stack" and read_kind(DEFAULT_SCENARIO) == "paper"
    spec = load_stack_scenario(BLUEVOLTA)
    setup = build_stack_setup(spec)
    assert [t.dim for t in setup.stack.tasks] == [3, 3, 3, 5]
    state = setup.stack.evaluate(setup.q_ref, setup.v0)
    assert np.linalg.svd(state.J_all, compute_uv=False).min() > 0.4
    # references: the value at the reference configuration, then the declared move
    ref = setup.references["ee_position"]
    start, end = ref.sample(0.0).x, ref.sample(15.0).x
    assert np.allclose(end - start, [0.0, 0.15, 0.0], atol=1e-12)
    assert np.allclose(setup.references["ee_orientation"].sample(3.0).x, 0.0)


def _variant(tmp_path: Path, old: str, new: str) -> Path:
    text = BLUEVOLTA.read_text()
    for o, n in zip(old.split("|"), new.split("|"), strict=True):
        assert o in text
        text = text.replace(o, n, 1)
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ('type = "base_orientation"', 'type = "base_pose"', "stack.task[3].type' must be one of"),
        ('frame = "grasping_poing"    #', 'frame = "nowhere"    #', "no frame 'nowhere'"),
        ("K = [20.0, 20.0, 20.0, 0.5, 0.5]", "K = [20.0, 20.0, 20.0, 0.5]", "stack.task[4].K"),
        (
            '"bravo_finger2_joint"]|0.5, 0.5]|0.05, 0.05]|0.01, 0.01]',
            '"bravo_finger2_joint", "joint4"]|0.5, 0.5, 1.0]|0.05, 0.05, 1.0]|0.01, 0.01, 1.0]',
            "sum to 15",
        ),
        (
            "offsets_m = [[0.0, 0.0, 0.0], [0.0, 0.15, 0.0]]",
            "offsets_m = [[0.0, 0.15, 0.0]]",
            "one row per time",
        ),
        ('name = "vehicle_attitude"', 'name = "ee_position"', "used twice"),
        ('urdf = "bluevolta_bravo7_gripper"', 'urdf = "nothing.urdf"', "neither a named robot"),
    ],
)
def test_bad_stack_declarations_name_the_file_and_the_key(tmp_path, old, new, message) -> None:
    path = _variant(tmp_path, old, new)
    with pytest.raises(EelumeError) as info:
        build_stack_setup(load_stack_scenario(path))
    assert message in str(info.value)
    if "named robot" not in message:  # a robot that cannot be found is a ModelFileError
        assert isinstance(info.value, ScenarioError) and str(path) in str(info.value)


@pytest.mark.parametrize(
    ("option", "message"),
    [("--meshcat", "writes no replays"), ("--sampled-only", "applies to the paper study only")],
)
def test_paper_only_options_are_refused_for_a_stack_scenario(
    tmp_path: Path, capsys, option: str, message: str
) -> None:
    assert main(["run", str(BLUEVOLTA), option, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "is a study of kind 'stack'" in err and message in err
    assert not (tmp_path / "o").exists()
