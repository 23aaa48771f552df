"""The seams of the controller, as Protocols: what it needs of its model and its task stack.

* :class:`ControllerModel` -- the NumPy backend: ``nq``, ``nv`` and ``terms(q, v)`` with ``M``,
  ``C``, ``D_L`` (nv x nv) and ``g`` (nv,) of eq. (1) (e.g. :class:`eelume.model.VehicleModel`).
* :class:`SymbolicModel` -- the compiled backend in addition: ``symbolic()`` returning an object
  whose ``terms`` has CasADi SX ``q``, ``v``, ``M``, ``C``, ``D_L``, ``g`` and the parameter
  symbols ``p`` (every number of those expressions), ``parameter_vector()`` (the numbers of
  ``p``) and ``structure()`` (a digest of everything else the expressions depend on: models of
  one digest share the compiled step, :mod:`eelume.parameters`).
* :class:`TaskStackLike` -- ``evaluate(q, v)`` (lists ``x``, ``J``, ``Jdot``), ``tasks``,
  ``dims``, ``names`` in priority order (e.g. :class:`tasks.TaskStack`).
* :class:`CompositeModel` -- optional, for ``projectors="structured"``: ``composite_terms(q, v)``
  returning (M, C, D_L, g) in O(n^2) (e.g. :meth:`eelume.model.VehicleModel.composite_terms`);
  without it the structured chain calls ``terms``.
* :class:`SymbolicTaskStack` -- the compiled backend in addition: ``symbolic``, the CasADi
  function (q, v) -> (x, J^T, Jdot^T, Jdot v), and ``check_unit_norms(q)``, the check of
  ``evaluate`` beyond shapes and finiteness (unit quaternions, (cos, sin) pairs), so that both
  backends refuse the same states (the controller checks shapes and finiteness itself), and
  ``structure()``, a digest of ``symbolic``.

:func:`missing` lists what an object lacks of a Protocol, for error messages.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "CompositeModel",
    "ControllerModel",
    "SymbolicModel",
    "SymbolicTaskStack",
    "TaskStackLike",
    "missing",
]


@runtime_checkable
class ControllerModel(Protocol):
    nq: int
    nv: int

    def terms(self, q: np.ndarray, v: np.ndarray) -> Any: ...


@runtime_checkable
class SymbolicModel(ControllerModel, Protocol):
    def symbolic(self) -> Any: ...

    def parameter_vector(self) -> np.ndarray: ...

    def structure(self) -> str: ...


@runtime_checkable
class CompositeModel(ControllerModel, Protocol):
    def composite_terms(self, q: np.ndarray, v: np.ndarray) -> Any: ...


@runtime_checkable
class TaskStackLike(Protocol):
    tasks: Any
    dims: Any
    names: Any

    def evaluate(self, q: np.ndarray, v: np.ndarray) -> Any: ...


@runtime_checkable
class SymbolicTaskStack(TaskStackLike, Protocol):
    symbolic: Any

    def check_unit_norms(self, q: np.ndarray) -> None: ...

    def structure(self) -> str: ...


_MEMBERS: dict[Any, tuple[str, ...]] = {
    ControllerModel: ("terms", "nv", "nq"),
    SymbolicModel: ("terms", "nv", "nq", "symbolic", "parameter_vector", "structure"),
    CompositeModel: ("terms", "nv", "nq", "composite_terms"),
    TaskStackLike: ("evaluate", "tasks", "dims", "names"),
    SymbolicTaskStack: (
        "evaluate",
        "tasks",
        "dims",
        "names",
        "symbolic",
        "check_unit_norms",
        "structure",
    ),
}


def missing(obj: object, protocol: Any) -> list[str]:
    """The members of ``protocol`` that ``obj`` does not have (empty if it satisfies it)."""
    return [name for name in _MEMBERS[protocol] if not hasattr(obj, name)]
