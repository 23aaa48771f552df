"""Hostile input, one property per file format: a valid file mutated (a value of another type,
NaN and infinities, huge and negative numbers, a key removed, an unknown key, deep nesting, a
long value, another encoding, truncated or flipped bytes) is read into a valid object or
refused with an EelumeError naming it; never another exception. Hypothesis, a bounded number
of examples per format; nothing is compiled and nothing is simulated."""

from __future__ import annotations

import copy
import json
import math
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from support import text_mutations

from eelume.errors import EelumeError
from eelume.toml_reader import tomllib

ROOT = Path(__file__).parents[1]
SCENARIOS = ROOT / "eelume" / "study" / "scenarios"
FUZZ = settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


# ----------------------------------------------------------------------------- TOML documents
def toml_value(x: Any) -> str:
    """``x`` as a TOML value (inline tables and arrays; any key quoted)."""
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return repr(x)
    if isinstance(x, str):
        return json.dumps(x, ensure_ascii=False)
    if isinstance(x, list):
        return "[" + ", ".join(toml_value(v) for v in x) + "]"
    if isinstance(x, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in x.items()) + "}"
    raise TypeError(type(x))


def toml_text(doc: dict) -> str:
    return "".join(f"{json.dumps(k)} = {toml_value(v)}\n" for k, v in doc.items())


HOSTILE = st.one_of(
    st.sampled_from(
        [math.nan, math.inf, -math.inf, -1, 0, -0.0, 1e300, 2**63, -(2**63), True, False, "", []]
    ),
    st.sampled_from(["x", "../../etc", "impedance", "1.0", {}, {"k": 1}, [[1.0]], [1, "a"]]),
    st.text(st.characters(blacklist_categories=("Cs",)), max_size=8),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**20), 10**20),
    st.just("x" * 100_000),
    st.just(list(range(10_000))),
)


def _paths(doc: Any) -> list[tuple]:
    """Every key path of ``doc`` (dict keys and list indices), without recursion."""
    out: list[tuple] = []
    stack: list[tuple[Any, tuple]] = [(doc, ())]
    while stack:
        node, prefix = stack.pop()
        if isinstance(node, dict):
            items = list(node.items())
        elif isinstance(node, list):
            items = list(enumerate(node))[:50]  # the first entries of a long list
        else:
            continue
        for k, v in items:
            out.append((*prefix, k))
            stack.append((v, (*prefix, k)))
    return out


def _parent(doc: Any, path: tuple) -> Any:
    for k in path[:-1]:
        doc = doc[k]
    return doc


@st.composite
def toml_mutations(draw: st.DrawFn, text: str) -> str:
    """A TOML file after 1-3 structural mutations of its document (values replaced by hostile
    ones of any type, keys dropped, unknown keys added, a value nested deeply), written back as
    TOML."""
    doc = tomllib.loads(text)
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        path = draw(st.sampled_from(paths))
        parent = _parent(doc, path)
        kind = draw(st.sampled_from(["replace", "replace", "drop", "unknown", "deep"]))
        if kind == "replace":
            parent[path[-1]] = copy.deepcopy(draw(HOSTILE))
        elif kind == "drop":
            del parent[path[-1]]
        elif kind == "unknown" and isinstance(parent, dict):
            key = draw(st.sampled_from(["unknown_key", "laws", "x" * 300]))
            parent[key] = copy.deepcopy(draw(HOSTILE))
        elif kind == "deep":
            value = parent[path[-1]]
            for _ in range(draw(st.sampled_from([2, 33, 200]))):
                value = [value]
            parent[path[-1]] = value
        if not doc:
            break
    return toml_text(doc)


@st.composite
def byte_mutations(draw: st.DrawFn, data: bytes) -> bytes:
    """``data`` truncated, with bytes flipped, re-encoded (latin-1, UTF-16, a BOM) or with
    garbage inserted."""
    kind = draw(st.sampled_from(["truncate", "flip", "encoding", "insert"]))
    if kind == "truncate":
        return data[: draw(st.integers(0, max(len(data) - 1, 0)))]
    if kind == "flip":
        out = bytearray(data)
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(out) - 1))
            out[i] = draw(st.integers(0, 255))
        return bytes(out)
    if kind == "encoding":
        text = data.decode("utf-8", "replace")
        encoding = draw(st.sampled_from(["utf-16", "utf-8-sig", "latin-1"]))
        return (text + "# caf\u00e9\n").encode(encoding, "replace")
    i = draw(st.integers(0, len(data)))
    return data[:i] + draw(st.binary(min_size=1, max_size=64)) + data[i:]


