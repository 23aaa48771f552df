"""Every notebook in notebooks/ executes top to bottom (nbclient, a fresh python3 kernel) with
EELUME_NOTEBOOK_QUICK=1 (the notebooks shorten their simulations), without an error, and shows
what it computes (text or figures). No wall time is asserted (time budgets belong to the
benchmarks): CELL_TIMEOUT_S only ends a cell that hangs. Measured on the 2-core shared machine
with QUICK=1: quickstart 6 s, custom_tasks 5 s, fixed_base_arm 6 s, your_vehicle 14 s (full
length: 8 s, 13 s, 14 s, ~40 s). The committed notebooks carry no outputs and no execution
counts.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
CELL_TIMEOUT_S = 1800  # a hang guard, not a budget (a cold compile cache is slow)
REQUIRED = ("quickstart", "custom_tasks", "fixed_base_arm")


def test_the_notebooks_exist():
    names = {p.stem for p in NOTEBOOKS}
    assert set(REQUIRED) <= names, sorted(names)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    assert nb.cells[0].cell_type == "markdown", "a notebook starts by saying what it does"
    for k, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert not cell.outputs, f"cell {k} has outputs"
            assert cell.execution_count is None, f"cell {k} has an execution count"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes_and_shows_its_results(path, monkeypatch):
    monkeypatch.setenv("EELUME_NOTEBOOK_QUICK", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    before = sorted(os.listdir(path.parent))
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        timeout=CELL_TIMEOUT_S,
        kernel_name="python3",
        resources={"metadata": {"path": str(path.parent)}},
    )
    try:
        client.execute()
    except nbclient.exceptions.CellExecutionError as exc:
        pytest.fail(f"{path.name} failed:\n{exc}", pytrace=False)
    outputs = [out for cell in nb.cells if cell.cell_type == "code" for out in cell.outputs]
    shown = [
        out for out in outputs if out.output_type in ("stream", "display_data", "execute_result")
    ]
    assert shown, f"{path.name} shows nothing"
    errors = [
        out
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.outputs
        if out.output_type == "error"
    ]
    assert not errors
    assert sorted(os.listdir(path.parent)) == before, "the notebook left files in notebooks/"
