"""The Zarr result file (format ``eelume-result/4``, suffix ``.zarr.zip``): the writer and the
reader behind :meth:`eelume.sim.result.SimulationResult.save` and ``load``.

One ZIP (members stored, not deflated: the chunks are compressed already) holding a Zarr v3
hierarchy, which ``zarr`` (with ``pcodec`` installed) and ``xarray`` open without this package
(the layout and the sizes are in :mod:`eelume.sim.result`'s module doc, "Zarr"). Numbers are
coded by pcodec (``numcodecs.pcodec``): order-preserving integer keys of the floats, consecutive
differences of an order pcodec chooses per chunk, entropy coding; lossless, bit for bit.
"""

from __future__ import annotations

import json
import math
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from eelume.errors import ResultFileError
from eelume.extras import require_extra

FORMAT = "eelume-result/4"
SUFFIX = ".zarr.zip"
#: Rows per chunk (one column per chunk): pcodec's own page size, 2 MB of float64.
CHUNK_ROWS = 262144
#: pcodec's compression level (0..12): 12 is 0.8 % smaller on the default study's sliding-mode
#: result for 5x the time (benchmarks/result_sizes.py).
PCODEC_LEVEL = 8
#: Candidate pcodec page sizes [rows] of an array (:func:`_page_rows`): pcodec picks its delta
#: order and bins per page, so short pages follow a log whose character changes (a chattering
#: law's transient, then its limit cycle), long ones cost less per page on a steady signal.
PAGE_ROWS = (4096, 16384, CHUNK_ROWS)
#: The reader refuses a file whose arrays claim more bytes than this many times the file's size
#: plus :data:`_FLOOR`: pcodec codes a constant column in a few bytes, so the bound is far above
#: any ratio of a real result (a 60 s study: 3-20), yet it bounds what a crafted file allocates.
_MAX_RATIO = 65536
_FLOOR = 2**26
_PCODEC_DTYPES = frozenset("<f4 <f8 <i2 <i4 <i8 <u2 <u4 <u8".split())


def _zarr() -> Any:
    """The zarr module, after the ``zarr`` extra's modules are checked (MissingExtraError)."""
    require_extra("zarr", f"a Zarr result file ({SUFFIX})")
    import zarr

    return zarr


def _dimensions(name: str, ndim: int) -> tuple[str, ...]:
    """``t`` for the first axis, ``NAME_column`` (``/`` as ``_``) for the second, ``NAME_axisK``
    beyond: unique per array, so xarray never aligns the columns of two arrays. ``diag/t``, the
    controller's own time stamps (equal to ``t`` to rounding: a decimated log sums its steps),
    is on the axis ``diag_t``: named ``t`` it would be an index that xarray's DataTree
    requires to equal the root's ``t`` exactly."""
    stem = name.replace("/", "_")
    if name == "diag/t":
        return ("diag_t",)
    if ndim == 1:
        return ("t",)
    if ndim == 2:
        return ("t", f"{stem}_column")
    return ("t", *(f"{stem}_axis{k}" for k in range(1, ndim)))


