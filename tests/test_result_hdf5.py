"""Result files as HDF5 (``save("x.h5")``, ``eelume convert R x.h5``: one labelled dataset per
array, shuffle + gzip) that h5py reads without this package, exactly at the stored precision;
files of the NPZ formats 1 and 2 still load; sweep tables come back as pandas DataFrames."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from test_result import assert_stored_exactly, bits, made_up

from eelume.errors import ParameterError, ResultFileError
from eelume.sim.result import SimulationResult, describe


@pytest.mark.parametrize("precision", ["compact", "full"])
def test_hdf5_round_trip_is_exact_at_the_stored_precision(tmp_path, precision: str) -> None:
    """Every array (float64/float32, bool, int, 3-D, empty, inf/NaN/-0.0/subnormals) loads
    back bit for bit at its stored dtype; metadata and the saturation count too."""
    result = made_up(seed=4)
    path = result.save(tmp_path / "run.h5", precision=precision)
    assert path.read_bytes()[:8] == b"\x89HDF\r\n\x1a\n"
    back = SimulationResult.load(path)
    assert_stored_exactly(back, result, precision)
    assert back.metadata == result.metadata
    assert back.saturated_fraction == result.saturated_fraction


def test_h5py_alone_reads_labelled_arrays(tmp_path) -> None:
    """Without this package: t, q, v are the simulated float64 bit for bit, every dataset has
    units and a description, t is the dimension scale of every array's first axis, the
    metadata is JSON text, and the datasets are compressed with HDF5's built-in filters."""
    result = made_up(n=3000, seed=5)
    path = result.save(tmp_path / "run.h5")
    with h5py.File(path, "r") as f:
        for name in ("t", "q", "v"):
            assert f[name].dtype == np.float64
            assert np.array_equal(bits(f[name][()]), bits(getattr(result, name)))
        assert f["u"].dtype == np.float32 and f["u"].attrs["logged_dtype"] == "float64"
        assert f["t"].attrs["units"] == "s"
        assert f["u"].attrs["units"] == "N | N m"
        assert "LOCAL" in f["v"].attrs["long_name"]
        assert f["diag/x_tilde_1"].attrs["long_name"] == "task error x~_1 of task 1 (10)"
        for name in ("q", "u", "diag/tau", "saturated"):
            assert f[name].dims[0][0] == f["t"]
        assert json.loads(f.attrs["metadata"]) == result.metadata
        assert f["q"].compression == "gzip" and f["q"].shuffle
        assert f["q"].chunks == (3000, 1)
        assert f["diag/empty"].shape == (3000, 0)


def test_hdf5_is_compressed(tmp_path) -> None:
    """Shuffle + gzip: the file is smaller than its arrays' stored bytes; "plain" is not."""
    result = made_up(n=4000, seed=6)
    stored = sum(
        SimulationResult.stored_dtype(k, a).itemsize * a.size for k, a in result.arrays().items()
    )
    packed = result.save(tmp_path / "a.h5").stat().st_size
    plain = result.save(tmp_path / "b.h5", encoding="plain").stat().st_size
    assert packed < 0.8 * stored < plain
    assert_stored_exactly(SimulationResult.load(tmp_path / "b.h5"), result, "compact")


def test_every_logged_name_has_units() -> None:
    """The names a study logs are described (the made-up ``special`` diagnostic is not)."""
    for name in (
        "t",
        "q",
        "v",
        "tau_cmd",
        "u",
        "saturated",
        "diag/t",
        "diag/x_d_2",
        "diag/x_tilde_dot_3",
        "diag/F_1",
        "diag/V",
        "diag/tau_level_3",
        "diag/tau_g",
        "interval/min/v",
        "interval/steps",
    ):
        units, text = describe(name)
        assert units and text, name
    assert describe("interval/max/u")[0] == describe("u")[0]
    assert describe("diag/special") == ("", "")


def test_old_npz_files_still_load(tmp_path) -> None:
    """The NPZ of format 2 (what earlier runs wrote) and of format 1 (the first writer) load,
    and equal the HDF5 file of the same result."""
    result = made_up(n=500, seed=7)
    new = SimulationResult.load(result.save(tmp_path / "new.h5"))
    old2 = SimulationResult.load(result.save(tmp_path / "old2.npz"))
    arrays = dict(result.arrays())
    arrays["metadata"] = np.array(json.dumps({"format": "eelume-result/1", **result.metadata}))
    with (tmp_path / "old1.npz").open("wb") as fh:
        np.savez_compressed(fh, **arrays)
    old1 = SimulationResult.load(tmp_path / "old1.npz")
    assert_stored_exactly(old1, result, "full")
    for name, a in new.arrays().items():
        assert np.array_equal(bits(a), bits(old2.arrays()[name])), name