def _mutated(text: str) -> st.SearchStrategy[bytes]:
    return st.one_of(
        toml_mutations(text).map(lambda s: s.encode("utf-8")),
        text_mutations(text).map(lambda s: s.encode("utf-8")),
        byte_mutations(text.encode("utf-8")),
    )


def _read_or_refuse(data: bytes, name: str, read: Callable[[Path], Any]) -> Any:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / name
        path.write_bytes(data)
        try:
            return read(path)
        except EelumeError as exc:
            assert str(exc).strip(), "an error must say what is wrong"
            return None


# ----------------------------------------------------------------------------- the formats
def _sidecar_text() -> str:
    from eelume.model.robot import EELUME_HYDRO

    return EELUME_HYDRO.read_text(encoding="utf-8")


SIDECAR = _sidecar_text()


@FUZZ
@given(_mutated(SIDECAR))
def test_fuzz_sidecar(data: bytes) -> None:
    from eelume.model.hydro_params import load_hydro_parameters
    from eelume.model.robot import EELUME_URDF
    from eelume.model.vehicle import VehicleModel

    def read(path: Path) -> Any:
        load_hydro_parameters(path)
        return VehicleModel.from_urdf(EELUME_URDF, path, backend="numpy")

    vehicle = _read_or_refuse(data, "robot.hydro.toml", read)
    assert vehicle is None or vehicle.nv == 14


URDF = (ROOT / "tests" / "data" / "rexrov_uuv.urdf").read_text(encoding="utf-8")


@st.composite
def xml_mutations(draw: st.DrawFn, text: str) -> bytes:
    kind = draw(st.sampled_from(["text", "bytes", "deep", "entity"]))
    if kind == "text":
        return draw(text_mutations(text, xml=True)).encode("utf-8")
    if kind == "bytes":
        return draw(byte_mutations(text.encode("utf-8")))
    if kind == "deep":  # an element nested deeply inside the robot
        n = draw(st.sampled_from([50, 5000]))
        at = text.index("</robot>")
        return (text[:at] + "<a>" * n + "</a>" * n + text[at:]).encode("utf-8")
    doctype = '<?xml version="1.0"?><!DOCTYPE r [<!ENTITY e "' + "x" * 1000 + '">]>'
    return (doctype + text.split("?>", 1)[-1].replace("<robot", "<robot a='&e;'", 1)).encode()


@FUZZ
@given(xml_mutations(URDF))
def test_fuzz_urdf_import(data: bytes) -> None:
    from eelume.model.uuv_import import read_uuv

    result = _read_or_refuse(data, "robot.urdf", read_uuv)
    assert result is None or result.density > 0


SCENARIO_FILES = {
    name: (SCENARIOS / name).read_text(encoding="utf-8")
    for name in ("paper.toml", "wall_contact.toml", "docking.toml")
}


@FUZZ
@given(st.sampled_from(sorted(SCENARIO_FILES)).flatmap(lambda n: _mutated(SCENARIO_FILES[n])))
def test_fuzz_scenario(data: bytes) -> None:
    """The paper's format and its [interaction] studies (wall contact, docking)."""
    from eelume.study.docking import load_docking
    from eelume.study.interaction import load_interaction
    from eelume.study.scenario import load_scenario

    def read(path: Path) -> Any:
        sc = load_scenario(path)
        load_interaction(path)
        load_docking(path)
        return sc

    sc = _read_or_refuse(data, "scenario.toml", read)
    assert sc is None or (
        sc.simulation.duration > 0
        and sc.simulation.dt > 0
        and len(set(sc.controller.laws)) == len(sc.controller.laws)
    )


STACK = (SCENARIOS / "bluevolta_intervention.toml").read_text(encoding="utf-8")


