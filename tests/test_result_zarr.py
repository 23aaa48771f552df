"""Result files in a standard, compact format: the Zarr ZIP (``.zarr.zip``, pcodec-coded
labelled arrays) that zarr and xarray open without this package, bit for bit at the stored
precision, within 1.5x of the predictive NPZ; older files load and equal it."""

from __future__ import annotations

import json
import warnings
import zipfile

import numpy as np
import pytest
from test_result import assert_stored_exactly, bits, made_up

from eelume.errors import ParameterError, ResultFileError
from eelume.sim.result import ZARR_SUFFIX, SimulationResult, result_stem, result_suffix

zarr = pytest.importorskip("zarr")
pytest.importorskip("pcodec")
from zarr.storage import ZipStore  # noqa: E402


def smooth(n: int = 20000) -> SimulationResult:
    """A log like a study's: a smooth state at 1 ms, commands that follow it in float32
    resolution, saturation in places, no noise (what the predictive codings exploit)."""
    t = np.arange(n) * 1e-3
    k = np.arange(1, 16)
    q = np.sin(np.outer(t, 0.3 * k)) + 0.01 * k
    v = np.cos(np.outer(t, 0.3 * k[:14])) * 0.3 * k[:14]
    tau = 20.0 * np.sin(np.outer(t, 0.5 * k[:14]) + 1.0)
    u_cmd = 70.0 * np.sin(np.outer(t, 0.2 * k))
    u = np.clip(u_cmd, -60.0, 60.0)
    return SimulationResult(
        t=t, q=q, v=v, tau_cmd=tau, tau_applied=tau.copy(), u_cmd=u_cmd, u=u,
        saturated=u != u_cmd, diagnostics={"t": t.copy(), "x_tilde_1": q[:, :3] - 0.5},
        metadata={"model": "eelume", "dt": 1e-3},
    )  # fmt: skip


def open_plain(path):
    """The root group, as a user opens it with zarr alone (read-only ZIP store)."""
    return zarr.open_group(ZipStore(path, mode="r"), mode="r")


@pytest.mark.parametrize(
    ("precision", "encoding"), [("compact", None), ("full", None), ("compact", "plain")]
)
def test_zarr_round_trip_is_exact_at_the_stored_precision(tmp_path, precision, encoding) -> None:
    """Every array (float64/float32, bool, int, 3-D, empty, inf/NaN/-0.0/subnormals) loads
    back bit for bit at its stored dtype; metadata and the saturation count too."""
    result = made_up(seed=4)
    # whole chunks equal to zarr's fill value 0.0 as numbers (-0.0) or not written (+0.0)
    result.diagnostics["zeros"] = np.zeros((len(result), 2))
    result.diagnostics["zeros"][:, 1] = -0.0
    path = result.save(tmp_path / "run.zarr.zip", precision=precision, encoding=encoding)
    assert zipfile.is_zipfile(path) and "zarr.json" in zipfile.ZipFile(path).namelist()
    back = SimulationResult.load(path)
    assert_stored_exactly(back, result, precision)
    assert back.metadata == result.metadata
    assert back.saturated_fraction == result.saturated_fraction


@pytest.mark.parametrize("n", [0, 1, 2, 3])
def test_short_zarr_results_round_trip(tmp_path, n: int) -> None:
    result = made_up(n=n, seed=n)
    assert_stored_exactly(
        SimulationResult.load(result.save(tmp_path / "r.zarr.zip")), result, "compact"
    )


