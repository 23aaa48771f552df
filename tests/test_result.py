"""Result files: compact (compressed, float32 where it suffices, a lossless predictive coding),
loaded back exactly to the stored precision, the precision recorded in the file, old files
still readable, and written atomically."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

import eelume.sim.result as result_module
from eelume.errors import ParameterError, ResultFileError
from eelume.sim.result import PRECISION, SimulationResult, decode_array, encode_array

FIELDS = ("t", "q", "v", "tau_cmd", "tau_applied", "u_cmd", "u", "saturated")


def made_up(n: int = 2001, seed: int = 0) -> SimulationResult:
    """A result of ``n`` samples at 1 ms with every kind of signal a study logs: smooth state,
    chattering commands (period 2), saturation (u != u_cmd in places), duplicated diagnostics,
    random noise, special values, and diagnostics of other shapes and dtypes."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    alt = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    q = np.column_stack([np.sin(t * (k + 1)) + 0.01 * k for k in range(15)])
    v = np.cumsum(rng.normal(0.0, 1e-3, (n, 14)), axis=0)
    tau_cmd = 30.0 * alt[:, None] * (1 + 0.1 * np.sin(t))[:, None] + rng.normal(0, 1, (n, 14))
    u_cmd = 70.0 * np.sin(3 * t)[:, None] * np.linspace(0.5, 1.0, 15)
    u = np.clip(u_cmd, -60.0, 60.0)
    special = rng.normal(size=(n, 4))
    odd = [0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, -1e308, 1e-40]
    special[:8, 0] = odd[:n]
    return SimulationResult(
        t=t,
        q=q,
        v=v,
        tau_cmd=tau_cmd,
        tau_applied=tau_cmd + 1e-12 * rng.normal(size=(n, 14)),
        u_cmd=u_cmd,
        u=u,
        saturated=u != u_cmd,
        diagnostics={
            "t": t.copy(),
            "tau": tau_cmd.copy(),
            "x_tilde_1": rng.normal(size=(n, 3)),
            "V": rng.normal(size=(n, 3)),
            "special": special,
            "block": rng.normal(size=(n, 2, 2)),
            "count": np.arange(n, dtype=np.int64),
            "flag": alt > 0,
            "single": rng.normal(size=(n, 2)).astype(np.float32),
            "empty": np.zeros((n, 0)),
        },
        metadata={"model": "eelume", "dt": 1e-3, "nested": {"a": [1, 2]}},
    )


def bits(a: np.ndarray) -> np.ndarray:
    """The bytes of a float array (bitwise comparison: NaN payloads, -0.0)."""
    return np.ascontiguousarray(a).view(np.uint8)


def assert_stored_exactly(back: SimulationResult, original: SimulationResult, precision: str):
    """Every array of ``back`` equals ``original`` cast to its stored dtype, bit for bit."""
    got, logged = back.arrays(), original.arrays()
    assert set(got) == set(logged)
    for name, a in logged.items():
        with np.errstate(over="ignore"):  # -1e308 -> -inf in float32
            stored = a.astype(SimulationResult.stored_dtype(name, a, precision))
        assert got[name].dtype == stored.dtype, name
        assert got[name].shape == a.shape, name
        if stored.dtype.kind == "f":
            assert np.array_equal(bits(got[name]), bits(stored)), name
        else:
            assert np.array_equal(got[name], stored), name


def stored_metadata(path) -> dict:
    with np.load(path) as npz:
        return json.loads(str(npz["metadata"]))


# ----------------------------------------------------------------------------- round trips
def test_save_load_equals_the_original_to_the_stored_precision(tmp_path) -> None:
    """Default precision: t, q, v (and diag/t) bitwise float64; the actuator signals and the
    diagnostics equal x.astype(float32) bitwise; bool/int/float32 arrays unchanged."""
    result = made_up()
    back = SimulationResult.load(result.save(tmp_path / "run.npz"))
    assert_stored_exactly(back, result, "compact")
    for name in ("t", "q", "v"):
        assert getattr(back, name).dtype == np.float64
        assert np.array_equal(getattr(back, name), getattr(result, name))
    for name in ("tau_cmd", "tau_applied", "u_cmd", "u"):
        assert getattr(back, name).dtype == np.float32
        assert np.array_equal(getattr(back, name), getattr(result, name).astype(np.float32))
    assert back.diagnostics["x_tilde_1"].dtype == np.float32
    assert back.diagnostics["t"].dtype == np.float64
    assert back.diagnostics["count"].dtype == np.int64
    assert back.saturated.dtype == bool and back.saturated.any()
    assert back.metadata == result.metadata
    assert back.saturated_fraction == result.saturated_fraction


