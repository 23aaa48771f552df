"""Robustness maps: what the report computes from a results table, and that
the committed sweeps' results belong to their committed specs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from eelume.study.robustness import success_rates, tolerated
from eelume.study.sweep_spec import load_sweep_spec

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

ROOT = Path(__file__).resolve().parent.parent
#: the committed sweeps whose results are committed in docs/results/<name>
COMMITTED = ("robustness", "atlas")


def _cols(x: list[float], ok: list[bool], law: str = "sliding") -> dict[str, np.ndarray]:
    return {"law": np.array([law] * len(x)), "p": np.array(x), "success": np.array(ok)}


def test_tolerated_interval_is_bounded_by_the_nearest_failures() -> None:
    cols = _cols([0.5, 0.75, 1.0, 1.0, 1.5, 2.0, 3.0], [False, True, True, True, True, False, True])
    assert tolerated(cols, "sliding", "p", 1.0) == (0.75, 1.5)
    # a failure at the nominal value itself: nothing is tolerated around it
    cols = _cols([0.5, 1.0, 1.0, 2.0], [True, True, False, True])
    lo, hi = tolerated(cols, "sliding", "p", 1.0)
    assert math.isnan(lo) and math.isnan(hi)
    # every sample succeeds: the whole swept range
    assert tolerated(_cols([0.5, 2.0], [True, True]), "sliding", "p", 1.0) == (0.5, 2.0)


def test_success_rates_per_grid_value_and_per_quantile_bin() -> None:
    cols = _cols([1.0, 1.0, 2.0, 2.0], [True, False, True, True])
    assert success_rates(cols, "sliding", "p", grid=True) == [(1.0, 0.5, 2), (2.0, 1.0, 2)]
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, 60)
    rates = success_rates(_cols(list(x), list(x < 0.5)), "sliding", "p", grid=False)
    assert sum(n for _, _, n in rates) == 60  # every sample in one bin
    assert rates[0][1] == 1.0 and rates[-1][1] == 0.0


@pytest.mark.parametrize("name", COMMITTED)
def test_committed_results_belong_to_the_committed_spec(name: str) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    spec = load_sweep_spec(ROOT / "eelume" / "sweeps" / f"{name}.toml")
    results = ROOT / "docs" / "results" / name
    manifest = json.loads((results / "sweep.json").read_text(encoding="utf-8"))
    assert manifest["spec_hash"] == spec.hash, f"re-run eelume/sweeps/{name}.toml and commit it"
    table = pq.read_table(results / "results.parquet")
    keys = list(
        zip(table.column("sample").to_pylist(), table.column("law").to_pylist(), strict=True)
    )
    assert sorted(keys) == sorted((i, law) for i in range(spec.samples) for law in spec.laws)
    assert set(table.column("spec_hash").to_pylist()) == {spec.hash}
    report = (results / "report.md").read_text(encoding="utf-8")
    assert spec.hash[:12] in report
    for figure in ("success.png", "metrics.png", "theorem3.png"):
        assert (results / figure).stat().st_size > 5000
    # Theorem 3 in every row and in the report
    from eelume.study.sweep import THEOREM3_FLAGS, THEOREM3_METRICS

    assert set(THEOREM3_METRICS) | set(THEOREM3_FLAGS) <= set(table.column_names)
    assert "## Theorem 3: Assumption 5 and the bound on s_i" in report
    assert "The premise holds on every level in" in report