def _page_rows(values: np.ndarray) -> int:
    """The page size of :data:`PAGE_ROWS` that codes ``values`` (N, ...) smallest, judged on
    its first chunk's first, middle and last column (the coding is lossless with any page
    size; the choice decides only the file's size)."""
    from pcodec import ChunkConfig, PagingSpec, standalone

    if len(values) <= PAGE_ROWS[0] or not values.size:
        return CHUNK_ROWS
    m = values.reshape(len(values), -1)[:CHUNK_ROWS]
    columns = [np.ascontiguousarray(m[:, j]) for j in sorted({0, m.shape[1] // 2, m.shape[1] - 1})]
    sizes = [
        sum(
            len(
                standalone.simple_compress(
                    c,
                    ChunkConfig(
                        compression_level=PCODEC_LEVEL,
                        paging_spec=PagingSpec.equal_pages_up_to(rows),
                    ),
                )
            )
            for c in columns
        )
        for rows in PAGE_ROWS
    ]
    return PAGE_ROWS[int(np.argmin(sizes))]


def write(
    path: Path,
    arrays: dict[str, np.ndarray],
    attributes: dict[str, dict[str, Any]],
    metadata: dict[str, Any],
    encoding: str,
) -> None:
    """Write ``arrays`` (stored name -> array at its stored dtype) with their ``attributes``
    (name -> units, long_name, columns, ...) and ``metadata`` as the Zarr ZIP ``path`` (a new
    file). ``encoding``: "pcodec" (numbers) or "plain" (every chunk uncompressed)."""
    zarr = _zarr()
    from zarr.codecs.numcodecs import PCodec
    from zarr.storage import MemoryStore

    chunks_of: dict[str, Any] = {}
    store = MemoryStore(chunks_of)
    with warnings.catch_warnings():
        # "numcodecs codecs are not in the Zarr v3 spec", "consolidated metadata is not part of
        # the spec": both are what zarr-python reads, the format's readers (module doc)
        warnings.filterwarnings("ignore", module=r"zarr\.")
        root = zarr.create_group(
            store,
            attributes={
                "format": FORMAT,
                "title": "eelume-tpic simulation result",
                "metadata": json.dumps(metadata),
            },
        )
        for name, values in arrays.items():
            parent, _, leaf = name.rpartition("/")
            group = root.require_group(parent) if parent else root
            values = np.ascontiguousarray(values)
            if values.dtype.byteorder == ">":
                values = values.astype(values.dtype.newbyteorder("<"))
            rows = max(1, min(len(values), CHUNK_ROWS)) if values.ndim else 1
            options: dict[str, Any] = {"compressors": None}
            if encoding == "pcodec":
                if values.dtype.str in _PCODEC_DTYPES:
                    pages = _page_rows(values)
                    options["serializer"] = PCodec(level=PCODEC_LEVEL, equal_pages_up_to=pages)
                else:
                    options = {}  # zarr's default: bytes + zstd
            array = group.create_array(
                leaf,
                shape=values.shape,
                dtype=values.dtype,
                chunks=(rows, *(1,) * (values.ndim - 1)) if values.ndim else (),
                dimension_names=_dimensions(name, values.ndim) if values.ndim else None,
                attributes=attributes.get(name, {}),
                **options,
            )
            if values.size:
                array[...] = values  # chunk by chunk, each column copied contiguous for pcodec
        zarr.consolidate_metadata(store)
    keys = sorted(chunks_of, key=lambda k: (k != "zarr.json", k.count("/"), k))
    with zipfile.ZipFile(path, "x", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for key in keys:
            zf.writestr(key, chunks_of[key].to_bytes())


def is_zarr(path: Path) -> bool:
    """Whether ``path`` is a ZIP holding a Zarr hierarchy (a root ``zarr.json``)."""
    if not zipfile.is_zipfile(path):
        return False
    try:
        with zipfile.ZipFile(path) as zf:
            return "zarr.json" in zf.namelist()
    except (OSError, zipfile.BadZipFile, ValueError, EOFError, NotImplementedError):
        return False


def read_header(path: Path, container: str, attrs: Any, expected: str) -> dict[str, Any]:
    """The metadata of a result file from its root attributes ``attrs`` (a mapping: the Zarr
    group's or the HDF5 file's): ``attrs["format"]`` must be ``expected`` (bytes are decoded)
    and ``attrs["metadata"]`` a JSON object; ResultFileError naming ``path`` and the
    ``container`` ("Zarr", "HDF5") otherwise. Shared by this reader and the HDF5 one."""
    fmt = attrs.get("format")
    fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
    if fmt != expected:
        raise ResultFileError(
            f"{path}: {container} attribute format must be {expected!r}, got {fmt!r}"
        )
    try:
        meta = json.loads(attrs["metadata"])
    except (KeyError, TypeError, json.JSONDecodeError) as exc:
        raise ResultFileError(f"{path}: missing or corrupt metadata: {exc}") from exc
    if not isinstance(meta, dict):
        raise ResultFileError(f"{path}: metadata must be a JSON object")
    return meta


def read(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays (by stored name) and the metadata of a file of format ``eelume-result/4``;
    ResultFileError if it is none (another format, arrays of strings or objects, arrays that
    claim more bytes than :data:`_MAX_RATIO` allows, a corrupt file)."""
    zarr = _zarr()
    from zarr.storage import ZipStore

    where = f"{path}: not a readable result file (Zarr)"
    data: dict[str, np.ndarray] = {}
    try:
        store = ZipStore(path, mode="r")
        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", module=r"zarr\.")
                root = zarr.open_group(store, mode="r", use_consolidated=False)
                meta = read_header(path, "Zarr", root.attrs, FORMAT)
                found = [
                    (name, a)
                    for name, a in root.members(max_depth=None)
                    if isinstance(a, zarr.Array)
                ]
                declared = 0
                for name, a in found:
                    if a.dtype.kind not in "biuf":
                        raise ResultFileError(
                            f"{where}: array {name!r} is of type {a.dtype}, not numbers"
                        )
                    declared += math.prod(a.shape) * a.dtype.itemsize
                limit = _MAX_RATIO * path.stat().st_size + _FLOOR
                if declared > limit:
                    raise ResultFileError(
                        f"{where}: its arrays claim {declared} bytes from a file of "
                        f"{path.stat().st_size} bytes (at most {limit})"
                    )
                for name, a in found:
                    data[name] = np.asarray(a[...])
        finally:
            store.close()
    except ResultFileError:
        raise
    except Exception as exc:  # zarr, pcodec and zipfile raise many kinds on a corrupt file
        raise ResultFileError(f"{where}: {type(exc).__name__}: {exc}") from exc
    return data, meta
