"""Turning a symbolic casadi.Function into the fastest evaluator that works on this machine.

Backends (the ``backend`` option of :class:`tasks.stack.TaskStack`):

* ``"function"`` -- the plain SX ``casadi.Function`` (CasADi's virtual machine); always works.
* ``"codegen"``  -- ``casadi.CodeGenerator`` C source compiled with a C compiler (``$CC`` or
  ``gcc``/``cc``) into a shared library loaded with ``casadi.external``. The library is cached
  on disk, keyed by the SHA-256 of the generated source and the flags, under
  ``$EELUME_TPIC_CACHE`` (default ``~/.cache/eelume_tpic/casadi``), so only the first build of
  a given stack pays the compile time.
* ``"jit"``      -- CasADi's own JIT (``jit=True``, ``compiler="shell"``); compiles on every
  construction (no cache).
* ``"auto"``     -- ``"codegen"`` if a compiler is found and the build succeeds, else
  ``"function"``; the fallback is logged (logger ``tasks.compile``) with its reason.

Measured on the Eelume study stack (3 + 3 + 8 = 14 rows, 5329 SX instructions; 2-core shared
machine, gcc 12, ``python -m tasks.benchmark``), per call:

=====================  =========  ==============  ====================
backend                build (s)  raw call (µs)   TaskStack.evaluate
=====================  =========  ==============  ====================
function (SX VM)       0.03       21-23           32-42 µs
codegen, empty cache   0.74-0.81  0.6-1.2         12-17 µs
codegen, warm cache    0.03-0.05  0.7-1.2         12-17 µs
jit (shell, gcc)       0.59-0.70  0.7-1.2         12-17 µs
=====================  =========  ==============  ====================

(The naive ``f(q, v)`` call through DM conversion costs 58-98 µs; all backends above go through
preallocated ``Function.buffer()`` memory.) Compiled code is ~20-30x faster per raw call; what
remains of ``evaluate`` is Python input validation and building the StackState. Codegen and JIT
run equally fast, but only codegen can be cached across processes, so ``"auto"`` = codegen.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path

import casadi as ca

from eelume.errors import TaskError

__all__ = ["BACKENDS", "CompiledFunction", "compile_function", "find_compiler"]

log = logging.getLogger("tasks.compile")

BACKENDS: tuple[str, ...] = ("auto", "function", "codegen", "jit")
#: Optimisation flags of the generated C code (-O1: nearly the speed of -O2/-O3 for this
#: straight-line code at a fraction of the compile time, see tasks.benchmark).
DEFAULT_FLAGS: tuple[str, ...] = ("-O1", "-fPIC", "-shared")


class CompiledFunction:
    """A casadi.Function plus the backend actually used and, if any, why it fell back."""

    def __init__(self, function: ca.Function, backend: str, reason: str = "") -> None:
        self.function = function
        self.backend = backend
        self.fallback_reason = reason

    def __repr__(self) -> str:
        extra = f", fallback_reason={self.fallback_reason!r}" if self.fallback_reason else ""
        return f"CompiledFunction(backend={self.backend!r}{extra})"


def find_compiler() -> str | None:
    """Path of the C compiler ($CC, else gcc, else cc), or None."""
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand:
            path = shutil.which(cand)
            if path:
                return path
    return None


def cache_dir() -> Path:
    root = os.environ.get("EELUME_TPIC_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "eelume_tpic" / "casadi"


def cached_library(
    source: Callable[[str], str], compiler: str, flags: tuple[str, ...]
) -> tuple[Path, str]:
    """Build (once) the shared library of the C code ``source(prefix)`` in :func:`cache_dir`.

    The prefix, and so the file name, is a SHA-256 of the generated source, the flags and the
    CasADi version; the build is atomic, so concurrent builders agree. Returns (library path,
    prefix). RuntimeError (with the compiler's message) if the build fails.
    """
    digest = hashlib.sha256(
        "\0".join([source("tpic_probe"), " ".join(flags), ca.__version__]).encode()
    ).hexdigest()[:20]
    prefix = f"tpic_{digest}"
    directory = cache_dir()
    lib = directory / f"{prefix}.so"
    if not lib.is_file():
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=directory) as tmp:
            c_file = Path(tmp) / f"{prefix}.c"
            c_file.write_text(source(prefix))
            tmp_lib = Path(tmp) / f"{prefix}.so"
            cmd = [compiler, *flags, "-o", str(tmp_lib), str(c_file), "-lm"]
            proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
            if proc.returncode != 0:
                raise RuntimeError(
                    f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()[:2000]}"
                )
            os.replace(tmp_lib, lib)  # atomic: concurrent builders agree on the result
    return lib, prefix


def _codegen(f: ca.Function, compiler: str, flags: tuple[str, ...]) -> ca.Function:
    def source(name: str) -> str:
        with tempfile.TemporaryDirectory() as tmp:
            cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
            cg.add(_renamed(f, name))
            cg.generate(tmp + os.sep)
            return (Path(tmp) / f"{name}.c").read_text()

    lib, name = cached_library(source, compiler, flags)
    return ca.external(name, str(lib))


def _renamed(f: ca.Function, name: str) -> ca.Function:
    args = [f.sx_in(i) for i in range(f.n_in())]
    return ca.Function(name, args, f.call(args), f.name_in(), f.name_out())


def _jit(f: ca.Function, compiler: str, flags: tuple[str, ...]) -> ca.Function:
    args = [f.sx_in(i) for i in range(f.n_in())]
    opts = {
        "jit": True,
        "compiler": "shell",
        "jit_options": {"compiler": compiler, "flags": [fl for fl in flags if fl.startswith("-O")]},
    }
    return ca.Function(f.name() + "_jit", args, f.call(args), f.name_in(), f.name_out(), opts)


def compile_function(
    f: ca.Function, backend: str = "auto", flags: tuple[str, ...] = DEFAULT_FLAGS
) -> CompiledFunction:
    """Compile the SX function ``f`` with ``backend`` (see the module docstring).

    An explicit ``"codegen"``/``"jit"`` raises TaskError if no compiler is found or the build
    fails; ``"auto"`` falls back to ``"function"`` and logs a warning with the reason.
    """
    if backend not in BACKENDS:
        raise TaskError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "function":
        return CompiledFunction(f, "function")
    compiler = find_compiler()
    wanted = "codegen" if backend == "auto" else backend
    reason = ""
    if compiler is None:
        reason = "no C compiler found ($CC, gcc, cc not on PATH)"
    else:
        try:
            build = _codegen if wanted == "codegen" else _jit
            return CompiledFunction(build(f, compiler, flags), wanted)
        except Exception as exc:  # any build/load failure -> explicit fallback or error
            reason = f"{wanted} build failed: {exc}"
    if backend != "auto":
        raise TaskError(f"backend {backend!r} unavailable: {reason}")
    log.warning("TaskStack: falling back to the plain casadi.Function backend: %s", reason)
    return CompiledFunction(f, "function", reason)