@pytest.mark.parametrize("encoding", ["predictive", "plain"])
def test_full_precision_is_bitwise(tmp_path, encoding: str) -> None:
    result = made_up(seed=1)
    back = SimulationResult.load(
        result.save(tmp_path / "run.npz", precision="full", encoding=encoding)
    )
    assert_stored_exactly(back, result, "full")
    for name, a in result.arrays().items():
        assert back.arrays()[name].dtype == a.dtype


@pytest.mark.parametrize("precision", ["compact", "full"])
def test_saving_leaves_the_result_untouched(tmp_path, precision: str) -> None:
    """The codec works in place on the arrays it owns (eelume.sim.result._to_keys): never on
    the result's own arrays (with ``precision="full"`` they reach the coder uncast), and
    the arrays loaded back are C-contiguous, writable and independent of each other (u is
    decoded against u_cmd)."""
    result = made_up(seed=2)
    # a 1-D column (its (1, N) transpose is contiguous: the one case a view could be coded)
    result.diagnostics["lyapunov"] = np.random.default_rng(3).normal(size=len(result))
    before = {name: a.copy() for name, a in result.arrays().items()}
    back = SimulationResult.load(result.save(tmp_path / "run.npz", precision=precision))
    for name, a in result.arrays().items():
        assert np.array_equal(bits(a), bits(before[name])), name
    for name, a in back.arrays().items():
        assert a.flags.c_contiguous and a.flags.writeable, name
    u_cmd = back.u_cmd.copy()
    back.u[:] = 0.0
    assert np.array_equal(back.u_cmd, u_cmd)


def test_plain_encoding_is_readable_by_numpy_alone(tmp_path) -> None:
    result = made_up(n=50)
    path = result.save(tmp_path / "run.npz", encoding="plain")
    with np.load(path) as npz:
        assert np.array_equal(npz["q"], result.q)
        assert np.array_equal(npz["u"], result.u.astype(np.float32))
        assert np.array_equal(npz["diag/x_tilde_1"], result.diagnostics["x_tilde_1"].astype("f4"))


def test_the_stored_precision_is_in_the_file(tmp_path) -> None:
    result = made_up(n=100)
    path = result.save(tmp_path / "run.npz")
    meta = stored_metadata(path)
    assert meta["format"] == "eelume-result/2"
    storage = {entry["name"]: entry for entry in meta["storage"]}
    assert set(storage) == set(result.arrays())
    for name, dtype in PRECISION.items():
        if name in storage:
            assert storage[name]["dtype"] == dtype, name
    assert storage["diag/x_tilde_1"]["dtype"] == "float32"
    assert storage["saturated"] == {
        "name": "saturated",
        "dtype": "bool",
        "shape": [100, 15],
        "encoding": "plain",
    }
    assert storage["q"]["encoding"] == "predictive" and len(storage["q"]["predictors"]) == 15
    # identical arrays are coded against the earlier one (nothing is stored twice)
    assert set(storage["diag/tau"]["predictors"]) == {"ref:tau_cmd"}
    assert set(storage["diag/t"]["predictors"]) == {"ref:t"}
    assert "storage" not in SimulationResult.load(path).metadata


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_short_results_round_trip(tmp_path, n: int) -> None:
    result = made_up(n=n)
    assert_stored_exactly(SimulationResult.load(result.save(tmp_path / "r.npz")), result, "compact")