@FUZZ
@given(_mutated(STACK))
def test_fuzz_stack_scenario(data: bytes) -> None:
    from eelume.study.general import load_stack_scenario

    spec = _read_or_refuse(data, "stack.toml", load_stack_scenario)
    assert spec is None or all(t.name for t in spec.tasks)


SWEEP = (ROOT / "eelume" / "sweeps" / "robustness.toml").read_text(encoding="utf-8")


@settings(FUZZ, max_examples=25)
@given(_mutated(SWEEP))
def test_fuzz_sweep_spec(data: bytes) -> None:
    import re

    from eelume.study.sweep_spec import load_sweep_spec

    try:  # a valid spec of many samples builds each sample's scenario: valid, but slow here
        doc = tomllib.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError):
        doc = {}
    samples = doc.get("samples")
    assume(not (isinstance(samples, int) and 100 < samples <= 10**6))
    params = doc.get("parameters")
    grids = (
        [t.get("grid") for t in params.values() if isinstance(t, dict)]
        if isinstance(params, dict)
        else []
    )
    assume(not any(isinstance(g, list) and len(g) > 100 for g in grids))
    spec = _read_or_refuse(data, "spec.toml", load_sweep_spec)
    assert spec is None or (1 <= spec.samples and re.fullmatch(r"[A-Za-z_][\w-]*", spec.name))


# ----------------------------------------------------------------------------- binary files
@pytest.fixture(scope="module")
def archive(tmp_path_factory) -> bytes:
    from eelume.model.vehicle import VehicleModel
    from eelume.sim.result import SimulationResult

    model = VehicleModel.eelume(backend="numpy")
    n = 21
    t = np.linspace(0.0, 1.0, n)
    q = np.tile(model.neutral(), (n, 1))
    q[:, 7:] = 0.2 * np.sin(t[:, None] + np.arange(model.nq - 7))
    u = np.outer(t, np.linspace(-1.0, 1.0, model.n_u))
    result = SimulationResult(
        t=t,
        q=q,
        v=np.zeros((n, model.nv)),
        tau_cmd=np.ones((n, model.nv)),
        tau_applied=np.ones((n, model.nv)),
        u_cmd=u,
        u=u,
        saturated=np.zeros((n, model.n_u), dtype=bool),
        diagnostics={"x_d_1": np.column_stack([t, t, t])},
        metadata={"model": "eelume"},
    )
    path = result.save(tmp_path_factory.mktemp("archive") / "r.npz")
    return path.read_bytes()


@st.composite
def archive_mutations(draw: st.DrawFn, data: bytes) -> bytes:
    """Bytes of the archive mutated, or one member replaced (metadata JSON changed, a member
    of random bytes, a .npy header of another shape or dtype)."""
    import io
    import zipfile

    if draw(st.booleans()):
        return draw(byte_mutations(data))
    src = zipfile.ZipFile(io.BytesIO(data))
    names = src.namelist()
    kind = draw(st.sampled_from(["random", "header", "metadata"]))
    target = "metadata.npy" if kind == "metadata" else draw(st.sampled_from(names))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for name in names:
            body = src.read(name)
            if name == target:
                if kind == "random":
                    body = draw(st.binary(max_size=200))
                elif kind == "header":
                    header = io.BytesIO()
                    shape = draw(st.sampled_from([(), (0,), (10**9,), (3, 10**10), (21, 999)]))
                    descr = draw(st.sampled_from(["<f8", "<f4", "|u1", "<c16", "|O", "<U4"]))
                    np.lib.format.write_array_header_1_0(
                        header, {"descr": descr, "fortran_order": False, "shape": shape}
                    )
                    body = header.getvalue() + body[128:]
                else:
                    meta = json.loads(str(np.load(io.BytesIO(src.read("metadata.npy")))))
                    key = draw(st.sampled_from(sorted(meta)))
                    meta[key] = draw(
                        HOSTILE.filter(lambda v: not isinstance(v, str) or len(v) < 99)
                    )
                    member = io.BytesIO()
                    np.save(member, np.array(json.dumps(meta)))
                    body = member.getvalue()
            dst.writestr(name, body)
    return out.getvalue()


