"""Array namespaces: the operations user extensions are written against, once for both backends.

A control law's ``force``, a task's ``error`` and a reference's sample are evaluated by the
readable NumPy backend on float arrays AND traced once by the compiled backend on CasADi
symbols (SX columns). Arithmetic (``+ - * /``, ``@``, ``.T``, indexing) is shared by NumPy
arrays and CasADi matrices; where the two libraries spell an elementwise function differently,
write it through the namespace of the data at hand::

    from eelume.ops import ops_for

    def error(self, x, x_d):
        ops = ops_for(x, x_d)
        return ops.where(self.mask, ops.sin(x - x_d), x - x_d)

Vectors are 1-D arrays ``(m,)`` for NumPy and columns ``(m, 1)`` for CasADi; ``s.T @ (A @ s)``
is a scalar in both (a 1 x 1 matrix for CasADi). What must not appear in an extension that the
compiled backend traces: calls into libraries that do not know CasADi (SciPy, ``math``),
``float(x)`` of an input, and Python branches on input values (``if x[0] > 0``); the compiled
backend then raises :class:`~eelume.errors.BackendError` naming the extension (use ``where``
instead of a branch).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import casadi as ca
import numpy as np

__all__ = ["CASADI", "NUMPY", "ArrayOps", "is_symbolic", "ops_for"]

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)


class ArrayOps:
    """The elementwise functions and constructors where NumPy and CasADi differ.

    ``name`` is ``"numpy"`` or ``"casadi"``; ``symbolic`` is True for CasADi. Every function
    takes and returns arrays of the backend (NumPy arrays, or CasADi SX/MX/DM).
    """

    name: str = ""
    symbolic: bool = False
    abs: Callable[[Any], Any]
    sqrt: Callable[[Any], Any]
    sin: Callable[[Any], Any]
    cos: Callable[[Any], Any]
    tan: Callable[[Any], Any]
    tanh: Callable[[Any], Any]
    exp: Callable[[Any], Any]
    log: Callable[[Any], Any]
    floor: Callable[[Any], Any]
    sign: Callable[[Any], Any]
    atan2: Callable[[Any, Any], Any]
    fmin: Callable[[Any, Any], Any]
    fmax: Callable[[Any, Any], Any]
    mod: Callable[[Any, Any], Any]
    #: ``where(cond, a, b)``: a where cond else b, elementwise (cond may be a constant mask)
    where: Callable[[Any, Any, Any], Any]
    #: ``concat(parts)``: one vector of the vectors ``parts``
    concat: Callable[[Sequence[Any]], Any]
    #: ``zeros(n)``: a zero vector of n entries
    zeros: Callable[[int], Any]
    #: ``constant(a)``: a fresh constant of the backend holding the numbers ``a``
    constant: Callable[[Any], Any]

    def __repr__(self) -> str:
        return f"<ArrayOps {self.name}>"


#: The elementwise functions of :class:`ArrayOps` that NumPy and CasADi both have, taken from
#: the library by name (:func:`_from_library`; ``mod`` and ``where`` differ in more than a name).
_ELEMENTWISE: tuple[str, ...] = (
    "abs",
    "sqrt",
    "sin",
    "cos",
    "tan",
    "tanh",
    "exp",
    "log",
    "atan2",
    "floor",
    "sign",
    "fmin",
    "fmax",
)

_Ops = TypeVar("_Ops", bound=type[ArrayOps])


def _from_library(library: Any, **spelled: str) -> Callable[[_Ops], _Ops]:
    """A class decorator: the functions ``_ELEMENTWISE`` of ``library`` (``numpy`` or
    ``casadi``) as static methods of the namespace; ``spelled`` maps an :class:`ArrayOps` name
    to the library's where the two differ (NumPy's ``arctan2``, CasADi's ``fabs``)."""

    def take(cls: _Ops) -> _Ops:
        for name in _ELEMENTWISE:
            setattr(cls, name, staticmethod(getattr(library, spelled.get(name, name))))
        return cls

    return take


@_from_library(np, atan2="arctan2")
class _NumpyOps(ArrayOps):
    name = "numpy"
    symbolic = False
    mod = staticmethod(np.mod)

    @staticmethod
    def where(cond: Any, a: Any, b: Any) -> np.ndarray:
        return np.where(cond, a, b)

    @staticmethod
    def concat(parts: Sequence[Any]) -> np.ndarray:
        return np.concatenate([np.atleast_1d(p) for p in parts])

    @staticmethod
    def zeros(n: int) -> np.ndarray:
        return np.zeros(n)

    @staticmethod
    def constant(a: Any) -> np.ndarray:
        return np.array(a, dtype=float)  # a fresh copy


def _ca_mod(a: Any, b: Any) -> Any:
    """a - b floor(a / b): the sign of b, as numpy.mod (equal to rounding)."""
    return a - b * ca.floor(a / b)


def _ca_where(cond: Any, a: Any, b: Any) -> Any:
    if isinstance(cond, (bool, np.bool_)):
        return a if cond else b
    c = np.asarray(cond) if not isinstance(cond, _CASADI_TYPES) else cond
    if isinstance(c, np.ndarray):
        c = ca.DM(c.astype(float).reshape(-1, 1) if c.ndim == 1 else c.astype(float))
    return ca.if_else(c, a, b)


@_from_library(ca, abs="fabs")
class _CasadiOps(ArrayOps):
    name = "casadi"
    symbolic = True
    mod = staticmethod(_ca_mod)
    where = staticmethod(_ca_where)

    @staticmethod
    def concat(parts: Sequence[Any]) -> Any:
        return ca.vertcat(*parts)

    @staticmethod
    def zeros(n: int) -> Any:
        return ca.SX.zeros(n, 1)

    @staticmethod
    def constant(a: Any) -> Any:
        return ca.DM(np.asarray(a, dtype=float))


NUMPY: ArrayOps = _NumpyOps()
CASADI: ArrayOps = _CasadiOps()


def is_symbolic(*xs: Any) -> bool:
    """True if any argument is a CasADi matrix (SX, MX or DM)."""
    return any(isinstance(x, _CASADI_TYPES) for x in xs)


def ops_for(*xs: Any) -> ArrayOps:
    """The namespace of the data: :data:`CASADI` if any argument is a CasADi matrix, else
    :data:`NUMPY`."""
    return CASADI if is_symbolic(*xs) else NUMPY