# ----------------------------------------------------------------------------- the codec
@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize(
    "predictor", ["raw", "d1", "d11", "d111", "d1111", "d11111", "d2", "d2222"]
)
def test_every_predictor_inverts_exactly_on_any_bits(monkeypatch, dtype, predictor) -> None:
    """Arbitrary bit patterns (NaN payloads, infinities, denormals, -0.0): the coding with
    each predictor forced is inverted bit for bit (integer arithmetic wraps around)."""
    width = np.dtype(dtype).itemsize
    rng = np.random.default_rng(7)
    raw = rng.integers(0, 256, size=(513 * 3 * width), dtype=np.uint8)
    values = raw.view(dtype).reshape(513, 3)
    monkeypatch.setattr(result_module, "_PREDICTORS", (result_module._lags(predictor),))
    planes, predictors = encode_array(values)
    assert predictors == [predictor] * 3
    assert planes.dtype == np.uint8 and planes.shape == (3, width, 513)
    back = decode_array(planes, dtype, values.shape, predictors)
    assert np.array_equal(bits(back), bits(values))


def test_the_chosen_predictor_fits_the_signal() -> None:
    n = 4000
    k = np.arange(n)
    smooth = np.sin(k * 1e-3)
    alternating = np.where(k % 2 == 0, 1.0, -1.0) * (1 + 0.2 * np.sin(k * 1e-3))
    values = np.column_stack([smooth, alternating, np.full(n, 3.25)])
    planes, predictors = encode_array(values)
    assert predictors[0].startswith("d1") and len(predictors[0]) >= 4  # high-order difference
    assert predictors[1].startswith("d2")  # lag 2 removes the alternation
    assert np.array_equal(decode_array(planes, "float64", values.shape, predictors), values)


def test_predictors_chosen_on_sampled_blocks_code_every_row() -> None:
    """A long array (rows > CHOICE_ROWS): the predictors are chosen on spread blocks of rows
    (_sample_rows), the choice fits the signal as on a short array, the reference column is
    found, and every row decodes exactly (a jump and NaNs outside the sampled blocks too)."""
    n = 4 * result_module.CHOICE_ROWS + 37
    blocks = result_module._sample_rows(n)
    assert len(blocks) > 1 and sum(b.stop - b.start for b in blocks) <= result_module.CHOICE_ROWS
    assert blocks[0].start == 0 and blocks[-1].stop == n
    k = np.arange(n)
    smooth = np.sin(k * 1e-3)
    alternating = np.where(k % 2 == 0, 1.0, -1.0) * (1 + 0.2 * np.sin(k * 1e-3))
    ref = np.cos(k * 2e-3)
    same = ref.copy()
    outside = blocks[0].stop + 5  # a row no sampled block holds
    assert not any(b.start <= outside < b.stop for b in blocks)
    smooth[outside : outside + 3] = [np.nan, 1e30, -0.0]
    values = np.column_stack([smooth, alternating, same])
    planes, predictors = encode_array(values, {"u_cmd": np.column_stack([ref, ref, ref])})
    assert predictors[0].startswith("d1") and len(predictors[0]) >= 4
    assert predictors[1].startswith("d2")
    assert predictors[2] == "ref:u_cmd"
    back = decode_array(
        planes, "float64", values.shape, predictors, {"u_cmd": np.column_stack([ref, ref, ref])}
    )
    assert np.array_equal(bits(back), bits(values))


def test_decode_rejects_pieces_that_do_not_fit() -> None:
    planes, predictors = encode_array(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="does not fit"):
        decode_array(planes, "float64", (10, 3), predictors)
    with pytest.raises(ValueError, match="unknown float dtype"):
        decode_array(planes, "float16", (10, 2), predictors)
    with pytest.raises(ValueError, match="unknown predictor"):
        decode_array(planes, "float64", (10, 2), ["d3", "raw"])
    with pytest.raises(ValueError, match="refers to a missing"):
        decode_array(planes, "float64", (10, 2), ["ref:u", "raw"])


# ----------------------------------------------------------------------------- size
def test_files_are_compact(tmp_path) -> None:
    """A smooth 60 001-sample result: much smaller than the raw float64 arrays, and than the
    format-1 writer (np.savez_compressed of float64)."""
    n = 60_001
    t = np.arange(n) * 1e-3
    smooth = np.column_stack([np.sin(0.3 * t + k) for k in range(15)])
    result = SimulationResult(
        t=t,
        q=smooth,
        v=smooth[:, :14],
        tau_cmd=5 * smooth[:, 1:],
        tau_applied=5 * smooth[:, 1:],
        u_cmd=20 * smooth,
        u=20 * smooth,
        saturated=np.zeros((n, 15), dtype=bool),
    )
    raw = sum(a.nbytes for a in result.arrays().values())
    size = result.save(tmp_path / "new.npz").stat().st_size
    with (tmp_path / "old.npz").open("wb") as fh:
        np.savez_compressed(fh, **result.arrays())
    old = (tmp_path / "old.npz").stat().st_size
    assert size < raw / 8 and size < old / 4, (size, raw, old)


