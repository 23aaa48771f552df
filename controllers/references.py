"""Task references: the desired x_{i,d}(t), xdot_{i,d}(t), xddot_{i,d}(t) of one task (paper (10)).

Every reference has a dimension ``dim`` and ``evaluate(t) -> ReferenceSample(x, xdot, xddot)``
(also available as ``ref(t)``), each a float array of shape ``(dim,)`` in the task's units
(m, rad, ...; per second, per second squared). Time t is in seconds.

Extension point: a subclass implements :meth:`Reference.sample`, written once for both
controller backends. ``evaluate`` checks t and calls ``sample`` with a float; the compiled
controller backend traces ``sample`` ONCE with a CasADi symbol t (so the whole step, reference
included, is one compiled call) when the class says ``traceable = True`` (constants and
quintics here; write such a sample with :mod:`eelume.ops`: ``ops.where`` instead of ``if``).
Classes with ``traceable = False`` (SciPy splines, Python callables) are sampled in Python at
every step and their values passed to the compiled call: the same code gives the same values on
both backends. A ``traceable`` reference that fails to trace raises
:class:`~eelume.errors.BackendError` naming the task.

- :class:`ConstantReference` -- a set point (zero velocity and acceleration).
- :class:`QuinticReference` -- smooth point-to-point move x0 -> x1 over [t0, t1] with zero velocity
  and acceleration at both ends (minimum-jerk polynomial 10 s^3 - 15 s^4 + 6 s^5), held outside.
- :class:`PiecewiseQuinticReference` -- a sequence of such moves through knots; equal consecutive
  knots are holds. ``PiecewiseQuinticReference.from_moves(x0, [(duration, target), ...])``.
- :class:`SampledReference` -- samples (t_k, x_k[, xdot_k[, xddot_k]]): a cubic spline through x,
  a cubic Hermite spline if xdot is given, a quintic Hermite spline if xdot and xddot are given.
- :class:`CallableReference` -- any ``f(t) -> (x, xdot, xddot)``.

:func:`as_reference` turns an array (constant), a callable or a :class:`Reference` into one, and
checks its dimension. Invalid input raises :class:`~eelume.errors.ControllerError` naming the task.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import Any, ClassVar, Literal, NamedTuple

import numpy as np
from scipy.interpolate import CubicHermiteSpline, CubicSpline

from eelume.errors import ControllerError
from eelume.ops import ArrayOps, ops_for

__all__ = [
    "CallableReference",
    "ConstantReference",
    "PiecewiseQuinticReference",
    "QuinticReference",
    "Reference",
    "ReferenceSample",
    "SampledReference",
    "as_reference",
    "finite_time",
    "quintic_coefficients",
]


class ReferenceSample(NamedTuple):
    """Desired position x_d, velocity xdot_d and acceleration xddot_d at one time, each (dim,)
    (CasADi columns (dim, 1) when traced)."""

    x: Any
    xdot: Any
    xddot: Any


def _vector(value, what: str, dim: int | None = None) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ControllerError(f"{what} must be an array of numbers, got {value!r}") from exc
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1 or arr.size == 0:
        raise ControllerError(f"{what} must be a non-empty 1-D array, got shape {arr.shape}")
    if dim is not None and arr.shape != (dim,):
        raise ControllerError(f"{what} must have shape ({dim},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ControllerError(f"{what} must be finite, got {arr}")
    return arr


def finite_time(t: Any, what: str = "time t", error: type[Exception] = ControllerError) -> float:
    """``t`` [s] as a finite float; ``error`` naming ``what`` for a value that is not a real
    number or not finite (the one check of a time given to a reference or the controller)."""
    try:
        tf = float(t)
    except (TypeError, ValueError) as exc:
        raise error(f"{what} must be a real number, got {t!r}") from exc
    if not math.isfinite(tf):
        raise error(f"{what} must be finite, got {t!r}")
    return tf


def _times(times, what: str) -> np.ndarray:
    ts = _vector(times, what)
    if ts.size < 2:
        raise ControllerError(f"{what} needs at least two time points, got {ts.size}")
    if np.any(np.diff(ts) <= 0):
        raise ControllerError(f"{what} must be strictly increasing, got {ts}")
    return ts


def _samples(values, what: str, count: int, dim: int | None) -> np.ndarray:
    try:
        arr = np.array(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ControllerError(f"{what} must be an array of numbers") from exc
    if arr.ndim == 1:
        arr = arr.reshape(-1, 1)
    expected = f"({count}, {dim if dim is not None else 'dim'})"
    if arr.ndim != 2 or arr.shape[0] != count or (dim is not None and arr.shape[1] != dim):
        raise ControllerError(f"{what} must have shape {expected}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ControllerError(f"{what} must be finite")
    return arr


def quintic_coefficients(
    T: float,
    x0: np.ndarray,
    v0: np.ndarray,
    a0: np.ndarray,
    x1: np.ndarray,
    v1: np.ndarray,
    a1: np.ndarray,
) -> np.ndarray:
    """Coefficients c (6, dim) of x(tau) = sum_k c_k tau^k on [0, T] matching x, xdot, xddot at
    both ends (quintic Hermite interpolation). Rest-to-rest (v = a = 0 at both ends) gives the
    minimum-jerk profile x0 + (x1 - x0)(10 s^3 - 15 s^4 + 6 s^5), s = tau / T."""
    dx = x1 - x0
    c0, c1, c2 = x0, v0, 0.5 * a0
    c3 = (20 * dx - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T**2) / (2 * T**3)
    c4 = (-30 * dx + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T**2) / (2 * T**4)
    c5 = (12 * dx - 6 * (v1 + v0) * T - (a0 - a1) * T**2) / (2 * T**5)
    return np.array([c0, c1, c2, c3, c4, c5])


def _eval_quintic(c: np.ndarray, tau: Any, ops: ArrayOps) -> ReferenceSample:
    """x, xdot, xddot of sum_k c_k tau^k (c: (6, dim)); NumPy or CasADi tau."""
    cs = [ops.constant(ck) for ck in c]
    pw = [1.0, tau, tau**2, tau**3, tau**4, tau**5]
    x = sum(pw[k] * cs[k] for k in range(6))
    xdot = sum(k * pw[k - 1] * cs[k] for k in range(1, 6))
    xddot = sum(k * (k - 1) * pw[k - 2] * cs[k] for k in range(2, 6))
    return ReferenceSample(x, xdot, xddot)


class Reference(ABC):
    """A desired trajectory of one task: ``evaluate(t) -> ReferenceSample``, each entry (dim,).

    Subclasses implement :meth:`sample`; ``traceable`` says whether the compiled controller
    backend may trace it with a symbolic t (module docstring)."""

    dim: int
    #: True if :meth:`sample` is written with operations CasADi can trace (eelume.ops).
    traceable: ClassVar[bool] = True

    @abstractmethod
    def sample(self, t: Any) -> ReferenceSample:
        """(x_d, xdot_d, xddot_d) at time t [s]: a float (NumPy arrays out) or, when traced, a
        CasADi symbol (CasADi columns out)."""

    def evaluate(self, t: float) -> ReferenceSample:
        """(x_d, xdot_d, xddot_d) at time ``t`` [s]; raises ControllerError for a non-finite t."""
        return self.sample(finite_time(t))

    def __call__(self, t: float) -> ReferenceSample:
        """The sample at ``t`` (as :meth:`evaluate`)."""
        return self.evaluate(t)


class ConstantReference(Reference):
    """x_d(t) = x (a set point), xdot_d = xddot_d = 0."""

    def __init__(self, x, *, dim: int | None = None) -> None:
        self.x = _vector(x, "constant reference x", dim)
        self.dim = self.x.size

    def sample(self, t: Any) -> ReferenceSample:
        """The constant, with zero velocity and acceleration."""
        ops = ops_for(t)
        return ReferenceSample(ops.constant(self.x), ops.zeros(self.dim), ops.zeros(self.dim))


class PiecewiseQuinticReference(Reference):
    """Rest-to-rest quintic moves through knots (times t_k, points x_k).

    On [t_k, t_{k+1}] the reference moves from x_k to x_{k+1} along the minimum-jerk quintic (zero
    velocity and acceleration at both knots), so it is C^2 everywhere; equal consecutive points are
    holds. Before t_0 it holds x_0, after the last knot the last point.
    """

    def __init__(self, times, points, *, dim: int | None = None) -> None:
        self.times = _times(times, "knot times")
        self.points = _samples(points, "knot points", self.times.size, dim)
        self.dim = self.points.shape[1]
        zero = np.zeros(self.dim)
        self._coeffs = [
            quintic_coefficients(t1 - t0, x0, zero, zero, x1, zero, zero)
            for t0, t1, x0, x1 in zip(
                self.times[:-1], self.times[1:], self.points[:-1], self.points[1:], strict=True
            )
        ]

    @classmethod
    def from_moves(
        cls,
        x0,
        moves: Sequence[tuple[float, Sequence[float] | np.ndarray]],
        *,
        t0: float = 0.0,
        dim: int | None = None,
    ) -> PiecewiseQuinticReference:
        """Start at ``x0`` at time ``t0`` and perform each ``(duration, target)`` in turn; a move
        whose target equals the current point is a hold. Durations must be positive."""
        x0 = _vector(x0, "initial point x0", dim)
        times, points = [finite_time(t0, "start time t0")], [x0]
        for k, move in enumerate(moves):
            try:
                duration, target = move
            except (TypeError, ValueError) as exc:
                raise ControllerError(f"move {k} must be a (duration, target) pair") from exc
            duration = finite_time(duration, f"move {k} duration")
            if duration <= 0:
                raise ControllerError(f"move {k} duration must be positive, got {duration}")
            times.append(times[-1] + duration)
            points.append(_vector(target, f"move {k} target", x0.size))
        if len(moves) == 0:
            raise ControllerError("from_moves needs at least one (duration, target) move")
        return cls(times, points)

    def sample(self, t: Any) -> ReferenceSample:
        """Segment k on [t_k, t_{k+1}), x_0 up to t_0, the last point from the last knot on;
        written with ``ops.where`` so that the compiled backend traces it."""
        ops = ops_for(t)
        times = self.times
        x, xdot, xddot = ops.constant(self.points[-1]), ops.zeros(self.dim), ops.zeros(self.dim)
        for k in reversed(range(len(self._coeffs))):
            seg = _eval_quintic(self._coeffs[k], t - float(times[k]), ops)
            inside = t < float(times[k + 1])
            x = ops.where(inside, seg.x, x)
            xdot = ops.where(inside, seg.xdot, xdot)
            xddot = ops.where(inside, seg.xddot, xddot)
        before = t <= float(times[0])
        zero = ops.zeros(self.dim)
        return ReferenceSample(
            ops.where(before, ops.constant(self.points[0]), x),
            ops.where(before, zero, xdot),
            ops.where(before, zero, xddot),
        )


class QuinticReference(PiecewiseQuinticReference):
    """One smooth point-to-point move: x0 until t0, minimum-jerk quintic to x1 over [t0, t1]
    (zero velocity and acceleration at both ends), x1 afterwards."""

    def __init__(self, x0, x1, t0: float, t1: float, *, dim: int | None = None) -> None:
        x0 = _vector(x0, "start point x0", dim)
        x1 = _vector(x1, "end point x1", x0.size)
        t0, t1 = finite_time(t0, "start time t0"), finite_time(t1, "end time t1")
        if not t1 > t0:
            raise ControllerError(f"end time t1 = {t1} must be after start time t0 = {t0}")
        super().__init__([t0, t1], [x0, x1])


class SampledReference(Reference):
    """A reference interpolated from samples at strictly increasing times.

    - only ``x``: a C^2 cubic spline (not-a-knot), derivatives from the spline;
    - ``x`` and ``xdot``: a cubic Hermite spline (matches x, xdot at the samples);
    - ``x``, ``xdot`` and ``xddot``: a quintic Hermite spline (matches all three).

    ``x`` (and ``xdot``, ``xddot``) have shape (K, dim) (or (K,) for dim 1). Outside
    [times[0], times[-1]], ``extrapolate="hold"`` returns the end sample's x with zero velocity
    and acceleration; ``extrapolate="error"`` raises ControllerError. Not traceable (SciPy
    splines): the compiled controller samples it in Python.
    """

    traceable = False

    def __init__(
        self,
        times,
        x,
        xdot=None,
        xddot=None,
        *,
        dim: int | None = None,
        extrapolate: Literal["hold", "error"] = "hold",
    ) -> None:
        if extrapolate not in ("hold", "error"):
            raise ControllerError(f"extrapolate must be 'hold' or 'error', got {extrapolate!r}")
        self.extrapolate = extrapolate
        self.times = _times(times, "sample times")
        K = self.times.size
        self.x = _samples(x, "sampled x", K, dim)
        self.dim = self.x.shape[1]
        if xddot is not None and xdot is None:
            raise ControllerError("sampled xddot given without xdot")
        self.xdot = None if xdot is None else _samples(xdot, "sampled xdot", K, self.dim)
        self.xddot = None if xddot is None else _samples(xddot, "sampled xddot", K, self.dim)
        if self.xdot is not None and self.xddot is not None:
            self._coeffs = [
                quintic_coefficients(
                    self.times[k + 1] - self.times[k],
                    self.x[k],
                    self.xdot[k],
                    self.xddot[k],
                    self.x[k + 1],
                    self.xdot[k + 1],
                    self.xddot[k + 1],
                )
                for k in range(K - 1)
            ]
            self._spline = None
        elif self.xdot is not None:
            self._spline = CubicHermiteSpline(self.times, self.x, self.xdot, axis=0)
        else:
            self._spline = CubicSpline(self.times, self.x, axis=0, bc_type="not-a-knot")

    def sample(self, t: Any) -> ReferenceSample:
        """x_d, xdot_d, xddot_d at ``t`` on the piecewise quintic."""
        if t < self.times[0] or t > self.times[-1]:
            if self.extrapolate == "error":
                raise ControllerError(
                    f"time t = {t} is outside the sampled reference's range "
                    f"[{self.times[0]}, {self.times[-1]}]"
                )
            end = 0 if t < self.times[0] else -1
            zero = np.zeros(self.dim)
            return ReferenceSample(self.x[end].copy(), zero, zero.copy())
        if self._spline is None:
            k = min(int(np.searchsorted(self.times, t, side="right")) - 1, self.times.size - 2)
            return _eval_quintic(self._coeffs[k], t - self.times[k], ops_for(t))
        s = self._spline
        return ReferenceSample(s(t), s(t, 1), s(t, 2))


class CallableReference(Reference):
    """Any ``f(t) -> (x_d, xdot_d, xddot_d)``; the result is checked (shape (dim,), finite) at
    every call and a bad result raises ControllerError. Not traceable (any Python): the compiled
    controller samples it in Python."""

    traceable = False

    def __init__(self, f: Callable[[float], Sequence], dim: int, *, name: str = "callable") -> None:
        if not callable(f):
            raise ControllerError(f"reference {name!r} is not callable")
        if not (isinstance(dim, (int, np.integer)) and dim > 0):
            raise ControllerError(f"reference {name!r}: dim must be a positive integer, got {dim}")
        self.f, self.dim, self.name = f, int(dim), name

    def sample(self, t: Any) -> ReferenceSample:
        """The callable's (x_d, xdot_d, xddot_d) at ``t``, checked."""
        out = self.f(t)
        if not (isinstance(out, (tuple, list)) and len(out) == 3):
            raise ControllerError(
                f"reference {self.name!r} must return a tuple (x_d, xdot_d, xddot_d), got {out!r}"
            )
        x, xdot, xddot = (
            _vector(val, f"reference {self.name!r} {what} at t = {t}", self.dim)
            for val, what in zip(out, ("x_d", "xdot_d", "xddot_d"), strict=True)
        )
        return ReferenceSample(x, xdot, xddot)


def as_reference(obj, dim: int, *, name: str = "task") -> Reference:
    """Coerce ``obj`` into a :class:`Reference` of dimension ``dim`` for task ``name``:
    a Reference is checked, a callable wrapped in :class:`CallableReference`, anything else taken
    as a constant set point. A dimension mismatch raises ControllerError naming the task."""
    if isinstance(obj, Reference):
        ref = obj
    elif callable(obj):
        ref = CallableReference(obj, dim, name=name)
    else:
        try:
            ref = ConstantReference(obj)
        except ControllerError as exc:
            raise ControllerError(f"task {name!r}: invalid constant reference: {exc}") from exc
    if ref.dim != dim:
        raise ControllerError(
            f"task {name!r}: reference has dimension {ref.dim}, the task has dimension {dim}"
        )
    return ref
