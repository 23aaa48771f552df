"""The scenario schema: a parsed Scenario is nested like its file (one object per table, the
keys without their unit suffix, degrees read as radians), a stack file leaves the paper-only
tables None, ``Scenario.replace`` merges a table's mapping, and the former flat field names are
gone (every reader uses the nested form). Expected values are read from the files with
tomllib, independently of the scenario reader."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import tomllib

from eelume.errors import ScenarioError
from eelume.study.general import load_stack_scenario
from eelume.study.scenario import (
    DEFAULT_SCENARIO,
    Actuators,
    Scenario,
    Simulation,
    load_scenario,
)
from eelume.study.setup import build_setup

SCENARIOS = DEFAULT_SCENARIO.parent
#: the committed files in the paper format (read by load_scenario), the rest are stack files
PAPER_FORMAT = sorted(
    [*SCENARIOS.glob("paper*.toml"), SCENARIOS / "docking.toml", *SCENARIOS.glob("wall_*.toml")]
)
STACK_FORMAT = [SCENARIOS / "bluevolta_intervention.toml", SCENARIOS / "bluevolta_wall.toml"]


def _doc(path: Path) -> dict:
    with path.open("rb") as f:
        return tomllib.load(f)


def _check_common(sc: Scenario, doc: dict) -> None:
    """The tables every scenario format shares, against the file's values."""
    sim = doc["simulation"]
    assert sc.simulation.duration == sim["duration_s"]
    assert sc.simulation.dt == sim["dt_s"]
    assert sc.simulation.control_period == sim["control_period_s"]
    assert sc.simulation.continuous is sim["continuous_control"]
    assert sc.simulation.motion_start == sim["motion_start_s"]
    assert sc.simulation.log_period == sim.get("log_period_s")
    assert sc.simulation.divergence_error == sim.get("divergence_error_m")
    ref = doc["reference_configuration"]
    np.testing.assert_array_equal(sc.reference_configuration.base_position, ref["base_position_m"])
    np.testing.assert_allclose(
        sc.reference_configuration.base_rpy, np.deg2rad(ref["base_rpy_deg"]), rtol=1e-15
    )
    np.testing.assert_allclose(
        sc.reference_configuration.joints, np.deg2rad(ref["joints_deg"]), rtol=1e-15
    )
    init = doc["initial_state"]
    np.testing.assert_array_equal(
        sc.initial_state.base_position_offset, init["base_position_offset_m"]
    )
    assert sc.initial_state.joint_offset == pytest.approx(
        math.pi * init["joint_offset_deg"] / 180, rel=1e-15
    )
    assert sc.controller.laws == tuple(doc["controller"]["laws"])
    assert sc.controller.sign_epsilon == doc["controller"]["sign_epsilon"]
    assert sc.controller.feedforward == doc["controller"]["feedforward"]
    assert sc.controller_model.inertia_scale == doc["controller_model"]["inertia_scale"]
    assert sc.controller_model.nonlinear_drag is doc["controller_model"]["nonlinear_drag"]
    assert sc.actuators.saturation == doc["actuators"]["saturation"]


@pytest.mark.parametrize("path", PAPER_FORMAT, ids=lambda p: p.name)
def test_a_paper_format_scenario_is_nested_like_its_file(path: Path) -> None:
    sc, doc = load_scenario(path), _doc(path)
    _check_common(sc, doc)
    traj = doc["trajectory"]
    assert sc.trajectory is not None
    assert (sc.trajectory.hold, sc.trajectory.forward, sc.trajectory.back) == (
        traj["hold_s"],
        traj["forward_s"],
        traj["back_s"],
    )
    np.testing.assert_array_equal(sc.trajectory.ee_displacement, traj["ee_displacement_m"])
    np.testing.assert_allclose(
        sc.trajectory.c_shape_joints, np.deg2rad(traj["c_shape_joints_deg"]), rtol=1e-15
    )
    assert sc.tasks.order == tuple(doc["tasks"]["order"])
    assert sc.tasks.end_effector_frame == doc["tasks"]["end_effector_frame"]
    assert sc.actuators.thrust_limit == doc["actuators"]["thrust_limit_N"]
    assert sc.actuators.joint_torque_limit == doc["actuators"]["joint_torque_limit_Nm"]
    for task, g in doc["gains"].items():
        np.testing.assert_array_equal(sc.gains[task].K, g["K"])
        np.testing.assert_array_equal(sc.gains[task].D, g["D"])
        np.testing.assert_array_equal(sc.gains[task].K_S, g["K_S"])
        assert sc.gains[task].lam == g["lambda"]


