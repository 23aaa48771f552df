"""The one code-generation layer: CasADi functions built into the fastest evaluator available.

Every compiled path of the toolkit (task stacks, model terms, the controller step, allocation,
the plant step) goes through :func:`compile_functions`. ``build`` chooses how:

* ``"function"`` -- the plain ``casadi.Function`` (CasADi's virtual machine); always works.
* ``"codegen"``  -- ``casadi.CodeGenerator`` C source compiled with a C compiler (``$CC`` or
  ``gcc``/``cc``) into ONE shared library holding every function given (shared sub-functions
  written once), loaded with ``casadi.external``. The library is cached on disk, keyed by the
  SHA-256 of the generated source, the flags and the CasADi version, under
  ``$EELUME_TPIC_CACHE`` (default ``~/.cache/eelume_tpic/casadi``); the build writes to a
  temporary name and renames, so concurrent builders agree and no half-written library is ever
  loaded.
* ``"jit"``      -- CasADi's own JIT (``jit=True``, ``compiler="shell"``); compiles on every
  construction (no cache). SX functions only.
* ``"auto"``     -- ``"codegen"`` if a compiler is found and the build succeeds, else
  ``"function"``; the fallback is logged (logger ``eelume.codegen``) with its reason and kept
  in :attr:`Compiled.fallback_reason`.

An explicit ``"codegen"`` / ``"jit"`` that cannot be built raises :class:`CodegenError`.

**Compiled parts.** A function that several libraries call -- a controller's step, called by its
own library and by its sampled and continuous closed loops; the plant step, called by the closed
loops of every law -- is compiled once as a part (:func:`linked_part`): its own object file in
the cache, keyed like a library by its code and flags. A graph calls the part's
``casadi.external``; the library of that graph compiles only its own code and links the part's
object file (``-Wl,-Bsymbolic``: each library calls its own copy). The numbers are the ones of
the function compiled into the graph: the same operations in the same order, behind a call.
:func:`part_linker` makes parts where the build is generated C and leaves the function as it is
otherwise. Concurrent builders of one library or part (the worker processes of a study) compile
it once: each build holds a lock file of its prefix in the cache.

Measured on the Eelume study task stack (3 + 3 + 8 = 14 rows, 5329 SX instructions; 2-core
machine, gcc 12, ``python benchmarks/task_backends.py``), per call:

=====================  =========  ==============  ====================
build                  build (s)  raw call (us)   TaskStack.evaluate
=====================  =========  ==============  ====================
function (SX VM)       0.03       21-23           32-42 us
codegen, empty cache   0.74-0.81  0.6-1.2         12-17 us
codegen, warm cache    0.03-0.05  0.7-1.2         12-17 us
jit (shell, gcc)       0.59-0.70  0.7-1.2         12-17 us
=====================  =========  ==============  ====================

Compiler flags: ``-O1 -fstrict-aliasing -march=native -fPIC -shared
-fno-semantic-interposition`` by default (:func:`default_flags`, :data:`LINK_FLAGS`;
``-march=native`` only where the compiler accepts it, and the CPU it resolves to is part of the
cache key). ``$EELUME_TPIC_CFLAGS`` replaces the optimisation part, e.g. ``"-O2 -march=native"``:
on the Eelume's closed-loop step (controller + allocation + plant RKMK4 step, one library) that
is ~30 % faster than -O1 but takes ~5x as long to compile (40-90 s instead of 8-14 s on this
2-core machine), so it pays for long studies and sweeps, not for the test suite. No flag that
changes floating-point semantics (-ffast-math) is ever used: the NaN checks of the compiled
paths rely on IEEE arithmetic.

Big functions compile at -Og instead of -O1 (:data:`BIG_FUNCTION`, :func:`level_for`): gcc's
register allocation at -O1 grows faster than the code, and on the Eelume's controller step
(one SX function of 51,600 instructions, 1.2 MB of C) -O1 takes 18.7 s and -Og 1.9 s, and the
-Og code runs ~10 % faster (11.7 against 12.0 us a call, the two alternately). On smaller
functions -O1's code is the faster one (the model's terms, 19,400 instructions: 5.6 against
6.2 us; the plant step 20.6 against 25.5 us) and compiles in seconds, so they keep it. Neither
level contracts a*b + c into fused multiply-adds, so both give the same numbers, bit for bit
(the paper's six runs are identical either way).

:class:`BufferedFunction` calls a function through ``Function.buffer()`` on preallocated NumPy
arrays: ~1-3 us of Python per call plus the compiled code (the naive ``f(q, v)`` call through DM
conversion costs 58-98 us).
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import json
import logging
import os
import shutil
import subprocess
import tempfile
import threading
import time
from collections import Counter, OrderedDict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import casadi as ca
import numpy as np

from eelume import progress
from eelume.errors import CodegenError, ParameterError

__all__ = [
    "BIG_FUNCTION",
    "BUILDS",
    "COUNTERS",
    "DEFAULT_FLAGS",
    "LINK_FLAGS",
    "OPT_FLAGS",
    "BufferedFunction",
    "Compiled",
    "Link",
    "cache_dir",
    "cached_library",
    "called_parts",
    "check_optimisation",
    "clear_memo",
    "compile_functions",
    "default_flags",
    "find_compiler",
    "level_for",
    "library_of",
    "linked_part",
    "load_external",
    "memo",
    "part_linker",
]

log = logging.getLogger("eelume.codegen")

BUILDS: tuple[str, ...] = ("auto", "function", "codegen", "jit")
#: Optimisation of the generated C code unless ``$EELUME_TPIC_CFLAGS`` says otherwise (module
#: doc, "Compiler flags"): -O1 compiles this straight-line code in seconds; -fstrict-aliasing
#: (part of -O2, no extra pass) lets the compiler keep the input pointers of the generated code in
#: registers across its stores, so that the parameter input p, read throughout the code, costs
#: nothing (without it the controller step is ~8 % slower with p than with folded numbers; with
#: it ~10 % faster than folded numbers at plain -O1); -march=native (dropped
#: where the compiler refuses it) lets it use the CPU's vector and FMA instructions.
OPT_FLAGS: tuple[str, ...] = ("-O1", "-fstrict-aliasing", "-march=native")
#: SX functions of more instructions than this compile at -Og where the flags say -O1 (module
#: doc, "Big functions"): the controller steps of the Eelume (51,600) and the BlueVolta; not the
#: model's terms (19,400) nor anything smaller.
BIG_FUNCTION = 30_000
#: What every build needs: position-independent code in a shared library; and
#: -fno-semantic-interposition, without which gcc does not inline CasADi's helpers (casadi_sq,
#: casadi_fabs, ...: external functions of the generated file) into -fPIC code, so that the
#: controller step makes about 1,000 calls, each spilling the live floating-point registers
#: (the same numbers: inlining changes no operation).
LINK_FLAGS: tuple[str, ...] = ("-fPIC", "-shared", "-fno-semantic-interposition")
#: ``None``: :func:`default_flags` at build time (the environment read then).
DEFAULT_FLAGS: tuple[str, ...] | None = None
_CASADI_VERSION: str = ca.__version__  # type: ignore[attr-defined]  # not in casadi's stubs

#: What this layer did in this process: ``"compiler_runs"`` (C compiler invocations: libraries
#: that were not in the disk cache), ``"compilations"`` (calls of :func:`compile_functions`:
#: code generated and a library loaded, from the disk cache or just built), ``"memo_hits"`` /
#: ``"memo_misses"`` (:func:`memo`). Tests count them ("a changed number builds nothing").
COUNTERS: Counter[str] = Counter()

#: How many structures :func:`memo` keeps per process (least recently used dropped first).
MEMO_SIZE = 64
_memo: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
_memo_lock = threading.Lock()


def clear_memo() -> None:
    """Forget every structure :func:`memo` holds (the next object of each is traced again; the
    disk cache still holds its library)."""
    with _memo_lock:
        _memo.clear()


def memo(
    key: tuple[Any, ...],
    make: Callable[[], Any],
    *,
    find: Callable[[], Any] | None = None,
    keep: Callable[[Any], None] | None = None,
) -> Any:
    """``make()`` once per ``key`` in this process (at most :data:`MEMO_SIZE` keys, least
    recently used dropped): the compiled functions of one STRUCTURE (the key names it: a
    digest of everything the generated code depends on, never the numbers, which are the
    functions' parameter input, :mod:`eelume.parameters`). A second object of the same structure
    -- ``replace`` of a gain, a sweep's next sample -- takes the compiled functions as they are:
    no tracing, no code generation, no compiler.

    ``find()``: the value found elsewhere (None: not found), asked before ``make``; ``keep(value)``
    is called with what ``make`` returned (:func:`eelume.library_index.stored`: the index of
    the disk cache)."""
    with _memo_lock:
        if key in _memo:
            _memo.move_to_end(key)
            COUNTERS["memo_hits"] += 1
            return _memo[key]
    value = find() if find is not None else None
    if value is None:
        what = _WHAT.get(str(key[0]), str(key[0]))
        log.debug("tracing and compiling %s: no compiled code of this structure yet", key[0])
        with progress.phase(f"building {what} (tracing, code generation)", done=f"built {what}"):
            value = make()
        if keep is not None:
            keep(value)
    with _memo_lock:
        COUNTERS["memo_misses"] += 1
        _memo[key] = value
        while len(_memo) > MEMO_SIZE:
            _memo.popitem(last=False)
    return value


#: How the progress display names what :func:`memo` builds (its key's first element).
_WHAT: dict[str, str] = {
    "SymbolicDynamics": "the symbolic vehicle dynamics",
    "VehicleModel": "the compiled vehicle model",
    "RKMK4": "the plant step (RKMK4)",
    "TaskPriorityController": "the controller",
    "FusedLoop": "the fused closed loop",
    "Allocator": "the thrust allocator",
}

#: Seconds of compiler time per kB of generated C at -O1 before this cache has measured any
#: (gcc 12 on an idle 2-core machine: the closed loop's 2.2 MB in ~12 s), and how much longer
#: -O2/-O3 take (the module doc's ~5x). Only the estimate the progress display shows.
COMPILE_S_PER_KB = 0.0055
_OPT_FACTOR = {"-O0": 0.5, "-Og": 0.15, "-O1": 1.0, "-O2": 5.0, "-O3": 6.0, "-Os": 4.0}
#: Where the compiles of this cache are timed (``s_per_kB``, the last few, at -O1 terms):
#: the estimate of the next compile follows the machine's speed and load.
_RATES = "compile_rates.json"
_ANNOUNCED: set[str] = set()


def _opt_factor(flags: Sequence[str]) -> float:
    return max((_OPT_FACTOR.get(f, 1.0) for f in flags if f.startswith("-O")), default=0.5)


def compile_estimate(source_bytes: int, flags: Sequence[str]) -> float:
    """Estimated compiler time [s] of ``source_bytes`` of generated C with ``flags``: the
    median rate of the last compiles into :func:`cache_dir` (or :data:`COMPILE_S_PER_KB`),
    scaled by the optimisation level."""
    rate = COMPILE_S_PER_KB
    try:
        rates = json.loads((cache_dir() / _RATES).read_text())["s_per_kB"]
        if rates:
            rate = float(np.median(np.asarray(rates, dtype=float)))
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return rate * _opt_factor(flags) * source_bytes / 1e3


def _record_rate(source_bytes: int, flags: Sequence[str], seconds: float) -> None:
    """Keep the rate of a compile that took ``seconds`` for :func:`compile_estimate` (the
    last 8, written atomically; a failure to write only costs the estimate)."""
    if source_bytes < 50_000:  # small files: the compiler's start-up, not its rate
        return
    path = cache_dir() / _RATES
    try:
        rates = list(json.loads(path.read_text())["s_per_kB"])
    except (OSError, ValueError, KeyError, TypeError):
        rates = []
    rates = [*rates, seconds / _opt_factor(flags) / (source_bytes / 1e3)][-8:]
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps({"s_per_kB": rates}))
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)


@dataclass(frozen=True)
class Compiled:
    """The evaluators of :func:`compile_functions`, the build actually used and, if ``"auto"``
    fell back to the virtual machine, why."""

    functions: tuple[ca.Function, ...]
    build: str
    fallback_reason: str = ""

    @property
    def function(self) -> ca.Function:
        """The single function (when one was compiled)."""
        if len(self.functions) != 1:
            raise CodegenError(f"{len(self.functions)} functions were compiled, not one")
        return self.functions[0]


def find_compiler() -> str | None:
    """Path of the C compiler ($CC, else gcc, else cc), or None."""
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand:
            path = shutil.which(cand)
            if path:
                return path
    return None


@functools.cache
def _native_arch(compiler: str) -> str | None:
    """What ``-march=native`` resolves to for ``compiler`` on this CPU (e.g. "skylake-avx512"),
    or None if the compiler does not accept it. Part of the cache key of a native build, so a
    cache directory shared between different CPUs never loads a library built for another."""
    try:
        proc = subprocess.run(
            [compiler, "-march=native", "-Q", "--help=target"],
            capture_output=True,
            text=True,
            check=False,
            timeout=30,
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    if proc.returncode != 0:
        return None
    for line in proc.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0] == "-march=":
            return parts[1]
    return None


def default_flags(
    compiler: str | None = None, optimisation: Sequence[str] | None = None
) -> tuple[str, ...]:
    """The flags of a build: ``optimisation`` if given, else ``$EELUME_TPIC_CFLAGS`` (split on
    spaces, e.g. ``"-O2 -march=native"``) or :data:`OPT_FLAGS`, then :data:`LINK_FLAGS`;
    ``-march=native`` is dropped where ``compiler`` does not accept it."""
    env = os.environ.get("EELUME_TPIC_CFLAGS", "").split()
    if optimisation is not None:
        opt = tuple(optimisation)
    else:
        opt = tuple(env) if env else OPT_FLAGS
    compiler = compiler or find_compiler()
    if "-march=native" in opt and (compiler is None or _native_arch(compiler) is None):
        opt = tuple(f for f in opt if f != "-march=native")
    return opt + tuple(f for f in LINK_FLAGS if f not in opt)


def level_for(functions: Sequence[ca.Function], flags: tuple[str, ...]) -> tuple[str, ...]:
    """``flags`` for a library of ``functions``: -O1 replaced by -Og where one of them (or a
    function they call in the same library) is an SX function of more than
    :data:`BIG_FUNCTION` instructions (module doc, "Big functions"); other flags as given."""
    if "-O1" not in flags:
        return flags
    sizes = (
        g.n_instructions()
        for f in functions
        for g in (f, *f.find_functions())
        if g.is_a("SXFunction")
    )
    if max(sizes, default=0) <= BIG_FUNCTION:
        return flags
    return tuple("-Og" if flag == "-O1" else flag for flag in flags)


def check_optimisation(optimisation: Sequence[str] | None, what: str) -> tuple[str, ...] | None:
    """``optimisation`` (the optimisation part of :func:`default_flags`: ``("-O2",
    "-march=native")`` or the string ``"-O2 -march=native"``) as a tuple, None for the default;
    ParameterError naming ``what`` unless it is compiler flags (words starting with "-")."""
    if optimisation is None:
        return None
    flags = tuple(optimisation.split()) if isinstance(optimisation, str) else tuple(optimisation)
    if not flags or not all(
        isinstance(f, str) and f.startswith("-") and f.split() == [f] for f in flags
    ):
        raise ParameterError(
            f"{what} must be compiler flags such as ('-O2', '-march=native'), got {optimisation!r}"
        )
    return flags


def cache_dir() -> Path:
    """Directory of the compiled libraries ($EELUME_TPIC_CACHE or ~/.cache/eelume_tpic/casadi)."""
    root = os.environ.get("EELUME_TPIC_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "eelume_tpic" / "casadi"


def cached_library(
    source: Callable[[str], str],
    compiler: str,
    flags: tuple[str, ...],
    what: str = "",
    *,
    objects: Sequence[Path] = (),
    part: bool = False,
) -> tuple[Path, str]:
    """Build (once) the shared library of the C code ``source(prefix)`` in :func:`cache_dir`.

    The prefix, and so the file name, is a SHA-256 of the generated source, the flags and the
    CasADi version; the build is atomic (temporary name, then rename) and, across processes,
    done once: a builder holds the lock file of its prefix while it compiles, and a second one
    waits for it and then loads the library. Returns (library path, prefix). RuntimeError
    (with the compiler's message) if the build fails. ``what`` names the library on the
    progress display (:mod:`eelume.progress`): a compile is a phase with its size and
    estimate, a library found in the cache a "cached" line.

    ``objects``: object files of parts (:func:`linked_part`) that the code calls, linked into
    the library (with ``-Wl,-Bsymbolic``: its calls bind to its own copies). ``part``: also
    keep the object file ``prefix.o`` of the code, compiled with ``flags`` but ``-c`` (the
    library is then linked from it), for libraries that call this code to link.
    """
    arch = (_native_arch(compiler) or "") if "-march=native" in flags else ""
    digest = hashlib.sha256(
        "\0".join([source("tpic_probe"), " ".join(flags), _CASADI_VERSION, arch]).encode()
    ).hexdigest()[:20]
    prefix = f"tpic_{digest}"
    directory = cache_dir()
    lib = directory / f"{prefix}.so"
    wanted = [lib, lib.with_suffix(".o")] if part else [lib]
    if not all(f.is_file() for f in wanted):
        directory.mkdir(parents=True, exist_ok=True)
        with _build_lock(directory / f".{prefix}.lock"):
            if not all(f.is_file() for f in wanted):  # not built while this waited
                _build(source(prefix), lib, compiler, flags, what or prefix, objects, part)
                return lib, prefix
    if lib.name not in _ANNOUNCED:  # once per library and process
        _ANNOUNCED.add(lib.name)
        progress.note(f"{what or prefix}: compiled library cached ({lib.name})")
    return lib, prefix


@contextlib.contextmanager
def _build_lock(path: Path) -> Iterator[None]:
    """Hold the exclusive lock of ``path`` (created if missing) while the block runs: the
    builds of one prefix in concurrent processes happen one after the other."""
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _build(
    code: str,
    lib: Path,
    compiler: str,
    flags: tuple[str, ...],
    name: str,
    objects: Sequence[Path],
    part: bool,
) -> None:
    """Compile ``code`` into ``lib`` (and, for a ``part``, its object file beside it) in a
    temporary directory, then rename (:func:`cached_library`)."""
    with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
        c_file = Path(tmp) / f"{lib.stem}.c"
        c_file.write_text(code)
        tmp_lib = Path(tmp) / lib.name
        tmp_obj = tmp_lib.with_suffix(".o")
        linked = [str(o) for o in objects]
        if part:  # the object file, then the library of it alone
            compile_flags = [f for f in flags if f != "-shared"]
            cmds = [
                [compiler, *compile_flags, "-c", "-o", str(tmp_obj), str(c_file)],
                [compiler, *flags, "-o", str(tmp_lib), str(tmp_obj), "-lm"],
            ]
        else:
            bind = ["-Wl,-Bsymbolic"] if linked else []
            cmds = [[compiler, *flags, *bind, "-o", str(tmp_lib), str(c_file), *linked, "-lm"]]
        COUNTERS["compiler_runs"] += 1
        opt = " ".join(f for f in flags if f not in LINK_FLAGS)
        with_parts = f" + {len(linked)} compiled parts" if linked else ""
        with progress.phase(
            f"compiling {name}: {len(code) / 1e3:.0f} kB of C{with_parts}, "
            f"{Path(compiler).name} {opt}",
            estimate=compile_estimate(len(code), flags),
            done=f"compiled {name} ({lib.name})",
        ):
            started = time.perf_counter()
            for cmd in cmds:
                proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
                if proc.returncode != 0:
                    raise RuntimeError(
                        f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()[:2000]}"
                    )
        _record_rate(len(code), flags, time.perf_counter() - started)
        if part:
            os.replace(tmp_obj, lib.with_suffix(".o"))
        os.replace(tmp_lib, lib)  # atomic: concurrent builders agree on the result


def _renamed(f: ca.Function, name: str, options: dict | None = None) -> ca.Function:
    args: list[Any]
    if f.is_a("SXFunction"):
        args = [f.sx_in(i) for i in range(f.n_in())]
    else:
        args = [f.mx_in(i) for i in range(f.n_in())]
    return ca.Function(name, args, f.call(args), f.name_in(), f.name_out(), options or {})


#: The library of every ``casadi.external`` this layer loaded in this process, by function name
#: (the names are unique: they start with the library's digest), for :func:`library_of`.
_LIBRARY_OF: dict[str, Path] = {}


def _external(name: str, lib: Path) -> ca.Function:
    """``casadi.external(name, lib)``, its library remembered (:func:`library_of`)."""
    f = ca.external(name, str(lib))
    _LIBRARY_OF[name] = lib
    return f


def library_of(f: ca.Function) -> Path | None:
    """The cached library that ``f`` was loaded from by this layer, or None (``f`` is not a
    compiled function of this layer: a plain ``casadi.Function``, a JIT build)."""
    lib = _LIBRARY_OF.get(f.name())
    return lib if lib is not None and f.is_a("External") else None


def load_external(name: str, lib: Path) -> ca.Function:
    """The function ``name`` of the cached library ``lib`` (what :func:`library_of` named), as
    a ``casadi.external``; CodegenError if the library is gone or does not hold it."""
    if not lib.is_file():
        raise CodegenError(f"{name}: library {lib} is not in the cache")
    try:
        return _external(name, lib)
    except RuntimeError as exc:  # CasADi's message: symbol not found, bad file
        raise CodegenError(f"{name}: cannot be loaded from {lib}: {exc}") from exc


def _source(functions: Sequence[ca.Function], prefix: str) -> str:
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{prefix}.c", {"with_header": False})
        for f in functions:
            cg.add(_renamed(f, f"{prefix}_{f.name()}"))
        cg.generate(tmp + os.sep)
        return (Path(tmp) / f"{prefix}.c").read_text()


def _codegen(
    functions: Sequence[ca.Function], compiler: str, flags: tuple[str, ...], what: str = ""
):
    objects = sorted({_PARTS[name] for name in called_parts(functions)})
    lib, prefix = cached_library(
        lambda p: _source(functions, p),
        compiler,
        level_for(functions, flags),
        what,
        objects=objects,
    )
    return tuple(_external(f"{prefix}_{f.name()}", lib) for f in functions)


#: ``link(f, what)``: ``f`` as a compiled part of the calling library, or ``f`` itself
#: (:func:`part_linker`); ``what`` names it on the progress display.
Link = Callable[[ca.Function, str], ca.Function]

#: The object file of every part of this process (:func:`linked_part`), by the name its code
#: exports: what :func:`compile_functions` links into a library whose functions call it.
_PARTS: dict[str, Path] = {}


def linked_part(
    f: ca.Function, flags: tuple[str, ...] | None = DEFAULT_FLAGS, *, what: str = ""
) -> ca.Function:
    """``f`` compiled once, on its own, as a PART of the libraries that call it: returns the
    compiled function (a ``casadi.external`` of the same inputs and outputs) to call inside the
    CasADi graphs of other functions. Their library (:func:`compile_functions`, build
    "codegen") holds a call of it and links its object file instead of compiling its code
    again, so that the closed loops of one controller -- sampled and continuous, plain and
    fused -- compile the controller's code once between them (cached on disk like every
    library, keyed by ``f``'s code and ``flags``, default :func:`default_flags`).

    The numbers are the same as with ``f`` itself in the graph: the same operations in the same
    order, behind a function call. CodegenError if there is no C compiler or the build fails
    (the caller falls back to ``f``: :func:`part_linker`)."""
    compiler = find_compiler()
    if compiler is None:
        raise CodegenError("a compiled part needs a C compiler ($CC, gcc, cc not on PATH)")
    used = default_flags(compiler) if flags is None else flags
    try:
        lib, prefix = cached_library(
            lambda p: _source([f], p), compiler, level_for([f], used), what or f.name(), part=True
        )
        name = f"{prefix}_{f.name()}"
        compiled = _external(name, lib)
    except Exception as exc:  # the compiler's or the loader's message
        raise CodegenError(f"compiled part {what or f.name()!r}: {exc}") from exc
    _PARTS[name] = lib.with_suffix(".o")
    return compiled


def called_parts(functions: Sequence[ca.Function]) -> tuple[str, ...]:
    """The names of the parts (:func:`linked_part`) that ``functions`` call, sorted: what
    their library links."""
    called = {g.name() for f in functions for g in f.find_functions()}
    return tuple(sorted(called & _PARTS.keys()))


def part_linker(build: str, flags: tuple[str, ...] | None = DEFAULT_FLAGS) -> Link:
    """``link(f, what)`` for the graph of a library built with ``build`` and ``flags``:
    :func:`linked_part` of ``f`` where that library is generated C ("codegen", "auto" with a
    compiler), ``f`` itself otherwise (the plain virtual machine, the JIT) or where the part
    cannot be built under "auto" (logged)."""
    inline = build not in ("codegen", "auto") or find_compiler() is None

    def link(f: ca.Function, what: str = "") -> ca.Function:
        if inline:
            return f
        try:
            return linked_part(f, flags, what=what)
        except CodegenError as exc:
            if build != "auto":
                raise
            log.warning("%s: compiled into the calling library instead: %s", what, exc)
            return f

    return link


def _jit(functions: Sequence[ca.Function], compiler: str, flags: tuple[str, ...], what: str = ""):
    opts = {
        "jit": True,
        "compiler": "shell",
        "jit_options": {"compiler": compiler, "flags": [fl for fl in flags if fl.startswith("-O")]},
    }
    return tuple(_renamed(f, f.name() + "_jit", opts) for f in functions)


def compile_functions(
    functions: ca.Function | Sequence[ca.Function],
    build: str = "auto",
    flags: tuple[str, ...] | None = DEFAULT_FLAGS,
    *,
    what: str = "",
) -> Compiled:
    """Compile ``functions`` (SX or MX, unique names) with ``build`` (module docstring).

    ``what`` names the caller in the fallback warning (e.g. ``"TaskStack"``).
    CodegenError for an unknown build, or an explicit "codegen"/"jit" that cannot be built.
    """
    if build not in BUILDS:
        raise CodegenError(f"build must be one of {', '.join(BUILDS)}, got {build!r}")
    functions = (functions,) if isinstance(functions, ca.Function) else tuple(functions)
    names = [f.name() for f in functions]
    if len(set(names)) != len(names):
        raise CodegenError(f"function names must be unique, got {names}")
    COUNTERS["compilations"] += 1
    if build == "function":
        return Compiled(functions, "function")
    wanted = "codegen" if build == "auto" else build
    compiler = find_compiler()
    if compiler is None:
        reason = "no C compiler found ($CC, gcc, cc not on PATH)"
    else:
        try:
            maker = _codegen if wanted == "codegen" else _jit
            used = default_flags(compiler) if flags is None else flags
            return Compiled(maker(functions, compiler, used, what), wanted)
        except Exception as exc:  # any build/load failure -> explicit fallback or error
            reason = f"{wanted} build failed: {exc}"
    if build != "auto":
        raise CodegenError(f"build {build!r} unavailable: {reason}")
    label = f"{what}: " if what else ""
    log.warning("%sfalling back to the plain casadi.Function (virtual machine): %s", label, reason)
    return Compiled(functions, "function", reason)


class BufferedFunction:
    """Call a casadi.Function on preallocated float arrays (inputs ``args``, outputs ``res``).

    ``args[i]`` / ``res[i]`` are flat NumPy arrays (column-major for matrices, as CasADi);
    write the inputs in place, call :meth:`__call__`, read the outputs. Not re-entrant.
    """

    def __init__(self, f: ca.Function, args: Sequence[np.ndarray] | None = None) -> None:
        """``args``: optionally the input arrays to use (e.g. views of another function's
        buffers, so that a call reads them without a copy): flat, contiguous float64, one
        per input with its number of nonzeros; default zeros."""
        self.function = f
        if args is None:
            self.args = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        else:
            self.args = list(args)
            if len(self.args) != f.n_in() or any(
                a.dtype != np.float64 or a.shape != (f.nnz_in(i),) or not a.flags.c_contiguous
                for i, a in enumerate(self.args)
            ):
                raise CodegenError(
                    f"{f.name()}: args must be {f.n_in()} contiguous float64 arrays of sizes "
                    f"{[f.nnz_in(i) for i in range(f.n_in())]}"
                )
        self.res = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        for i in range(f.n_in()):
            if not f.sparsity_in(i).is_dense():
                raise CodegenError(f"{f.name()}: input {f.name_in(i)} must be dense")
        for i in range(f.n_out()):
            if not f.sparsity_out(i).is_dense():
                raise CodegenError(
                    f"{f.name()}: output {f.name_out(i)} must be dense (use ca.densify)"
                )
        self._buf: Any = None  # casadi.FunctionBuffer (its stubs want a size argument)
        self._call: Callable[[], None] | None = None
        try:
            buf, call = cast(Any, f.buffer())
            for i, a in enumerate(self.args):
                buf.set_arg(i, a.data)
            for i, r in enumerate(self.res):
                buf.set_res(i, r.data)
            self._buf, self._call = buf, call
        except (AttributeError, NotImplementedError, RuntimeError, TypeError):
            self._buf, self._call = None, None

    def __call__(self) -> None:
        if self._call is not None:
            self._call()
            return
        value = self.function(*self.args)
        outs = value if isinstance(value, (list, tuple)) else [value]
        for r, o in zip(self.res, outs, strict=True):
            r[:] = np.asarray(o, dtype=float).ravel(order="F")
