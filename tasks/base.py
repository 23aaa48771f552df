"""Abstract task: x_i = f_i(q) in R^{m_i} (paper eq. (4)), with units and a physical error.

A :class:`Task` only describes the map q -> x as a CasADi expression of a
:class:`~tasks.kinematics.SymbolicKinematics`; Jacobians (eq. (5)), their time derivatives
(eq. (6)) and the compiled evaluation are done once for a whole priority list by
:class:`tasks.stack.TaskStack`.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import Any, cast

import casadi as ca
import numpy as np

from eelume.errors import ShapeError, TaskError
from eelume.ops import is_symbolic
from tasks.derivatives import TaskDerivatives, task_derivatives
from tasks.kinematics import SymbolicKinematics

__all__ = ["Task", "check_expression"]


def _check_name(name: object, kind: str) -> str:
    if not isinstance(name, str) or not name.strip():
        raise TaskError(f"{kind}: task name must be a non-empty string, got {name!r}")
    return name


class Task(abc.ABC):
    """A task of dimension ``dim`` (m_i) with a unit string per component (e.g. ``("m",) * 3``).

    Subclasses implement :meth:`expression` (the extension point of a task, eq. (4)) and may
    override :meth:`error` (eq. (10)); :class:`~tasks.stack.TaskStack` checks the expression
    with :func:`check_expression` (shape m_i x 1, a function of q alone, no constant component).
    """

    def __init__(self, name: str, dim: int, units: Sequence[str]) -> None:
        kind = type(self).__name__
        self.name = _check_name(name, kind)
        if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1:
            raise TaskError(f"{kind} {name!r}: dim must be a positive integer, got {dim!r}")
        self.dim = int(dim)
        units = tuple(units) if not isinstance(units, str) else (units,) * self.dim
        if len(units) != self.dim or not all(isinstance(u, str) for u in units):
            raise TaskError(
                f"{kind} {name!r}: units must be {self.dim} strings (one per component), "
                f"got {units!r}"
            )
        self.units: tuple[str, ...] = units

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, dim={self.dim})"

    @abc.abstractmethod
    def expression(self, kin: SymbolicKinematics) -> ca.SX:
        """x_i = f_i(kin.q) (4) as an SX column (m_i x 1; units :attr:`units`) of the symbolic
        kinematics ``kin`` (:class:`~tasks.kinematics.SymbolicKinematics`)."""

    def checked_expression(self, kin: SymbolicKinematics) -> ca.SX:
        """:meth:`expression`, checked by :func:`check_expression` (TaskError naming the task)."""
        return check_expression(self.expression(kin), kin, self.dim, self.name)

    def derivatives(self, kin: SymbolicKinematics) -> TaskDerivatives:
        """x_i, J_i (5), Jdot_i (6) and Jdot_i zeta as SX of (kin.q, kin.v): by default CasADi's
        AD of :meth:`checked_expression` (:func:`~tasks.derivatives.task_derivatives`). A task
        whose Jacobian is known by construction may override it, so that a structural constant
        stays a constant in the generated code (:class:`~tasks.joint_tasks.JointTask`)."""
        return task_derivatives(kin, self.checked_expression(kin))

    def error(self, x: Any, x_d: Any) -> Any:
        """Task error x~ = x - x_d (10) in physical units (:attr:`units`).

        The extension point of a task's error, written ONCE for both controller backends: the
        NumPy backend calls it with float arrays (m_i,) (shapes checked here), the compiled
        backend traces it once with CasADi columns (m_i, 1). Override it with operations that
        both support (arithmetic, ``@``, and the functions of ``eelume.ops.ops_for(x)``, e.g.
        ``ops.where``, ``ops.atan2``; see :mod:`eelume.ops`) and call ``super().error`` for the
        shape checks. An override that cannot be traced (SciPy calls, branches on values) makes
        the compiled backend raise :class:`~eelume.errors.BackendError` naming the task.
        """
        if not is_symbolic(x, x_d):
            x = self._vector(x, "x")
            x_d = self._vector(x_d, "x_d")
        return x - x_d

    def _vector(self, value: object, what: str) -> np.ndarray:
        arr = np.asarray(value, dtype=float)
        if arr.shape != (self.dim,):
            raise ShapeError(
                f"task {self.name!r}: {what} must have shape ({self.dim},), got {arr.shape}"
            )
        return arr


def check_expression(x: object, kin: SymbolicKinematics, dim: int, name: str) -> ca.SX:
    """Check that ``x`` is an SX of shape (dim, 1) (a row or 1-D column is transposed/accepted)
    that depends on ``kin.q`` and on nothing else; return it as a dense column."""
    if isinstance(x, (ca.MX, ca.DM)) or not isinstance(x, ca.SX):
        if isinstance(x, ca.MX):
            raise TaskError(f"task {name!r}: expression must be a casadi.SX, got casadi.MX")
        try:
            x = ca.SX(cast(Any, x))
        except (NotImplementedError, TypeError, RuntimeError) as exc:
            raise TaskError(
                f"task {name!r}: expression must be a casadi.SX, got {type(x).__name__}"
            ) from exc
    if x.shape == (1, dim) and dim > 1:
        x = x.T
    if x.shape != (dim, 1):
        raise TaskError(
            f"task {name!r}: expression has shape {x.shape}, expected ({dim}, 1) "
            f"(task dimension m_i = {dim})"
        )
    q_elems = [kin.q[k] for k in range(kin.q.shape[0])]
    foreign = sorted(
        {s.name() for s in ca.symvar(x) if not any(ca.is_equal(s, qk) for qk in q_elems)}
    )
    if foreign:
        raise TaskError(
            f"task {name!r}: expression depends on symbols other than q: {', '.join(foreign)}"
        )
    if not ca.depends_on(x, kin.q):
        raise TaskError(
            f"task {name!r}: expression does not depend on q (constant task; its Jacobian is zero)"
        )
    constant_rows = [k for k in range(dim) if not ca.depends_on(x[k], kin.q)]
    if constant_rows:
        raise TaskError(
            f"task {name!r}: component(s) {constant_rows} of the expression do not depend on q "
            f"(their Jacobian rows are zero, the task can never have full rank)"
        )
    return ca.densify(x)
