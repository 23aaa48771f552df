"""Numbers are data: the parameter vector ``p`` of a compiled function.

Generated code depends on structure only (the kinematic tree, task kinds, the law's formula, the
sparsity of the constants); every number a user changes between runs -- masses, inertias, added
mass, damping, buoyancy, scales, the current, gains, eps, thresholds -- is an entry of ONE input
vector ``p`` of the compiled function, filled from the objects that own the numbers. Changing a
number therefore changes ``p``, never the C code: no compiler run, and the disk cache of
:mod:`eelume.codegen` (keyed by the generated source) shares one library between every object
of the same structure by construction.

While a function is traced, its owner registers each number as a named block
(:meth:`Parameters.add`) and gets back a CasADi SX expression of the same shape whose nonzero
entries are symbols. An entry that is zero stays a structural zero of the code (so a diagonal
inertia or a sparse added-mass matrix costs no more than when it was folded into the code); a
symmetric block has one symbol per pair. The blocks' names, shapes and sparsity are the
:class:`ParameterLayout`, part of the structure: :meth:`ParameterLayout.vector` turns new numbers
into a ``p`` of the same layout and raises :class:`~eelume.errors.StructureError` for a number
that would make a structural zero nonzero (the owner then builds new code and logs why).
"""

from __future__ import annotations

import functools
import hashlib
import types
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from eelume.errors import ParameterError, StructureError

__all__ = [
    "ParameterBlock",
    "ParameterLayout",
    "Parameters",
    "check_parameter_vector",
    "fingerprint",
    "finite_real",
    "replace_options",
    "type_identity",
]


@dataclass(frozen=True)
class ParameterBlock:
    """One named number (scalar, vector or matrix) of a parameter vector.

    ``shape``: the number's shape; ``support``: the flat (row-major) indices of its entries that
    are symbols (for a symmetric matrix: of the upper triangle, each standing for itself and its
    mirror); ``symmetric``: whether the matrix is symmetric; ``offset``: the index of its first
    symbol in ``p``."""

    name: str
    shape: tuple[int, ...]
    support: tuple[int, ...]
    symmetric: bool
    offset: int

    @property
    def size(self) -> int:
        """How many entries of ``p`` the block takes."""
        return len(self.support)


@dataclass(frozen=True)
class ParameterLayout:
    """The blocks of a parameter vector in order (hashable: part of a compiled function's
    structure). ``owner`` names what the numbers belong to, in error messages."""

    owner: str
    blocks: tuple[ParameterBlock, ...]

    @property
    def size(self) -> int:
        """Length of ``p``."""
        return sum(b.size for b in self.blocks)

    @property
    def names(self) -> tuple[str, ...]:
        """The blocks' names, in order."""
        return tuple(b.name for b in self.blocks)

    def key(self) -> str:
        """A short digest of the layout (names, shapes, sparsity)."""
        text = repr((self.owner, [(b.name, b.shape, b.support, b.symmetric) for b in self.blocks]))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def vector(self, values: Mapping[str, Any] | Iterable[tuple[str, Any]]) -> np.ndarray:
        """``p`` of this layout from the numbers of every block (a mapping name -> number, or
        (name, number) pairs as :meth:`Parameters.add` took them).

        ParameterError for a missing or unknown block, a wrong shape or a non-finite number;
        StructureError for a nonzero where the layout has a structural zero (or an asymmetric
        number for a symmetric block): the numbers need other code."""
        given = dict(values.items() if isinstance(values, Mapping) else values)
        unknown = sorted(set(given) - set(self.names))
        missing = [name for name in self.names if name not in given]
        if unknown or missing:
            raise ParameterError(
                f"{self.owner}: parameter blocks unknown {unknown}, missing {missing}"
            )
        out = np.empty(self.size)
        for block in self.blocks:
            value = finite_real(given[block.name], f"{self.owner}: parameter {block.name!r}")
            if value.shape != block.shape:
                raise ParameterError(
                    f"{self.owner}: parameter {block.name!r} must have shape {block.shape}, "
                    f"got {value.shape}"
                )
            support, extra = _support(value, block.symmetric)
            if extra:
                raise StructureError(
                    f"{self.owner}: parameter {block.name!r} {extra}; the compiled code has "
                    "it as a structural property"
                )
            outside = sorted(set(support) - set(block.support))
            if outside:
                raise StructureError(
                    f"{self.owner}: parameter {block.name!r} is nonzero at flat index "
                    f"{outside[:5]} where the compiled code has a structural zero"
                )
            flat = value.reshape(-1)
            out[block.offset : block.offset + block.size] = flat[list(block.support)]
        return out


