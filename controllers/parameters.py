"""The controller's numbers as the parameter input of its compiled step (:mod:`eelume.parameters`).

The compiled step of :class:`~controllers.controller.TaskPriorityController` is traced ONCE per
structure; its gains, eps and Assumption-4 thresholds -- like the controller model's masses,
inertias, added mass and damping (:meth:`eelume.model.VehicleModel.parameter_vector`) -- are
entries of its input ``p``. A controller with other numbers of the same structure
(:func:`controller_structure`) reuses the compiled step as it is: ``ctl.replace(gains=...)`` or
the next sample of a sweep costs no tracing and no compiler run.

Blocks (:func:`controller_parameters`), levels named by their task:

* ``gains.<task>.K``, ``gains.<task>.D`` -- K_i, D_i (symmetric; zeros of the given matrices
  stay structural: a diagonal gain costs m_i products) [task force units per m, rad, m/s, ...];
* ``gains.<task>.Lambda`` -- lambda_i of Lambda_i = lambda_i I [1/s], where the law has one;
* ``gains.<task>.K_S`` -- the diagonal of K_S,i [task force units], where the law has one;
* ``law.eps`` -- eps of sgn(s) ~ s / (|s| + eps), for a law with an ``eps`` attribute;
* ``singularity.sigma_min_squared``, ``singularity.inverse_condition_squared`` -- the fast
  Assumption-4 test's sigma_lim^2 and 1 / cond_lim^2 (:class:`~controllers.projectors.
  SingularityPolicy`).

What is NOT a parameter is structure and part of the key: the law's class and its other
attributes, the task stack (:meth:`tasks.TaskStack.structure`), the references that are traced
(their knots fold into the code; Python-sampled ones are inputs), the feedforward, force
feedback and the build options.
"""

from __future__ import annotations

import copy
import hashlib
from typing import TYPE_CHECKING, Any

import numpy as np

from controllers.gains import LevelGains
from eelume.parameters import Parameters, fingerprint, type_identity

if TYPE_CHECKING:
    from controllers.controller import TaskPriorityController
    from controllers.laws import ControlLaw

__all__ = [
    "controller_parameters",
    "controller_structure",
    "symbolic_parameters",
    "traced_law",
]

#: The law attributes that are parameters (everything else of a law is structure).
LAW_PARAMETERS = frozenset({"gains", "eps"})


def controller_parameters(ctl: TaskPriorityController) -> list[tuple[str, Any, bool]]:
    """The controller's own numbers as (name, value, symmetric) blocks (module doc)."""
    out: list[tuple[str, Any, bool]] = []
    for name, g in zip(ctl.names, ctl.law.gains, strict=True):
        out += [(f"gains.{name}.K", g.K, True), (f"gains.{name}.D", g.D, True)]
        if g.Lambda is not None:
            out.append((f"gains.{name}.Lambda", float(g.Lambda), False))
        if g.K_S is not None:
            out.append((f"gains.{name}.K_S", np.asarray(g.K_S, dtype=float), False))
    eps = getattr(ctl.law, "eps", None)
    if eps is not None:
        out.append(("law.eps", float(eps), False))
    policy = ctl.policy
    out.append(("singularity.sigma_min_squared", policy.min_singular_value**2, False))
    out.append(("singularity.inverse_condition_squared", policy.max_condition**-2.0, False))
    return out


def symbolic_parameters(ctl: TaskPriorityController) -> tuple[Parameters, dict[str, Any]]:
    """(the collector of the controller's blocks, their symbolic stand-ins by name)."""
    params = Parameters(f"TaskPriorityController ({ctl.law_name})")
    sym = {
        name: params.add(name, value, symmetric=symmetric)
        for name, value, symmetric in controller_parameters(ctl)
    }
    return params, sym


def traced_law(ctl: TaskPriorityController, sym: dict[str, Any]) -> ControlLaw:
    """A copy of the controller's law whose gains (and eps) are the symbols ``sym``: the law
    that the compiled step traces (its ``force`` is the user's, unchanged)."""
    law = copy.copy(ctl.law)
    gains = []
    for name, g in zip(ctl.names, ctl.law.gains, strict=True):
        gains.append(
            LevelGains(
                K=sym[f"gains.{name}.K"],
                D=sym[f"gains.{name}.D"],
                Lambda=sym.get(f"gains.{name}.Lambda") if g.Lambda is not None else None,
                K_S=sym.get(f"gains.{name}.K_S") if g.K_S is not None else None,
            )
        )
    law.gains = gains
    if "law.eps" in sym:
        law.eps = sym["law.eps"]  # type: ignore[attr-defined]
    return law


def _law_fingerprint(law: ControlLaw) -> Any:
    state = {k: v for k, v in vars(law).items() if k not in LAW_PARAMETERS}
    return (*type_identity(type(law)), fingerprint(state))


def controller_structure(ctl: TaskPriorityController, options: Any) -> str:
    """A digest of everything the compiled step's code depends on besides its numbers (module
    doc); ``options``: the build options (build, checks, diagnostics, ...)."""
    params = Parameters("layout", symbolic=False)
    for name, value, symmetric in controller_parameters(ctl):
        params.add(name, value, symmetric=symmetric)
    refs = [
        fingerprint(ref) if getattr(ref, "traceable", False) else ("sampled", ref.dim)
        for ref in ctl.references
    ]
    parts = (
        ctl.model.structure(),
        ctl.stack.structure(),
        [(*type_identity(type(t)), fingerprint(vars(t))) for t in ctl.stack.tasks],
        _law_fingerprint(ctl.law),
        ctl.law_name,
        refs,
        ctl.feedforward,
        ctl.compliant,
        ctl.force_feedback is not None,
        getattr(ctl.stack, "unit_norm_tol", None),  # a constant of the step's checks
        params.layout.key(),
        fingerprint(options),
    )
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:24]
