"""Simulation results: the logged time series, saved to and loaded from the compact NPZ files
the studies write, Zarr files that zarr and xarray open as labelled arrays (as compact, within
1.3-1.6x), or HDF5 files that any HDF5 library opens (h5py, HDFView, ``h5dump``; 5x larger).

Arrays have one row per logged time t_k (k = 0..N): ``t`` (N+1,) [s], ``q`` (N+1, nq),
``v`` (N+1, nv), ``tau_cmd`` / ``tau_applied`` (N+1, nv) [N, N m], ``u_cmd`` (N+1, n_u) the
allocated actuator commands before saturation and ``u`` after it [N | N m], ``saturated``
(N+1, n_u) bool, and any controller diagnostics under ``diag/NAME``. ``metadata`` is a
JSON-serialisable dict (model, dt, options, wall time).

A decimated log (``Simulator(log_period=m dt)``, ``metadata["log_every"]`` = m > 1) has a row
every m steps, and ``intervals`` (stored as ``interval/KEY``) keeps, per row, the min and max of
v and of the actuator signals over the row's m steps and the steps with a saturated actuator
(:mod:`eelume.sim.logs`): :meth:`SimulationResult.low` / :meth:`~SimulationResult.high` give
the band a signal covered between the rows, :attr:`~SimulationResult.saturated_fraction` stays
exact. Interval extremes are stored as float32 (as the actuator signals).

Stored precision (:meth:`SimulationResult.save`, recorded per array in the file's metadata
under ``"storage"``; :meth:`SimulationResult.load` returns exactly the stored values, in the
stored dtype):

=====================================  =========  ==========================================
array                                  stored as  why
=====================================  =========  ==========================================
``t`` [s], ``q``, ``v``, ``diag/t``    float64    the state and the time axis: a replay or a
                                                  restart from a logged state is exact
``tau_cmd``, ``tau_applied``,          float32    relative resolution 6e-8: far below any
``u_cmd``, ``u`` [N | N m]                        actuator's precision and below what the
                                                  study's metrics resolve (rel. 1e-6)
other float64 ``diag/NAME``            float32    the same
``saturated``, non-float diagnostics   as logged  (bool, integers: exact)
=====================================  =========  ==========================================

``save(path, precision="full")`` keeps every float array at its logged dtype (float64). A
float32 array holds ``x.astype(np.float32)``: round to nearest, a magnitude beyond 3.4e38
becomes +-inf. Computed from a reloaded 60 s study, every metric of ``metrics.json`` stays
within 1e-7 relative of the one computed from the float64 arrays (counts identical).

Zarr (format ``eelume-result/4``, suffix ``.zarr.zip``, :data:`ZARR_SUFFIX`; what ``eelume
convert RESULT.npz`` writes by default, ``save("x.zarr.zip")`` directly; module
:mod:`eelume.sim._zarr`): one ZIP, its members stored, holding a Zarr v3 group with one array
per array under its name (``diag`` and ``interval`` groups as in HDF5 below), at the stored
precision above, one column per chunk of up to ``_zarr.CHUNK_ROWS`` rows, every number coded by
pcodec (``numcodecs.pcodec``: order-preserving integer keys of the floats, consecutive
differences of an order it picks per page, entropy coding; lossless, the page size chosen per
array), booleans by zstd. Each array carries ``units``, ``long_name``, ``logged_dtype`` (as in
HDF5), ``columns`` (the actuator names, for ``u``, ``u_cmd``, ``saturated``) and the
dimension names ``t``, ``NAME_column`` (``NAME_axisK`` beyond), so xarray takes ``t`` as the
coordinate of every array (``diag/t``, equal to ``t`` to rounding, on its own axis ``diag_t``,
so that xarray's DataTree opens the file); the root's attributes hold ``format``, ``title``
and ``metadata`` (JSON text). Reading needs zarr >= 3.1.3 and pcodec (the ``zarr`` extra),
nothing of this package::

    import zarr
    from zarr.storage import ZipStore
    root = zarr.open_group(ZipStore("impedance.zarr.zip", mode="r"), mode="r")
    t, q = root["t"][:], root["q"][:]        # float64, as simulated
    import xarray as xr
    ds = xr.open_zarr(ZipStore("impedance.zarr.zip", mode="r"))

The default study's files (``benchmarks/result_sizes.py --formats-of RUN``, docs/result-files.md)
are 6.1, 6.3 and 27.7 MB for impedance, sliding and sliding mode (continuous time 6.0, 6.2,
11.0 MB): 1.28-1.56x the NPZ (63.4 MB for the whole study against 44.8 MB), which also predicts
a column from an earlier array (``u`` from ``u_cmd``, ``diag/tau`` from ``tau_cmd``) and at lag 2
(the sliding-mode law's period-2 chattering).

HDF5 (format ``eelume-result/3``, suffix ``.h5``; ``eelume convert RESULT.npz OUT.h5`` writes it
from a study's result, ``save("x.h5")`` directly): one dataset per array under its name (``t``,
``q``, ..., ``diag/NAME`` and
``interval/KEY`` in groups ``diag`` and ``interval``), at the stored precision above (t, q, v
float64, exact), compressed with HDF5's built-in shuffle (the byte-plane transform) and gzip
filters in chunks of one column and up to :data:`CHUNK_ROWS` rows, so any HDF5 library reads it;
each dataset carries ``units`` and ``long_name`` attributes (:data:`DESCRIPTIONS`), when it
is stored at a narrower dtype than logged ``logged_dtype``, and the actuator names as
``columns`` (as in Zarr); ``t`` is an HDF5 dimension scale
attached to the first axis of every array; the file's attributes hold ``format`` and the
``metadata`` (JSON text). Reading a dataset needs nothing of this package::

    import h5py
    with h5py.File("results/paper/impedance.h5") as f:
        t, q = f["t"][:], f["q"][:]          # float64, as simulated
        f["u"].attrs["units"]                # "N | N m"

Compactness: shuffle + gzip cannot predict a signal from its past samples, which the NPZ
coding below does; the default study's 60 s at 1 ms is 33.1, 33.2 and 34.2 MB for impedance,
sliding and sliding mode as HDF5 (its continuous-time runs 33.1, 33.2 and 48.7 MB), against
4.7, 4.9 and 17.8 MB (4.6, 4.8, 8.0 MB) as format-2 NPZ (the same arrays, bit for bit). So the
studies write the compact NPZ (:data:`RESULT_SUFFIX`); Zarr (as compact) and HDF5 (for tools
that read only HDF5: HDFView, MATLAB) are the conversions at the edge.

NPZ encoding (format ``eelume-result/2``): a ZIP of ``.npy`` members, deflate-compressed as
:func:`numpy.savez_compressed` writes them (at zlib level :data:`DEFLATE_LEVEL`), one member per
array under the array's name plus ``metadata`` (JSON text). Float arrays are coded losslessly before
deflate ("predictive"), which is what makes a 60 s study at 1 ms, with its diagnostics, fit in 6.0,
6.2 and 18.7 MB for impedance, sliding and sliding mode (``precision="full", encoding="plain"``: 54,
54 and 48 MB; ``benchmarks/result_sizes.py``): each column's values are mapped to integers that
increase with the float value (the IEEE bits, the sign-magnitude folded over), replaced by their
residual after a predictor (differences of order 0..5 at lag 1, or 1..4 at lag 2 for a signal
alternating every sample, or the difference to the same column of an earlier array of the same shape
and precision, e.g. ``u`` to ``u_cmd``: identical where nothing saturates), zigzag-mapped to
unsigned, and split into byte planes (byte k of every sample of a column together), so deflate sees
long runs of zero bytes in the high planes. The member then holds the uint8 byte planes (columns,
bytes per value, rows); :func:`decode_array` inverts it exactly. The predictor of every column is
chosen at save time (the smallest estimated code length) and recorded in the metadata.
``encoding="plain"`` writes the arrays as they are (readable by ``numpy.load`` alone).

Writing is atomic: the file is written under a temporary name in the target directory and
renamed, so a half-written file never exists under the final name. :meth:`SimulationResult.load`
reads every format (it tells them by the file's bytes: the HDF5 signature, a ZIP with a root
``zarr.json``, else an NPZ): Zarr of format 4, HDF5 of format 3, NPZ of format 2 and of
``eelume-result/1`` (uncompressed or compressed float64 arrays, the earliest writer).
"""