def replace_options(
    options: Mapping[str, Any], changes: Mapping[str, Any], owner: str
) -> dict[str, Any]:
    """A copy of an object's constructor ``options`` with ``changes`` applied, for its
    ``replace(**changes)``; ParameterError naming ``owner`` (e.g. ``"Allocator.replace"``) and
    the sorted unknown names for a change that is not one of the options."""
    unknown = set(changes) - set(options)
    if unknown:
        raise ParameterError(f"{owner}: unknown option(s) {sorted(unknown)}")
    return {**options, **changes}


def finite_real(value: Any, what: str, error: type[Exception] = ParameterError) -> np.ndarray:
    """``value`` as a float array, or ``error`` naming ``what`` for a complex, non-numeric or
    non-finite value (the one check of every number given as a parameter)."""
    if np.iscomplexobj(value):
        raise error(f"{what} must be real, got a complex value")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise error(f"{what} must be numeric (a real number or array), got {value!r}") from exc
    if not np.all(np.isfinite(arr)):
        raise error(f"{what} must be finite, got {arr}")
    return arr


def _support(value: np.ndarray, symmetric: bool) -> tuple[tuple[int, ...], str]:
    """(flat indices of the nonzero entries -- of the upper triangle if symmetric, why the value
    does not fit a symmetric block or "")."""
    if symmetric:
        if value.ndim != 2 or value.shape[0] != value.shape[1]:
            return (), f"must be a square matrix, got shape {value.shape}"
        if not np.array_equal(value, value.T):
            return (), "must be exactly symmetric"
        mask = np.triu(value != 0.0)
    else:
        mask = value != 0.0
    return tuple(int(k) for k in np.flatnonzero(mask)), ""


class Parameters:
    """The parameter vector of one traced function, collected while it is traced.

    ``Parameters("VehicleModel")``; :meth:`add` registers a number and returns its symbolic
    stand-in; afterwards :attr:`sx` is the input ``p`` of the function (an SX column),
    :attr:`values` its numbers and :attr:`layout` its structure. ``symbolic=False``: the
    layout and the numbers only (no symbols made; :meth:`add` returns None), for a structure
    key or a parameter vector without a trace."""

    def __init__(self, owner: str, *, symbolic: bool = True) -> None:
        self.owner = owner
        self.symbolic = symbolic
        self._blocks: list[ParameterBlock] = []
        self._symbols: list[ca.SX] = []
        self._values: list[float] = []

    def add(self, name: str, value: Any, *, symmetric: bool = False, dense: bool = False) -> Any:
        """The symbolic stand-in (CasADi SX of ``value``'s shape; a scalar is an SX scalar, or
        0.0 when the value is zero and not ``dense``) of the number ``value``, registered as the
        block ``name``.

        Zero entries stay structural zeros unless ``dense`` (for numbers whose zeros are not
        structural, e.g. a current's components); ``symmetric``: a symmetric matrix, one symbol
        per pair (ParameterError if the value is not exactly symmetric)."""
        if name in {b.name for b in self._blocks}:
            raise ParameterError(f"{self.owner}: parameter block {name!r} registered twice")
        arr = finite_real(value, f"{self.owner}: parameter {name!r}")
        if arr.ndim > 2:
            raise ParameterError(f"{self.owner}: parameter {name!r} has {arr.ndim} dimensions")
        if dense:
            if symmetric:
                support = tuple(int(k) for k in np.flatnonzero(np.triu(np.ones(arr.shape))))
            else:
                support = tuple(range(arr.size))
        else:
            support, why = _support(arr, symmetric)
            if why:
                raise ParameterError(f"{self.owner}: parameter {name!r} {why}")
        block = ParameterBlock(name, arr.shape, support, symmetric, len(self._values))
        self._blocks.append(block)
        flat = arr.reshape(-1)
        offset = len(self._values)
        self._values.extend(float(flat[k]) for k in support)
        if not self.symbolic:
            return None
        syms = [ca.SX.sym(f"p_{offset + i}") for i in range(len(support))]
        self._symbols.extend(syms)
        if arr.ndim == 0:
            return syms[0] if syms else 0.0
        rows = arr.shape[0]
        cols = arr.shape[1] if arr.ndim == 2 else 1
        out = ca.SX.zeros(rows, cols)
        for k, x in zip(support, syms, strict=True):
            a, b = divmod(k, cols) if arr.ndim == 2 else (k, 0)
            out[a, b] = x
            if symmetric:
                out[b, a] = x
        return out

    @property
    def sx(self) -> ca.SX:
        """The function's input ``p`` (an SX column of every symbol, in block order)."""
        return ca.vertcat(*self._symbols) if self._symbols else ca.SX(0, 1)

    @property
    def values(self) -> np.ndarray:
        """The numbers of :attr:`sx` (a fresh array)."""
        return np.array(self._values, dtype=float)

    @property
    def layout(self) -> ParameterLayout:
        """The layout of the blocks added so far."""
        return ParameterLayout(self.owner, tuple(self._blocks))