def test_the_studies_write_the_compact_npz_and_convert_makes_hdf5(tmp_path) -> None:
    """The studies keep the compact NPZ (5x smaller than HDF5, module doc); ``eelume convert
    R OUT.h5`` turns a result into HDF5 that h5py reads alone, t, q, v bit for bit, and back; it
    refuses to write over its input or an existing file without --force."""
    import h5py

    from eelume.cli import main
    from eelume.study.paper import diverged_path, study_jobs
    from eelume.study.scenario import load_scenario

    jobs = study_jobs(load_scenario(), continuous_study=False)
    assert [job.file for job in jobs] == [f"{law}.npz" for law in load_scenario().controller.laws]
    assert diverged_path(Path("out/paper"), "sliding").suffix == ".npz"

    result = made_up(seed=5)
    source = result.save(tmp_path / "run.npz")
    target = tmp_path / "run.h5"
    assert main(["convert", str(source), str(target)]) == 0
    with h5py.File(target, "r") as f:
        for name in ("t", "q", "v"):
            assert np.array_equal(f[name][:], getattr(result, name)), name
        assert f["q"].attrs["units"]
    back = tmp_path / "back.npz"
    assert main(["convert", str(target), str(back)]) == 0
    first = SimulationResult.load(source).arrays()
    for name, a in SimulationResult.load(back).arrays().items():
        assert np.array_equal(bits(a), bits(first[name])), name  # NaN, -0.0: bit for bit
    assert main(["convert", str(source), str(source)]) != 0  # never over its input
    assert main(["convert", str(source), str(target)]) != 0  # exists, no --force
    assert main(["convert", str(source), str(target), "--force"]) == 0


def test_bad_hdf5_files_and_options_are_clear_errors(tmp_path) -> None:
    result = made_up(n=20)
    with pytest.raises(ParameterError, match=r"suffix must be one of .zarr.zip, .h5, .hdf5, .npz"):
        result.save(tmp_path / "x.mat")
    with pytest.raises(ParameterError, match="encoding of a .h5 file"):
        result.save(tmp_path / "x.h5", encoding="predictive")
    good = result.save(tmp_path / "good.h5")
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(good.read_bytes()[:1000])
    with pytest.raises(ResultFileError, match="truncated.h5"):
        SimulationResult.load(truncated)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["format"] = "something/9"
    with pytest.raises(ResultFileError, match="format must be 'eelume-result/3'"):
        SimulationResult.load(other)
    strings = tmp_path / "strings.h5"
    with h5py.File(good, "r") as src, h5py.File(strings, "w") as f:
        for k, v in src.attrs.items():
            f.attrs[k] = v
        f["t"] = np.array([b"a", b"b"])
    with pytest.raises(ResultFileError, match="dataset 't' is of type"):
        SimulationResult.load(strings)
    lacking = tmp_path / "lacking.h5"
    with h5py.File(good, "r") as src, h5py.File(lacking, "w") as f:
        for k, v in src.attrs.items():
            f.attrs[k] = v
        src.copy("t", f)
    with pytest.raises(ResultFileError, match="lacks the array"):
        SimulationResult.load(lacking)
    huge = tmp_path / "huge.h5"
    with h5py.File(good, "r") as src, h5py.File(huge, "w") as f:
        for k, v in src.attrs.items():
            f.attrs[k] = v
        f.create_dataset("t", shape=(10**9,), dtype="f8", chunks=(65536,), compression="gzip")
    with pytest.raises(ResultFileError, match="claims shape"):
        SimulationResult.load(huge)


def test_sweep_results_as_pandas(tmp_path) -> None:
    """read_results(..., as_="pandas"): the same rows and columns as the Arrow table."""
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    pytest.importorskip("pandas")
    from eelume.study.sweep import PARTS, read_results

    parts = tmp_path / PARTS
    parts.mkdir()
    for sample, law, value in ((1, "sliding", 0.5), (0, "sliding", 0.25), (0, "impedance", 1.0)):
        table = pa.table({"sample": [sample], "law": [law], "max_error_m": [value]})
        pq.write_table(table, parts / f"{sample:06d}-{law}.parquet")
    arrow = read_results(tmp_path)
    frame = read_results(tmp_path, as_="pandas")
    assert list(frame.columns) == arrow.column_names
    assert frame.to_dict("records") == arrow.to_pylist()
    assert frame["law"].tolist() == ["impedance", "sliding", "sliding"]
    with pytest.raises(ParameterError, match="as_ must be 'arrow' or 'pandas'"):
        read_results(tmp_path, as_="polars")
