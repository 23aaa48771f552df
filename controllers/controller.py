"""The task-priority impedance controller: control law (19)-(20) of the paper.

    tau = g + tau_mu + tau_delta + sum_i Jbar_i^T F_i       (19)   (N_i J_i^T = Jbar_i^T)
    tau_mu    = sum_i Jbar_i^T sum_{j != i} mu_ij v_j       (20)   (actual v_j = Jbar_j zeta)
    tau_delta = sum_i Jbar_i^T sum_{j != i} delta_ij v_j    (20)

with F_i from one of the laws of :mod:`controllers.laws` ((26), (28), (33)), computed by one of
two backends (``backend="compiled" | "numpy"``, see :class:`TaskPriorityController`). The
controller uses
ITS OWN model (which may differ from the plant's: +10 % inertia, no d_N in the study): every
quantity above comes from ``model.terms(q, v)`` and ``stack.evaluate(q, v)``.

Top-down feedforward (docs/control.md, option ``feedforward``):

- ``"desired"`` (default): every F_i contains gamma_i(xdot^aug_{i-1,d}, xddot^aug_{i-1,d}) of
  (23)-(24) built from the DESIRED motion of the higher levels (as in Dietrich & Ott's
  hierarchical tracking controller, the paper's ref. [13]); the top-down disturbance left in the
  closed loop of level i is -gamma_i(x~dot^aug_{i-1}, x~ddot^aug_{i-1}), driven only by the higher
  levels' tracking errors, and vanishes once they have converged.
- ``"off"``: no gamma term; the closed loop of level i is disturbed by
  -gamma_i(xdot^aug_{i-1}, xddot^aug_{i-1}).
- ``"actual"`` (Remark 4 (b), :mod:`controllers.force_feedback`): gamma_i of the ACTUAL
  higher-level motion, xdot_j = J_j zeta and xddot_j predicted by the higher levels' closed loops
  (22) with the measured external force of ``force_feedback`` (zero without it); with an exact
  model and sensor the top-down disturbance vanishes even while a higher level is pushed off
  its reference (in contact). Both backends (the compiled step takes tau^_ext as an input).

External-force feedback (Remark 4 (a), option ``force_feedback``): with the measured tau^_ext
decoupled per level, f^_ext,i = (Jbar^-T tau^_ext)_i, tau gains -sum_{i not in C} Jbar_i^T
f^_ext,i: the external force acts only on the compliant levels C (docs/control.md section 10).

Result: with an exact model and no external force, level i obeys
Mbar_i vdot_i + (mu_ii + delta_ii) v_i = F_i  (18)/(22).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from controllers._chain import StructuredStep, structured_support
from controllers._compiled import CompiledStep
from controllers._compiled_chain import CompiledStructuredStep
from controllers._levels import FEEDFORWARDS
from controllers._numpy import NumpyStep
from controllers._step import Step, StepFusion, StepOptions
from controllers.force_feedback import ExternalForceFeedback
from controllers.laws import make_law
from controllers.projectors import ProjectorChain, SingularityPolicy
from controllers.protocols import (
    ControllerModel,
    SymbolicModel,
    SymbolicTaskStack,
    TaskStackLike,
    missing,
)
from controllers.references import Reference, as_reference, finite_time
from eelume.errors import BackendError, ControllerError, ShapeError, StateError

__all__ = ["BACKENDS", "StepOptions", "TaskPriorityController"]

#: The implementations of the controller step (the ``backend`` argument).
BACKENDS: tuple[str, ...] = ("compiled", "numpy")
#: How the projector chain is evaluated (the ``projectors`` argument).
PROJECTORS: tuple[str, ...] = ("dense", "structured", "auto")
#: ``projectors="auto"`` takes the structured chain from this many degrees of freedom on.
STRUCTURED_MIN_NV = 20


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
        feedforward: ``"desired"``, ``"off"`` or ``"actual"`` (see the module docstring).
        force_feedback: an :class:`~controllers.force_feedback.ExternalForceFeedback` (Remark 4:
            the measured external force removed from the non-compliant levels), or None.
            Both backends and both projector chains compute ``"actual"`` and
            ``force_feedback`` (the one level loop, :func:`controllers._levels.level_loop`; the
            compiled steps with tau^_ext as one more input; such a step is not fused into a
            compiled loop).
        eps: smoothing of sgn(s) ~ s / (|s| + eps) for ``"sliding_mode"`` (default 0.01).
        singularity: :class:`~controllers.projectors.SingularityPolicy` for Assumption 4.
        backend: how the step is computed, resolved once here. ``"compiled"`` (default): the
            whole step as ONE CasADi function built into C (:mod:`controllers._compiled`; the
            model must offer ``symbolic()`` and the stack ``symbolic``, see
            :mod:`controllers.protocols`). ``"numpy"``: the readable NumPy step
            (:mod:`controllers._numpy`), the oracle of the tests. Both evaluate the SAME law,
            task errors and references (written once, :mod:`eelume.ops`); they agree to 1e-8.
        options: a :class:`~controllers._step.StepOptions`: what only tunes how the step is
            computed -- ``build`` (how the compiled functions are built), ``checks``
            (Assumption 4 on the compiled backend: ``"fast"``, ``"exact"``, ``"off"``),
            ``diagnostics`` and ``whole_step`` (see there). ``build=``, ``checks=``,
            ``diagnostics=``, ``whole_step=`` given as keywords override its fields.
        projectors: ``"dense"`` (default) the literal chain of
            :class:`~controllers.projectors.ProjectorChain` (NumPy backend) or the compiled
            backend's whole step; ``"structured"`` the same equations in O(n^2) per level for a
            stack whose last level is a :class:`tasks.JointTask` (long snakes; same checks, a
            flagged step redone by the literal chain): on the NumPy backend
            :mod:`controllers._chain`, on the compiled backend :mod:`controllers._compiled_chain`
            (the model's ``composite_terms`` and LAPACK/BLAS around two compiled calls; the
            stack must offer ``symbolic``, the model need not; not with ``whole_step=False``);
            ``"auto"``: structured when the stack allows it and nv >= ``STRUCTURED_MIN_NV``,
            else dense. The choice is ``self.projectors``.

    Raises ControllerError at construction for Assumption 2 (sum m_i != nv), an unknown law,
    feedforward, backend or option, invalid gains (naming level and gain) or references
    (naming the task); BackendError if the compiled backend cannot take the model, the stack
    or an extension (a law, task error or reference it cannot trace), naming it.
    """

    def __init__(
        self,
        model: Any,
        stack: Any,
        gains: Sequence[Any] | Mapping[str, Any],
        references: Sequence[Any] | Mapping[str, Any],
        *,
        law: str = "sliding",
        feedforward: str = "desired",
        eps: float = 0.01,
        singularity: SingularityPolicy | None = None,
        backend: str = "compiled",
        build: str | None = None,
        checks: str | None = None,
        diagnostics: bool | None = None,
        whole_step: bool | None = None,
        force_feedback: ExternalForceFeedback | None = None,
        projectors: str = "dense",
        options: StepOptions | None = None,
    ) -> None:
        for attr in missing(model, ControllerModel):
            raise ControllerError(f"the controller model has no attribute {attr!r}")
        for attr in missing(stack, TaskStackLike):
            raise ControllerError(f"the task stack has no attribute {attr!r}")
        if backend not in BACKENDS:
            raise ControllerError(f"backend must be one of {BACKENDS}, got {backend!r}")
        self.options = StepOptions.merged(
            options, build=build, checks=checks, diagnostics=diagnostics, whole_step=whole_step
        )
        self.model, self.stack = model, stack
        self.nq, self.nv = int(model.nq), int(model.nv)
        self._q_shape, self._v_shape = (self.nq,), (self.nv,)
        self.dims, self.names = _levels_of(stack, self.nv)
        self.r = len(self.dims)
        if feedforward not in FEEDFORWARDS:
            raise ControllerError(
                f"feedforward must be 'desired', 'off' or 'actual', got {feedforward!r}"
            )
        if force_feedback is not None and not isinstance(force_feedback, ExternalForceFeedback):
            raise ControllerError(
                "force_feedback must be a controllers.ExternalForceFeedback, got "
                f"{force_feedback!r}"
            )
        self.force_feedback = force_feedback
        self.compliant = (
            force_feedback.compliant_levels(self.names)
            if force_feedback is not None
            else (True,) * self.r
        )
        if not (isinstance(eps, (int, float)) and math.isfinite(eps) and eps > 0):
            raise ControllerError(f"eps of sgn(s) ~ s/(|s|+eps) must be > 0, got {eps!r}")
        if singularity is not None and not isinstance(singularity, SingularityPolicy):
            raise ControllerError("singularity must be a SingularityPolicy")
        self.feedforward = feedforward
        self.policy = singularity if singularity is not None else SingularityPolicy()
        self.law = make_law(law, gains, self.dims, self.names, eps=eps)
        self.law_name = law
        self.references = self._coerce_references(references)
        self.backend = backend
        self._arguments = {
            "model": model,
            "stack": stack,
            "gains": list(self.law.gains),
            "references": list(self.references),
            "law": law,
            "feedforward": feedforward,
            "eps": eps,
            "singularity": self.policy,
            "backend": backend,
            "force_feedback": force_feedback,
            "projectors": projectors,
            "options": self.options,
        }
        self.projectors = self._resolve_projectors(projectors, self.options.whole_step)
        self._step: Step = _STEPS[(self.projectors, backend)](self)
        self._oracle: NumpyStep = self._step.oracle  # the literal step (every fallback's)

    def _resolve_projectors(self, projectors: str, whole_step: bool) -> str:
        """``"dense"`` or ``"structured"`` (the ``projectors`` argument, resolved once)."""
        if projectors not in PROJECTORS:
            raise ControllerError(f"projectors must be one of {PROJECTORS}, got {projectors!r}")
        if projectors == "dense":
            return "dense"
        why = structured_support(self)
        if self.backend != "numpy" and not whole_step:
            why = why or "whole_step=False (the compiled backend's NumPy chain) is dense"
        if projectors == "structured":
            if why is not None:
                raise ControllerError(f"projectors='structured' cannot take this stack: {why}")
            return "structured"
        return "structured" if why is None and self.nv >= STRUCTURED_MIN_NV else "dense"

    def replace(self, **changes: Any) -> TaskPriorityController:
        """A new controller with the same arguments except ``changes`` (e.g.
        ``ctl.replace(backend="numpy")`` for the oracle of the same configuration; the
        :class:`StepOptions` fields may be given by name, ``ctl.replace(build="function")``)."""
        valid = set(self._arguments) | set(_OPTION_FIELDS)
        unknown = sorted(set(changes) - valid)
        if unknown:
            raise ControllerError(f"replace: unknown argument(s) {unknown}; valid: {sorted(valid)}")
        return TaskPriorityController(**{**self._arguments, **changes})

    @property
    def build_option(self) -> str:
        """The ``build`` option ("auto", "codegen", "jit", "function") as given."""
        return self.options.build

    @property
    def build(self) -> str | None:
        """How the compiled step was built ("codegen", "jit", "function"); None for numpy."""
        return self._step.build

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
        t = finite_time(t, "time t", StateError)
        q, v = np.asarray(q), np.asarray(v)
        for name, x in (("q", q), ("v", v)):
            if x.dtype.kind not in "biuf":  # complex, strings, objects: never cast silently
                raise StateError(f"{name} must be real numbers, got dtype {x.dtype}")
        q, v = q.astype(float, copy=False), v.astype(float, copy=False)
        if q.shape != (self.nq,):
            raise ShapeError(f"q must have shape ({self.nq},), got {q.shape}")
        if v.shape != (self.nv,):
            raise ShapeError(f"v must have shape ({self.nv},), got {v.shape}")
        if not (np.isfinite(q).all() and np.isfinite(v).all()):
            raise StateError("q and v must be finite")
        return t, q, v

    def command(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Generalized control force tau (nv,) [N, N m] of (19) at time t [s], state (q, v = zeta).

        Deterministic (no internal state besides the diagnostics of the last call). ShapeError /
        StateError for a wrong shape or a non-finite input, on both backends. A step that checks
        the state itself (``checks_state``: the compiled whole step, inside its call) gets
        float64 arrays of the right shapes as they are; anything else is checked here first."""
        if (
            self._step.checks_state
            and type(q) is np.ndarray
            and type(v) is np.ndarray
            and q.shape == self._q_shape
            and v.shape == self._v_shape
            and q.dtype.char == "d"
            and v.dtype.char == "d"
            and isinstance(t, float)
        ):
            return self._step.command(t, q, v)
        t, q, v = self._check_state(t, q, v)
        return self._step.command(t, q, v)

    def fusion(self) -> StepFusion:
        """This controller's step for a compiled closed loop (``eelume.sim``'s fused loop): the
        compiled backend's SX step with its diagnostics layout, or (``function`` None) why it
        cannot be fused -- the NumPy backend, Python-sampled references, ``checks="exact"``,
        ``whole_step=False``."""
        return self._step.fusion()

    @property
    def chain(self) -> ProjectorChain | None:
        """The :class:`ProjectorChain` of the last step evaluated by the NumPy backend (every
        step of ``backend="numpy"``; the fallback steps of ``"compiled"``), None before."""
        return self._oracle.chain

    @property
    def fallbacks(self) -> int:
        """Steps the compiled backend or the structured chain handed to the literal NumPy step
        (flagged by the Assumption-4 checks, or not finite); 0 for the literal NumPy step."""
        return self._step.fallbacks

    def diagnostics(self) -> dict[str, np.ndarray]:
        """Quantities of the last :meth:`command`, levels numbered 1..r as in the paper.

        ``x_d_i``, ``x_tilde_i`` (10), ``x_tilde_dot_i``, ``s_i`` (29), ``V_i`` (41), ``F_i``,
        ``gamma_d_i`` (the feedforward gamma), ``sigma_min_i`` (smallest singular value of
        Jbar_i); ``V`` (r,), ``sigma_min`` (r,), ``cond_Jbar``, ``tau`` (nv,), ``t``;
        ``tau_g`` (= g) and ``tau_level_i`` = Jbar_i^T (F_i + coupling_i) (nv,), the terms of
        (19) per level, tau = tau_g + sum_i tau_level_i (priority-preserving saturation uses
        them). The compiled backend gives ``sigma_min*`` / ``cond_Jbar`` only with
        ``checks="exact"`` and only ``t`` and ``tau`` with ``diagnostics=False``. Empty before
        the first call.
        The arrays are never changed by later steps (copies, or views of a per-step block).
        """
        return self._step.diagnostics()


_OPTION_FIELDS = tuple(StepOptions.__dataclass_fields__)


def _levels_of(stack: Any, nv: int) -> tuple[tuple[int, ...], tuple[str, ...]]:
    """The task dimensions m_i and names of ``stack`` in priority order; ControllerError for
    an empty or inconsistent stack and for Assumption 2 (sum m_i != nv)."""
    dims = tuple(int(m) for m in stack.dims)
    names = tuple(str(name) for name in stack.names)
    if not dims:
        raise ControllerError("the task stack is empty")
    if len(names) != len(dims) or len(stack.tasks) != len(dims):
        raise ControllerError(
            f"the task stack is inconsistent: dims {dims}, names {names}, {len(stack.tasks)} tasks"
        )
    if sum(dims) != nv:
        raise ControllerError(
            f"Assumption 2: the task dimensions {dict(zip(names, dims, strict=True))}"
            f" sum to {sum(dims)}, the model has nv = {nv} degrees of freedom"
        )
    return dims, names


def _compiled_dense(ctl: TaskPriorityController) -> Step:
    """The compiled backend's whole step (or, ``whole_step=False``, its compiled terms)."""
    lacks = missing(ctl.model, SymbolicModel) + [
        f"stack.{a}" for a in missing(ctl.stack, SymbolicTaskStack)
    ]
    if lacks:
        raise BackendError(
            f"the compiled backend builds its CasADi twin from a model with symbolic() "
            f"(eelume.model.VehicleModel) and a stack with symbolic (tasks.TaskStack); "
            f"missing: {', '.join(lacks)}. Use backend='numpy' for other models."
        )
    return CompiledStep(ctl, ctl.options)


def _compiled_structured(ctl: TaskPriorityController) -> Step:
    """The structured chain with its algebra, law and checks compiled."""
    lacks = [f"stack.{a}" for a in missing(ctl.stack, SymbolicTaskStack)]
    if lacks:
        raise BackendError(
            "projectors='structured' on the compiled backend traces the stack's "
            f"symbolic (tasks.TaskStack); missing: {', '.join(lacks)}. Use "
            "backend='numpy'."
        )
    return CompiledStructuredStep(ctl, ctl.options)


#: The step of each (chain, evaluator): ``projectors`` (resolved) and ``backend``.
_STEPS: dict[tuple[str, str], Callable[[TaskPriorityController], Step]] = {
    ("dense", "numpy"): NumpyStep,
    ("dense", "compiled"): _compiled_dense,
    ("structured", "numpy"): StructuredStep,
    ("structured", "compiled"): _compiled_structured,
}
