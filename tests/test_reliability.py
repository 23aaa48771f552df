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

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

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


# ----------------------------------------------------------------------------- sweeps
SWEEP = """format = "eelume-sweep/1"
kind = "sweep"
name = {name}
laws = ["sliding"]
samples = 2
[set]
"simulation.duration_s" = 0.2
[parameters."initial_state.joint_offset_deg"]
distribution = "normal"
mean = 1.0
std = 0.5
"""


def _sweep_spec(tmp_path: Path, name: str = '"tiny"') -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(SWEEP.format(name=name), encoding="utf-8")
    return path


@pytest.mark.parametrize("name", ['"../../x"', '"/tmp/abs"', '"a/b"', '""', '"x\\n"', '".."'])
def test_a_sweep_name_is_an_identifier(tmp_path, capsys, name):
    from eelume.errors import ScenarioError
    from eelume.study.sweep_spec import load_sweep_spec

    path = _sweep_spec(tmp_path, name)
    with pytest.raises(ScenarioError, match="key 'name' must be an identifier") as err:
        load_sweep_spec(path)
    assert str(path) in str(err.value)
    before = sorted(tmp_path.parent.iterdir())
    assert main(["sweep", str(path)]) == 2
    _one_line(capsys, "key 'name'")
    assert sorted(tmp_path.parent.iterdir()) == before


def test_a_second_sweep_into_one_directory_is_refused(tmp_path):
    import subprocess
    import sys

    from eelume.study.sweep import run_sweep
    from eelume.study.sweep_spec import load_sweep_spec

    spec = load_sweep_spec(_sweep_spec(tmp_path))
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        (tmp_path / ".out.lock").write_text(f"{other.pid}\n")
        with pytest.raises(OutputError, match=rf"another run \(pid {other.pid}\)"):
            run_sweep(spec, tmp_path / "out", progress=False)
    finally:
        other.kill()
        other.wait()
    assert not (tmp_path / "out").exists()  # refused before the directory was created


@pytest.mark.parametrize(
    ("scheduler", "message"),
    [("not a url", "must be a Dask scheduler address"), ("tcp://127.0.0.1:1", "no Dask sch")],
)
def test_a_bad_scheduler_is_one_error_and_leaves_no_directory(tmp_path, scheduler, message):
    from eelume.errors import ServerError
    from eelume.study.sweep import run_sweep
    from eelume.study.sweep_spec import load_sweep_spec

    spec = load_sweep_spec(_sweep_spec(tmp_path))
    with pytest.raises(ServerError, match=message):
        run_sweep(spec, tmp_path / "out" / "s", scheduler=scheduler, connect_timeout=1.0)
    assert not (tmp_path / "out").exists()