# ----------------------------------------------------------------------------- old files
@pytest.mark.parametrize("writer", [np.savez, np.savez_compressed])
def test_files_of_the_format_1_writer_still_load(tmp_path, writer) -> None:
    """Exactly what the earlier code wrote: float64 arrays under their names, metadata JSON
    with format "eelume-result/1" (uncompressed or compressed)."""
    result = made_up(n=300)
    arrays = {name: getattr(result, name) for name in FIELDS}
    arrays.update({f"diag/{k}": v for k, v in result.diagnostics.items()})
    meta = {"format": "eelume-result/1", **result.metadata}
    arrays["metadata"] = np.array(json.dumps(meta))
    path = tmp_path / "old.npz"
    with path.open("wb") as fh:
        writer(fh, **arrays)
    back = SimulationResult.load(path)
    assert_stored_exactly(back, result, "full")
    assert back.metadata == result.metadata


def test_unknown_or_broken_files_are_clear_errors(tmp_path) -> None:
    good = made_up(n=20).save(tmp_path / "good.npz")

    def rewrite(name: str, change) -> None:
        with zipfile.ZipFile(good) as src, zipfile.ZipFile(tmp_path / name, "w") as dst:
            for item in src.namelist():
                data = src.read(item)
                dst.writestr(item, change(item, data))

    meta = stored_metadata(good)

    def with_meta(new: dict):
        def change(item: str, data: bytes) -> bytes:
            if item != "metadata.npy":
                return data
            import io

            buf = io.BytesIO()
            np.save(buf, np.array(json.dumps(new)))
            return buf.getvalue()

        return change

    rewrite("future.npz", with_meta({**meta, "format": "eelume-result/9"}))
    with pytest.raises(ResultFileError, match=r"future.npz: metadata format must be"):
        SimulationResult.load(tmp_path / "future.npz")
    rewrite("nostorage.npz", with_meta({k: v for k, v in meta.items() if k != "storage"}))
    with pytest.raises(ResultFileError, match="lacks the 'storage' list"):
        SimulationResult.load(tmp_path / "nostorage.npz")
    bad = [
        dict(e, predictors=["d9"] * len(e["predictors"])) if e["name"] == "q" else e
        for e in meta["storage"]
    ]
    rewrite("badpred.npz", with_meta({**meta, "storage": bad}))
    with pytest.raises(ResultFileError, match="array 'q' cannot be decoded"):
        SimulationResult.load(tmp_path / "badpred.npz")
    rewrite("noq.npz", lambda item, data: data if item != "q.npy" else b"")
    with pytest.raises(ResultFileError, match="noq.npz"):
        SimulationResult.load(tmp_path / "noq.npz")


def test_reserved_metadata_keys_and_bad_options(tmp_path) -> None:
    result = made_up(n=10)
    with pytest.raises(ParameterError, match="reserved"):
        SimulationResult(**{**result.__dict__, "metadata": {"storage": 1}}).save(tmp_path / "x")
    with pytest.raises(ParameterError, match="precision"):
        result.save(tmp_path / "x.npz", precision="half")
    with pytest.raises(ParameterError, match="encoding"):
        result.save(tmp_path / "x.npz", encoding="zfp")


# ----------------------------------------------------------------------------- atomic writes
def test_writing_is_atomic(tmp_path, monkeypatch) -> None:
    """A writer that fails half-way leaves no file under the final name (and an earlier file
    there untouched), and no temporary file behind."""
    result = made_up(n=200)
    path = tmp_path / "run.npz"
    real = result_module._write_npz

    def crash(fh, members):
        fh.write(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(result_module, "_write_npz", crash)
    with pytest.raises(OSError, match="disk full"):
        result.save(path)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(result_module, "_write_npz", real)
    result.save(path)
    before = path.read_bytes()
    monkeypatch.setattr(result_module, "_write_npz", crash)
    with pytest.raises(OSError, match="disk full"):
        made_up(n=50).save(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["run.npz"]
    assert len(SimulationResult.load(path)) == 200
