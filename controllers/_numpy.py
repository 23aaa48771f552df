"""The ``"numpy"`` backend of :class:`~controllers.controller.TaskPriorityController`: the
readable step, the oracle of every test.

One step = the controller model's terms (one pass), the task stack's x, J, Jdot (one call),
the literal projector chain of :mod:`controllers.projectors` (11)-(18), (23)-(24), then the
controller's one level loop (:func:`controllers._levels.level_loop`, the same code every chain
and the compiled backend use): per level the law's F_i (26)/(28)/(33), the feedforward gamma_i,
Remark 4 and the coupling of (20), summed into tau of (19); the diagnostics
``tau_g`` (= g) and ``tau_level_i`` (= Jbar_i^T (F_i + coupling_i)) are its terms, tau = tau_g +
sum_i tau_level_i (the levels of ``Allocator(saturation="priority")``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from controllers._levels import LawTerms, Level, LevelLoop, level_loop
from controllers._step import StepFusion
from controllers.laws import LevelTerms
from controllers.projectors import ProjectorChain
from eelume.errors import ShapeError
from eelume.ops import NUMPY

if TYPE_CHECKING:
    from controllers.controller import TaskPriorityController

__all__ = ["NumpyStep", "checked_law", "level_diagnostics", "run_levels"]


def checked_law(ctl: TaskPriorityController) -> LawTerms:
    """(F_k, s_k, V_k) of the controller's law on NumPy arrays: F_k ((26), (28) or (33)) as a
    float array, its shape checked (ShapeError naming the law and the level), s_k (29) and
    V_k (41)."""
    law = ctl.law

    def terms(k: int, level: LevelTerms) -> tuple[np.ndarray, Any, Any]:
        F_k = np.asarray(law.force(k, level), dtype=float)
        if F_k.shape != (ctl.dims[k],):
            raise ShapeError(
                f"law {ctl.law_name!r}: force of level {k + 1} ({ctl.names[k]!r}) has shape "
                f"{F_k.shape}, expected ({ctl.dims[k]},)"
            )
        s_k = law.sliding_variable(k, level.x_tilde, level.x_tilde_dot)
        return F_k, s_k, law.lyapunov(k, s_k, level.Mbar, level.x_tilde)

    return terms


def level_diagnostics(
    t: float,
    x_d: list[np.ndarray],
    x_tilde: list[np.ndarray],
    out: LevelLoop,
    g: np.ndarray,
    sigma_min: np.ndarray,
    cond: float,
) -> dict[str, np.ndarray]:
    """The diagnostics of one step of the level loop ``out`` (levels numbered 1..r): x_d,
    x~, x~dot, s, V, F, gamma_d, sigma_min (of Jbar_i), tau_level (and f_ext_hat with Remark 4
    (a)) per level; ``V``, ``sigma_min``, ``cond_Jbar``, ``tau``, ``tau_g`` (= g) and ``t``."""
    diag: dict[str, np.ndarray] = {"t": np.array(t)}
    for k in range(len(x_d)):
        n = k + 1  # paper's level number
        diag[f"x_d_{n}"] = x_d[k]
        diag[f"x_tilde_{n}"] = x_tilde[k]
        diag[f"x_tilde_dot_{n}"] = out.x_tilde_dot[k]
        diag[f"s_{n}"] = out.s[k]
        diag[f"V_{n}"] = np.array(out.V[k])
        diag[f"F_{n}"] = out.F[k]
        diag[f"gamma_d_{n}"] = out.gamma_d[k]
        diag[f"sigma_min_{n}"] = np.array(sigma_min[k])
        diag[f"tau_level_{n}"] = out.tau_level[k]
        if out.f_ext:
            diag[f"f_ext_hat_{n}"] = out.f_ext[k]
    diag["V"] = np.array(out.V, dtype=float)
    diag["sigma_min"] = np.array(sigma_min, dtype=float)
    diag["cond_Jbar"] = np.array(cond)
    diag["tau"] = out.tau.copy()
    diag["tau_g"] = g.copy()  # tau = tau_g + sum_i tau_level_i
    return diag


def run_levels(
    ctl: TaskPriorityController,
    law: LawTerms,
    levels: Sequence[Level],
    g: np.ndarray,
    x: Sequence[np.ndarray],
    t: float,
    q: np.ndarray,
    v: np.ndarray,
) -> tuple[list[np.ndarray], list[np.ndarray], LevelLoop]:
    """The controller's level loop on NumPy arrays at time ``t`` [s] for the chain's ``levels``:
    the references sampled at t, the task errors x~_i = x_i (-) x_d,i of (10) from the stack's
    task values ``x``, the feedforward, and Remark 4's measured wrench when the controller has
    force feedback (at (q, v), q of size nq, v of size nv in the model's frames). ``g`` is the
    model's gravity/buoyancy term (nv,) and is copied, not written. Returns (x_d, x~, the loop's
    output), the NumPy chains' shared step (literal and structured)."""
    samples = [ref.evaluate(t) for ref in ctl.references]
    x_tilde = [  # (10)
        np.asarray(task.error(np.asarray(x_k, dtype=float), s.x), dtype=float)
        for task, x_k, s in zip(ctl.stack.tasks, x, samples, strict=True)
    ]
    fb = ctl.force_feedback  # Remark 4 (controllers.force_feedback)
    out = level_loop(
        NUMPY,
        levels,
        law,
        g.copy(),
        x_tilde,
        [s.xdot for s in samples],
        [s.xddot for s in samples],
        ctl.feedforward,
        None if fb is None else fb.measure(t, q, v, ctl.nv),
        ctl.compliant,
    )
    return [s.x for s in samples], x_tilde, out


class NumpyStep:
    """tau of (19)-(20) at (t, q, v) with NumPy + the model's and the stack's own evaluation:
    the literal chain's levels (:meth:`ProjectorChain.levels`) through the one level loop."""

    keep_diagnostics = True

    def __init__(self, ctl: TaskPriorityController) -> None:
        self.ctl = ctl
        self.chain: ProjectorChain | None = None
        self.last: dict[str, np.ndarray] = {}
        self.fallbacks = 0  # the literal chain is the oracle: nothing is handed on
        self.checks_state = False  # the controller checks the state first
        self.build: str | None = None  # nothing is compiled
        self._law = checked_law(ctl)

    @property
    def oracle(self) -> NumpyStep:
        """The literal step is its own oracle."""
        return self

    def fusion(self) -> StepFusion:
        """Not fused: the readable step runs in Python."""
        return StepFusion(None, reason="backend='numpy' (the readable step runs in Python)")

    def command(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        ctl = self.ctl
        terms = ctl.model.terms(q, v)
        state = ctl.stack.evaluate(q, v)
        chain = ProjectorChain(
            terms.M,
            terms.C,
            terms.D_L,
            state.J,
            state.Jdot,
            v,
            policy=ctl.policy,
            names=ctl.names,
        )
        g = np.asarray(terms.g, dtype=float)
        if g.shape != (ctl.nv,):
            raise ShapeError(f"model g must have shape ({ctl.nv},), got {g.shape}")
        x_d, x_tilde, out = run_levels(ctl, self._law, chain.levels(), g, state.x, t, q, v)
        diag = level_diagnostics(t, x_d, x_tilde, out, g, chain.singular_values_min, chain.cond)
        self.chain = chain
        self.last = diag
        return out.tau

    def diagnostics(self) -> dict[str, np.ndarray]:
        return {key: np.array(val, copy=True) for key, val in self.last.items()}