def check_parameter_vector(p: Any, size: int, owner: str) -> np.ndarray:
    """``p`` as a float (size,) array; ParameterError naming ``owner`` for a wrong size, a
    complex or a non-finite entry."""
    arr = finite_real(p, f"{owner}: the parameter vector")
    if arr.shape != (size,):
        raise ParameterError(
            f"{owner}: the parameter vector must have shape ({size},), got {arr.shape}"
        )
    return arr


def fingerprint(obj: Any, depth: int = 0) -> Any:
    """A hashable, exact image of ``obj`` for structure keys: arrays by dtype, shape and bytes,
    containers and dataclass-like objects recursively (their type by :func:`type_identity`, and
    their attributes), Python functions by :func:`type_identity` and the values they close
    over, other callables by their qualified name; at depth 8 the type name alone."""
    if isinstance(obj, np.ndarray):
        return ("ndarray", obj.dtype.str, obj.shape, obj.tobytes())
    if obj is None or isinstance(obj, (bool, int, float, str, bytes)):
        return obj
    if isinstance(obj, np.generic):
        return obj.item()
    if depth >= 8:
        return type(obj).__qualname__
    if isinstance(obj, dict):
        return tuple(sorted((str(k), fingerprint(v, depth + 1)) for k, v in obj.items()))
    if isinstance(obj, (list, tuple)):
        return tuple(fingerprint(v, depth + 1) for v in obj)
    if isinstance(obj, (set, frozenset)):
        return tuple(sorted(repr(fingerprint(v, depth + 1)) for v in obj))
    if isinstance(obj, types.FunctionType):  # its code, and the values it closes over
        cells = tuple(c.cell_contents for c in obj.__closure__ or ())
        captured = fingerprint((cells, obj.__defaults__, obj.__kwdefaults__), depth + 1)
        return ("callable", *type_identity(obj), captured)
    state = getattr(obj, "__dict__", None)
    if state is None and hasattr(obj, "__slots__"):
        state = {k: getattr(obj, k, None) for k in obj.__slots__}
    if callable(obj) and state is None:
        return ("callable", *type_identity(obj))
    name = type_identity(type(obj))
    if state is None:
        return (name, repr(obj))
    return (name, fingerprint(state, depth + 1))


#: The toolkit's own packages, whose code the structure index covers by its source digest
#: (:func:`eelume.library_index.source_digest`); a structure key names their classes by name.
OWN_PACKAGES: tuple[str, ...] = ("eelume", "controllers", "tasks")