def test_sweep_out_a_file_and_a_bad_dashboard_are_clear(tmp_path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    path = _sweep_spec(tmp_path)
    assert main(["sweep", str(path), "--out", str(a_file)]) == 2
    _one_line(capsys, "--out", "is a file")
    assert main(["sweep", str(path), "--out", str(a_file / "x")]) == 2
    _one_line(capsys, "lies under the file")
    assert main(["sweep", str(path), "--out", str(tmp_path / "o"), "--dashboard", "8787"]) == 2
    _one_line(capsys, "--dashboard must be HOST:PORT")
    assert a_file.read_text() == "x" and not (tmp_path / "o").exists()


def test_unreadable_parts_are_recomputed_and_foreign_parts_named(tmp_path):
    import pyarrow as pa

    from eelume.study import sweep
    from eelume.study.sweep_spec import load_sweep_spec

    spec = load_sweep_spec(_sweep_spec(tmp_path))
    out = tmp_path / "out"
    assert sweep._prepare(spec, out, print) == set()
    sweep._write_row(spec, out, sweep._row(spec, 0, "sliding"))
    sweep._write_row(spec, out, sweep._row(spec, 1, "sliding"))
    good = sweep._part(out, 0, "sliding")
    bad = sweep._part(out, 1, "sliding")
    bad.write_bytes(bad.read_bytes()[:40])  # truncated
    said: list[str] = []
    assert sweep._prepare(spec, out, said.append) == {(0, "sliding")}
    assert len(said) == 1 and str(bad) in said[0] and "recomputed" in said[0]
    assert not bad.exists() and good.exists()
    bad.write_bytes(b"garbage, no Parquet" * 10)
    assert sweep._prepare(spec, out, said.append) == {(0, "sliding")}
    # a row of another spec under this sweep's name of a part: named, never replaced
    row = sweep._row(spec, 1, "sliding") | {"spec_hash": "0" * 64}
    sweep._write_atomic(pa.Table.from_pylist([row], schema=sweep._schema(spec)), bad)
    with pytest.raises(OutputError, match="not the row") as err:
        sweep._prepare(spec, out, said.append)
    assert str(bad) in str(err.value)
    bad.unlink()
    (out / sweep.PARTS / "notes.parquet").write_text("x")
    with pytest.raises(OutputError, match="not a part of this sweep") as err:
        sweep._prepare(spec, out, said.append)
    assert "notes.parquet" in str(err.value)


def _listening(pids: list[int]) -> list[tuple[str, int]]:
    import psutil

    out = []
    for conn in psutil.net_connections(kind="inet"):
        if conn.status == psutil.CONN_LISTEN and conn.pid in pids:
            out.append((conn.laddr.ip, conn.laddr.port))
    return out


def test_the_local_cluster_and_its_dashboard_listen_on_loopback_only(tmp_path):
    psutil = pytest.importorskip("psutil")
    from eelume.study.sweep import run_sweep
    from eelume.study.sweep_spec import load_sweep_spec

    spec = load_sweep_spec(_sweep_spec(tmp_path))
    seen: list[list[tuple[str, int]]] = []
    said: list[str] = []

    def log(text: str) -> None:
        said.append(text)
        if "dashboard" in text:  # the cluster is up: every socket it listens on
            me = psutil.Process()
            pids = [me.pid, *(p.pid for p in me.children(recursive=True))]
            seen.append(_listening(pids))

    summary = run_sweep(spec, tmp_path / "out", workers=1, progress=False, log=log)
    assert summary.ok == 2
    assert any("http://127.0.0.1:" in text for text in said), said
    assert len(seen) == 1 and seen[0], said  # the scheduler, its dashboard, the worker
    assert {ip for ip, _ in seen[0]} == {"127.0.0.1"}, seen


def test_a_run_never_replaces_the_directory_holding_its_input(tmp_path):
    from eelume.study.rundir import RunDirectory

    with RunDirectory(tmp_path / "run") as run:
        run.path("metrics.json").write_text("{}")
        run.commit()
    scenario = tmp_path / "run" / "my.toml"  # a scenario kept in the run directory by hand
    scenario.write_text("name = 'mine'\n")
    with pytest.raises(OutputError, match="holds the input"):
        RunDirectory(tmp_path / "run", inputs={"scenario": str(scenario), "laws": ["x"]})
    assert scenario.read_text() == "name = 'mine'\n"
    RunDirectory(tmp_path / "run", inputs={"scenario": str(tmp_path / "elsewhere.toml")})


# ----------------------------------------------------------------------------- servers
def test_the_live_replay_server_listens_on_loopback_only(model, tmp_path):
    from eelume.viz.viewer import replay

    viewer = replay(small_result(model).save(tmp_path / "x.npz"))
    try:
        proc = viewer.window.server_proc
        listening = _listening([proc.pid])
        assert viewer.url().startswith("http://127.0.0.1:")
        assert len(listening) == 2, listening  # the web page and the ZMQ socket
        assert {ip for ip, _ in listening} == {"127.0.0.1"}, listening
        assert "<!DOCTYPE html>" in viewer.window.get_scene()  # the scene got there
    finally:
        viewer.close()
    assert proc.poll() is not None


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("not a url", "--zmq-url must be the ZMQ address of a meshcat server"),
        ("tcp://127.0.0.1", "--zmq-url must be"),
        ("tcp://127.0.0.1:1", "no meshcat server answers there within 0.3 s"),
    ],
)
def test_a_bad_zmq_url_is_one_clear_error(model, tmp_path, capsys, monkeypatch, url, message):
    import eelume.viz.viewer.live as viewer

    monkeypatch.setattr(viewer, "ZMQ_TIMEOUT", 0.3)
    npz = small_result(model).save(tmp_path / "x.npz")
    assert main(["replay", str(npz), "--zmq-url", url]) == 2
    _one_line(capsys, message)


