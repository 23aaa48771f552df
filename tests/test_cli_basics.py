"""The command's basics: ``eelume --version`` from the installed metadata, and shares of the
samples printed so that a non-zero share never reads as 0."""

from __future__ import annotations

import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

import eelume
from eelume.cli import main, share_percent

ROOT = Path(__file__).resolve().parent.parent


def test_version_flag_prints_the_package_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    out = capsys.readouterr().out.strip()
    assert out == f"eelume {eelume.__version__} (eelume-tpic)"
    assert eelume.__version__ == metadata.version("eelume-tpic")


def test_version_flag_of_the_installed_command() -> None:
    run = subprocess.run(
        [sys.executable, "-m", "eelume.cli", "--version"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == f"eelume {eelume.__version__} (eelume-tpic)"


@pytest.mark.parametrize(
    ("fraction", "text"),
    [
        (0.0, "0.0 %"),
        (0.0002, "0.02 %"),
        (0.00057, "0.057 %"),
        (0.00001, "<0.01 %"),
        (0.001, "0.1 %"),
        (0.0149, "1.5 %"),
        (0.9999, ">99.9 %"),
        (1.0, "100.0 %"),
    ],
)
def test_small_shares_are_printed_as_such(fraction: float, text: str) -> None:
    assert share_percent(fraction) == text


def test_run_prints_a_small_saturated_share(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """`eelume run` prints the metrics' saturated_fraction 0.0002 as 0.02 % (it printed 0.0 %)."""
    import eelume.study.study as study

    def fake_run_study(stack_study, out, **options):  # the metrics' keys the command prints
        assert stack_study.kind == "stack"
        law = {
            "transient_over": True,
            "tasks": {"ee_position": {"max_after_transient": 0.001}},
            "max_thrust_N": 55.0,
            "saturated_fraction": 0.0002,
            "wall_time_s": 1.0,
        }
        return {"laws": {"sliding": law}}

    monkeypatch.setattr(study, "run_study", fake_run_study)
    scenario = ROOT / "eelume" / "study" / "scenarios" / "bluevolta_intervention.toml"
    assert main(["run", str(scenario), "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "saturated 0.02 % " in out and "0.0 %" not in out