from __future__ import annotations

import json
import math
import os
import re
import threading
import uuid
import zipfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from eelume.errors import ParameterError, ResultFileError
from eelume.sim import _zarr

__all__ = [
    "DESCRIPTIONS",
    "PRECISION",
    "RESULT_SUFFIX",
    "ZARR_SUFFIX",
    "SimulationResult",
    "decode_array",
    "describe",
    "encode_array",
    "result_stem",
    "result_suffix",
]

_ARRAYS = ("t", "q", "v", "tau_cmd", "tau_applied", "u_cmd", "u", "saturated")
_NPZ_READ_LOCK = threading.Lock()
_FORMAT = "eelume-result/2"
_OLD_FORMATS = ("eelume-result/1",)
_RESERVED = ("format", "storage")

PRECISION: dict[str, str] = {
    "t": "float64",
    "q": "float64",
    "v": "float64",
    "diag/t": "float64",
    "tau_cmd": "float32",
    "tau_applied": "float32",
    "u_cmd": "float32",
    "u": "float32",
}
"""Stored float dtype per array name (see the module doc); any other float64 array (the
diagnostics ``diag/NAME``) is stored as float32."""

_DEFAULT_FLOAT = "float32"
_FLOATS: dict[str, np.dtype[Any]] = {"float32": np.dtype("<f4"), "float64": np.dtype("<f8")}
_SIGNED: dict[int, np.dtype[Any]] = {4: np.dtype("<i4"), 8: np.dtype("<i8")}
_UNSIGNED: dict[int, np.dtype[Any]] = {4: np.dtype("<u4"), 8: np.dtype("<u8")}
_PREDICTORS: tuple[tuple[int, ...], ...] = (
    (),
    *((1,) * order for order in range(1, 6)),
    *((2,) * order for order in range(1, 5)),
)
"""Candidate predictors of a column: lags of successive differences (e.g. (1, 1): second
difference; (2,): x_k - x_{k-2}, which removes a period-2 alternation)."""


# ----------------------------------------------------------------------------- the codec
def _to_keys(bits: np.ndarray) -> np.ndarray:
    """In place: the IEEE bits of floats (little-endian, viewed as signed integers of their
    width) -> integers that increase with the float values (the magnitude bits of negative
    numbers inverted); the map is its own inverse. Returns ``bits``, modified.

    The codec's array passes work in place on arrays they own: a 60 s log at 0.1 ms has
    columns of 600 000 samples, and every fresh temporary of that size costs its page faults."""
    width = bits.dtype.itemsize
    sign = bits >> (8 * width - 1)
    sign &= np.iinfo(bits.dtype).max
    bits ^= sign
    return bits