# ----------------------------------------------------------------------------- scenario files
SCENARIOS = Path(__file__).parents[1] / "eelume" / "study" / "scenarios"
STACK = (SCENARIOS / "bluevolta_intervention.toml").read_text(encoding="utf-8")


def test_duplicated_laws_in_a_scenario_file_are_refused(tmp_path):
    from eelume.errors import ScenarioError
    from eelume.study.scenario import DEFAULT_SCENARIO, load_scenario

    text = DEFAULT_SCENARIO.read_text(encoding="utf-8")
    start = text.index("laws = [")
    end = text.index("]", start) + 1
    path = tmp_path / "twice.toml"
    path.write_text(text[:start] + 'laws = ["impedance", "impedance"]' + text[end:])
    with pytest.raises(ScenarioError, match=r"'controller.laws': law\(s\) \['impedance'\] given"):
        load_scenario(path)
    path.write_text(text[:start] + "laws = [[1]]" + text[end:])
    with pytest.raises(ScenarioError, match="'controller.laws' must list laws"):
        load_scenario(path)


@pytest.mark.parametrize("loader", ["scenario", "stack", "sidecar", "sweep"])
def test_deeply_nested_toml_is_one_error_in_every_loader(tmp_path, loader):
    from eelume.errors import EelumeError
    from eelume.model.hydro_params import load_hydro_parameters
    from eelume.study.general import load_stack_scenario
    from eelume.study.scenario import load_scenario
    from eelume.study.sweep_spec import load_sweep_spec

    load = {
        "scenario": load_scenario,
        "stack": load_stack_scenario,
        "sidecar": load_hydro_parameters,
        "sweep": load_sweep_spec,
    }[loader]
    path = tmp_path / "deep.toml"
    for depth, needle in ((20_000, "deeper than the TOML parser"), (40, "more than 32 levels")):
        path.write_text("x = " + "[" * depth + "]" * depth + "\n")
        with pytest.raises(EelumeError, match=needle) as err:
            load(path)
        assert str(path) in str(err.value)


@pytest.mark.parametrize(
    ("old", "new", "needle"),
    [
        ("times_s = [5.0, 15.0]", "times_s = 5.0", "stack.task[1].times_s' must be a list"),
        (
            "times_s = [5.0, 15.0]\noffsets_m = [[0.0, 0.0, 0.0], [0.0, 0.15, 0.0]]",
            "times_s = []\noffsets_m = []",
            "stack.task[1].times_s' must list at least one",
        ),
        (
            'frame = "grasping_poing"\nK = [20.0',
            'frame = ""\nK = [20.0',
            "stack.task[2].frame' must name a frame",
        ),
        (
            "joints_deg = [0.0, 60.0, 90.0, 0.0, 90.0, 0.0, 20.0, 20.0]",
            "joints_deg = [0.0, 60.0]",
            "key 'reference_configuration.joints_deg' gives 2 joint angles",
        ),
    ],
)
def test_stack_file_errors_name_the_file_and_key(tmp_path, old, new, needle):
    from eelume.errors import ScenarioError
    from eelume.study.general import build_stack_setup, load_stack_scenario

    assert old in STACK
    path = tmp_path / "stack.toml"
    path.write_text(STACK.replace(old, new, 1), encoding="utf-8")
    with pytest.raises(ScenarioError) as err:
        build_stack_setup(load_stack_scenario(path))
    assert needle in str(err.value) and str(path) in str(err.value)


# ----------------------------------------------------------------------------- eelume check
@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--pose", "1e300,0,0,0,0,0,0,0"], "--pose 1e300,0,0,0,0,0,0,0: joint 'joint_1'"),
        (["--pose", "170,0,0,0,0,0,0,0"], "(170 deg) is outside its limits [-1.5708, 1.5708]"),
        (["--pose", "nan,0,0,0,0,0,0,0"], "--pose: joint angles must be finite"),
        (["--pose", "1,2"], "--pose 1,2: model 'eelume' has 8 joint velocities"),
        (["--seed", "-1"], "--seed must be an integer >= 0"),
        (["--samples", "100000000000"], "--samples must be an integer in [1, 10000]"),
        (["--buoyancy-tolerance", "nan"], "--buoyancy-tolerance must be a number >= 0"),
        (["--buoyancy-tolerance", "-1"], "--buoyancy-tolerance must be a number >= 0"),
    ],
)
def test_check_options_out_of_range_are_one_error_naming_the_option(capsys, args, needle):
    assert main(["check", "eelume", *args]) == 2
    err = _one_line(capsys, needle)
    assert len(err.splitlines()) == 1


