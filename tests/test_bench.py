"""The benchmark harness (benchmarks/harness.py, behind ``eelume bench``): statistics, JSON, A/B
compare, scenes, the command's entry point. No timing assertions: benchmarks are not timed tests."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
import harness as bench

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)


def _row(d: int, scale: float) -> dict:
    return {
        "dof": d,
        "n_joints": d - 6,
        "controller_step_us": d**2 * scale,
        "structured_step_us": 4.0 * (d - 6) * scale,
        "reference_step_us": 10.0 * d**2,
    }


def _result(scale: float = 1.0) -> dict:
    s = {"median": 100.0 * scale, "p95": 120.0 * scale, "p99": 150.0 * scale}
    return {
        "controller_step_us": {law: dict(s) for law in bench.LAWS},
        "reference_step_us": {law: {k: 10 * v for k, v in s.items()} for law in bench.LAWS},
        "speedup": dict.fromkeys(bench.LAWS, 10.0),
        "plant_step_us": dict(s),
        "reference_plant_step_us": dict(s),
        "phases_us": {
            "fast": {law: {"dynamics_terms": 10.0, "total": 100.0} for law in bench.LAWS},
            "reference": {law: {"dynamics_terms": 200.0, "total": 1000.0} for law in bench.LAWS},
            "plant": {"fast": 50.0, "reference": 900.0},
        },
        "panda": {"fast": dict(s), "reference": dict(s), "dof": 7, "law": "sliding"},
        "priority_added_us": {
            law: {
                "active": {"scale_us": 17.0, "priority_us": 24.0, "added_us": 7.0, "states": 9},
                "feasible": {"scale_us": 17.0, "priority_us": 18.0, "added_us": 1.0, "states": 0},
            }
            for law in bench.LAWS
        },
        "study_wall_s": 60.0 * scale,
        "study_duration_s": 60.0,
        "study_realtime_factor": 1.0 / scale,
        "scaling": [_row(d, scale) for d in (14, 22, 38, 70)],
    }


def test_stats_and_interleaved_timing():
    s = bench.stats(np.arange(1, 101, dtype=float))
    assert s["median"] == 50.5 and s["n"] == 100
    assert s["median"] <= s["p95"] <= s["p99"]
    calls = []
    out = bench.time_calls({"a": calls.append, "b": lambda i: None}, 120, 3, block=50)
    assert set(out) == {"a", "b"} and out["a"].shape == (120,) and np.all(out["a"] >= 0)
    assert calls[:3] == [0, 1, 2] and len(calls) == 123  # warm-up, then every index once


def test_table_compare_and_cli(tmp_path, capsys):
    a, b = _result(1.0), _result(0.5)
    text = bench.table(a)
    assert "eelume sliding_mode fast" in text and "scaling" in text and "study" in text
    assert "priority saturation, sliding_mode active: scale 17.0, priority 24.0" in text
    assert "feasible" not in text  # a case without states is not a row
    a["scaling_summary"] = bench.scaling_summary(a["scaling"])
    summary = a["scaling_summary"]
    assert summary["n_joints"] == 64 and abs(summary["slope_structured_step"] - 1.0) < 1e-12
    assert summary["ratio_structured_step"] == 10.0 * 70**2 / (4.0 * 64)
    assert "structured 1.00" in bench.table(a)
    pa, pb = tmp_path / "a.json", tmp_path / "b.json"
    pa.write_text(json.dumps(a))
    pb.write_text(json.dumps(b))
    assert bench.main(["--compare", str(pa), str(pb)]) == 0
    out = capsys.readouterr().out
    assert "controller sliding" in out and "0.50" in out


def test_eelume_bench_runs_the_checkouts_harness(tmp_path, capsys, monkeypatch):
    """``eelume bench`` loads benchmarks/harness.py of this checkout and hands it its arguments;
    where that file is absent (an installed wheel) it says that the benchmarks ship with the
    source checkout, and exits with 2."""
    import eelume.cli as cli

    checkout = Path(bench.__file__).resolve().parent.parent
    assert cli.bench_harness(checkout) == Path(bench.__file__).resolve()
    pa, pb = tmp_path / "a.json", tmp_path / "b.json"
    pa.write_text(json.dumps(_result(1.0)))
    pb.write_text(json.dumps(_result(0.5)))
    assert cli.main(["bench", "--compare", str(pa), str(pb)]) == 0
    assert "controller sliding" in capsys.readouterr().out
    # installed with `pip install .`: no harness beside the package, found in the checkout
    monkeypatch.setattr(cli, "BENCH_HARNESS", tmp_path / "site-packages" / "harness.py")
    assert cli.bench_harness(checkout / "tests") == Path(bench.__file__).resolve()
    # neither beside the package nor in the current directory or above it
    monkeypatch.chdir(tmp_path)
    assert cli.bench_harness() is None
    assert cli.main(["bench", "--quick"]) == 2
    err = capsys.readouterr().err
    assert "ship with the source checkout" in err and "site-packages" in err


def test_scaling_plot(tmp_path):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "plot_scaling.py"
    spec = importlib.util.spec_from_file_location("plot_scaling", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.plot(_result(), tmp_path / "scaling.png")
    assert out.stat().st_size > 1000


def test_controller_scene_on_a_small_snake(tmp_path):
    from eelume.model.actuators import Allocator

    plant, ref, q0 = bench.snake_setup(6, tmp_path)
    assert plant.nv == 12 and ref.dims == (3, 3, 6)
    fast = ref.replace(backend="compiled", whole_step=False, build="function")
    states = bench._states(plant.model, q0, 4, 0, 1.0)
    allocator = Allocator(plant.actuator_limits, names=plant.actuator_names)
    res, phases = bench._controller_scene(plant, ref, fast, allocator, states, 20, 2, phases=False)
    assert set(res) == {"fast", "reference"} and phases == {}
    assert {"median", "p95", "p99"} <= set(res["fast"])
    t, q, v = states[0]
    assert np.allclose(fast.command(t, q, v), ref.command(t, q, v), atol=1e-8)


def test_study_wall_times_eelume_paper_with_its_phases(tmp_path):
    """The study benchmark runs eelume paper itself (every output written) and reports where the
    wall time went: the worker runs (each law's build, simulation, save), then loading the
    results, the metrics and the figures in the main process."""
    out = tmp_path / "paper"
    st = bench.study_wall(duration=0.2, out=out)
    assert st["duration_s"] == 0.2 and st["dt_s"] == 1e-3
    assert {"fig3.png", "fig4.svg", "report.md", "metrics.json", "sliding.npz"} <= {
        p.name for p in out.iterdir()
    }
    assert set(st["phases_s"]) == {"runs", "load", "metrics", "figures"}
    assert set(st["per_law"]) == set(bench.LAWS)
    for ph in st["per_law"].values():
        assert set(ph) == {"build", "simulate", "save"} and min(ph.values()) > 0
        assert sum(ph.values()) <= st["phases_s"]["runs"]  # each run fits in the runs phase
    assert 0 < sum(st["phases_s"].values()) <= st["wall_s"]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["phases_wall_time_s"]["per_run"]["sliding.npz"] == st["per_law"]["sliding"]
    res = _result()
    res["study"] = st
    assert "study (dt 1 ms) phases [s]: runs" in bench.table(res)