def _keys(values: np.ndarray) -> np.ndarray:
    """The keys (:func:`_to_keys`) of float ``values`` (m, N), as a new C-contiguous array."""
    width = values.dtype.itemsize
    return _to_keys(np.array(values, order="C").view(_SIGNED[width]))


def _floats(keys: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """In place: inverse of :func:`_keys` (``keys`` is modified; returns it viewed as floats)."""
    return _to_keys(keys).view(dtype)


def _difference(x: np.ndarray, lag: int) -> np.ndarray:
    """y_k = x_k - x_{k-lag} along the last axis (the first ``lag`` samples kept), wrapping
    integers; a new array."""
    y = x.copy()
    y[..., lag:] -= x[..., :-lag]
    return y


def _undifference(y: np.ndarray, lag: int) -> None:
    """In place, on one column (1-D): inverse of :func:`_difference`, cumulative sums of every
    lag-th sample, wrapping."""
    for phase in range(lag):
        np.cumsum(y[phase::lag], dtype=y.dtype, out=y[phase::lag])


def _zigzag(r: np.ndarray) -> np.ndarray:
    """In place: signed -> unsigned with small magnitudes small: 0, -1, 1, -2, ... -> 0, 1, 2,
    3, ... (``r`` is modified; returns it viewed as unsigned)."""
    width = r.dtype.itemsize
    sign = r >> (8 * width - 1)
    r <<= 1
    r ^= sign
    return r.view(_UNSIGNED[width])


def _unzigzag(z: np.ndarray) -> np.ndarray:
    """In place: inverse of :func:`_zigzag` (``z`` is modified; returns it viewed as signed)."""
    width = z.dtype.itemsize
    signed = _SIGNED[width]
    low = (z & 1).view(signed)
    np.negative(low, out=low)
    z >>= 1
    r = z.view(signed)
    r ^= low
    return r


def _code_length(z: np.ndarray) -> np.ndarray:
    """Estimated bits per column of unsigned residuals ``z`` (m, N): sum of log2(1 + z)."""
    return np.log2(z.astype(np.float32) + np.float32(1.0)).sum(axis=-1, dtype=np.float64)


def _byte_planes(z: np.ndarray) -> np.ndarray:
    """(m, N) unsigned little-endian -> uint8 (m, bytes per value, N), least significant first."""
    m, n = z.shape
    width = z.dtype.itemsize
    return np.ascontiguousarray(z.view(np.uint8).reshape(m, n, width).transpose(0, 2, 1))


def _from_byte_planes(planes: np.ndarray, width: int) -> np.ndarray:
    """Inverse of :func:`_byte_planes`: uint8 (m, width, N) -> unsigned (m, N)."""
    m, _, n = planes.shape
    raw = np.ascontiguousarray(planes.transpose(0, 2, 1))
    return raw.view(_UNSIGNED[width]).reshape(m, n)


def _predictor_name(lags: tuple[int, ...]) -> str:
    return "d" + "".join(str(lag) for lag in lags) if lags else "raw"


def _lags(name: str) -> tuple[int, ...]:
    if name == "raw":
        return ()
    if name.startswith("d") and len(name) > 1 and set(name[1:]) <= {"1", "2"}:
        return tuple(int(c) for c in name[1:])
    raise ValueError(f"unknown predictor {name!r}")


#: Predictors are chosen on at most this many rows (:func:`_sample_rows`): the choice only
#: decides the file's size (the coding is lossless with any predictor), and it costs every
#: candidate's residuals; on a 60 s log at 1 ms this is 8x fewer rows.
CHOICE_ROWS = 8192
_CHOICE_BLOCKS = 16


def _sample_rows(n: int) -> list[slice]:
    """Row blocks the predictors are chosen on: all rows, or :data:`_CHOICE_BLOCKS` runs of
    consecutive rows spread evenly over the array (differences need consecutive samples)."""
    if n <= CHOICE_ROWS:
        return [slice(0, n)]
    size = CHOICE_ROWS // _CHOICE_BLOCKS
    starts = np.linspace(0, n - size, _CHOICE_BLOCKS).astype(int)
    return [slice(int(a), int(a) + size) for a in starts]


def _residuals(keys: np.ndarray, predictor: tuple[int, ...] | np.ndarray) -> np.ndarray:
    """Zigzag residuals of ``keys`` after successive differences at ``predictor``'s lags, or
    after subtracting the reference keys (an array)."""
    if isinstance(predictor, np.ndarray):
        return _zigzag(keys - predictor)
    if not predictor:
        return _zigzag(keys.copy())
    r = _difference(keys, predictor[0])
    for lag in predictor[1:]:
        r[..., lag:] -= r[..., :-lag].copy()
    return _zigzag(r)


def encode_array(
    values: np.ndarray, references: dict[str, np.ndarray] | None = None
) -> tuple[np.ndarray, list[str]]:
    """Losslessly code a float32/float64 array (N, ...) for deflate (see the module doc).

    ``references``: earlier arrays (name -> array of the same shape and dtype) a column may be
    coded against. Returns the uint8 byte planes (m, bytes per value, N) and, per column of
    ``values.reshape(N, -1)``, its predictor: "raw", "d1", "d11", ..., "d2", "d22", ..., or
    "ref:NAME". Each column's predictor is the one of smallest estimated code length on the
    rows of :func:`_sample_rows`; only the chosen residuals are computed on every row."""
    dtype = _FLOATS[values.dtype.name]
    n = len(values)
    # columns as rows (m, N): every difference, residual and byte plane on contiguous samples
    with np.errstate(over="ignore"):
        keys = _keys(values.reshape(n, -1).T.astype(dtype, copy=False))
        candidates: list[tuple[str, tuple[int, ...] | np.ndarray]] = [
            (_predictor_name(lags), lags) for lags in _PREDICTORS
        ]
        for name, ref in (references or {}).items():
            ref_keys = _keys(ref.reshape(n, -1).T.astype(dtype, copy=False))
            candidates.append((f"ref:{name}", ref_keys))
        blocks = _sample_rows(n)
        costs = np.zeros((len(candidates), keys.shape[0]))
        for rows in blocks:
            for c, (_, pred) in enumerate(candidates):
                sub = pred[:, rows] if isinstance(pred, np.ndarray) else pred
                costs[c] += _code_length(_residuals(keys[:, rows], sub))
        best = costs.argmin(axis=0)
        z = np.empty(keys.shape, _UNSIGNED[dtype.itemsize])
        for c in np.unique(best):
            cols = np.flatnonzero(best == c)
            pred = candidates[c][1]
            sub = pred[cols] if isinstance(pred, np.ndarray) else pred
            z[cols] = _residuals(keys[cols], sub)
    return _byte_planes(z), [candidates[c][0] for c in best]


def decode_array(
    planes: np.ndarray,
    dtype: str,
    shape: Sequence[int],
    predictors: Sequence[str],
    references: dict[str, np.ndarray] | None = None,
) -> np.ndarray:
    """Inverse of :func:`encode_array`: the array of ``dtype`` ("float32" | "float64") and
    ``shape``, bit for bit. Raises ValueError if the pieces do not fit together."""
    if dtype not in _FLOATS:
        raise ValueError(f"unknown float dtype {dtype!r}")
    ftype = _FLOATS[dtype]
    width = ftype.itemsize
    n = int(shape[0])
    m = int(np.prod(shape[1:], dtype=np.int64))
    if planes.dtype != np.uint8 or planes.shape != (m, width, n) or len(predictors) != m:
        raise ValueError(
            f"coded array {planes.dtype} {planes.shape} with {len(predictors)} predictors does "
            f"not fit shape {tuple(shape)} of {dtype}"
        )
    with np.errstate(over="ignore"):
        # (m, N): columns as rows; r becomes the keys, column by column, in place
        r = _unzigzag(_from_byte_planes(planes, width))
        for j, name in enumerate(predictors):
            if name.startswith("ref:"):
                ref = (references or {}).get(name[4:])
                if ref is None or ref.dtype != ftype or ref.shape != tuple(shape):
                    raise ValueError(f"column {j} refers to a missing or unlike array {name!r}")
                r[j] += _keys(ref.reshape(n, -1)[:, j])
                continue
            for lag in reversed(_lags(name)):
                _undifference(r[j], lag)
    values = np.ascontiguousarray(_floats(r, ftype).T)
    return values.reshape(tuple(shape)).astype(np.dtype(dtype), copy=False)


# ----------------------------------------------------------------------------- the result
@dataclass
class SimulationResult:
    """Time series of one simulation (see the module doc for shapes, units and precision)."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau_cmd: np.ndarray
    tau_applied: np.ndarray
    u_cmd: np.ndarray
    u: np.ndarray
    saturated: np.ndarray
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)
    intervals: dict[str, np.ndarray] = field(default_factory=dict)
    """Of a decimated log (:class:`eelume.sim.logs.RunLog`, ``metadata["log_every"]`` > 1):
    per sample, over its interval of steps, ``min/NAME`` and ``max/NAME`` of v and the
    actuator signals, ``steps`` (steps in the interval) and ``saturated_steps`` (steps with a
    saturated actuator). Empty when every step is logged."""

    def __len__(self) -> int:
        return len(self.t)

    @property
    def saturated_fraction(self) -> float:
        """Fraction of the simulated steps in which at least one actuator saturated (exact
        for a decimated log too: its interval counts)."""
        if "saturated_steps" in self.intervals:
            steps = int(self.intervals["steps"].sum())
            return float(self.intervals["saturated_steps"].sum() / steps) if steps else 0.0
        return float(self.saturated.any(axis=1).mean()) if len(self.saturated) else 0.0

    def low(self, name: str) -> np.ndarray:
        """Per sample the smallest value of array ``name`` over its interval (the samples
        themselves when every step is logged or ``name`` has no envelope)."""
        return self.intervals.get(f"min/{name}", getattr(self, name))

    def high(self, name: str) -> np.ndarray:
        """Per sample the largest value of array ``name`` over its interval (see :meth:`low`)."""
        return self.intervals.get(f"max/{name}", getattr(self, name))

    def arrays(self) -> dict[str, np.ndarray]:
        """Every logged array by its stored name (``t``, ..., ``saturated``, ``diag/NAME``,
        ``interval/KEY``)."""
        out = {name: np.asarray(getattr(self, name)) for name in _ARRAYS}
        out.update({f"diag/{k}": np.asarray(v) for k, v in self.diagnostics.items()})
        out.update({f"interval/{k}": np.asarray(v) for k, v in self.intervals.items()})
        return out

    @staticmethod
    def stored_dtype(name: str, values: np.ndarray, precision: str = "compact") -> np.dtype:
        """The dtype array ``name`` is stored at by :meth:`save` (see the module doc)."""
        if values.dtype.kind != "f" or values.dtype.itemsize not in (4, 8):
            return values.dtype
        if precision == "full" or values.dtype.itemsize == 4:
            return np.dtype(values.dtype.name)
        return np.dtype(PRECISION.get(name, _DEFAULT_FLOAT))

    def save(
        self,
        path: str | Path,
        *,
        precision: str = "compact",
        encoding: str | None = None,
    ) -> Path:
        """Write the result atomically; returns the path.

        The format follows the suffix:

        * ``.zarr.zip`` (what ``eelume convert`` writes by default): Zarr, one labelled,
          pcodec-coded array per array (module doc, "Zarr"); ``encoding`` "pcodec" (default)
          or "plain" (uncompressed);
        * ``.h5`` / ``.hdf5`` (``eelume convert R OUT.h5``): HDF5, one
          labelled dataset per array (module doc, "HDF5"); ``encoding`` "shuffle-gzip"
          (default) or "plain" (uncompressed);
        * ``.npz`` (:data:`RESULT_SUFFIX`, what the studies write): the NPZ of format
          ``eelume-result/2``; ``encoding`` "predictive" (default:
          the lossless coding of the module doc, several times smaller, read back by
          :meth:`load` only) or "plain" (arrays as they are, for ``numpy.load``).

        ``precision``: "compact" (the module doc's table: state and time float64, the rest
        float32) or "full" (every array at its logged dtype). ParameterError for another
        suffix, precision or encoding, or reserved metadata keys."""
        if precision not in ("compact", "full"):
            raise ParameterError(f"precision must be 'compact' or 'full', got {precision!r}")
        clash = [k for k in _RESERVED if k in self.metadata]
        if clash:
            raise ParameterError(f"metadata keys {clash} are reserved for the file format")
        path = Path(path)
        suffix = result_suffix(path)
        if suffix not in _ENCODINGS:
            raise ParameterError(
                f"result file {path}: suffix must be one of {', '.join(_ENCODINGS)} (Zarr, "
                f"HDF5 or NPZ), got {path.suffix!r}"
            )
        encoding = encoding or _ENCODINGS[suffix][0]
        if encoding not in _ENCODINGS[suffix]:
            choices = " or ".join(repr(e) for e in _ENCODINGS[suffix])
            raise ParameterError(f"encoding of a {suffix} file must be {choices}, got {encoding!r}")
        if suffix == ".npz":
            return self._save_npz(path, precision, encoding)
        stored = {}
        for name, values in self.arrays().items():
            with np.errstate(over="ignore"):  # beyond float32's range: +-inf, as astype
                stored[name] = values.astype(self.stored_dtype(name, values, precision), copy=False)
        logged = {name: values.dtype.name for name, values in self.arrays().items()}
        if suffix == _zarr.SUFFIX:
            attrs = {
                name: _attributes(name, a, logged[name], self.metadata)
                for name, a in stored.items()
            }
            return _atomic(
                path, lambda tmp: _zarr.write(tmp, stored, attrs, self.metadata, encoding)
            )
        return _atomic(path, lambda tmp: _write_hdf5(tmp, stored, logged, self.metadata, encoding))

    def _save_npz(self, path: Path, precision: str, encoding: str) -> Path:
        """:meth:`save` of a ``.npz`` file (format ``eelume-result/2``)."""
        members: dict[str, Any] = {}  # name -> the array written
        storage: list[dict[str, Any]] = []
        stored: dict[str, np.ndarray] = {}
        for name, values in self.arrays().items():
            with np.errstate(over="ignore"):  # beyond float32's range: +-inf, as astype
                values = values.astype(self.stored_dtype(name, values, precision), copy=False)
            entry: dict[str, Any] = {
                "name": name,
                "dtype": values.dtype.name,
                "shape": list(values.shape),
            }
            if encoding == "predictive" and values.dtype.name in _FLOATS and values.size:
                refs = {k: a for k, a in stored.items() if _alike(a, values.shape, values.dtype)}
                members[name], entry["predictors"] = encode_array(values, refs)
                entry["encoding"] = "predictive"
            else:
                members[name] = values
                entry["encoding"] = "plain"
            stored[name] = values
            storage.append(entry)
        meta = {**self.metadata, "format": _FORMAT, "storage": storage}
        members["metadata"] = np.array(json.dumps(meta))

        def write(tmp: Path) -> None:
            with tmp.open("xb") as fh:
                _write_npz(fh, members)

        return _atomic(path, write)

    @classmethod
    def load(cls, path: str | Path) -> SimulationResult:
        """Read a file written by :meth:`save` (or by the format-1 writer); every array comes
        back exactly as stored, in its stored dtype. Raises ResultFileError if the file is
        missing, corrupt or of an unknown format."""
        path = Path(path)
        if not path.is_file():
            raise ResultFileError(f"simulation result file not found: {path}")
        if _is_hdf5(path):
            data, meta = _read_hdf5(path)
            return cls._from_arrays(path, data, meta)
        if _zarr.is_zarr(path):
            data, meta = _zarr.read(path)
            return cls._from_arrays(path, data, meta)
        try:
            # one archive read at a time: NumPy parses member headers with ast.literal_eval,
            # which CPython 3.11 does not run safely in concurrent threads (SystemError "AST
            # constructor recursion depth mismatch"; load_results reads files in threads). The
            # decoding below, the larger part, still runs in parallel.
            with _NPZ_READ_LOCK:
                _check_archive(path)  # before NumPy allocates or reads anything
                with np.load(path, allow_pickle=False) as npz:
                    data = {k: npz[k] for k in npz.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError, zlib.error) as exc:
            raise ResultFileError(f"{path}: not a readable result file (NPZ): {exc}") from exc
        if "metadata" not in data:
            raise ResultFileError(f"{path}: result file lacks the array(s) ['metadata']")
        try:
            meta = json.loads(str(data.pop("metadata")))
        except json.JSONDecodeError as exc:
            raise ResultFileError(f"{path}: corrupt metadata: {exc}") from exc
        fmt = meta.pop("format", None) if isinstance(meta, dict) else None
        if fmt == _FORMAT:
            data = _decode_members(path, data, meta.pop("storage", None))
        elif fmt not in _OLD_FORMATS:
            raise ResultFileError(
                f"{path}: metadata format must be {_FORMAT!r} (or the older "
                f"{', '.join(map(repr, _OLD_FORMATS))}), got {fmt!r}"
            )
        return cls._from_arrays(path, data, meta)

    @classmethod
    def _from_arrays(
        cls, path: Path, data: dict[str, np.ndarray], meta: dict[str, Any]
    ) -> SimulationResult:
        """The result of the stored arrays ``data`` (by stored name) and the metadata, checked:
        every array of a result present, rows as many as ``t``, ``t`` increasing."""
        odd = [k for k, a in data.items() if not isinstance(a, np.ndarray)]
        if odd:
            raise ResultFileError(f"{path}: member(s) {odd} are not arrays (.npy)")
        missing = [k for k in _ARRAYS if k not in data]
        if missing:
            raise ResultFileError(f"{path}: result file lacks the array(s) {missing}")
        n = len(data["t"])
        for k in (*_ARRAYS, *(k for k in data if k.startswith(("diag/", "interval/")))):
            if len(data[k]) != n:
                raise ResultFileError(f"{path}: array {k!r} has {len(data[k])} rows, t has {n}")
        if n > 1 and not np.all(np.diff(data["t"]) > 0):
            raise ResultFileError(f"{path}: time stamps 't' are not strictly increasing")
        diags = {k[5:]: data.pop(k) for k in list(data) if k.startswith("diag/")}
        intervals = {k[9:]: data.pop(k) for k in list(data) if k.startswith("interval/")}
        return cls(
            **{k: data[k] for k in _ARRAYS},
            diagnostics=diags,
            metadata=meta,
            intervals=intervals,
        )


#: Largest ratio of a member's size to its compressed size accepted on reading (deflate cannot
#: exceed about 1032): bounds what a crafted archive can make the reader allocate.
_MAX_RATIO = 1100


def _check_archive(path: Path) -> None:
    """ResultFileError unless ``path`` is a ZIP of ``.npy`` members whose headers are sane: a
    plain (never an object, i.e. pickled) dtype, and no more bytes than the member holds, which
    is bounded by its compressed size. Checked from the headers alone, so that neither a file
    that is no archive (NumPy would suggest loading it as a pickle) nor a header that claims a
    huge shape makes :func:`numpy.load` misbehave."""
    where = f"{path}: not a readable result file (NPZ)"
    if not zipfile.is_zipfile(path):
        raise ResultFileError(f"{where}: no ZIP archive (result files are NPZ archives of .npy)")
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                name = info.filename
                if not name.endswith(".npy"):
                    raise ResultFileError(f"{where}: member {name!r} is no .npy array")
                if info.file_size > _MAX_RATIO * info.compress_size + 4096:
                    raise ResultFileError(
                        f"{where}: member {name!r} claims {info.file_size} bytes from "
                        f"{info.compress_size} compressed (more than deflate can give)"
                    )
                with zf.open(info) as fh:
                    version = np.lib.format.read_magic(fh)
                    if version == (1, 0):
                        shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
                    elif version in ((2, 0), (3, 0)):
                        shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
                    else:
                        raise ValueError(f"member {name!r}: unknown .npy version {version}")
                if dtype.hasobject:
                    raise ResultFileError(
                        f"{where}: member {name!r} holds Python objects (pickled data); result "
                        "files never do, and they are never unpickled"
                    )
                nbytes = math.prod(shape) * dtype.itemsize
                if nbytes > info.file_size:
                    raise ResultFileError(
                        f"{where}: member {name!r} claims shape {shape} of {dtype} ({nbytes} "
                        f"bytes), the archive holds {info.file_size} bytes for it"
                    )
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, zlib.error) as exc:
        raise ResultFileError(f"{where}: {exc}") from exc
    except NotImplementedError as exc:  # a ZIP feature zipfile lacks (a version, a compression)
        raise ResultFileError(f"{where}: {exc}") from exc


#: zlib level of the members: 4 deflates a coded 60 s log at 0.1 ms (681 MB of byte planes) in
#: 2.4 s instead of 5.3 s at zlib's default 6, for files 1-8 % larger (benchmarks/README.md)
DEFLATE_LEVEL = 4


def _write_npz(fh: Any, members: dict[str, np.ndarray]) -> None:
    """``members`` as the ``.npy`` members of a deflated ZIP (what :func:`numpy.savez_compressed`
    writes, at :data:`DEFLATE_LEVEL`): readable by :func:`numpy.load`."""
    with zipfile.ZipFile(
        fh, mode="w", compression=zipfile.ZIP_DEFLATED, compresslevel=DEFLATE_LEVEL
    ) as zf:
        for name, values in members.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(values), allow_pickle=False)


def _alike(a: np.ndarray, shape: tuple[int, ...], dtype: np.dtype) -> bool:
    """Whether ``a`` can be a reference array of a coded array of ``shape`` and ``dtype``."""
    return a.shape == tuple(shape) and a.dtype == dtype


def _decode_members(path: Path, data: dict[str, np.ndarray], storage: Any) -> dict[str, np.ndarray]:
    """The arrays of a format-2 file from its members and its ``storage`` list."""
    if not isinstance(storage, list):
        raise ResultFileError(f"{path}: metadata lacks the 'storage' list of format {_FORMAT!r}")
    out: dict[str, np.ndarray] = {}
    for entry in storage:
        try:
            name, dtype, shape = entry["name"], entry["dtype"], tuple(entry["shape"])
            coding = entry["encoding"]
        except (KeyError, TypeError) as exc:
            raise ResultFileError(f"{path}: malformed storage entry {entry!r}") from exc
        if name not in data:
            raise ResultFileError(f"{path}: result file lacks the array(s) [{name!r}]")
        member = data[name]
        if not isinstance(member, np.ndarray):
            raise ResultFileError(f"{path}: member {name!r} is not an array (.npy)")
        try:
            if coding == "predictive":
                refs = {k: a for k, a in out.items() if _alike(a, shape, np.dtype(dtype))}
                values = decode_array(member, dtype, shape, entry["predictors"], refs)
            elif coding == "plain":
                values = member
            else:
                raise ValueError(f"unknown encoding {coding!r}")
        except (KeyError, ValueError, TypeError) as exc:
            raise ResultFileError(f"{path}: array {name!r} cannot be decoded: {exc}") from exc
        if values.shape != shape or values.dtype.name != dtype:
            raise ResultFileError(
                f"{path}: array {name!r} is {values.dtype} {values.shape}, its storage entry "
                f"says {dtype} {shape}"
            )
        out[name] = values
    return out


# ----------------------------------------------------------------------------- HDF5
#: The suffix of the result files the studies write (the compact NPZ of format
#: ``eelume-result/2``; ``eelume convert`` makes the Zarr of format ``eelume-result/4`` or the
#: HDF5 of format ``eelume-result/3``).
RESULT_SUFFIX = ".npz"
#: The suffix of the Zarr result file (format ``eelume-result/4``, module doc "Zarr").
ZARR_SUFFIX = _zarr.SUFFIX
_FORMAT_HDF5 = "eelume-result/3"
_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
_ENCODINGS: dict[str, tuple[str, ...]] = {
    _zarr.SUFFIX: ("pcodec", "plain"),
    ".h5": ("shuffle-gzip", "plain"),
    ".hdf5": ("shuffle-gzip", "plain"),
    ".npz": ("predictive", "plain"),
}
#: Rows per HDF5 chunk (one column per chunk): 512 kB of float64.
CHUNK_ROWS = 65536

_TASK = "task {i}'s coordinates (m for a position task, rad for an angle task, per row)"
#: (pattern, units, description) of every array by its stored name; ``{i}`` is a level.
DESCRIPTIONS: tuple[tuple[str, str, str], ...] = (
    ("t", "s", "time of the logged sample"),
    (
        "q",
        "m | 1 | rad",
        "configuration (Pinocchio q): base position [m] in the world frame, base orientation "
        "as a unit quaternion (x, y, z, w) [1], joint angles [rad]",
    ),
    (
        "v",
        "m/s | rad/s",
        "velocity (Pinocchio v): base linear [m/s] and angular [rad/s] velocity in the base "
        "frame (LOCAL), joint rates [rad/s]",
    ),
    ("tau_cmd", "N | N m", "commanded generalized force tau (17): base force, moment, joints"),
    ("tau_applied", "N | N m", "generalized force B(q) u the actuators applied"),
    ("u_cmd", "N | N m", "allocated actuator commands before saturation: thrusts, joints"),
    ("u", "N | N m", "actuator commands after saturation: thrusts [N], joint torques [N m]"),
    ("saturated", "1", "whether each actuator saturated at the sample"),
    ("diag/t", "s", "time of the controller's diagnostics"),
    ("diag/x_d_{i}", _TASK, "desired value x_d of task {i}"),
    ("diag/x_tilde_{i}", _TASK, "task error x~_{i} of task {i} (10)"),
    ("diag/x_tilde_dot_{i}", f"{_TASK} per s", "rate of the task error x~_{i} of task {i}"),
    ("diag/s_{i}", f"{_TASK} per s", "sliding variable s_{i} of task {i} (29)"),
    ("diag/F_{i}", "N | N m", "task-space force F_{i} of task {i}'s law"),
    ("diag/gamma_d_{i}", "N | N m", "robustifying term gamma_d of task {i} (23)-(24)"),
    ("diag/V_{i}", "J", "Lyapunov function V_{i} of task {i} (41)"),
    ("diag/V", "J", "Lyapunov functions V_i of every task (41)"),
    ("diag/sigma_min_{i}", "1", "smallest singular value of task {i}'s projected Jacobian"),
    ("diag/sigma_min", "1", "smallest singular values of every level"),
    ("diag/cond_Jbar", "1", "condition numbers of the projected Jacobians"),
    ("diag/tau_level_{i}", "N | N m", "generalized force of level {i}, Jbar_{i}^T F_{i} (19)"),
    ("diag/tau_g", "N | N m", "restoring-force compensation g(q): tau = tau_g + sum of levels"),
    ("diag/tau", "N | N m", "the controller's generalized force tau (17)"),
    ("diag/f_ext_hat_{i}", "N | N m", "estimated external force on task {i} (Remark 4)"),
    ("interval/min/{name}", "", "smallest value of {name} over the row's steps"),
    ("interval/max/{name}", "", "largest value of {name} over the row's steps"),
    ("interval/steps", "1", "simulation steps in the row's interval"),
    ("interval/saturated_steps", "1", "steps of the interval with a saturated actuator"),
)


def describe(name: str) -> tuple[str, str]:
    """(units, description) of the array stored as ``name`` (:data:`DESCRIPTIONS`;
    ("", "") for a diagnostic the table does not know)."""
    for pattern, units, text in DESCRIPTIONS:
        regex = re.escape(pattern).replace(r"\{i\}", r"(?P<i>\d+)")
        regex = regex.replace(r"\{name\}", r"(?P<name>.+)")
        m = re.fullmatch(regex, name)
        if m is None:
            continue
        if "name" in m.groupdict():  # an interval extreme: the units of the array it bounds
            inner = m["name"]
            return describe(inner)[0] or "", text.format(name=inner)
        if "i" in m.groupdict():
            return units.format(i=m["i"]), text.format(i=m["i"])
        return units, text
    return "", ""


def result_suffix(path: str | Path) -> str:
    """The format suffix of a result file's name, lower case: ``.zarr.zip`` (two dots) or the
    last suffix (``.npz``, ``.h5``, ...)."""
    name = Path(path).name.lower()
    return _zarr.SUFFIX if name.endswith(_zarr.SUFFIX) else Path(name).suffix


def result_stem(path: str | Path) -> str:
    """A result file's name without its format suffix (:func:`result_suffix`)."""
    name = Path(path).name
    return name[: len(name) - len(result_suffix(name))]


#: The arrays with one column per actuator (named in ``metadata["actuator_names"]``).
_PER_ACTUATOR = ("u_cmd", "u", "saturated")


def _attributes(
    name: str, values: np.ndarray, logged: str, metadata: dict[str, Any]
) -> dict[str, Any]:
    """The attributes of array ``name`` (stored as ``values``) in a labelled file: ``units``,
    ``long_name`` (:func:`describe`), when stored narrower than logged ``logged_dtype``, and
    for an array per actuator (``u``, ``u_cmd``, ``saturated`` and their interval envelopes)
    ``columns``, the actuator names of the metadata, when it has one per column."""
    units, text = describe(name)
    out: dict[str, Any] = {"units": units, "long_name": text}
    if logged != values.dtype.name:
        out["logged_dtype"] = logged
    names = metadata.get("actuator_names")
    if (
        name.rpartition("/")[2] in _PER_ACTUATOR
        and values.ndim == 2
        and isinstance(names, list)
        and len(names) == values.shape[1]
        and all(isinstance(n, str) for n in names)
    ):
        out["columns"] = list(names)
    return out


def _atomic(path: Path, write: Any) -> Path:
    """``write(tmp)`` a temporary file beside ``path``, flush it to disk, rename it to
    ``path``: a half-written file never exists under the final name."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        write(tmp)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _is_hdf5(path: Path) -> bool:
    with path.open("rb") as fh:
        return fh.read(len(_HDF5_MAGIC)) == _HDF5_MAGIC


def _write_hdf5(
    path: Path,
    arrays: dict[str, np.ndarray],
    logged: dict[str, str],
    metadata: dict[str, Any],
    encoding: str,
) -> None:
    """The HDF5 file of format ``eelume-result/3`` (module doc, "HDF5")."""
    import h5py

    with h5py.File(path, "w-", track_order=True) as f:
        f.attrs["format"] = _FORMAT_HDF5
        f.attrs["metadata"] = json.dumps(metadata)
        f.attrs["title"] = "eelume-tpic simulation result"
        time_axis = None
        for name, values in arrays.items():
            options: dict[str, Any] = {}
            if encoding == "shuffle-gzip" and values.size:
                rows = max(1, min(len(values), CHUNK_ROWS))
                options = {
                    "chunks": (rows, *(1,) * (values.ndim - 1)),
                    "shuffle": True,
                    "compression": "gzip",
                    "compression_opts": DEFLATE_LEVEL,
                }
            ds = f.create_dataset(name, data=values, **options)
            attributes = _attributes(name, values, logged.get(name, values.dtype.name), metadata)
            for key, value in attributes.items():
                ds.attrs[key] = value
            if name == "t":
                ds.make_scale("t")
                time_axis = ds
        if time_axis is not None:
            for name in arrays:
                ds = f[name]
                if name != "t" and ds.ndim and ds.shape[0] == time_axis.shape[0]:
                    ds.dims[0].attach_scale(time_axis)


def _read_hdf5(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays (by stored name) and the metadata of a format-3 HDF5 file; ResultFileError
    if it is not one (a dataset of Python objects or strings, one claiming more bytes than its
    compressed storage can give, a corrupt file)."""
    import h5py

    where = f"{path}: not a readable result file (HDF5)"
    data: dict[str, np.ndarray] = {}
    try:
        with h5py.File(path, "r") as f:
            meta = _zarr.read_header(path, "HDF5", f.attrs, _FORMAT_HDF5)
            datasets: list[tuple[str, Any]] = []
            f.visititems(
                lambda name, obj: (
                    datasets.append((name, obj)) if isinstance(obj, h5py.Dataset) else None
                )
            )
            for name, ds in datasets:
                if ds.dtype.kind not in "biuf":
                    raise ResultFileError(
                        f"{where}: dataset {name!r} is of type {ds.dtype}, not numbers"
                    )
                nbytes = math.prod(ds.shape) * ds.dtype.itemsize
                if nbytes > _MAX_RATIO * ds.id.get_storage_size() + 4096:
                    raise ResultFileError(
                        f"{where}: dataset {name!r} claims shape {ds.shape} of {ds.dtype} "
                        f"({nbytes} bytes) from {ds.id.get_storage_size()} stored bytes"
                    )
                data[name] = ds[()]
    except ResultFileError:
        raise
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        raise ResultFileError(f"{where}: {exc}") from exc
    return data, meta
