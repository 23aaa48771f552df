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
    """What the controller asks of its model: nq, nv and ``terms(q, v)`` of eq. (1)."""

    nq: int
    nv: int

    def terms(self, q: np.ndarray, v: np.ndarray) -> Any:
        """The terms of eq. (1) at (q, v)."""


@runtime_checkable
class SymbolicModel(ControllerModel, Protocol):
    """A model the compiled backend can trace: its symbolic terms and its parameter vector."""

    def symbolic(self) -> Any:
        """The model's terms as CasADi expressions."""

    def parameter_vector(self) -> np.ndarray:
        """The numbers of the compiled model (its input ``p``)."""

    def structure(self) -> str:
        """The digest of what the generated code depends on."""


@runtime_checkable
class CompositeModel(ControllerModel, Protocol):
    """A model with the O(n^2) composite terms the structured projectors use."""

    def composite_terms(self, q: np.ndarray, v: np.ndarray) -> Any:
        """M, C, D_L, g at (q, v) by composite 6x6 inertias."""


@runtime_checkable
class TaskStackLike(Protocol):
    """What the controller asks of its task stack: the tasks, their sizes and names."""

    tasks: Any
    dims: Any
    names: Any

    def evaluate(self, q: np.ndarray, v: np.ndarray) -> Any:
        """x_i, J_i, Jdot_i of every level at (q, v)."""


@runtime_checkable
class SymbolicTaskStack(TaskStackLike, Protocol):
    """A task stack the compiled backend can trace."""

    symbolic: Any

    def check_unit_norms(self, q: np.ndarray) -> None:
        """Raise if q's quaternions or (cos, sin) pairs are not of unit norm."""

    def structure(self) -> str:
        """The digest of what the generated code depends on."""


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
