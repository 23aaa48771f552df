"""The code base is ruff-clean (the lint rules of pyproject.toml) and mypy-clean (its
``[tool.mypy]`` section) on the public packages."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGETS = ["eelume", "tasks", "controllers", "urdf", "tests", "notebooks"]
TYPED = ["eelume", "tasks", "controllers"]


def test_ruff_check() -> None:
    run = subprocess.run(
        [sys.executable, "-m", "ruff", "check", *TARGETS], cwd=ROOT, capture_output=True, text=True
    )
    assert run.returncode == 0, run.stdout + run.stderr


def test_mypy() -> None:
    run = subprocess.run(
        [sys.executable, "-m", "mypy", *TYPED], cwd=ROOT, capture_output=True, text=True
    )
    assert run.returncode == 0, run.stdout + run.stderr