@pytest.mark.parametrize("path", STACK_FORMAT, ids=lambda p: p.name)
def test_a_stack_scenario_leaves_the_paper_only_tables_none(path: Path) -> None:
    sc, doc = load_stack_scenario(path).scenario, _doc(path)
    _check_common(sc, doc)
    names = tuple(t["name"] for t in doc["stack"]["task"])
    assert sc.tasks.order == names and sc.tasks.end_effector_frame is None
    assert sc.trajectory is None
    assert sc.actuators == Actuators(saturation=doc["actuators"]["saturation"])
    assert list(sc.gains) == list(names)
    with pytest.raises(
        ScenarioError, match=rf"{path.name}: the paper's study needs \[trajectory\]"
    ):
        build_setup(sc)


def test_replace_merges_a_table_mapping_and_keeps_the_original() -> None:
    sc = load_scenario()
    out = sc.replace(simulation={"duration": 0.3}, actuators={"saturation": "clip"}, name="x")
    assert out.simulation == Simulation(**{**vars(sc.simulation), "duration": 0.3})
    assert out.actuators.saturation == "clip"
    assert out.actuators.thrust_limit == sc.actuators.thrust_limit
    assert out.name == "x" and out.controller is sc.controller
    assert sc.simulation.duration != 0.3 and sc.actuators.saturation != "clip"  # unchanged
    whole = Simulation(1.0, 0.01, 0.01, False, 0.0)
    assert sc.replace(simulation=whole).simulation is whole
    with pytest.raises(TypeError, match="duration"):
        sc.replace(simulation={"duration_s": 0.3})
    with pytest.raises(TypeError, match="dt"):
        sc.replace(dt=0.01)  # no flat fields: dt lives in the simulation table


def test_with_overrides_changes_only_the_tables_it_names() -> None:
    sc = load_scenario()
    out = sc.with_overrides(duration=0.5, dt=5e-4, laws=("sliding",))
    assert (out.simulation.duration, out.simulation.dt) == (0.5, 5e-4)
    assert out.simulation.control_period == sc.simulation.control_period  # a multiple of 5e-4
    assert out.controller.laws == ("sliding",)
    assert out.controller.sign_epsilon == sc.controller.sign_epsilon
    for name in ("trajectory", "tasks", "actuators", "reference_configuration", "gains"):
        assert getattr(out, name) is getattr(sc, name)


#: The former flat fields of Scenario and the nested attribute that holds each now.
FORMER_FLAT = {
    "duration": "simulation.duration",
    "dt": "simulation.dt",
    "control_period": "simulation.control_period",
    "continuous": "simulation.continuous",
    "motion_start": "simulation.motion_start",
    "divergence_error": "simulation.divergence_error",
    "log_period": "simulation.log_period",
    "base_position": "reference_configuration.base_position",
    "joints": "reference_configuration.joints",
    "joint_offset": "initial_state.joint_offset",
    "hold": "trajectory.hold",
    "ee_displacement": "trajectory.ee_displacement",
    "task_order": "tasks.order",
    "end_effector_frame": "tasks.end_effector_frame",
    "laws": "controller.laws",
    "sign_epsilon": "controller.sign_epsilon",
    "inertia_scale": "controller_model.inertia_scale",
    "controller_nonlinear_drag": "controller_model.nonlinear_drag",
    "thrust_limit": "actuators.thrust_limit",
    "saturation": "actuators.saturation",
}


@pytest.mark.parametrize("path", [DEFAULT_SCENARIO, STACK_FORMAT[0]], ids=lambda p: p.name)
def test_the_former_flat_fields_live_in_their_tables_only(path: Path) -> None:
    sc = load_scenario(path) if path == DEFAULT_SCENARIO else load_stack_scenario(path).scenario
    for flat, nested in FORMER_FLAT.items():
        assert not hasattr(sc, flat), f"Scenario.{flat} still exists (now {nested})"
        table, key = nested.split(".")
        if getattr(sc, table) is not None:  # a stack file has no trajectory
            assert hasattr(getattr(sc, table), key), nested
