"""The ``"numpy"`` backend of :class:`~controllers.controller.TaskPriorityController`: the
readable step, the oracle of every test.

One step = the controller model's terms (one pass), the task stack's x, J, Jdot (one call),
the literal projector chain of :mod:`controllers.projectors` (11)-(18), (23)-(24), then per level
the law's F_i (26)/(28)/(33) and the coupling of (20), summed into tau of (19); the diagnostics
``tau_g`` (= g) and ``tau_level_i`` (= Jbar_i^T (F_i + coupling_i)) are its terms, tau = tau_g +
sum_i tau_level_i (the levels of ``Allocator(saturation="priority")``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from controllers.force_feedback import decoupled_forces, level_acceleration
from controllers.laws import LevelTerms
from controllers.projectors import ProjectorChain
from eelume.errors import ShapeError
from eelume.ops import NUMPY

if TYPE_CHECKING:
    from controllers.controller import TaskPriorityController

__all__ = ["NumpyStep"]


def level_law(
    ctl: TaskPriorityController,
    k: int,
    Mbar: np.ndarray,
    h: np.ndarray,
    ref: Any,
    x_tilde: np.ndarray,
    x_tilde_dot: np.ndarray,
    gamma_d: np.ndarray,
) -> tuple[np.ndarray, Any, Any]:
    """Level k's force F_k of the law ((26), (28) or (33), its shape checked), its sliding
    variable s_k and Lyapunov term V_k (41), from the level's Mbar_k (16), h_k = mu_kk +
    delta_kk (17), the reference sample ``ref`` (xdot, xddot) and the errors."""
    level = LevelTerms(
        Mbar=Mbar,
        h=h,
        x_tilde=x_tilde,
        x_tilde_dot=x_tilde_dot,
        xd_dot=ref.xdot,
        xd_ddot=ref.xddot,
        gamma_d=gamma_d,
        ops=NUMPY,
    )
    F_k = np.asarray(ctl.law.force(k, level), dtype=float)
    if F_k.shape != (ctl.dims[k],):
        raise ShapeError(
            f"law {ctl.law_name!r}: force of level {k + 1} ({ctl.names[k]!r}) has shape "
            f"{F_k.shape}, expected ({ctl.dims[k]},)"
        )
    s_k = ctl.law.sliding_variable(k, x_tilde, x_tilde_dot)
    return F_k, s_k, ctl.law.lyapunov(k, s_k, Mbar, x_tilde)


class NumpyStep:
    """tau of (19)-(20) at (t, q, v) with NumPy + the model's and the stack's own evaluation."""

    def __init__(self, ctl: TaskPriorityController) -> None:
        self.ctl = ctl
        self.chain: ProjectorChain | None = None
        self.last: dict[str, np.ndarray] = {}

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

        samples = [ref.evaluate(t) for ref in ctl.references]
        diag: dict[str, np.ndarray] = {"t": np.array(t)}
        tau = g.copy()
        V, forces = [], []
        # Remark 4 (controllers.force_feedback): measured tau^_ext decoupled per level (25)
        fb = ctl.force_feedback
        f_hat = (
            decoupled_forces(chain.Jbar_inv_blocks, fb.measure(t, q, v, ctl.nv))
            if fb is not None
            else None
        )
        # feedforward "actual": the higher levels' actual xdot_j and predicted xddot_j, top down
        xdot_act: list[np.ndarray] = []
        xddot_act: list[np.ndarray] = []
        for k in range(ctl.r):
            task = ctl.stack.tasks[k]
            x = np.asarray(state.x[k], dtype=float)
            ref = samples[k]
            x_tilde = np.asarray(task.error(x, ref.x), dtype=float)  # (10)
            x_tilde_dot = chain.xdot[k] - ref.xdot
            if ctl.feedforward == "desired" and k > 0:
                # gamma_i(xdot^aug_{i-1,d}, xddot^aug_{i-1,d}) of (23)-(24)
                xd_dot_aug = np.concatenate([s.xdot for s in samples[:k]])
                xd_ddot_aug = np.concatenate([s.xddot for s in samples[:k]])
                gamma_d = chain.gamma(k, xd_dot_aug, xd_ddot_aug)
            elif ctl.feedforward == "actual" and k > 0:
                # gamma_i(xdot^aug_{i-1}, xddot^aug_{i-1}) of the ACTUAL higher-level motion
                gamma_d = chain.gamma(k, np.concatenate(xdot_act), np.concatenate(xddot_act))
            else:
                gamma_d = np.zeros(ctl.dims[k])
            Mbar_k = chain.Mbar_blocks[k]
            h_k = chain.mu_block(k, k) + chain.delta_block(k, k)
            F_k, s_k, V_k = level_law(ctl, k, Mbar_k, h_k, ref, x_tilde, x_tilde_dot, gamma_d)

            # (20): off-diagonal coupling of level k with every other level j, actual v_j
            coupling = np.zeros(ctl.dims[k])
            for j in range(ctl.r):
                if j != k:
                    coupling += (chain.mu_block(k, j) + chain.delta_block(k, j)) @ chain.v_levels[j]
            # (19): tau += Jbar_i^T (F_i + [tau_mu + tau_delta]_i)
            feedback = np.zeros(ctl.dims[k])
            if f_hat is not None and not ctl.compliant[k]:
                feedback = -f_hat[k]  # Remark 4 (a): no external force on a non-compliant level
            tau_level = chain.Jbar_levels[k].T @ (F_k + coupling + feedback)
            tau += tau_level
            if ctl.feedforward == "actual":  # this level's acceleration by its loop (22)
                acting = F_k + (f_hat[k] if f_hat is not None and ctl.compliant[k] else 0.0)
                prev_dot = np.concatenate(xdot_act) if k else np.zeros(0)
                prev_ddot = np.concatenate(xddot_act) if k else np.zeros(0)
                xddot_k = level_acceleration(
                    Mbar_k,
                    h_k,
                    chain.v_levels[k],
                    acting,
                    chain.B[k],
                    chain.Bdot[k],
                    prev_dot,
                    prev_ddot,
                )
                xdot_act.append(chain.xdot[k])
                xddot_act.append(xddot_k)

            forces.append(F_k)
            V.append(V_k)
            n = k + 1  # paper's level number
            diag[f"x_d_{n}"] = ref.x
            diag[f"x_tilde_{n}"] = x_tilde
            diag[f"x_tilde_dot_{n}"] = x_tilde_dot
            diag[f"s_{n}"] = s_k
            diag[f"V_{n}"] = np.array(V_k)
            diag[f"F_{n}"] = F_k
            diag[f"gamma_d_{n}"] = gamma_d
            diag[f"sigma_min_{n}"] = np.array(chain.sigma_min[k])
            diag[f"tau_level_{n}"] = tau_level
            if f_hat is not None:
                diag[f"f_ext_hat_{n}"] = f_hat[k]
        diag["V"] = np.array(V)
        diag["sigma_min"] = chain.singular_values_min.copy()
        diag["cond_Jbar"] = np.array(chain.cond)
        diag["tau"] = tau.copy()
        diag["tau_g"] = g.copy()  # tau = tau_g + sum_i tau_level_i
        self.chain = chain
        self.last = diag
        return tau

    def diagnostics(self) -> dict[str, np.ndarray]:
        return {key: np.array(val, copy=True) for key, val in self.last.items()}