def test_zarr_alone_reads_labelled_arrays(tmp_path) -> None:
    """Without this package: t, q, v are the simulated float64 bit for bit, every array has
    units and a description, dimension names with ``t`` first, pcodec as its coding, the
    stored narrower dtype named, and the metadata as JSON text."""
    result = made_up(n=3000, seed=5)
    path = result.save(tmp_path / "run.zarr.zip")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zarr: "numcodecs codecs are not in the v3 spec"
        root = open_plain(path)
        for name in ("t", "q", "v"):
            assert root[name].dtype == np.float64
            assert np.array_equal(bits(root[name][...]), bits(getattr(result, name)))
        assert root["u"].dtype == np.float32 and root["u"].attrs["logged_dtype"] == "float64"
        assert root["t"].attrs["units"] == "s"
        assert root["u"].attrs["units"] == "N | N m"
        assert "LOCAL" in root["v"].attrs["long_name"]
        assert root["diag/x_tilde_1"].attrs["long_name"] == "task error x~_1 of task 1 (10)"
        assert root["q"].metadata.dimension_names == ("t", "q_column")
        assert root["diag/block"].metadata.dimension_names == (
            "t", "diag_block_axis1", "diag_block_axis2"
        )  # fmt: skip
        assert root["q"].chunks == (3000, 1)
        assert [type(c).__name__ for c in root["q"].metadata.codecs] == ["PCodec"]
        assert root.attrs["format"] == "eelume-result/4"
        assert json.loads(root.attrs["metadata"]) == result.metadata
        assert root["diag/empty"].shape == (3000, 0)


def test_xarray_opens_the_file_as_labelled_datasets(tmp_path) -> None:
    """xarray: the root as a Dataset with ``t`` the coordinate, units in attrs; the groups
    (diag, interval) as a DataTree, also when the controller's time stamps ``diag/t`` differ
    from ``t`` by rounding (a decimated log's are sums of steps)."""
    xr = pytest.importorskip("xarray")
    result = smooth(n=500)
    result.diagnostics["t"] = np.cumsum(np.full(500, 1e-3)) - 1e-3
    assert not np.array_equal(result.diagnostics["t"], result.t)
    path = result.save(tmp_path / "run.zarr.zip")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = xr.open_zarr(ZipStore(path, mode="r"))
        assert list(ds.coords) == ["t"] and ds["q"].dims == ("t", "q_column")
        assert ds["q"].attrs["units"] == "m | 1 | rad"
        assert np.array_equal(bits(ds["q"].values), bits(smooth(n=500).q))
        tree = xr.open_datatree(ZipStore(path, mode="r"), engine="zarr")
        assert tree["diag"]["x_tilde_1"].attrs["long_name"].startswith("task error")
        assert tree["diag"]["x_tilde_1"].dims == ("t", "diag_x_tilde_1_column")
        assert tree["diag"]["t"].dims == ("diag_t",)
        assert np.array_equal(bits(tree["diag"]["t"].values), bits(result.diagnostics["t"]))
        assert np.array_equal(bits(tree["t"].values), bits(result.t))


def test_zarr_is_as_compact_as_the_predictive_npz(tmp_path) -> None:
    """On a smooth log the Zarr file is within 1.5x of the predictive NPZ and at least 3x
    smaller than HDF5 (shuffle + gzip); measured on the default study in the module doc."""
    result = smooth()
    size = {s: result.save(tmp_path / f"r{s}").stat().st_size for s in (ZARR_SUFFIX, ".npz", ".h5")}
    assert size[ZARR_SUFFIX] <= 1.5 * size[".npz"]
    assert 3 * size[ZARR_SUFFIX] <= size[".h5"]


def test_old_files_load_and_equal_the_zarr_file(tmp_path) -> None:
    """HDF5 of format 3 and NPZ of format 2 and 1 (earlier runs) load to the same arrays."""
    result = made_up(n=500, seed=7)
    new = SimulationResult.load(result.save(tmp_path / "new.zarr.zip")).arrays()
    for old in (result.save(tmp_path / "old3.h5"), result.save(tmp_path / "old2.npz")):
        for name, a in SimulationResult.load(old).arrays().items():
            assert np.array_equal(bits(a), bits(new[name])), (old.name, name)
    arrays = dict(result.arrays())
    arrays["metadata"] = np.array(json.dumps({"format": "eelume-result/1", **result.metadata}))
    with (tmp_path / "old1.npz").open("wb") as fh:
        np.savez_compressed(fh, **arrays)
    assert_stored_exactly(SimulationResult.load(tmp_path / "old1.npz"), result, "full")


