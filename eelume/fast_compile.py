"""Compiled CasADi functions (SX or MX) with a disk cache, and a zero-allocation caller.

:func:`compile_casadi` is :func:`tasks.compile.compile_function` generalised to MX functions
(an MX graph that calls SX sub-functions, e.g. an RK4 step calling the dynamics four times, is
generated as one C file in which the sub-function is written once). The shared library is cached
under the same directory (``$EELUME_TPIC_CACHE``), keyed by the SHA-256 of the source and flags.

:class:`BufferedFunction` calls a function through ``Function.buffer()`` on preallocated NumPy
arrays: one call costs ~1-3 us of Python overhead plus the compiled code.
"""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from tasks.compile import DEFAULT_FLAGS, cached_library, find_compiler

__all__ = ["BufferedFunction", "compile_casadi"]

log = logging.getLogger("eelume.fast")


def _renamed(f: ca.Function, name: str) -> ca.Function:
    if f.is_a("SXFunction"):
        args = [f.sx_in(i) for i in range(f.n_in())]
    else:
        args = [f.mx_in(i) for i in range(f.n_in())]
    return ca.Function(name, args, f.call(args), f.name_in(), f.name_out())


def _source(functions: list[ca.Function], prefix: str) -> str:
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{prefix}.c", {"with_header": False})
        for f in functions:
            cg.add(_renamed(f, f"{prefix}_{f.name()}"))
        cg.generate(tmp + os.sep)
        return (Path(tmp) / f"{prefix}.c").read_text()


def compile_casadi(
    functions: ca.Function | list[ca.Function],
    backend: str = "auto",
    flags: tuple[str, ...] = DEFAULT_FLAGS,
) -> tuple[list[ca.Function], str]:
    """([functions], backend used): ONE generated C library holding every function (shared
    sub-functions are written once), loaded with ``casadi.external`` ("codegen"); or the
    functions themselves ("function") when ``backend="function"`` or, for ``"auto"``, when no
    compiler works (logged). Function names must be unique."""
    functions = [functions] if isinstance(functions, ca.Function) else list(functions)
    if backend == "function":
        return functions, "function"
    compiler = find_compiler()
    reason = "no C compiler found"
    if compiler is not None:
        try:
            lib, prefix = cached_library(lambda p: _source(functions, p), compiler, flags)
            return [ca.external(f"{prefix}_{f.name()}", str(lib)) for f in functions], "codegen"
        except Exception as exc:  # build or load failure: fall back (auto) or raise
            reason = f"codegen failed: {exc}"
    if backend == "codegen":
        raise RuntimeError(f"codegen backend unavailable: {reason}")
    log.warning("falling back to the CasADi virtual machine: %s", reason)
    return functions, "function"


class BufferedFunction:
    """Call a casadi.Function on preallocated float arrays (inputs ``args``, outputs ``res``).

    ``args[i]`` / ``res[i]`` are flat NumPy arrays (column-major for matrices, as CasADi);
    write the inputs in place, call :meth:`__call__`, read the outputs. Not re-entrant.
    """

    def __init__(self, f: ca.Function) -> None:
        self.function = f
        self.args = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self.res = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        for i in range(f.n_in()):
            if not f.sparsity_in(i).is_dense():
                raise ValueError(f"input {f.name_in(i)} must be dense")
        for i in range(f.n_out()):
            if not f.sparsity_out(i).is_dense():
                raise ValueError(f"output {f.name_out(i)} must be dense (use ca.densify)")
        try:
            buf, call = f.buffer()
            for i, a in enumerate(self.args):
                buf.set_arg(i, memoryview(a))
            for i, r in enumerate(self.res):
                buf.set_res(i, memoryview(r))
            self._buf, self._call = buf, call
        except (AttributeError, NotImplementedError, RuntimeError, TypeError):
            self._buf, self._call = None, None

    def __call__(self) -> None:
        if self._call is not None:
            self._call()
            return
        out = self.function(*self.args)
        out = out if isinstance(out, (list, tuple)) else [out]
        for r, o in zip(self.res, out, strict=True):
            r[:] = np.asarray(o, dtype=float).ravel(order="F")