def test_check_model_refuses_out_of_range_arguments():
    import math

    from eelume.errors import ParameterError
    from eelume.model.doctor import check_model

    for kw in (
        {"pose": [math.radians(170.0)] + [0.0] * 7},
        {"pose": [math.nan] * 8},
        {"seed": -1},
        {"samples": 0},
        {"buoyancy_tolerance": math.nan},
    ):
        with pytest.raises(ParameterError):
            check_model("eelume", **kw)


# ----------------------------------------------------------------------------- Python API
@pytest.fixture(scope="module")
def study():
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    return build_setup(load_scenario())


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
@pytest.mark.parametrize("which", ["q", "v"])
@pytest.mark.parametrize("bad", ["complex", "string"])
def test_complex_and_string_states_are_refused_on_both_backends(study, backend, which, bad):
    import warnings

    from eelume.errors import StateError

    plant = study.plant.replace(backend=backend)
    q, v = plant.neutral(), np.zeros(plant.nv)
    state = {"q": q, "v": v}
    x = state[which]
    state[which] = x + 1e-3j if bad == "complex" else np.array([str(e) for e in x])
    controller = study.controller("impedance", backend=backend)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning: a refusal
        with pytest.raises(StateError, match=rf"{which}\b.*(real numbers)"):
            plant.terms(state["q"], state["v"])
        with pytest.raises(StateError, match=rf"{which} must be real numbers"):
            controller.command(0.0, state["q"], state["v"])
    with pytest.raises(StateError, match="tau: expected real numbers"):
        plant.check_tau(np.array(["1"] * plant.nv))


def test_simulator_arguments_of_the_wrong_type_name_the_argument(model):
    from eelume.errors import ParameterError
    from eelume.sim.simulator import Simulator

    for kw, needle in (
        ({"log_period": "x"}, "log_period must be a number of seconds, got 'x'"),
        ({"control_period": 1j}, "control_period must be a number of seconds"),
        ({"dt": "0.001"}, "time step dt must be a number of seconds"),
    ):
        with pytest.raises(ParameterError, match=needle):
            Simulator(model, **kw)
    sim = Simulator(model, actuation="direct")
    with pytest.raises(ParameterError, match="duration must be a number of seconds, got '1'"):
        sim.run(model.neutral(), np.zeros(model.nv), "1")


# ----------------------------------------------------------------------------- result files
@pytest.mark.parametrize("content", [b"\x80\x04K\x01.", b"hello, not an archive", b""])
def test_a_file_that_is_no_archive_is_named_without_the_pickle_hint(tmp_path, capsys, content):
    from eelume.errors import ResultFileError

    path = tmp_path / "x.npz"
    path.write_bytes(content)
    with pytest.raises(ResultFileError, match="no ZIP archive") as err:
        SimulationResult.load(path)
    assert "pickle" not in str(err.value) and str(path) in str(err.value)
    assert main(["replay", str(path), "--html", str(tmp_path / "x.html")]) == 2
    err_text = _one_line(capsys, "no ZIP archive")
    assert "allow_pickle" not in err_text
    np.save(tmp_path / "plain.npy", np.zeros(3))  # a .npy is no result archive either
    with pytest.raises(ResultFileError, match="no ZIP archive"):
        SimulationResult.load(tmp_path / "plain.npy")


def _with_member(path: Path, name: str, data: bytes, out: Path) -> Path:
    import zipfile

    with zipfile.ZipFile(path) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            dst.writestr(info.filename, data if info.filename == name else src.read(info))
    return out


