"""Nothing lost, nobody let in: no command writes over one of its inputs or into a finished run,
servers listen on loopback unless opened, and hostile input is one clear error naming it."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from eelume.cli import main
from eelume.errors import OutputError
from eelume.model.vehicle import VehicleModel
from eelume.outputs import check_output
from eelume.sim.result import SimulationResult

DATA = Path(__file__).parent / "data"
REXROV = DATA / "rexrov_uuv.urdf"


@pytest.fixture(scope="module")
def model() -> VehicleModel:
    return VehicleModel.eelume()


def small_result(model: VehicleModel, n: int = 11) -> SimulationResult:
    """A made-up result of the Eelume: joints waving, nothing else."""
    t = np.linspace(0.0, 1.0, n)
    q = np.tile(model.neutral(), (n, 1))
    q[:, 7:] = 0.3 * np.sin(t[:, None] + np.arange(model.nq - 7))
    zeros = np.zeros((n, model.nv))
    return SimulationResult(
        t=t,
        q=q,
        v=zeros,
        tau_cmd=zeros,
        tau_applied=zeros,
        u_cmd=np.zeros((n, model.n_u)),
        u=np.zeros((n, model.n_u)),
        saturated=np.zeros((n, model.n_u), dtype=bool),
        metadata={"model": "eelume", "actuator_names": list(model.actuator_names)},
    )


def _one_line(capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and "unexpected error" not in err, err
    for needle in needles:
        assert needle in err, err
    return err


# ----------------------------------------------------------------------------- data lost
@pytest.mark.parametrize("spelling", ["same", "dotdot", "hardlink", "symlink"])
def test_import_uuv_never_writes_over_its_input(tmp_path, capsys, spelling):
    src = tmp_path / "dir" / "r.urdf"
    src.parent.mkdir()
    src.write_bytes(REXROV.read_bytes())
    before = src.read_bytes()
    out = {
        "same": src,
        "dotdot": Path(os.path.relpath(src.parent / ".." / "dir" / "r.urdf")),
        "hardlink": tmp_path / "link.toml",
        "symlink": tmp_path / "sym.toml",
    }[spelling]
    if spelling == "hardlink":
        os.link(src, out)
    elif spelling == "symlink":
        out.symlink_to(src)
    assert main(["import-uuv", str(src), "-o", str(out)]) == 2
    _one_line(capsys, "-o", "is the input", "choose another path")
    assert src.read_bytes() == before


def test_replay_html_never_writes_over_a_hard_link_of_the_result(model, tmp_path, capsys):
    npz = small_result(model).save(tmp_path / "x.npz")
    before = npz.read_bytes()
    os.link(npz, tmp_path / "y.html")
    assert main(["replay", str(npz), "--html", str(tmp_path / "y.html")]) == 2
    _one_line(capsys, "--html", "is the input")
    assert npz.read_bytes() == before


@pytest.mark.parametrize("target", ["metrics.json", "manifest.json", "new.html"])
def test_replay_html_never_writes_into_a_finished_run(model, tmp_path, capsys, target):
    from eelume.study.rundir import RunDirectory, verify

    with RunDirectory(tmp_path / "run") as run:
        small_result(model).save(run.path("impedance.npz"))
        run.path("metrics.json").write_text("{}")
        run.commit()
    before = {p.name: p.read_bytes() for p in (tmp_path / "run").iterdir()}
    npz = tmp_path / "run" / "impedance.npz"
    assert main(["replay", str(npz), "--html", str(tmp_path / "run" / target)]) == 2
    _one_line(capsys, "--html", "finished run directory")
    assert {p.name: p.read_bytes() for p in (tmp_path / "run").iterdir()} == before
    assert verify(tmp_path / "run") == []
    assert main(["replay", str(npz), "--html", str(tmp_path / "out.html")]) == 0  # outside: ok


def test_save_html_refuses_a_sweep_directory_and_a_directory(model, tmp_path):
    from eelume.viz.viewer import RobotViewer

    (tmp_path / "sweep.json").write_text(json.dumps({"spec_hash": "x"}))
    viewer = RobotViewer(model)
    with pytest.raises(OutputError, match="finished run directory"):
        viewer.save_html(tmp_path / "page.html")
    with pytest.raises(OutputError, match="is a directory"):
        viewer.save_html(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.json"]


@pytest.mark.parametrize("case", ["missing_dir", "a_dir", "under_file"])
def test_import_uuv_output_problems_are_clear_and_leave_nothing(tmp_path, capsys, case):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    (tmp_path / "d").mkdir()
    out, message = {
        "missing_dir": (tmp_path / "missing" / "r.hydro.toml", "does not exist"),
        "a_dir": (tmp_path / "d", "is a directory"),
        "under_file": (a_file / "r.hydro.toml", "is a file, not a directory"),
    }[case]
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert main(["import-uuv", str(REXROV), "-o", str(out)]) == 2
    _one_line(capsys, "-o", message)
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


def test_check_output_accepts_a_plain_new_file(tmp_path):
    assert check_output(tmp_path / "a.html", inputs=[tmp_path / "missing.npz"]) == (
        tmp_path / "a.html"
    )
    assert check_output(tmp_path / "new" / "a.html", create_parents=True)
