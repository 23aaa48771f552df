"""The paper study through the CLI (shortened), its outputs and schema, the scenario loader's
errors, and a regression against committed metrics of a medium-length run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from eelume.cli import main
from eelume.errors import ScenarioError
from eelume.study.metrics import local_maxima
from eelume.study.scenario import DEFAULT_SCENARIO, LAWS, load_scenario

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

DATA = Path(__file__).parent / "data"
TASKS = ("ee_position", "ee_orientation", "joints")
LAW_KEYS = {"max_thrust_N", "max_joint_torque_Nm", "saturated_fraction", "wall_time_s"}
TASK_KEYS = {"rms_after_transient", "max_after_transient", "final"}


def _check_schema(metrics: dict, laws: tuple[str, ...]) -> None:
    assert isinstance(metrics["scenario"], str)
    assert isinstance(metrics["duration_s"], float) and isinstance(metrics["dt_s"], float)
    assert tuple(metrics["laws"]) == laws
    for law in laws:
        m = metrics["laws"][law]
        assert LAW_KEYS <= set(m)
        assert all(isinstance(m[k], float) for k in LAW_KEYS)
        assert set(m["tasks"]) == set(TASKS)
        for task in TASKS:
            assert TASK_KEYS <= set(m["tasks"][task])
            assert all(isinstance(m["tasks"][task][k], float) for k in TASK_KEYS)


def test_cli_short_study_writes_every_file(tmp_path) -> None:
    """Both studies of `eelume paper`: the sampled one and the continuous-time one (the
    paper.toml's [continuous_study]: the sliding-mode law at 0.2 ms, logged every 1 ms with
    its intervals' envelopes), their figures, metrics and the report's two columns."""
    out = tmp_path / "paper"
    assert main(["paper", "--duration", "0.3", "--out", str(out)]) == 0
    for name in ("fig2", "fig3", "fig4", "fig3-continuous", "fig4-continuous"):
        for ext in ("png", "svg"):
            path = out / f"{name}.{ext}"
            assert path.stat().st_size > 5000, path
    metrics = json.loads((out / "metrics.json").read_text())
    _check_schema(metrics, LAWS)
    assert metrics["duration_s"] == 0.3
    cont = metrics["continuous"]
    _check_schema({**metrics, "laws": cont["laws"]}, LAWS)
    assert cont["dt_s"] == {"impedance": 1e-3, "sliding": 1e-3, "sliding_mode": 2e-4}
    assert all(max(r) * cont["dt_s"][law] <= 2.5 for law, r in cont["rates_per_s"].items())
    report = (out / "report.md").read_text()
    assert "| claim | check | sampled: measured | holds | continuous time: measured | holds |" in (
        report
    )
    assert "## In continuous time (the paper's analysis)" in report
    # 0.3 s ends long before the motion starts (10 s): flagged in the metrics and the report
    assert all(m["transient_over"] is False for m in metrics["laws"].values())
    assert "The run ends before the transient is over" in report
    from eelume.sim.result import SimulationResult

    for law in LAWS:
        result = SimulationResult.load(out / f"{law}.npz")
        assert len(result) == 301
        assert result.metadata["law"] == law
        continuous = SimulationResult.load(out / f"{law}-continuous.npz")
        assert len(continuous) == 301 and continuous.metadata["continuous"] is True
        every = round(1e-3 / cont["dt_s"][law])
        assert continuous.metadata["log_every"] == every
        assert bool(continuous.intervals) == (every > 1)  # envelopes only when decimated
    assert main(["paper", "--duration", "0.05", "--sampled-only", "--out", str(out)]) == 0
    assert "continuous" not in json.loads((out / "metrics.json").read_text())
    assert not (out / "sliding-continuous.npz").exists()


def test_cli_reports_bad_arguments(tmp_path, capsys) -> None:
    assert main(["paper", "--laws", "pid", "--out", str(tmp_path)]) == 2
    assert "unknown law(s) ['pid']" in capsys.readouterr().err


def _scenario_with(tmp_path: Path, old: str, new: str) -> Path:
    text = DEFAULT_SCENARIO.read_text()
    assert old in text, old
    path = tmp_path / "scenario.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("duration_s = 60.0\n", "", "missing key 'simulation.duration_s'"),
        ("dt_s = 0.001", "dt_s = 1.0", r"key 'simulation.dt_s' = 1.0 is outside \[1e-06, 0.1\]"),
        ("dt_s = 0.001", 'dt_s = "1 ms"', "key 'simulation.dt_s' must be a number"),
        (
            "joint_offset_deg = 1.0",
            "joint_offset_rad = 0.017",
            r"unknown key\(s\) \['joint_offset_rad'\]",
        ),
        (
            "base_rpy_deg = [0.0, 0.0, 0.0]",
            "base_rpy_deg = [0.0, 0.0]",
            "key 'reference_configuration.base_rpy_deg' must be 3 finite numbers",
        ),
        (
            "c_shape_joints_deg = [30.0, 45.0, 30.0, 45.0, 30.0, 45.0, 30.0, 45.0]",
            "c_shape_joints_deg = [30.0, 45.0]",
            "key 'trajectory.c_shape_joints_deg' must be 8 finite numbers",
        ),
        (
            "joints_deg = [0.0, 45.0, 0.0, 45.0, 0.0, 45.0, 0.0, 45.0]",
            "joints_deg = [0.0, 0.785, 0.0, 0.785, 0.0, 0.785, 0.0, 400.0]",
            "is in degrees and must lie within",
        ),
        (
            "K = [40.0, 30.0, 30.0]",
            "K = [40.0, -30.0, 30.0]",
            "key 'gains.ee_position.K' must be 3 positive",
        ),
        (
            'laws = ["impedance", "sliding", "sliding_mode"]',
            'laws = ["pid"]',
            "key 'controller.laws'",
        ),
        ('saturation = "scale"', 'saturation = "ignore"', "key 'actuators.saturation'"),
        ("[controller_model]", "[controller_modell]", "unknown key"),
    ],
)
def test_scenario_loader_rejects_malformed_files(
    tmp_path, old: str, new: str, message: str
) -> None:
    with pytest.raises(ScenarioError, match=message):
        load_scenario(_scenario_with(tmp_path, old, new))


def test_scenario_limits_must_match_the_robot(tmp_path) -> None:
    """The joint torque limit is the robot description's; the thrust limit is the scenario's
    (a sweep axis: a number of the compiled allocation)."""
    from eelume.study.setup import build_setup

    sc = load_scenario(
        _scenario_with(tmp_path, "joint_torque_limit_Nm = 16.0", "joint_torque_limit_Nm = 20.0")
    )
    with pytest.raises(ScenarioError, match="disagrees with the robot description"):
        build_setup(sc)
    sc = load_scenario(_scenario_with(tmp_path, "thrust_limit_N = 60.0", "thrust_limit_N = 80.0"))
    plant = build_setup(sc).plant
    n_t = len(plant.thruster_names)
    assert plant.actuator_limits[:n_t].tolist() == [80.0] * n_t


def test_default_scenario_holds_the_papers_numbers() -> None:
    sc = load_scenario()
    assert sc.gains["ee_position"].K.tolist() == [40, 30, 30]
    assert sc.gains["ee_orientation"].D.tolist() == [40, 40, 60]
    assert sc.gains["joints"].K.tolist() == [10] * 8
    assert all(g.lam == 0.4 and set(g.K_S) == {20.0} for g in sc.gains.values())
    assert (
        sc.controller_model.inertia_scale,
        sc.controller.sign_epsilon,
        sc.simulation.duration,
        sc.simulation.dt,
    ) == (1.1, 0.01, 60.0, 0.001)


REGRESSION = DATA / "paper_3s_metrics.json"
"""Metrics of `eelume paper --duration 3` (committed, compiled implementation). The run is
deterministic. Rounding differences (another BLAS, the NumPy reference instead of the compiled
path) stay at 1e-13 relative for the smooth laws over 3 s, but the sampled sliding-mode law
chatters and amplifies them: the reference and the compiled path differ by 5e-3 relative
there, and so do the build flags (-march=native lets the compiler fuse multiply-adds, which
rounds differently; measured 8e-3 on the final orientation error against the -O1 reference).
Hence 1e-6 for impedance and sliding, 2e-2 for sliding_mode, on the forces and (with at
least 1e-3) on the task errors."""
RTOL = {"impedance": 1e-6, "sliding": 1e-6, "sliding_mode": 2e-2}


def test_medium_run_matches_committed_metrics(tmp_path) -> None:
    from eelume.study.paper import run_paper

    reference = json.loads(REGRESSION.read_text())
    sc = load_scenario().with_overrides(duration=reference["duration_s"])
    metrics = run_paper(sc, tmp_path, progress=False, continuous_study=False)  # the sampled study
    _check_schema(metrics, LAWS)
    for law in LAWS:
        got, ref = metrics["laws"][law], reference["laws"][law]
        for task in TASKS:
            for key in TASK_KEYS:
                assert got["tasks"][task][key] == pytest.approx(
                    ref["tasks"][task][key], rel=max(RTOL[law], 1e-3)
                ), (
                    law,
                    task,
                    key,
                )
        for key in ("max_thrust_N", "max_joint_torque_Nm", "saturated_fraction"):
            assert got[key] == pytest.approx(ref[key], rel=max(RTOL[law], 1e-6), abs=1e-9), (
                law,
                key,
            )


@pytest.mark.parametrize("law", ["impedance", "sliding"])
def test_sampling_and_step_do_not_change_the_metrics(law: str) -> None:
    """The default discretization (1 ms RK4, controller sampled every step, zero-order hold)
    against continuous-time control with a 0.5 ms step, over the first 2 s (the transient,
    where the errors and forces are largest): task errors and force maxima agree within 3 %.
    (Not so for "sliding_mode" with the paper's eps = 0.01: its smoothed sign term is too stiff
    for a 1 kHz sampled loop and chatters; see docs/results/report.md.)"""
    from eelume.study.metrics import law_metrics
    from eelume.study.runner import run_law
    from eelume.study.setup import build_setup

    base = load_scenario().with_overrides(duration=2.0, laws=(law,))
    fine = base.with_overrides(dt=5e-4, continuous=True)
    metrics = []
    for sc in (base, fine):
        result, wall = run_law(build_setup(sc), law)
        metrics.append(law_metrics(result, sc, 7, wall))
    coarse, ref = metrics
    for task in TASKS:
        for key in ("max_transient", "final"):
            assert coarse["tasks"][task][key] == pytest.approx(ref["tasks"][task][key], rel=0.03), (
                task,
                key,
            )
    for key in ("max_thrust_N", "max_joint_torque_Nm"):
        assert coarse[key] == pytest.approx(ref[key], rel=0.03), key


def test_configuration_sets_continuous_joints(tmp_path) -> None:
    """The study's configuration() on a model with a continuous joint: its angle as (cos, sin),
    the other joints after it at their own q entries (it crashed with a broadcasting error)."""
    import numpy as np

    from eelume.model import VehicleModel
    from eelume.model.robot import EELUME_HYDRO, EELUME_URDF
    from eelume.study.setup import configuration

    urdf = tmp_path / "eelume.urdf"
    text = EELUME_URDF.read_text()
    old = '<joint name="joint_3" type="revolute">'
    assert old in text
    urdf.write_text(text.replace(old, '<joint name="joint_3" type="continuous">'))
    vehicle = VehicleModel.from_urdf(urdf, EELUME_HYDRO, backend="numpy")
    angles = np.linspace(0.1, 0.8, 8)
    q = configuration(vehicle, np.zeros(3), np.zeros(3), angles)
    assert q.shape == (vehicle.nq,) == (16,)
    # joint_3 (the third 1-DoF joint) is continuous: q[9:11] = (cos, sin)
    assert np.allclose(q[9:11], [np.cos(angles[2]), np.sin(angles[2])])
    assert np.allclose(np.r_[q[7:9], q[11:]], np.r_[angles[:2], angles[3:]])


def test_worker_count_picks_the_earlier_schedule():
    """run_study's default processes (eelume.study.study.worker_count): the LPT makespan on
    one worker per core against all runs sharing the cores, by hand on small cases."""
    from eelume.study.study import lpt_makespan, shared_makespan, worker_count

    assert lpt_makespan([1, 1, 1], 2) == 2.0  # two on one worker
    assert shared_makespan([1, 1, 1], 2) == pytest.approx(1.5)  # 3 jobs at rate 2/3
    assert worker_count([1, 1, 1], 2) == 3  # the sampled study on 2 cores
    assert worker_count([1, 1], 2) == 2 and worker_count([1, 1, 1, 1], 2) == 2  # even: per core
    # one long run (the continuous sliding-mode run) dominates: one worker per core, it first
    costs = [1.0, 1.0, 1.0, 4.0, 4.0, 20.0]
    assert lpt_makespan(costs, 2) == 20.0
    assert shared_makespan(costs, 2) == pytest.approx(23.5)  # 3 + 4.5 + 16
    assert worker_count(costs, 2) == 2
    assert worker_count([5.0], 8) == 1 and worker_count([1.0, 2.0], 1) == 1


def test_local_maxima_count_oscillations_not_quantisation_steps() -> None:
    """The transient's oscillation count of the report: a plateau is one sample, so a rise
    quantised into float32 steps (the stored diagnostics at 0.1 ms) is no maximum, a flat peak
    is one, and resampling the same oscillation 10x finer gives the same count."""
    rise = np.repeat(np.linspace(0.01, 0.02, 50), 7).astype(np.float32)  # a staircase
    assert local_maxima(rise, floor=1e-3) == 0
    assert local_maxima(np.array([0.0, 1.0, 1.0, 1.0, 0.0]), floor=1e-3) == 1
    assert local_maxima(np.array([0.0, 1.0, 1.0, 2.0, 0.0]), floor=1e-3) == 1
    assert local_maxima(np.array([0.5, 0.2, 0.5, 0.2]), floor=0.3) == 1
    assert local_maxima(np.array([0.5, 0.2, 0.5, 0.2]), floor=0.6) == 0
    for step in (1e-3, 1e-4):
        t = np.arange(0.0, 10.0, step)
        x = (0.1 * np.exp(-0.3 * t) * (1.5 + np.cos(2.0 * t))).astype(np.float32)
        assert local_maxima(x, floor=1e-3) == 3  # peaks at t = pi, 2 pi, 3 pi
