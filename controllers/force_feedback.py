"""External-force feedback, the paper's Remark 4 (derivation: docs/control.md section 10).

With a measured external generalized force tau^_ext (e.g. a wrist force/torque sensor,
tau^_ext = J_S^T W_meas) the controller can

(a) decouple it level by level, f^_ext,i = (Jbar^-T tau^_ext)_i = (Jbar^-1)_i^T tau^_ext
    (so tau^_ext = sum_i Jbar_i^T f^_ext,i, (25)), and add

        tau_ff = - sum_{i not in C} Jbar_i^T f^_ext,i                                   (19 + ff)

    to (19): the external force then acts only on the levels of the chosen compliant set C
    (default: the top level), where the specified compliance (38)/(40) is wanted;

(b) compensate the top-down disturbance with the ACTUAL motion of the higher levels
    (``feedforward="actual"`` of the controller): gamma_i(xdot^aug_{i-1}, xddot^aug_{i-1}) of
    (23)-(24) with the measured task velocities xdot_j = J_j zeta and the accelerations the closed
    loop (22) gives them,

        vdot_j = Mbar_j^-1 (F_j + [j in C] f^_ext,j - h_j v_j),
        xddot_j = vdot_j + B_j xddot^aug_{j-1} + Bdot_j xdot^aug_{j-1}    (d/dt of (13)),

    computed from the top: F_j of level j needs only the levels above it (no algebraic loop).

:class:`ExternalForceFeedback` is the controller option (``TaskPriorityController(...,
force_feedback=...)``); :class:`Remark4Terms` is the per-level bookkeeping of (a) and (b), written
once for NumPy arrays and CasADi SX (:mod:`eelume.ops`) and used by the controller's one level
loop (:func:`controllers._levels.level_loop`) on every projector chain and both backends (the
compiled step takes tau^_ext as one more input).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from eelume.errors import ControllerError, ShapeError, StateError
from eelume.ops import ArrayOps

__all__ = ["ExternalForceFeedback", "Remark4Terms"]

ExternalForceSource = Callable[[float, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class ExternalForceFeedback:
    """Remark 4's external-force feedback (module docstring).

    ``source(t, q, v) -> tau^_ext`` (nv,) [N, N m]: the measured external generalized force
    (``eelume.sim.force_sensor.ForceTorqueSensor.generalized_force``, or for exact sensing the
    simulator's own ``tau_ext``); ``compliant``: the names of the compliant levels C (default:
    the top level only); every other level gets -Jbar_i^T f^_ext,i.
    """

    source: ExternalForceSource
    compliant: Sequence[str] | None = None

    def __post_init__(self) -> None:
        if not callable(self.source):
            raise ControllerError(
                f"ExternalForceFeedback: source must be a callable (t, q, v) -> tau_ext, got "
                f"{self.source!r}"
            )
        if self.compliant is not None and (
            isinstance(self.compliant, str) or not isinstance(self.compliant, Sequence)
        ):
            raise ControllerError(
                "ExternalForceFeedback: compliant must be a sequence of task names, got "
                f"{self.compliant!r}"
            )

    def compliant_levels(self, names: Sequence[str]) -> tuple[bool, ...]:
        """Per level (priority order): is it compliant? ControllerError if the set is empty or
        names a task that is not in the stack."""
        if self.compliant is None:
            return tuple(k == 0 for k in range(len(names)))
        chosen = list(self.compliant)
        unknown = [c for c in chosen if c not in names]
        if unknown or not chosen:
            raise ControllerError(
                f"ExternalForceFeedback: the compliant levels {chosen} must name at least one "
                f"task of the stack {list(names)}" + (f"; unknown: {unknown}" if unknown else "")
            )
        return tuple(name in chosen for name in names)

    def measure(self, t: float, q: np.ndarray, v: np.ndarray, nv: int) -> np.ndarray:
        """tau^_ext (nv,) from the source, checked."""
        tau = np.asarray(self.source(t, q, v), dtype=float)
        if tau.shape != (nv,):
            raise ShapeError(
                f"ExternalForceFeedback: the source returned tau_ext of shape {tau.shape}, "
                f"expected ({nv},)"
            )
        if not np.all(np.isfinite(tau)):
            raise StateError(f"ExternalForceFeedback: non-finite tau_ext at t = {t:.6f} s")
        return tau


@dataclass
class Remark4Terms:
    """Remark 4 inside one controller step, level by level from the top, for NumPy arrays or
    CasADi SX (``ops``; vectors 1-D for NumPy, columns for SX).

    ``tau_ext``: the measured tau^_ext (nv) or None (no feedback (a): then every f^_ext,i = 0);
    ``compliant``: per level, is it in C; ``actual``: ``feedforward="actual"`` (b). Per level k
    the chain calls :meth:`external` (f^_ext,k from the Jbar^-1 column block, (25)), then, for
    k > 0 and (b), :meth:`higher_motion` (xdot^aug_{k-1}, xddot^aug_{k-1} of the ACTUAL motion,
    the arguments of gamma_k (23)-(24)), :meth:`feedback` (the term -f^_ext,k added to F_k in
    (19) when k is not in C) and :meth:`record` (xdot_k, and xddot_k by (22) with the force
    left on level k, from Mbar_k^-1 (16)): the equations of the module docstring."""

    ops: ArrayOps
    tau_ext: Any
    compliant: Sequence[bool]
    actual: bool
    f_ext: list[Any] = field(default_factory=list)
    xdot: list[Any] = field(default_factory=list)
    xddot: list[Any] = field(default_factory=list)

    def external(self, Jbar_inv_T: Callable[[Any], Any]) -> Any:
        """f^_ext,k = (Jbar^-1)_k^T tau^_ext (m_k) [task force units], ``Jbar_inv_T(tau)`` the
        chain's product with level k's column block of Jbar^-1; None without (a)."""
        f = None if self.tau_ext is None else Jbar_inv_T(self.tau_ext)
        self.f_ext.append(f)
        return f

    def higher_motion(self) -> tuple[Any, Any]:
        """(xdot^aug_{k-1}, xddot^aug_{k-1}) of the levels recorded so far (actual motion)."""
        return self.ops.concat(self.xdot), self.ops.concat(self.xddot)

    def feedback(self, k: int, F: Any) -> Any:
        """F_k plus Remark 4 (a)'s -f^_ext,k when level k is not compliant."""
        f = self.f_ext[k]
        return F if f is None or self.compliant[k] else F - f

    def record(
        self, k: int, Mbar_inv: Any, h: Any, v_k: Any, F: Any, B: Any, Bdot: Any, xdot_k: Any
    ) -> None:
        """Level k's actual xdot_k and its xddot_k by its closed loop (22) under F_k and the
        external force left on it ([k in C] f^_ext,k): vdot_k = Mbar_k^-1 (force - h_k v_k),
        xddot_k = vdot_k + B_k xddot^aug_{k-1} + Bdot_k xdot^aug_{k-1} (13); only for (b)."""
        if not self.actual:
            return
        f = self.f_ext[k]
        force = F + f if f is not None and self.compliant[k] else F
        xddot = Mbar_inv @ (force - h @ v_k)
        if k > 0:
            a, b = self.higher_motion()
            xddot = xddot + B @ b + Bdot @ a
        self.xdot.append(xdot_k)
        self.xddot.append(xddot)
