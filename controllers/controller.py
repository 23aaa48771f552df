"""The task-priority impedance controller: control law (19)-(20) of the paper.

    tau = g + tau_mu + tau_delta + sum_i Jbar_i^T F_i       (19)   (N_i J_i^T = Jbar_i^T)
    tau_mu    = sum_i Jbar_i^T sum_{j != i} mu_ij v_j       (20)   (actual v_j = Jbar_j zeta)
    tau_delta = sum_i Jbar_i^T sum_{j != i} delta_ij v_j    (20)

with F_i from one of the laws of :mod:`controllers.laws` ((26), (28), (33)). The controller uses
ITS OWN model (which may differ from the plant's: +10 % inertia, no d_N in the study): every
quantity above comes from ``model.terms(q, v)`` and ``stack.evaluate(q, v)``.

Top-down feedforward (CONTROL.md, option ``feedforward``):
- ``"desired"`` (default): every F_i contains gamma_i(xdot^aug_{i-1,d}, xddot^aug_{i-1,d}) of
  (23)-(24) built from the DESIRED motion of the higher levels (as in Dietrich & Ott's
  hierarchical tracking controller, the paper's ref. [13]); the top-down disturbance left in the
  closed loop of level i is -gamma_i(x~dot^aug_{i-1}, x~ddot^aug_{i-1}), driven only by the higher
  levels' tracking errors, and vanishes once they have converged.
- ``"off"``: no gamma term; the closed loop of level i is disturbed by
  -gamma_i(xdot^aug_{i-1}, xddot^aug_{i-1}).

Result: with an exact model and no external force, level i obeys
Mbar_i vdot_i + (mu_ii + delta_ii) v_i = F_i  (18)/(22).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np

from controllers.laws import LevelTerms, make_law
from controllers.projectors import ProjectorChain, SingularityPolicy
from controllers.references import Reference, as_reference
from eelume.errors import ControllerError, ShapeError, StateError

__all__ = ["TaskPriorityController"]


class TaskPriorityController:
    """Robust task-priority impedance controller (paper Section IV).

    Args:
        model: the controller's model: ``terms(q, v)`` returning ``M``, ``C``, ``D_L``
            (nv x nv) and ``g`` (nv,); attributes ``nq``, ``nv``.
        stack: the task stack: ``evaluate(q, v)`` returning lists ``x``, ``J``, ``Jdot``;
            ``tasks`` (``name``, ``dim``, ``error(x, x_d)``), ``dims``, ``names``; priority order.
        gains: per level, a :class:`~controllers.gains.LevelGains` or mapping (K, D, Lambda,
            K_S), as a sequence in priority order or a mapping task name -> gains.
        references: per task, a :class:`~controllers.references.Reference`, a callable
            ``t -> (x_d, xdot_d, xddot_d)`` or a constant array; sequence or mapping by name.
        law: ``"impedance"`` (26), ``"sliding"`` (28) or ``"sliding_mode"`` (33).
        feedforward: ``"desired"`` or ``"off"`` (see the module docstring).
        eps: smoothing of sgn(s) ~ s / (|s| + eps) for ``"sliding_mode"`` (default 0.01).
        singularity: :class:`~controllers.projectors.SingularityPolicy` for Assumption 4.

    Raises ControllerError at construction for Assumption 2 (sum m_i != nv), an unknown law or
    feedforward, invalid gains (naming level and gain) or references (naming the task).
    """

    def __init__(
        self,
        model: Any,
        stack: Any,
        gains: Sequence[Any] | Mapping[str, Any],
        references: Sequence[Any] | Mapping[str, Any],
        *,
        law: str = "sliding",
        feedforward: Literal["desired", "off"] = "desired",
        eps: float = 0.01,
        singularity: SingularityPolicy | None = None,
    ) -> None:
        for attr in ("terms", "nv", "nq"):
            if not hasattr(model, attr):
                raise ControllerError(f"the controller model has no attribute {attr!r}")
        for attr in ("evaluate", "tasks", "dims", "names"):
            if not hasattr(stack, attr):
                raise ControllerError(f"the task stack has no attribute {attr!r}")
        self.model, self.stack = model, stack
        self.nq, self.nv = int(model.nq), int(model.nv)
        self.dims = tuple(int(m) for m in stack.dims)
        self.names = tuple(str(name) for name in stack.names)
        self.r = len(self.dims)
        if self.r == 0:
            raise ControllerError("the task stack is empty")
        if len(self.names) != self.r or len(stack.tasks) != self.r:
            raise ControllerError(
                f"the task stack is inconsistent: dims {self.dims}, names {self.names}, "
                f"{len(stack.tasks)} tasks"
            )
        if sum(self.dims) != self.nv:
            raise ControllerError(
                f"Assumption 2: the task dimensions {dict(zip(self.names, self.dims, strict=True))}"
                f" sum to {sum(self.dims)}, the model has nv = {self.nv} degrees of freedom"
            )
        if feedforward not in ("desired", "off"):
            raise ControllerError(f"feedforward must be 'desired' or 'off', got {feedforward!r}")
        if not (isinstance(eps, (int, float)) and math.isfinite(eps) and eps > 0):
            raise ControllerError(f"eps of sgn(s) ~ s/(|s|+eps) must be > 0, got {eps!r}")
        if singularity is not None and not isinstance(singularity, SingularityPolicy):
            raise ControllerError("singularity must be a SingularityPolicy")
        self.feedforward = feedforward
        self.policy = singularity if singularity is not None else SingularityPolicy()
        self.law = make_law(law, gains, self.dims, self.names, eps=eps)
        self.law_name = law
        self.references = self._coerce_references(references)
        self.chain: ProjectorChain | None = None
        self._diagnostics: dict[str, np.ndarray] = {}

    def _coerce_references(self, references) -> list[Reference]:
        if isinstance(references, Mapping):
            unknown = [key for key in references if key not in self.names]
            missing = [name for name in self.names if name not in references]
            if unknown or missing:
                raise ControllerError(
                    f"references by task name: unknown {unknown}, missing {missing}; "
                    f"tasks are {list(self.names)}"
                )
            entries = [references[name] for name in self.names]
        else:
            if isinstance(references, (str, bytes)) or not isinstance(references, Sequence):
                raise ControllerError("references must be a sequence (one per task) or a mapping")
            entries = list(references)
            if len(entries) != self.r:
                raise ControllerError(
                    f"got {len(entries)} references, the task stack has {self.r} tasks "
                    f"{list(self.names)}"
                )
        return [
            as_reference(obj, dim, name=name)
            for obj, dim, name in zip(entries, self.dims, self.names, strict=True)
        ]

    def _check_state(self, t, q, v) -> tuple[float, np.ndarray, np.ndarray]:
        try:
            t = float(t)
        except (TypeError, ValueError) as exc:
            raise StateError(f"time t must be a real number, got {t!r}") from exc
        if not math.isfinite(t):
            raise StateError(f"time t must be finite, got {t}")
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        if q.shape != (self.nq,):
            raise ShapeError(f"q must have shape ({self.nq},), got {q.shape}")
        if v.shape != (self.nv,):
            raise ShapeError(f"v must have shape ({self.nv},), got {v.shape}")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise StateError("q and v must be finite")
        return t, q, v

    def command(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Generalized control force tau (nv,) of (19) at time t [s] and state (q, v = zeta).

        Deterministic (no internal state besides the stored diagnostics of the last call).
        """
        t, q, v = self._check_state(t, q, v)
        terms = self.model.terms(q, v)
        state = self.stack.evaluate(q, v)
        chain = ProjectorChain(
            terms.M,
            terms.C,
            terms.D_L,
            state.J,
            state.Jdot,
            v,
            policy=self.policy,
            names=self.names,
        )
        g = np.asarray(terms.g, dtype=float)
        if g.shape != (self.nv,):
            raise ShapeError(f"model g must have shape ({self.nv},), got {g.shape}")

        samples = [ref.evaluate(t) for ref in self.references]
        diag: dict[str, np.ndarray] = {"t": np.array(t)}
        tau = g.copy()
        V, forces = [], []
        for k in range(self.r):
            task = self.stack.tasks[k]
            x = np.asarray(state.x[k], dtype=float)
            ref = samples[k]
            x_tilde = np.asarray(task.error(x, ref.x), dtype=float)  # (10)
            x_tilde_dot = chain.xdot[k] - ref.xdot
            if self.feedforward == "desired" and k > 0:
                # gamma_i(xdot^aug_{i-1,d}, xddot^aug_{i-1,d}) of (23)-(24)
                xd_dot_aug = np.concatenate([s.xdot for s in samples[:k]])
                xd_ddot_aug = np.concatenate([s.xddot for s in samples[:k]])
                gamma_d = chain.gamma(k, xd_dot_aug, xd_ddot_aug)
            else:
                gamma_d = np.zeros(self.dims[k])
            Mbar_k = chain.Mbar_blocks[k]
            level = LevelTerms(
                Mbar=Mbar_k,
                h=chain.mu_block(k, k) + chain.delta_block(k, k),
                x_tilde=x_tilde,
                x_tilde_dot=x_tilde_dot,
                xd_dot=ref.xdot,
                xd_ddot=ref.xddot,
                gamma_d=gamma_d,
            )
            F_k = self.law.force(k, level)
            s_k = self.law.sliding_variable(k, x_tilde, x_tilde_dot)
            V_k = self.law.lyapunov(k, s_k, Mbar_k, x_tilde)

            # (20): off-diagonal coupling of level k with every other level j, actual v_j
            coupling = np.zeros(self.dims[k])
            for j in range(self.r):
                if j != k:
                    coupling += (chain.mu_block(k, j) + chain.delta_block(k, j)) @ chain.v_levels[j]
            # (19): tau += Jbar_i^T (F_i + [tau_mu + tau_delta]_i)
            tau += chain.Jbar_levels[k].T @ (F_k + coupling)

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
        diag["V"] = np.array(V)
        diag["sigma_min"] = chain.singular_values_min.copy()
        diag["cond_Jbar"] = np.array(chain.cond)
        diag["tau"] = tau.copy()
        self.chain = chain
        self._diagnostics = diag
        return tau

    def diagnostics(self) -> dict[str, np.ndarray]:
        """Quantities of the last :meth:`compute` (copies), levels numbered 1..r as in the paper:

        ``x_d_i``, ``x_tilde_i`` (10), ``x_tilde_dot_i``, ``s_i`` (29), ``V_i`` (41), ``F_i``,
        ``gamma_d_i`` (the feedforward gamma), ``sigma_min_i`` (smallest singular value of
        Jbar_i); ``V`` (r,), ``sigma_min`` (r,), ``cond_Jbar``, ``tau`` (nv,), ``t``.
        Empty before the first call.
        """
        return {key: np.array(val, copy=True) for key, val in self._diagnostics.items()}