def type_identity(kind: Any) -> tuple[str, ...]:
    """How a structure key names a class or function ``kind``: its module and qualified name,
    and for code outside the toolkit (:data:`OWN_PACKAGES`: a user's law, task, reference or
    scheme) also a digest of its code (every method's bytecode, constants and names, not its
    file or line numbers), so that an edited class is a new structure and never meets the
    compiled code of the old one. The values its code reads that are not arguments -- plain
    class attributes (numbers, strings, arrays, ...) and the module globals its methods name --
    count too: they may be constants of the traced code."""
    module = str(getattr(kind, "__module__", None) or "")
    qualname = str(getattr(kind, "__qualname__", None) or type(kind).__qualname__)
    if module.partition(".")[0] in OWN_PACKAGES:
        return (module, qualname)
    try:
        code = _cached_code_digest(kind)
    except TypeError:  # unhashable
        code = _code_digest(kind)
    return (module, qualname, code, _values_digest(kind))


@functools.lru_cache(maxsize=1024)
def _cached_code_digest(kind: Any) -> str:
    return _code_digest(kind)


def _code_digest(kind: Any) -> str:
    """SHA-256 (24 hex digits) of the code of a class (its MRO below ``object``) or function."""
    h = hashlib.sha256()
    for owner, attr, value in _members(kind):
        for f in _functions_of(value):
            h.update(f"{owner}.{attr}\0".encode())
            _hash_code(h, f.__code__)
    return h.hexdigest()[:24]


def _members(kind: Any) -> list[tuple[str, str, Any]]:
    """(owner's qualified name, attribute, value) of every attribute of a class's MRO below
    ``object``, sorted by attribute in each class; for a function, the function itself."""
    if not isinstance(kind, type):
        return [(str(getattr(kind, "__qualname__", "")), "", kind)]
    return [
        (klass.__qualname__, attr, value)
        for klass in kind.__mro__[:-1]
        for attr, value in sorted(vars(klass).items(), key=lambda item: item[0])
    ]


#: Values that :func:`_values_digest` records (others -- modules, functions, classes -- are
#: code, or not constants of a trace).
_PLAIN = (bool, int, float, complex, str, bytes, type(None), np.ndarray, np.generic, tuple, list)


def _values_digest(kind: Any) -> str:
    """SHA-256 (24 hex digits) of the plain class attributes of a class outside the toolkit
    (its MRO below ``object``) and of the plain module globals its functions name, now (not
    cached: both can change after the class is defined)."""
    h = hashlib.sha256()
    for owner, attr, value in _members(kind):
        if attr and not attr.startswith("__") and isinstance(value, _PLAIN):
            h.update(repr((owner, attr, fingerprint(value))).encode())
        for f in _functions_of(value):
            module_globals = getattr(f, "__globals__", {})
            for name in sorted(_names(f.__code__)):
                seen = module_globals.get(name)
                if name in module_globals and isinstance(seen, _PLAIN):
                    h.update(repr((name, fingerprint(seen))).encode())
    return h.hexdigest()[:24]


def _names(code: types.CodeType) -> set[str]:
    """The global names that ``code`` and the code nested in it read."""
    out = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            out |= _names(const)
    return out


def _functions_of(value: Any) -> list[Any]:
    """The Python functions behind a class attribute (methods, static and class methods,
    properties' accessors, functools.partial's function)."""
    if isinstance(value, (staticmethod, classmethod)):
        value = value.__func__
    if isinstance(value, property):
        return [f for f in (value.fget, value.fset, value.fdel) if f is not None]
    if isinstance(value, functools.partial):
        value = value.func
    return [value] if hasattr(value, "__code__") else []


def _hash_code(h: Any, code: types.CodeType) -> None:
    h.update(code.co_code)
    h.update(repr((code.co_names, code.co_varnames, code.co_freevars)).encode())
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            _hash_code(h, const)
        else:
            h.update(repr(const).encode())
