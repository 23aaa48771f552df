"""The model doctor (eelume check): each failure kind is caught with its reason."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from eelume.cli import main
from eelume.model.doctor import check_model
from eelume.model.robot import DESCRIPTION_DIR
from eelume.model.robots import describe

NAME = "bluevolta_bravo7_gripper"
SIDECAR = DESCRIPTION_DIR / f"{NAME}.hydro.toml"


def _drop_table(text: str, name: str) -> str:
    """The sidecar without its [links.NAME] table."""
    out, skip = [], False
    for line in text.splitlines(keepends=True):
        if line.startswith("["):
            skip = line.strip() == f"[links.{name}]"
        if not skip:
            out.append(line)
    return "".join(out)


def _variant(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "variant.hydro.toml"
    path.write_text(text)
    return path


def test_shipped_robots_pass_and_the_eelume_start_pose_shows_its_conditioning() -> None:
    assert check_model(NAME).ok
    deg = [1.0, 46.0] * 4  # the paper study's start pose: reference + 1 deg
    report = check_model("eelume", pose=[math.radians(a) for a in deg])
    assert report.ok, report.table()
    row = report.row("thrusters (pose)")
    assert row.status == "warn" and "sigma_min 0.0252" in row.value


def test_link_without_parameters_fails(tmp_path: Path) -> None:
    sidecar = _variant(tmp_path, _drop_table(SIDECAR.read_text(), "link3"))
    report = check_model(NAME, sidecar)
    row = report.row("hydrodynamic links")
    assert not report.ok and row.status == "FAIL"
    assert "bodies with mass but no [links.NAME] table: joint2 (link3, 1.14 kg)" in row.reason


def test_sidecar_table_naming_no_frame_fails(tmp_path: Path) -> None:
    text = SIDECAR.read_text().replace("[links.link3]", "[links.link_3]")
    report = check_model(NAME, _variant(tmp_path, text))
    assert "naming no frame of the model: ['link_3']" in report.row("hydrodynamic links").reason


def test_non_spd_added_mass_fails_naming_the_link(tmp_path: Path) -> None:
    text = SIDECAR.read_text()
    i = text.index("[links.bluevolta_base_link]")
    j = text.index("added_mass = [", i)
    k = text.index("[", j + 15) + 1  # the first row of the matrix
    first = text[k : text.index("]", k)].split(",")
    first[0] = " -5.0"
    text = text[:k] + ",".join(first).strip() + text[text.index("]", k) :]
    report = check_model(NAME, _variant(tmp_path, text))
    row = report.row("load")
    assert row.status == "FAIL" and not report.ok
    assert "links.bluevolta_base_link" in row.reason and "positive semidefinite" in row.reason


def test_massless_moving_body_makes_m_singular(tmp_path: Path) -> None:
    """The URDF's fingers have no mass: without their added mass M is singular."""
    text = _drop_table(_drop_table(SIDECAR.read_text(), "bravo_finger1_link"), "bravo_finger2_link")
    report = check_model(NAME, _variant(tmp_path, text))
    assert report.row("hydrodynamic links").status == "warn"
    assert "massless moving bodies" in report.row("hydrodynamic links").reason
    row = report.row("M SPD")
    assert row.status == "FAIL" and "not positive definite" in row.reason


def test_rank_deficient_thrusters_fail(tmp_path: Path) -> None:
    text = re.sub(
        r"thrusters = \[.*\]",
        'thrusters = ["Thruster_BOTTOM_BL", "Thruster_BOTTOM_BR", "Thruster_TOP_B"]',
        SIDECAR.read_text(),
    )
    report = check_model(NAME, _variant(tmp_path, text))
    row = report.row("thrusters (neutral)")
    assert row.status == "FAIL" and "rank 3 < 6" in row.reason


def test_buoyancy_weight_mismatch_fails(tmp_path: Path) -> None:
    text = SIDECAR.read_text()
    i = text.index("volume = ", text.index("[links.bluevolta_base_link]")) + len("volume = ")
    j = text.index(" ", i)
    text = text[:i] + repr(0.8 * float(text[i:j])) + text[j:]
    report = check_model(NAME, _variant(tmp_path, text))
    row = report.row("weight vs buoyancy")
    assert row.status == "FAIL" and "exceeds the tolerance 0.05" in row.reason
    # within a looser tolerance it passes
    assert check_model(NAME, _variant(tmp_path, text), buoyancy_tolerance=0.25).ok


def test_cli_check_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", NAME]) == 0
    out = capsys.readouterr().out
    assert "result: OK" in out and "M SPD" in out and "Mdot - 2C skew" in out
    sidecar = _variant(tmp_path, _drop_table(SIDECAR.read_text(), "link3"))
    urdf, _ = describe(NAME)
    assert main(["check", str(urdf), str(sidecar)]) == 1
    captured = capsys.readouterr()
    assert "result: 1 check(s) FAILED" in captured.out
    assert "eelume check: FAIL hydrodynamic links: bodies with mass" in captured.err
    assert main(["check", str(tmp_path / "missing.urdf")]) == 1
    assert "neither a named robot" in capsys.readouterr().err
    assert main(["check", NAME, "--pose", "a,b"]) == 2


def test_an_inconsistent_coriolis_matrix_fails_the_skew_check(monkeypatch) -> None:
    """A model whose C is not the Christoffel-consistent one (here: C + 0.1 I) is caught."""
    import dataclasses

    from eelume.model import doctor
    from eelume.model.vehicle import VehicleModel

    class BrokenC(VehicleModel):
        def terms(self, q, v):
            t = super().terms(q, v)
            return dataclasses.replace(t, C=t.C + 0.1 * np.eye(self.nv))

    monkeypatch.setattr(doctor, "VehicleModel", BrokenC)
    report = check_model(NAME)
    row = report.row("Mdot - 2C skew")
    assert row.status == "FAIL" and "C is not consistent with M" in row.reason
