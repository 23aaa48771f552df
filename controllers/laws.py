"""The three task-level control forces F_i of the paper, Section IV (docs/control.md "Control law").

Each law maps the level-i quantities (:class:`LevelTerms`) to F_i (task force units: N for
position rows, N m for angle rows). With h_i = mu_ii + delta_ii and gamma_d = gamma_i built from
the desired higher-level motion (or zero when the feedforward is off):

- ``"impedance"`` -- equation (26):
      F_i = Mbar_i xddot_{i,d} + h_i xdot_{i,d} - D_i x~dot_i - K_i x~_i + gamma_d
- ``"sliding"`` -- equations (28)-(31):
      xdot_{i,r} = xdot_{i,d} - Lambda_i x~_i                                  (30)
      xddot_{i,r} = xddot_{i,d} - Lambda_i x~dot_i                             (30), d/dt
      s_i = xdot_i - xdot_{i,r} = x~dot_i + Lambda_i x~_i                       (29), (31)
      F_i = Mbar_i xddot_{i,r} + h_i xdot_{i,r} - D_i s_i - K_i x~_i + gamma_d  (28)
- ``"sliding_mode"`` -- equation (33): the sliding force minus K_S,i sgn(s_i), with the Lipschitz
  approximation sgn(s) ~ s / (|s| + eps) element-wise (paper Section VI, eps = 0.01 by default).

Lyapunov function (41): V_i = 1/2 s_i^T Mbar_i s_i + 1/2 x~_i^T K_i x~_i. For ``"impedance"``,
which has no sliding variable, s_i = x~dot_i + lambda_i x~_i if a Lambda was given and
s_i = x~dot_i otherwise (then V_i is the energy of the closed loop (38)).

Extension point, written once for both controller backends: a law is a :class:`ControlLaw`
subclass registered in :data:`LAWS`; its :meth:`~ControlLaw.force` receives a
:class:`LevelTerms` whose arrays are NumPy arrays (m_i,) on the ``"numpy"`` backend and CasADi
columns (m_i, 1) that the ``"compiled"`` backend traces ONCE at construction. Write it with the
operations both share (``+ - * @ .T``) and, for elementwise functions, ``terms.ops``
(:mod:`eelume.ops`: ``ops.abs``, ``ops.tanh``, ``ops.where``, ...). A law that cannot be traced
(it calls SciPy, converts an input to float, branches on values) makes the compiled backend
raise :class:`~eelume.errors.BackendError` naming the law; the compiled backend also checks,
at construction, that the traced law equals the NumPy evaluation on random inputs, so the two
backends never silently differ.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from controllers.gains import LevelGains, validate_gains
from eelume.errors import ControllerError
from eelume.ops import NUMPY, ArrayOps, ops_for

__all__ = [
    "LAWS",
    "ControlLaw",
    "ImpedanceLaw",
    "LevelTerms",
    "SlidingLaw",
    "SlidingModeLaw",
    "make_law",
    "smooth_sign",
]


@dataclass(frozen=True)
class LevelTerms:
    """What a law needs at level i (all in task coordinates of that level).

    Mbar: Mbar_i (16); h: mu_ii + delta_ii (17); x_tilde: x~_i = x_i - x_{i,d} (10);
    x_tilde_dot: xdot_i - xdot_{i,d}; xd_dot, xd_ddot: the desired velocity/acceleration;
    gamma_d: gamma_i of (23)-(24) evaluated on the desired higher-level motion (zeros if off);
    ops: the array namespace of these arrays (:data:`eelume.ops.NUMPY` or ``CASADI``).
    """

    Mbar: Any
    h: Any
    x_tilde: Any
    x_tilde_dot: Any
    xd_dot: Any
    xd_ddot: Any
    gamma_d: Any
    ops: ArrayOps = NUMPY


def smooth_sign(s: Any, eps: float) -> Any:
    """sgn(s) ~ s / (|s| + eps), element-wise (paper Section VI); NumPy or CasADi."""
    return s / (ops_for(s).abs(s) + eps)


class ControlLaw(ABC):
    """Base class: validated per-level gains, the sliding variable and the Lyapunov function."""

    name: ClassVar[str]
    needs_lambda: ClassVar[bool] = False
    needs_sliding_gain: ClassVar[bool] = False

    def __init__(
        self,
        gains: Sequence[LevelGains | Mapping[str, Any]] | Mapping[str, Any],
        dims: Sequence[int],
        names: Sequence[str],
    ) -> None:
        self.dims = tuple(int(m) for m in dims)
        self.names = tuple(names)
        self.gains = validate_gains(
            gains,
            self.dims,
            self.names,
            law=self.name,
            need_lambda=self.needs_lambda,
            need_sliding_gain=self.needs_sliding_gain,
        )

    def sliding_variable(self, k: int, x_tilde: Any, x_tilde_dot: Any) -> Any:
        """s_i = x~dot_i + lambda_i x~_i (29); s_i = x~dot_i when no Lambda is set (impedance)."""
        lam = self.gains[k].Lambda
        return x_tilde_dot if lam is None else x_tilde_dot + lam * x_tilde

    def lyapunov(self, k: int, s: Any, Mbar: Any, x_tilde: Any) -> Any:
        """V_i = 1/2 s^T Mbar_i s + 1/2 x~^T K_i x~  (41) (a float for NumPy inputs)."""
        V = 0.5 * (s.T @ (Mbar @ s)) + 0.5 * (x_tilde.T @ (self.gains[k].K @ x_tilde))
        return V if ops_for(V).symbolic else float(V)

    @abstractmethod
    def force(self, k: int, terms: LevelTerms) -> Any:
        """F_i (11)-(19) for 0-based level ``k`` [task force units], from ``terms`` only
        (NumPy or CasADi arrays: see the module docstring)."""


class ImpedanceLaw(ControlLaw):
    """Alternative 1, impedance / compliance control, equation (26)."""

    name = "impedance"

    def force(self, k: int, terms: LevelTerms) -> np.ndarray:
        """F_i of the impedance law (26)."""
        g = self.gains[k]
        return (
            terms.Mbar @ terms.xd_ddot
            + terms.h @ terms.xd_dot
            - g.D @ terms.x_tilde_dot
            - g.K @ terms.x_tilde
            + terms.gamma_d
        )


class SlidingLaw(ControlLaw):
    """Alternative 2, sliding variable, equations (28)-(31)."""

    name = "sliding"
    needs_lambda = True

    def force(self, k: int, terms: LevelTerms) -> np.ndarray:
        """F_i of the sliding-variable law (28), with xdot_r, xddot_r of (30)."""
        g = self.gains[k]
        xr_dot = terms.xd_dot - g.Lambda * terms.x_tilde  # (30)
        xr_ddot = terms.xd_ddot - g.Lambda * terms.x_tilde_dot  # (30), differentiated
        s = terms.x_tilde_dot + g.Lambda * terms.x_tilde  # (29) = (31)
        return (
            terms.Mbar @ xr_ddot + terms.h @ xr_dot - g.D @ s - g.K @ terms.x_tilde + terms.gamma_d
        )  # (28)


class SlidingModeLaw(SlidingLaw):
    """Alternative 3, sliding mode, equation (33): (28) - K_S,i sgn(s_i), sgn smoothed by eps."""

    name = "sliding_mode"
    needs_sliding_gain = True

    def __init__(
        self,
        gains: Sequence[LevelGains | Mapping[str, Any]] | Mapping[str, Any],
        dims: Sequence[int],
        names: Sequence[str],
        *,
        eps: float = 0.01,
    ) -> None:
        if not (isinstance(eps, (int, float)) and math.isfinite(eps) and eps > 0):
            raise ControllerError(
                f"sliding_mode: eps of sgn(s) ~ s/(|s|+eps) must be > 0, got {eps!r}"
            )
        self.eps = float(eps)
        super().__init__(gains, dims, names)

    def force(self, k: int, terms: LevelTerms) -> np.ndarray:
        """F_i of the sliding-mode law (33): (28) minus K_S,i sgn(s_i), the sign smoothed."""
        s = self.sliding_variable(k, terms.x_tilde, terms.x_tilde_dot)
        return super().force(k, terms) - self.gains[k].K_S * smooth_sign(s, self.eps)  # (33)


LAWS: dict[str, type[ControlLaw]] = {
    "impedance": ImpedanceLaw,
    "sliding": SlidingLaw,
    "sliding_mode": SlidingModeLaw,
}


def make_law(
    name: str,
    gains: Sequence[LevelGains | Mapping[str, Any]] | Mapping[str, Any],
    dims: Sequence[int],
    names: Sequence[str],
    *,
    eps: float = 0.01,
) -> ControlLaw:
    """The law called ``name`` ("impedance", "sliding", "sliding_mode") with validated gains."""
    if name not in LAWS:
        raise ControllerError(f"unknown control law {name!r}; choose one of {sorted(LAWS)}")
    if name == "sliding_mode":
        return SlidingModeLaw(gains, dims, names, eps=eps)
    return LAWS[name](gains, dims, names)
