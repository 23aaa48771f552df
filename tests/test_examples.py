"""The scripts of examples/ run as a user runs them (a fresh interpreter from the repository's
root) and do what their docstrings say; the closed loop is shortened by EELUME_EXAMPLE_QUICK=1
and writes its plot to the file named on the command line."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def run(script: str, *args: str) -> str:
    env = {**os.environ, "EELUME_EXAMPLE_QUICK": "1", "MPLBACKEND": "Agg"}
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, f"{script} failed:\n{done.stdout}\n{done.stderr}"
    return done.stdout


def test_there_are_three_documented_examples() -> None:
    scripts = sorted(p.name for p in EXAMPLES.glob("*.py"))
    assert scripts == ["closed_loop.py", "custom_task_and_law.py", "model_terms.py"]
    for name in scripts:
        source = (EXAMPLES / name).read_text(encoding="utf-8")
        assert source.startswith('"""') and f"python examples/{name}" in source, name


def test_model_terms() -> None:
    out = run("model_terms.py")
    assert "nq = 15, nv = 14" in out and "M SPD" in out


def test_custom_task_and_law() -> None:
    out = run("custom_task_and_law.py")
    assert "('base_attitude', 3)" in out and "base attitude error 0.200 ->" in out


@pytest.mark.parametrize("suffix", [".png", ".svg"])
def test_closed_loop_writes_its_plot(tmp_path: Path, suffix: str) -> None:
    plot = tmp_path / "figures" / f"closed_loop{suffix}"
    out = run("closed_loop.py", str(plot))
    assert "sliding: simulated 1.0 s" in out and f"wrote {plot}" in out
    head = plot.read_bytes()[:8]
    assert head.startswith(b"\x89PNG") if suffix == ".png" else b"<?xml" in head
