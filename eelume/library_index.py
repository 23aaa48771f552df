"""The index of compiled libraries by structure: a second process finds the compiled functions of
a structure on disk without tracing it.

:func:`eelume.codegen.memo` builds the compiled functions of one STRUCTURE once per process: the
key names the structure (a digest of everything the generated code depends on, never the
numbers), and ``make()`` traces the CasADi graph, generates its C, and finds the library in the
disk cache by the SHA-256 of that C (:func:`eelume.codegen.cached_library`). A new process --
a sweep's Dask worker, a notebook kernel, ``eelume paper`` run again -- pays the trace and the
code generation again (1-2 s for the Eelume's controller and closed loop) only to find the same
library. :func:`stored` keeps, beside the libraries, a small JSON entry per structure key:
what ``make()`` returned, with each compiled function written as its library and name; a
process that finds the entry loads the functions (``casadi.external``) and traces nothing.

An entry is keyed by the SHA-256 of

* the structure key, which must be made of plain values (str, int, float, bool, None, tuples;
  a key holding any other object is never stored: its ``repr`` need not name its content);
* :func:`source_digest`: the source of the toolkit's packages (``eelume``, ``controllers``,
  ``tasks``), so an edited tracer never meets an entry of the old code; code of the user's own
  classes and functions that a structure depends on (a law, a task, a reference, a scheme) is
  part of the key itself, with the plain class attributes and module globals it reads
  (:func:`eelume.parameters.type_identity`);
* the CasADi version, the compiler, its default flags (``$EELUME_TPIC_CFLAGS``) and the CPU
  that ``-march=native`` resolves to.

Only values made of plain data and functions that :mod:`eelume.codegen` loaded from its cache
(:func:`~eelume.codegen.library_of`) are stored; anything else (a symbolic graph, a build that
fell back to the virtual machine) is simply not stored, and the next process traces as before.
An entry whose library has gone from the cache, or that cannot be read, is logged and traced
again (never a silent wrong answer); entries are written atomically (temporary name, rename).
``COUNTERS["index_hits"]`` / ``["index_writes"]`` count what happened in this process.
``$EELUME_TPIC_STRUCTURE_INDEX=off`` (or :func:`bypassed`, for a block) neither reads nor writes
entries: every structure is traced as if no process had built it before.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import os
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from eelume import codegen
from eelume.errors import CodegenError
from eelume.parameters import OWN_PACKAGES

__all__ = ["LazyLibrary", "bypassed", "index_dir", "source_digest", "stored"]

log = logging.getLogger("eelume.codegen")

_FORMAT = "eelume-structure/1"


_bypass = threading.local()


@contextlib.contextmanager
def bypassed() -> Iterator[None]:
    """A block of this thread in which :func:`stored` neither reads nor writes the index (the
    structures built in it are traced, as in a process that finds no entry)."""
    before = getattr(_bypass, "depth", 0)
    _bypass.depth = before + 1
    try:
        yield
    finally:
        _bypass.depth = before


def _enabled() -> bool:
    off = os.environ.get("EELUME_TPIC_STRUCTURE_INDEX", "").strip().lower() in ("off", "0", "no")
    return not off and getattr(_bypass, "depth", 0) == 0


class _NotStorable(Exception):
    """A value (or key) that the index does not store (module doc)."""


def index_dir() -> Path:
    """Where the entries live: ``structures/`` in :func:`eelume.codegen.cache_dir`."""
    return codegen.cache_dir() / "structures"


@functools.cache
def source_digest() -> str:
    """SHA-256 of every ``.py`` file of the toolkit's packages (``OWN_PACKAGES``), by path
    relative to its package: the code that traces the structures."""
    import importlib

    h = hashlib.sha256()
    for name in OWN_PACKAGES:
        root = Path(importlib.import_module(name).__file__ or "").parent
        for path in sorted(root.rglob("*.py")):
            h.update(f"{name}/{path.relative_to(root).as_posix()}\0".encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def _plain_key(key: Any) -> Any:
    """``key`` if it is made of plain values only (module doc), else _NotStorable."""
    if key is None or isinstance(key, (str, int, float, bool)):
        return key
    if isinstance(key, np.generic):
        return key.item()
    if isinstance(key, tuple):
        return tuple(_plain_key(k) for k in key)
    raise _NotStorable(f"a key part of type {type(key).__name__}")


def _entry_path(key: tuple[Any, ...]) -> Path:
    compiler = codegen.find_compiler() or ""
    flags = codegen.default_flags(compiler) if compiler else ()
    arch = codegen._native_arch(compiler) if compiler and "-march=native" in flags else ""
    context = (
        repr(_plain_key(key)),
        source_digest(),
        ca.__version__,  # type: ignore[attr-defined]  # not in casadi's stubs
        compiler,
        " ".join(flags),
        arch or "",
    )
    digest = hashlib.sha256("\0".join(context).encode()).hexdigest()[:32]
    return index_dir() / f"{digest}.json"


def _encode(value: Any) -> Any:
    """``value`` as JSON data: containers tagged by kind, functions by library and name."""
    if value is None or isinstance(value, (str, bool, int, float)):
        return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, ca.Function):
        lib = codegen.library_of(value)
        if lib is None:
            raise _NotStorable(f"function {value.name()!r} is not a cached library's")
        return {"function": value.name(), "library": lib.name}
    if isinstance(value, codegen.Compiled):
        if value.fallback_reason:
            raise _NotStorable("a build that fell back to the virtual machine")
        return {"compiled": [_encode(f) for f in value.functions], "build": value.build}
    if isinstance(value, tuple):
        return {"tuple": [_encode(v) for v in value]}
    if isinstance(value, list):
        return {"list": [_encode(v) for v in value]}
    raise _NotStorable(f"a value of type {type(value).__name__}")


def _decode(data: Any) -> Any:
    if not isinstance(data, dict):
        return data
    if "function" in data:
        return codegen.load_external(data["function"], codegen.cache_dir() / data["library"])
    if "compiled" in data:
        return codegen.Compiled(tuple(_decode(f) for f in data["compiled"]), data["build"])
    if "tuple" in data:
        return tuple(_decode(v) for v in data["tuple"])
    if "list" in data:
        return [_decode(v) for v in data["list"]]
    raise CodegenError(f"unknown entry {sorted(data)}")


def _load(path: Path, what: str) -> Any:
    """The value of the entry at ``path``, or None (no entry; a bad one is logged)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    except OSError as exc:
        log.warning("%s: structure index entry %s unreadable (%s): traced again", what, path, exc)
        return None
    try:
        data = json.loads(text)
        if data.get("format") != _FORMAT:
            raise CodegenError(f"format {data.get('format')!r}, not {_FORMAT!r}")
        return _decode(data["value"])
    except (ValueError, KeyError, TypeError, AttributeError, CodegenError) as exc:
        log.warning("%s: structure index entry %s not usable (%s): traced again", what, path, exc)
        return None