def test_a_header_claiming_a_huge_shape_is_refused_before_allocating(model, tmp_path):
    import io

    from eelume.errors import ResultFileError

    good = small_result(model).save(tmp_path / "good.npz", encoding="plain")
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": (10**11,)}
    )
    bad = _with_member(good, "t.npy", header.getvalue() + b"\0" * 64, tmp_path / "bad.npz")
    with pytest.raises(ResultFileError, match=r"claims shape \(100000000000,\)") as err:
        SimulationResult.load(bad)
    assert "'t.npy'" in str(err.value) and str(bad) in str(err.value)
    objects = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        objects, {"descr": "|O", "fortran_order": False, "shape": (1,)}
    )
    pickled = _with_member(good, "t.npy", objects.getvalue() + b"\0" * 8, tmp_path / "obj.npz")
    with pytest.raises(ResultFileError, match="holds Python objects"):
        SimulationResult.load(pickled)
    assert len(SimulationResult.load(good)) == 11


def test_replay_refuses_quaternions_not_of_unit_norm(model, tmp_path, capsys):
    result = small_result(model)
    result.q[5, 3:7] *= 1.5
    path = result.save(tmp_path / "x.npz")
    assert main(["replay", str(path), "--html", str(tmp_path / "x.html")]) == 2
    _one_line(capsys, str(path), "q[3:7] of joint", "must have unit norm", "sample 5", "1.5")
    assert not (tmp_path / "x.html").exists()


# ----------------------------------------------------------------------------- found by fuzzing
@pytest.mark.parametrize("urdf", ["x" * 5000, "a\x00b"])
def test_a_path_the_system_cannot_name_is_a_scenario_error(tmp_path, urdf):
    from eelume.errors import ScenarioError
    from eelume.study.general import load_stack_scenario
    from eelume.study.scenario import DEFAULT_SCENARIO, load_scenario

    text = DEFAULT_SCENARIO.read_text(encoding="utf-8")
    start = text.index('urdf = "')
    end = text.index("\n", start)
    path = tmp_path / "s.toml"
    path.write_text(text[:start] + f"urdf = {json.dumps(urdf)}" + text[end:], encoding="utf-8")
    with pytest.raises(ScenarioError, match="robot.urdf") as err:
        load_scenario(path)
    assert str(path) in str(err.value)
    path.write_text(STACK.replace('"bluevolta_bravo7_gripper"', json.dumps(urdf), 1))
    with pytest.raises(ScenarioError, match="robot.urdf"):
        load_stack_scenario(path)


def test_an_archive_of_an_unknown_zip_version_is_a_result_file_error(model, tmp_path):
    from eelume.errors import ResultFileError

    data = bytearray(small_result(model).save(tmp_path / "x.npz").read_bytes())
    at = data.index(b"PK\x03\x04")
    data[at + 4 : at + 6] = (64).to_bytes(2, "little")  # "version needed to extract" 6.4
    at = data.index(b"PK\x01\x02")
    data[at + 6 : at + 8] = (64).to_bytes(2, "little")
    (tmp_path / "v.npz").write_bytes(bytes(data))
    with pytest.raises(ResultFileError, match="not a readable result file"):
        SimulationResult.load(tmp_path / "v.npz")


def test_grids_of_too_many_points_are_refused_at_once(tmp_path):
    from eelume.errors import ScenarioError
    from eelume.study.sweep_spec import load_sweep_spec

    text = SWEEP.format(name='"big"').replace("samples = 2\n", "")
    text = text.replace(
        'distribution = "normal"\nmean = 1.0\nstd = 0.5',
        f"grid = {list(range(2000))}\n"
        f'[parameters."initial_state.base_position_offset_m[0]"]\ngrid = {list(range(2000))}',
    )
    path = tmp_path / "big.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError, match="4000000 points together, more than 1000000"):
        load_sweep_spec(path)


def test_a_part_with_bytes_that_are_no_utf8_is_recomputed(tmp_path):
    from eelume.study import sweep
    from eelume.study.sweep_spec import load_sweep_spec

    spec = load_sweep_spec(_sweep_spec(tmp_path))
    out = tmp_path / "out"
    sweep._prepare(spec, out, print)
    sweep._write_row(spec, out, sweep._row(spec, 0, "sliding"))
    part = sweep._part(out, 0, "sliding")
    data = part.read_bytes()
    at = data.index(b"sliding")  # the first copy: the law column's data page
    part.write_bytes(data[:at] + b"\x80" + data[at + 1 :])
    said: list[str] = []
    assert sweep._prepare(spec, out, said.append) == set()
    assert said and "recomputed" in said[0]


