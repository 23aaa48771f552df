"""The peer benchmark's coordinator and protocol (benchmarks/peers/): two workers of THIS
project's environment (no PlaCo needed) run the interleaved protocol on a few calls, so that the
harness cannot rot. No timing assertions: benchmarks are not timed tests."""

from __future__ import annotations

import importlib.util
import itertools
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

PEERS = Path(__file__).resolve().parent.parent / "benchmarks" / "peers"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"peers_{name}", PEERS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve their module by name
    spec.loader.exec_module(module)
    return module


co = _load("coordinator")


@pytest.fixture(scope="module")
def scene():
    return co.eelume_scene(count=5)


def test_scene_is_the_study_start_pose(scene):
    from harness import _states  # benchmarks/ (the coordinator puts it on sys.path)

    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    setup = build_setup(load_scenario())
    expected = _states(setup.plant.model, setup.q0, 5, 0, 60.0)
    assert len(scene["states"]) == 5
    for row, (t, q, v) in zip(scene["states"], expected, strict=True):
        assert row["t"] == t and row["q"] == q.tolist() and row["v"] == v.tolist()
    t0 = scene["states"][0]["t"]
    x = scene["targets"]["ee_position"][0][0]  # x_d(t_0) of the study's reference
    np.testing.assert_array_equal(x, setup.references["ee_position"].evaluate(t0).x)
    m = setup.plant.model
    assert scene["targets"]["joint_names"] == [m.names[j] for j in range(2, m.njoints)]
    np.testing.assert_array_equal(scene["targets"]["R_ref"], setup.R_ref)


def test_two_project_workers_interleaved(scene):
    specs = [
        co.project_worker([co.Subject("floor", "floor")], name="env_a"),
        co.project_worker([co.Subject("reference", "tpic", {"backend": "numpy"})], name="env_b"),
    ]
    res = co.run(specs, scene, calls=7, block=3, warmup=1, log=lambda s: None)
    assert res["not_run"] == {}
    pids = {env["pid"] for env in res["environments"].values()}
    assert len(pids) == 2  # one process per environment
    for name in ("floor", "reference"):
        u = res["subjects"][name]["us"]
        assert u["n"] == 7 and 0 < u["min"] <= u["median"] <= u["p95"]
    # blocks 0-2, 3-5, 6 of each subject, alternating, the first subject rotated each block
    names = [b[0] for b in res["blocks"]]
    assert names == ["floor", "reference", "reference", "floor", "floor", "reference"]
    assert [b[1] for b in res["blocks"]] == [0, 0, 3, 3, 6, 6]
    # ... and one after the other on the machine's monotonic clock (never concurrently)
    for (_, _, _, end), (_, _, begin, _) in itertools.pairwise(res["blocks"]):
        assert end <= begin
    # both environments read the same robot and the same state 0
    assert res["probe_check"]["ee_position_max_abs_diff_m"] <= 1e-12
    r = co.ratios(res, ["reference"])["reference"]
    assert r["reference"] == 1.0 and r["floor"] > 0
    table = co.markdown(res, baseline="reference")
    assert "| floor | env_a |" in table and "| reference | env_b |" in table


def test_absent_peer_venv_is_reported_not_skipped(scene, tmp_path):
    absent = co.placo_worker([co.Subject("placo", "placo")], python=tmp_path / "no" / "python")
    specs = [co.project_worker([co.Subject("floor", "floor")]), absent]
    logged: list[str] = []
    res = co.run(specs, scene, calls=2, block=1, warmup=0, log=logged.append)
    reason = res["not_run"]["placo"]
    assert "no virtual environment" in reason and "setup_venvs.sh placo" in reason
    assert any(line.startswith("NOT RUN: placo") for line in logged)
    assert "| placo | NOT RUN |" in co.markdown(res, baseline="floor")
    assert res["subjects"]["floor"]["us"]["n"] == 2
    with pytest.raises(co.PeerError, match="no subject could run"):
        co.run([absent], scene, calls=2, log=lambda s: None)


def test_worker_errors_name_the_worker_and_the_subject(scene):
    specs = [co.project_worker([co.Subject("bad", "no_such_kind")], name="env_a")]
    with pytest.raises(co.PeerError, match=r"env_a.*setup bad.*no_such_kind.*known"):
        co.run(specs, scene, calls=1, log=lambda s: None)


def test_probes_must_agree():
    good = {"a": {"ee_position": [1.0, 2.0, 3.0]}, "b": {"ee_position": [1.0, 2.0, 3.0]}}
    assert co.check_probes(good)["ee_position_max_abs_diff_m"] == 0.0
    bad = {"a": {"ee_position": [1.0, 2.0, 3.0]}, "b": {"ee_position": [1.0, 2.0, 3.001]}}
    with pytest.raises(co.PeerError, match="do not agree on state 0"):
        co.check_probes(bad)
    M = np.eye(3)
    masses = {
        "a": {"ee_position": [0, 0, 0], "mass_matrix": M.tolist()},
        "b": {"ee_position": [0, 0, 0], "mass_matrix": (1.01 * M).tolist()},
    }
    with pytest.raises(co.PeerError, match="mass matrices"):
        co.check_probes(masses)


def test_dof_plot_and_slopes(tmp_path):
    dof_mod = _load("dof")
    rows = []
    for n in (8, 16, 32, 64):
        d = n + 6.0
        us = {
            name: {"median": c * d**p, "p95": 2 * c * d**p, "min": 0.5 * c * d**p}
            for name, c, p in (
                ("fast", 1.0, 2.0),
                ("reference", 3.0, 1.0),
                ("pinocchio_floor", 0.1, 1.5),
            )
        }
        rows.append({"n_joints": n, "dof": n + 6, "us": us})
    eelume = {"subjects": {"tpic_sliding_mode": {"us": {"median": 55.0}}}}
    out = tmp_path / "dof.png"
    slopes = dof_mod.plot({"rows": rows, "meta": {"calls": 3}}, out, eelume)
    assert out.stat().st_size > 1000
    assert slopes["fast"] == pytest.approx(2.0) and slopes["reference"] == pytest.approx(1.0)
    assert slopes["pinocchio_floor"] == pytest.approx(1.5) and "placo" not in slopes