def test_convert_writes_zarr_by_default_and_back(tmp_path, monkeypatch) -> None:
    """``eelume convert R.npz`` writes ``R.zarr.zip`` here (zarr reads it alone, t, q, v bit for
    bit), ``eelume convert R.zarr.zip`` writes ``R.npz``; never over its input."""
    from eelume.cli import main

    result = made_up(seed=5)
    source = result.save(tmp_path / "in" / "run.npz")
    monkeypatch.chdir(tmp_path)
    assert main(["convert", str(source)]) == 0
    target = tmp_path / "run.zarr.zip"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        root = open_plain(target)
        for name in ("t", "q", "v"):
            assert np.array_equal(bits(root[name][...]), bits(getattr(result, name))), name
    (tmp_path / "back").mkdir()
    monkeypatch.chdir(tmp_path / "back")
    assert main(["convert", str(target)]) == 0
    first = SimulationResult.load(source).arrays()
    for name, a in SimulationResult.load(tmp_path / "back" / "run.npz").arrays().items():
        assert np.array_equal(bits(a), bits(first[name])), name
    assert main(["convert", str(target), str(target), "--force"]) != 0  # never over its input


def test_suffix_helpers() -> None:
    assert result_suffix("a/B.ZARR.zip") == ".zarr.zip" and result_stem("a/b.zarr.zip") == "b"
    assert result_suffix("x.npz") == ".npz" and result_stem("x.y.h5") == "x.y"


