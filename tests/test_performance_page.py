"""docs/performance.md is what benchmarks/performance_page.py makes of benchmarks/runs/ (byte for
byte), and the generator takes, per kind, the newest run file and shows its provenance."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

import performance_page  # noqa: E402

BENCH = "eelume-2core-20261224-quick.json"


def test_committed_page_is_the_generated_one() -> None:
    committed = (ROOT / "docs" / "performance.md").read_bytes()
    assert performance_page.render().encode("utf-8") == committed, (
        "docs/performance.md is stale: python benchmarks/performance_page.py"
    )


def test_check_mode_reports_a_stale_page(tmp_path: Path) -> None:
    page = tmp_path / "performance.md"
    assert performance_page.main(["--out", str(page)]) == 0
    assert performance_page.main(["--out", str(page), "--check"]) == 0
    page.write_text(page.read_text(encoding="utf-8") + "edited\n", encoding="utf-8")
    assert performance_page.main(["--out", str(page), "--check"]) == 1


def test_the_newest_run_of_a_kind_is_shown(tmp_path: Path) -> None:
    """A newer run of the same kind replaces the older one's numbers, row by row with its own
    commit and date; a run without ``meta`` is not shown."""
    runs = tmp_path / "runs"
    runs.mkdir()
    shutil.copy(ROOT / "benchmarks" / "runs" / BENCH, runs / "old.json")
    newer = json.loads((runs / "old.json").read_text(encoding="utf-8"))
    newer["meta"] = {**newer["meta"], "date": "2030-01-02 03:04:05", "commit": "abc1234"}
    newer["controller_step_us"]["impedance"]["median"] = 12.345
    (runs / "new.json").write_text(json.dumps(newer), encoding="utf-8")
    undated = {k: v for k, v in newer.items() if k != "meta"}
    undated["controller_step_us"] = {
        law: {"median": 1.0} for law in ("impedance", "sliding", "sliding_mode")
    }
    (runs / "undated.json").write_text(json.dumps(undated), encoding="utf-8")
    page = performance_page.render(runs)
    row = next(line for line in page.splitlines() if "compiled, impedance (26)" in line)
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1:] == [
        "12.3",
        "us",
        "`benchmarks/runs/new.json`",
        "`abc1234`",
        "x86_64, 2 CPUs",
        "2030-01-02 03:04",
        "0.7",
    ]
    assert "old.json" not in page and "undated.json" not in page


@pytest.mark.parametrize(
    ("x", "text"),
    [(1725.4, "1725"), (132.2, "132"), (37.63, "37.6"), (2.813, "2.81"), (0.6186, "0.62"),
     (-0.01, "-0.01"), (0.004, "0.004")],
)  # fmt: skip
def test_numbers_have_three_significant_digits_at_most(x: float, text: str) -> None:
    assert performance_page._fmt(x) == text
