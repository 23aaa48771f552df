"""The docking variant of the interaction study: eelume/study/scenarios/docking.toml,
its ``[interaction.dock]`` table, and a shortened run; the BlueVolta + Bravo 7 wall scenario
(a stack scenario with ``[interaction]``) and its wrist sensor frame."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from eelume.errors import ScenarioError
from eelume.sim.contact import ConstantWrench
from eelume.sim.force_sensor import ForceTorqueSensor
from eelume.study.docking import handle_pose, load_docking, run_docking
from eelume.study.general import build_stack_setup, load_stack_scenario
from eelume.study.interaction import load_interaction, top_frame
from eelume.study.scenario import DEFAULT_SCENARIO, load_scenario
from eelume.study.setup import build_setup

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

DOCK = DEFAULT_SCENARIO.parent / "docking.toml"
BLUEVOLTA = DEFAULT_SCENARIO.parent / "bluevolta_wall.toml"


def test_the_shipped_docking_scenario_parses() -> None:
    spec = load_docking(DOCK)
    assert spec is not None and load_interaction(DOCK) is None  # by its kind, "docking"
    assert load_docking(DEFAULT_SCENARIO.parent / "wall_contact.toml") is None
    assert spec.variants == ("impedance", "impedance+feedback", "sliding", "sliding+feedback")
    assert np.allclose(spec.preload, [0.02, 0, 0]) and spec.stiffness == 2000.0
    assert np.allclose(np.rad2deg(spec.preload_rotation), [0, 0, 3])
    assert spec.disturbance is not None and np.allclose(spec.disturbance, [0, 3, 0, 0, 0, 0])
    sc = load_scenario(DOCK)
    assert list(spec.phases(sc)) == ["preload", "move", "rest", "pushed"]
    assert spec.phases(sc)["pushed"] == (12.0, 20.0)
    setup = build_setup(sc)
    assert np.allclose(handle_pose(setup).translation, setup.ee_position_ref)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (("stiffness_N_per_m = 2000.0", "stiffness_N_per_m = -1.0"), "stiffness_N_per_m"),
        (("preload_s = 1.5", "preload_s = 1.5\nspeed = 1"), r"unknown key\(s\) \['speed'\]"),
        (("force_N = [0.0, 3.0, 0.0]", "force_N = [0.0, 3.0]"), "force_N"),
        (("seed = 0", "seed = 0\ntare_margin_m = 0.01"), "does not apply to a docking study"),
    ],
)
def test_bad_docking_tables_are_named(tmp_path: Path, edit, match) -> None:
    text = DOCK.read_text()
    assert edit[0] in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(edit[0], edit[1]))
    with pytest.raises(ScenarioError, match=match) as info:
        load_docking(path)
    assert str(path) in str(info.value)


def test_a_short_docking_run(tmp_path: Path) -> None:
    """Preload 1.6 s (the references' quintics in 1 s), joints move 0.2 s, pushed from 1.9 s
    (impedance with and without the feedback, the scenario's dt = 2 ms, NumPy backend: no
    compile in CI): every output is written; with the feedback the orientation level is not
    loaded by the docking torque (Remark 4 (a): only the top level is compliant), so its error
    at the end of the preload is 20 times smaller (measured 6e-4 vs 3.1e-2 rad; the full run:
    3e-4 vs 3.8e-2) and the docking torque is the handle's spring on the whole preload angle,
    k_r 3 deg = 2.62 N m (measured 2.59 N m; without the feedback 0.98 N m: level 2 yields)."""
    spec = load_docking(DOCK)
    assert spec is not None
    spec = dataclasses.replace(
        spec, variants=("impedance", "impedance+feedback"), disturbance_start=1.9, preload_time=1.0
    )
    sc = (
        load_scenario(DOCK)
        .with_overrides(duration=2.0)
        .replace(trajectory={"hold": 1.6, "forward": 0.2})
    )
    out = tmp_path / "docking"
    metrics = run_docking(sc, spec, out, progress=False, backend="numpy")
    names = {p.name for p in out.iterdir()}
    expected = {"impedance.npz", "impedance+feedback.npz", "metrics.json", "report.md"}
    expected |= {f"{f}.{e}" for f in ("dock_wrench", "lower_tasks") for e in ("png", "svg")}
    assert expected | {"manifest.json"} <= names
    assert json.loads((out / "metrics.json").read_text()) == json.loads(json.dumps(metrics))
    report = (out / "report.md").read_text()
    assert "| impedance+feedback | preload |" in report
    assert "mean \\|f\\| preload [N]" in report  # the sensor's distal loads, tabulated
    assert 0.0 < metrics["variants"]["impedance"]["sensor_distal_load"]["preload_force_N"] < 50.0
    m, f = metrics["variants"]["impedance"], metrics["variants"]["impedance+feedback"]
    for v in (m, f):
        ratio = np.linalg.norm(v["preload"]["force_N"]) / np.linalg.norm(
            v["preload"]["force_predicted_N"]
        )
        print(f"\npreload |f| / predicted {ratio:.3f}, |m| {v['preload']['torque_norm_Nm']:.3f}")
    e_m = m["lower_task_errors"]["ee_orientation"]["final_preload"]
    e_f = f["lower_task_errors"]["ee_orientation"]["final_preload"]
    print(f"\nmax |x~_2| in the preload: {e_m:.2e} without, {e_f:.2e} with the feedback")
    assert e_f < 0.05 * e_m
    k_r_angle = spec.rotational_stiffness * np.deg2rad(3.0)
    assert f["preload"]["torque_norm_Nm"] == pytest.approx(k_r_angle, rel=0.05)


def test_the_bluevolta_wall_scenario() -> None:
    """The BlueVolta + Bravo 7 wall study is a stack scenario with ``[interaction]``: its top
    task is the grasping point's position, its feedback sensor the URDF's
    ``force_torque_sensor`` link, which is on the same body (joint 6's) as the grasping point,
    so J_S^T of the contact's wrench at the sensor is the contact's generalized force J_c^T W
    exactly. Its reading adds the loads of joint 6's body and the fingers, at rest a torque of
    1.85 N m (their buoyancy and weight about different points), so the feedback variants tare
    it in the approach."""
    stack = load_stack_scenario(BLUEVOLTA)
    spec = load_interaction(BLUEVOLTA)
    assert spec is not None and spec.sensor_frame == "force_torque_sensor"
    assert spec.tare_margin == 0.005
    assert all(v.endswith("+feedback+tare") for v in spec.variants if "feedback" in v)
    setup = build_stack_setup(stack)
    assert top_frame(setup) == "grasping_poing"
    assert spec.phases["retract"][1] <= stack.scenario.simulation.duration
    model = setup.plant.model
    rng = np.random.default_rng(4)
    q = pin.integrate(model, setup.q_ref, 0.2 * rng.standard_normal(model.nv))
    load = ConstantWrench(model, "grasping_poing", [3.0, -2.0, 5.0, 0.4, -0.7, 0.2])
    sensor = ForceTorqueSensor(setup.plant, "force_torque_sensor", [load])
    v = np.zeros(model.nv)
    tau = load(0.0, q, v)
    assert np.abs(sensor.jacobian(q).T @ sensor.contact_wrench(0.0, q, v) - tau).max() < 1e-10
    at_rest = sensor.wrench(0.0, setup.q_ref, v, np.zeros(model.nv)) - sensor.contact_wrench(
        0.0, setup.q_ref, v
    )
    assert np.linalg.norm(at_rest[3:]) == pytest.approx(1.85, abs=0.01)


def test_cli_dispatches_the_docking_and_the_stack_interaction_studies(
    tmp_path: Path, capsys
) -> None:
    """``eelume run docking.toml`` is the docking study and ``eelume run bluevolta_wall.toml``
    the BlueVolta's wall study, by their kind: options that do not apply are refused with a
    one-line error (exit 2) before anything is simulated or written."""
    from eelume.cli import main

    out = tmp_path / "o"
    assert main(["run", str(DOCK), "--laws", "impedance", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "is a study of kind 'docking': --laws does not apply" in err
    assert main(["run", str(BLUEVOLTA), "--laws", "impedance", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "is a study of kind 'interaction': --laws does not apply" in err
    assert len(err.splitlines()) == 1 and not out.exists()