def _rewrite(src, dst, change) -> None:
    """``dst``: the ZIP ``src`` with ``change(name, body)`` applied to every member."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            body = change(name, zin.read(name))
            if body is not None:
                zout.writestr(name, body)


def test_bad_zarr_files_and_options_are_clear_errors(tmp_path) -> None:
    result = made_up(n=50)
    with pytest.raises(ParameterError, match=r"suffix must be one of .zarr.zip, .h5"):
        result.save(tmp_path / "x.zip")
    with pytest.raises(ParameterError, match="encoding of a .zarr.zip file"):
        result.save(tmp_path / "x.zarr.zip", encoding="predictive")
    good = result.save(tmp_path / "good.zarr.zip")
    truncated = tmp_path / "truncated.zarr.zip"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ResultFileError, match="truncated.zarr.zip"):
        SimulationResult.load(truncated)

    def root_json(change):
        def apply(name, body):
            if name != "zarr.json":
                return body
            doc = json.loads(body)
            change(doc)
            doc.pop("consolidated_metadata", None)
            return json.dumps(doc).encode()

        return apply

    other = tmp_path / "other.zarr.zip"
    _rewrite(good, other, root_json(lambda d: d["attributes"].update(format="something/9")))
    with pytest.raises(ResultFileError, match="format must be 'eelume-result/4'"):
        SimulationResult.load(other)
    lacking = tmp_path / "lacking.zarr.zip"
    _rewrite(good, lacking, lambda n, b: None if n.startswith("q/") else b)
    with pytest.raises(ResultFileError, match="lacks the array"):
        SimulationResult.load(lacking)

    def claim(shape):
        def apply(name, body):
            if name != "t/zarr.json":
                return body
            doc = json.loads(body)
            doc["shape"] = shape
            return json.dumps(doc).encode()

        return apply

    huge = tmp_path / "huge.zarr.zip"
    _rewrite(good, huge, claim([10**12]))
    with pytest.raises(ResultFileError, match="claim"):
        SimulationResult.load(huge)
    garbage = tmp_path / "garbage.zarr.zip"
    _rewrite(good, garbage, lambda n, b: b"\x00" * 17 if n == "q/c/0/0" else b)
    with pytest.raises(ResultFileError, match="garbage.zarr.zip"):
        SimulationResult.load(garbage)


def test_actuator_columns_are_named(tmp_path) -> None:
    """``u``, ``u_cmd``, ``saturated`` carry the metadata's actuator names as ``columns`` (Zarr
    and HDF5); an array of another width, or metadata without names, gets none."""
    import h5py

    result = smooth(n=100)
    names = [f"thruster_{k}" for k in range(1, 8)] + [f"joint_{k}" for k in range(1, 9)]
    result.metadata["actuator_names"] = names
    zpath, hpath = result.save(tmp_path / "r.zarr.zip"), result.save(tmp_path / "r.h5")
    with warnings.catch_warnings(), h5py.File(hpath, "r") as f:
        warnings.simplefilter("ignore")
        root = open_plain(zpath)
        for name in ("u", "u_cmd", "saturated"):
            assert root[name].attrs["columns"] == names, name
            assert [
                c.decode() if isinstance(c, bytes) else c for c in f[name].attrs["columns"]
            ] == names
        assert "columns" not in root["tau_cmd"].attrs and "columns" not in f["q"].attrs
    result.metadata["actuator_names"] = names[:3]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert "columns" not in open_plain(result.save(tmp_path / "s.zarr.zip"))["u"].attrs


def test_the_page_size_follows_the_signal() -> None:
    """A steady signal (ramps, as a time axis) gets the longest pages, whose overhead is the
    smallest; one whose character changes every 4096 rows (the ramps, then white noise,
    alternately) the shortest, each page coded for its own statistics."""
    from eelume.sim._zarr import PAGE_ROWS, _page_rows

    n = 65536
    t = np.arange(n) * 1e-3
    steady = np.outer(t, [1.0, 2.0, 3.0])
    assert _page_rows(steady) == PAGE_ROWS[-1]
    rng = np.random.default_rng(1)
    noisy = ((np.arange(n) // 4096) % 2 == 1)[:, None] * rng.normal(size=(n, 3))
    assert _page_rows(steady + noisy) == PAGE_ROWS[0]
    assert _page_rows(steady[:100]) == PAGE_ROWS[-1]  # too short to choose


@pytest.mark.slow
def test_a_study_result_converted_opens_with_zarr_alone(tmp_path, monkeypatch) -> None:
    """What a user does with a study's output: ``eelume paper`` (short) writes ``impedance.npz``,
    ``eelume convert`` makes ``impedance.zarr.zip``; zarr alone gives t, q, v bit for bit as the
    package loads them, units and a description for every array the controller logged, the
    actuator names on u, and xarray the labelled Dataset."""
    xr = pytest.importorskip("xarray")
    from eelume.cli import main

    out = tmp_path / "paper"
    args = ["paper", "--duration", "0.05", "--processes", "1", "--laws", "impedance"]
    assert main([*args, "--sampled-only", "--out", str(out)]) == 0
    study = SimulationResult.load(out / "impedance.npz")
    monkeypatch.chdir(tmp_path)
    assert main(["convert", str(out / "impedance.npz")]) == 0
    path = tmp_path / "impedance.zarr.zip"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        root = open_plain(path)
        for name in ("t", "q", "v"):
            assert root[name].dtype == np.float64
            assert np.array_equal(bits(root[name][...]), bits(getattr(study, name))), name
        names = [n for n, a in root.members(max_depth=None) if isinstance(a, zarr.Array)]
        assert set(names) == set(study.arrays()) and len(study.diagnostics) > 10
        for name in names:
            assert root[name].attrs["units"] and root[name].attrs["long_name"], name
        assert root["u"].attrs["columns"] == study.metadata["actuator_names"]
        ds = xr.open_zarr(ZipStore(path, mode="r"))
        assert ds["u"].dims == ("t", "u_column") and ds["u"].attrs["units"] == "N | N m"


def test_without_the_zarr_extra_saving_and_loading_name_it(tmp_path, monkeypatch) -> None:
    """pcodec (or zarr) absent: a MissingExtraError names the extra; NPZ still works."""
    import sys

    from eelume.errors import MissingExtraError

    result = made_up(n=50)
    good = result.save(tmp_path / "good.zarr.zip")
    with monkeypatch.context() as patch:
        patch.setitem(sys.modules, "pcodec", None)
        with pytest.raises(MissingExtraError, match=r"pip install 'eelume-tpic\[zarr\]'"):
            result.save(tmp_path / "x.zarr.zip")
        with pytest.raises(MissingExtraError, match="'pcodec'"):
            SimulationResult.load(good)
        assert not (tmp_path / "x.zarr.zip").exists()
        assert_stored_exactly(
            SimulationResult.load(result.save(tmp_path / "x.npz")), result, "compact"
        )