def test_a_task_order_of_other_types_is_a_scenario_error(tmp_path):
    from eelume.errors import ScenarioError
    from eelume.study.scenario import DEFAULT_SCENARIO, load_scenario

    text = DEFAULT_SCENARIO.read_text(encoding="utf-8")
    start = text.index("order = ")
    end = text.index("\n", start)
    path = tmp_path / "s.toml"
    path.write_text(text[:start] + 'order = [["ee_position"], "joints", 1.0]' + text[end:])
    with pytest.raises(ScenarioError, match="'tasks.order' must be a permutation"):
        load_scenario(path)


# ----------------------------------------------------------------------------- every subcommand
@pytest.mark.parametrize(
    "argv",
    [
        ["paper", "--dt", "nan"],
        ["paper", "--duration", "-1"],
        ["paper", "--scenario", "{missing}"],
        ["paper", "--scenario", "{dir}"],
        ["run", "{missing}"],
        ["run", "{dir}"],
        ["run", "{binary}"],
        ["check", "{missing}"],
        ["check", "eelume", "{missing}"],
        ["check", "{binary}"],
        ["import-uuv", "{missing}", "-o", "{dir}/o.toml"],
        ["import-uuv", "{dir}", "-o", "{dir}/o.toml"],
        ["import-uuv", "{binary}", "-o", "{dir}/o.toml"],
        ["replay", "{missing}"],
        ["replay", "{dir}", "--html", "{dir}/x.html"],
        ["replay", "{binary}", "--html", "{dir}/x.html"],
        ["sweep", "{missing}"],
        ["sweep", "{dir}"],
        ["sweep", "{binary}", "--out", "{dir}/s"],
        ["sweep", "{deep}", "--out", "{dir}/s"],
        ["bench", "--compare", "{binary}", "{binary}"],
    ],
)
def test_no_subcommand_prints_an_unexpected_error(tmp_path, capsys, argv):
    (tmp_path / "d").mkdir()
    (tmp_path / "b.toml").write_bytes(b"\x00\xff" * 64)
    (tmp_path / "deep.toml").write_text("x = " + "[" * 5000 + "]" * 5000)
    names = {
        "missing": tmp_path / "missing.toml",
        "dir": tmp_path / "d",
        "binary": tmp_path / "b.toml",
        "deep": tmp_path / "deep.toml",
    }
    args = [a.format(**names) for a in argv]
    try:
        code = main(args)
    except SystemExit as exc:  # argparse: a value of the wrong type
        code = exc.code
    assert code == (1 if args[0] == "check" else 2), args  # check: a model that fails "load"
    err = _one_line(capsys)
    assert err.startswith(("eelume", "usage:")), err
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == []  # nothing written


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--html", "{out}", "--host", "0.0.0.0"], "--html starts no server"),
        (["--zmq-url", "tcp://127.0.0.1:6000", "--host", "0.0.0.0"], "no --zmq-url"),
    ],
)
def test_replay_server_options_that_do_not_apply_are_refused(
    model, tmp_path, capsys, extra, needle
):
    npz = small_result(model).save(tmp_path / "x.npz")
    args = [a.format(out=tmp_path / "x.html") for a in extra]
    assert main(["replay", str(npz), *args]) == 2
    _one_line(capsys, needle)
    assert not (tmp_path / "x.html").exists()


def test_bench_json_is_refused_in_a_finished_run_before_benchmarking(tmp_path, capsys):
    (tmp_path / "manifest.json").write_text("{}")
    assert main(["bench", "--json", str(tmp_path / "bench.json")]) == 2
    _one_line(capsys, "--json", "finished run directory")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["manifest.json"]


def test_an_integer_beyond_the_float_range_in_a_stack_file_is_named(tmp_path):
    from eelume.errors import ScenarioError
    from eelume.study.general import load_stack_scenario

    old = "offsets_m = [[0.0, 0.0, 0.0], [0.0, 0.15, 0.0]]"
    assert old in STACK
    path = tmp_path / "stack.toml"
    path.write_text(STACK.replace(old, f"offsets_m = [[0.0, 0.0, 0.0], [0.0, 1{'0' * 400}, 0.0]]"))
    with pytest.raises(ScenarioError, match=r"stack.task\[1\].offsets_m' must be rows of 3"):
        load_stack_scenario(path)
