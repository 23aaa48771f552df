"""What :class:`~controllers.controller.TaskPriorityController` asks of its step, and the
options that only tune how the compiled step is built.

:class:`Step` is the protocol every step satisfies (the literal NumPy step of
:mod:`controllers._numpy`, the structured one of :mod:`controllers._chain`, the compiled ones of
:mod:`controllers._compiled` and :mod:`controllers._compiled_chain`): the controller calls it
and never asks which class it is. :class:`StepOptions` holds the options that change how the
step is computed but never what it computes (results equal to rounding), validated once.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import casadi as ca
import numpy as np

from eelume.codegen import BUILDS
from eelume.errors import ControllerError
from eelume.parameters import ParameterLayout

__all__ = ["CHECKS", "Step", "StepFusion", "StepOptions"]

#: The Assumption-4 checks of the compiled step.
CHECKS: tuple[str, ...] = ("fast", "exact", "off")


class Step(Protocol):
    """One controller step: tau of (19)-(20) at (t, q, v) and what it leaves behind.

    ``fallbacks``: steps handed to the literal NumPy step (flagged by the Assumption-4
    checks, or not finite); ``build``: how the compiled code was built ("codegen", "jit",
    "function"), None for a step that compiles nothing; ``oracle``: the literal NumPy step
    (the step itself for ``backend="numpy", projectors="dense"``), whose ``chain`` is the
    last :class:`~controllers.projectors.ProjectorChain` it evaluated; ``checks_state``: True
    if :meth:`command` checks the finiteness and unit norms of the state itself (it is then
    given float64 arrays of the right shapes unchecked), False if it needs them checked."""

    checks_state: bool

    @property
    def fallbacks(self) -> int: ...

    @property
    def build(self) -> str | None: ...

    @property
    def oracle(self) -> Any: ...

    def command(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """tau (nv,) [N, N m] at time t [s] and the state (q, v), already checked."""

    def diagnostics(self) -> dict[str, np.ndarray]:
        """The quantities of the last :meth:`command` (TaskPriorityController.diagnostics)."""

    def fusion(self) -> StepFusion:
        """This step for a compiled closed loop, or why it cannot be fused."""


@dataclass(frozen=True)
class StepOptions:
    """The options that only tune how the step is computed (never what it computes).

    Attributes:
        build: ``"auto"`` / ``"codegen"`` / ``"jit"`` / ``"function"``: how the compiled
            backend's CasADi functions are built (:mod:`eelume.codegen`; ``"auto"`` falls back
            to CasADi's virtual machine, logged, without a C compiler).
        checks: Assumption 4 on the compiled backend: ``"fast"`` (a conservative test inside
            the compiled call; a flagged step is redone by the literal NumPy step), ``"exact"``
            (an SVD per step, also logged) or ``"off"``. The NumPy backend checks exactly.
        diagnostics: ``False``: the compiled backend keeps only ``t`` and ``tau``.
        whole_step: compiled backend only; ``False`` compiles the model terms and the tasks
            and runs the same chain and level loop in NumPy (for large n).

    ControllerError naming the option for a value that is not one of the above.
    """

    build: str = "auto"
    checks: str = "fast"
    diagnostics: bool = True
    whole_step: bool = True

    def __post_init__(self) -> None:
        if self.build not in BUILDS:
            raise ControllerError(f"build must be one of {BUILDS}, got {self.build!r}")
        if self.checks not in CHECKS:
            raise ControllerError(f"checks must be 'fast', 'exact' or 'off', got {self.checks!r}")
        for name in ("diagnostics", "whole_step"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ControllerError(f"{name} must be True or False, got {getattr(self, name)!r}")

    @classmethod
    def merged(cls, options: StepOptions | None, **given: Any) -> StepOptions:
        """``options`` (default: the defaults) with the keyword options that are not None
        (the controller's ``build=``, ``checks=``, ``diagnostics=``, ``whole_step=``)."""
        if options is not None and not isinstance(options, StepOptions):
            raise ControllerError(f"options must be a StepOptions, got {options!r}")
        base = {} if options is None else vars(options)
        return cls(**{**base, **{k: v for k, v in given.items() if v is not None}})


@dataclass(frozen=True)
class StepFusion:
    """What a compiled closed loop (:mod:`eelume.sim._fused`) needs to evaluate this controller's
    step inside its own generated code, or why it cannot (``trace`` None, ``reason``).

    ``trace()``: the SX step (q, v, t, x_d, xdot_d, xddot_d, p) -> (tau, diagnostics, Jbar_T,
    pivots), the same function this backend compiles (``p``: :attr:`parameters`), traced when
    first asked for (:attr:`function`): a closed loop whose library is already compiled never
    traces it; ``layout``: (key, start, stop, shape) of every logged diagnostic in its
    ``diagnostics`` output (``tau`` always); ``check_pivots``: a step whose pivots are not all
    > 0 must be redone by :meth:`controllers._compiled.CompiledStep.command` (which hands it to
    the NumPy backend, ``checks="fast"``)."""

    trace: Callable[[], ca.Function] | None
    layout: tuple[tuple[str, int, int, tuple | None], ...] = ()
    check_pivots: bool = False
    reason: str = ""
    #: ``adopt(t, diagnostics)``: make the ``diagnostics`` output of the step at t the
    #: controller's last diagnostics (what a call of ``command`` at t would have left)
    adopt: Callable[[float, np.ndarray], None] | None = None
    #: the value of ``function``'s last input ``p`` (the controller's numbers,
    #: :func:`step_parameters`)
    parameters: np.ndarray | None = None
    #: the digest of ``function``'s structure (:func:`controllers.parameters.
    #: controller_structure`): steps of one structure share ``function``
    structure: str = ""
    #: the names, shapes and sparsity of :attr:`parameters` (:func:`step_layout`)
    parameter_layout: ParameterLayout | None = None

    @property
    def fusable(self) -> bool:
        """Whether a compiled closed loop can hold this step (else :attr:`reason` says why)."""
        return self.trace is not None

    @property
    def function(self) -> ca.Function | None:
        """The SX step (``trace()``, traced now if not yet), None where not fusable."""
        return None if self.trace is None else self.trace()