def _write(path: Path, value: Any) -> None:
    """Store ``value`` at ``path`` if it can be (module doc); atomic."""
    try:
        data = {"format": _FORMAT, "value": _encode(value)}
    except _NotStorable as exc:
        log.debug("structure index: not stored (%s)", exc)
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        tmp.write_text(json.dumps(data))
        os.replace(tmp, path)
        codegen.COUNTERS["index_writes"] += 1
    except OSError as exc:  # a read-only cache costs the next process a trace, nothing else
        tmp.unlink(missing_ok=True)
        log.debug("structure index: %s not written (%s)", path, exc)


def stored(key: tuple[Any, ...], make: Callable[[], Any]) -> Any:
    """:func:`eelume.codegen.memo` of ``make`` under ``key`` that, in a process that has not
    built the structure yet, first looks for its entry in the index (module doc): found, the
    value is loaded from the cached libraries and ``make`` (the trace) never runs; else
    ``make()``, and its value is stored for the next process where it can be. A structure this
    process already holds costs a memo lookup, nothing more."""
    if not _enabled():
        return codegen.memo(key, make)
    path: list[Path] = []  # the entry's path, found on a miss (find runs before keep)

    def find() -> Any:
        try:
            path.append(_entry_path(key))
        except _NotStorable as exc:
            log.debug("structure index: key of %s not stored (%s)", key[0], exc)
            return None
        value = _load(path[0], str(key[0]))
        if value is not None:
            codegen.COUNTERS["index_hits"] += 1
        return value

    def keep(value: Any) -> None:
        if path:
            _write(path[0], value)

    return codegen.memo(key, make, find=find, keep=keep)


class LazyLibrary:
    """:func:`~eelume.codegen.compile_functions` of ``functions`` on first use (:meth:`get`),
    once: an object whose compiled code is often not needed (a controller step that only ever
    runs inside a fused closed loop, which compiles it into its own library) costs no compiler
    run.

    ``functions``: the functions, or ``make(link)`` returning them, ``link`` the
    :func:`~eelume.codegen.part_linker` of this build: their big sub-functions are then compiled
    parts, shared with every other library that calls them (the controller's own step and the
    closed loops of that controller compile the step's code once). ``key``: the structure key
    of the library (plain values): :meth:`get` then finds it through :func:`stored`, in this
    process (every object of the structure shares one library) and on disk (a new process
    loads it without calling ``make``: no trace)."""

    def __init__(
        self,
        functions: Sequence[ca.Function] | Callable[[codegen.Link], Sequence[ca.Function]],
        build: str,
        flags: tuple[str, ...] | None = codegen.DEFAULT_FLAGS,
        *,
        what: str = "",
        key: tuple[Any, ...] | None = None,
    ) -> None:
        self.functions = functions if callable(functions) else tuple(functions)
        self._args = (build, flags, what)
        self._key = key
        self._compiled: codegen.Compiled | None = None
        self._lock = threading.Lock()

    def get(self) -> codegen.Compiled:
        """The compiled functions (compiled now if not yet)."""
        with self._lock:
            if self._compiled is None:
                if self._key is None:
                    self._compiled = self._compile()
                else:
                    build, flags, what = self._args
                    key = (*self._key, "library", build, flags, what)
                    self._compiled = stored(key, self._compile)
            return self._compiled

    def _compile(self) -> codegen.Compiled:
        build, flags, what = self._args
        functions: Any = self.functions
        if callable(functions):
            functions = functions(codegen.part_linker(build, flags))
        return codegen.compile_functions(functions, build, flags, what=what)