@FUZZ
@given(data=st.data())
def test_fuzz_result_archive(archive: bytes, data: st.DataObject) -> None:
    from eelume.sim.result import SimulationResult

    mutated = data.draw(archive_mutations(archive))
    result = _read_or_refuse(mutated, "r.npz", SimulationResult.load)
    assert result is None or len(result.t) == len(result.q)


@pytest.fixture(scope="module")
def zarr_archive(archive: bytes, tmp_path_factory) -> bytes:
    """The result of :func:`archive` as a Zarr ZIP (format 4)."""
    pytest.importorskip("zarr")
    pytest.importorskip("pcodec")
    from eelume.sim.result import SimulationResult

    tmp = tmp_path_factory.mktemp("zarr")
    (tmp / "r.npz").write_bytes(archive)
    return SimulationResult.load(tmp / "r.npz").save(tmp / "r.zarr.zip").read_bytes()


@st.composite
def zarr_mutations(draw: st.DrawFn, data: bytes) -> bytes:
    """Bytes of the Zarr ZIP mutated, or one member replaced: a chunk or a ``zarr.json`` of
    random bytes, or a ``zarr.json`` with a hostile value at one of its keys (a shape, a dtype,
    the codecs, the attributes)."""
    import io
    import zipfile

    if draw(st.booleans()):
        return draw(byte_mutations(data))
    src = zipfile.ZipFile(io.BytesIO(data))
    names = src.namelist()
    target = draw(st.sampled_from(names))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as dst:
        for name in names:
            body = src.read(name)
            if name == target:
                if name.endswith("zarr.json") and draw(st.booleans()):
                    doc = json.loads(body)
                    key = draw(st.sampled_from(sorted(doc)))
                    doc[key] = draw(HOSTILE.filter(lambda v: not isinstance(v, str) or len(v) < 99))
                    body = json.dumps(doc, allow_nan=True).encode()
                else:
                    body = draw(st.binary(max_size=200))
            dst.writestr(name, body)
    return out.getvalue()


@FUZZ
@given(data=st.data())
def test_fuzz_result_zarr(zarr_archive: bytes, data: st.DataObject) -> None:
    from eelume.sim.result import SimulationResult

    mutated = data.draw(zarr_mutations(zarr_archive))
    result = _read_or_refuse(mutated, "r.zarr.zip", SimulationResult.load)
    assert result is None or len(result.t) == len(result.q)


@pytest.fixture(scope="module")
def sweep_part(tmp_path_factory) -> tuple[Any, bytes]:
    from eelume.study import sweep
    from eelume.study.sweep_spec import load_sweep_spec

    tmp = tmp_path_factory.mktemp("part")
    spec_path = tmp / "spec.toml"
    spec_path.write_text(
        'format = "eelume-sweep/1"\nname = "fuzz"\nlaws = ["sliding"]\nsamples = 1\n'
        '[parameters."initial_state.joint_offset_deg"]\ngrid = [1.0]\n',
        encoding="utf-8",
    )
    spec = load_sweep_spec(spec_path)
    out = tmp / "out"
    sweep._prepare(spec, out, print)
    sweep._write_row(spec, out, sweep._row(spec, 0, "sliding"))
    return spec, sweep._part(out, 0, "sliding").read_bytes()


@FUZZ
@given(data=st.data())
def test_fuzz_parquet_part(sweep_part: tuple[Any, bytes], data: st.DataObject) -> None:
    """A mutated part is a finished row, or recomputed (it does not read), or an OutputError
    naming the file (another row in it)."""
    from eelume.study import sweep

    spec, part = sweep_part
    mutated = data.draw(byte_mutations(part))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        sweep._prepare(spec, out, print)
        path = sweep._part(out, 0, "sliding")
        path.write_bytes(mutated)
        said: list[str] = []
        try:
            done = sweep._prepare(spec, out, said.append)
        except EelumeError as exc:
            assert str(path) in str(exc)
            return
        if done:
            assert done == {(0, "sliding")} and len(sweep.read_results(out)) == 1
        else:
            assert not path.exists() and str(path) in said[0]
