"""Task-priority impedance control of the paper (Sections III-IV), on two backends.

One :class:`TaskPriorityController` computes the control law with ``backend="compiled"``
(generated C) or ``backend="numpy"`` (the readable oracle of the tests).

- :mod:`controllers.projectors` -- the projector chain (11)-(18), (23)-(24), Assumption 4 checks.
- :mod:`controllers.references` -- desired task trajectories x_d, xdot_d, xddot_d.
- :mod:`controllers.gains` -- per-level gains K_i, D_i, Lambda_i, K_S,i and their validation.
- :mod:`controllers.laws` -- the task forces F_i: impedance (26), sliding (28), sliding mode (33).
- :mod:`controllers.controller` -- :class:`TaskPriorityController`, the control law (19)-(20):
  a chain (``projectors=``) hands per level its terms to the one level loop
  (``controllers._levels``), evaluated by NumPy or traced (``backend=``).
- :mod:`controllers.actuation` -- :class:`~controllers.actuation.Actuation`, the control sample:
  the controller step with the allocation and saturation of its tau (one compiled call where it
  can be fused), used by every loop of the simulator and by the benchmarks.

Equation index (paper numbering; docs/control.md restates each one):

=========  ==========================================================================
(7)        ``ProjectorChain.J_aug``               augmented Jacobians J^aug_i
(11)       ``ProjectorChain.N``                   torque projectors N_i
(12)       ``ProjectorChain.Jbar_levels``         extended Jacobians Jbar_i = J_i N_i^T
(13)       ``ProjectorChain.v_levels``, ``.B``    v_i = Jbar_i zeta = xdot_i - B_i xdot^aug_{i-1}
(14)       ``ProjectorChain.Jbar``, ``.Jbardot``  v = Jbar zeta, vdot = Jbardot zeta + Jbar zetadot
(16)       ``ProjectorChain.Mbar_blocks``         Mbar_i = (Jbar_i M^-1 Jbar_i^T)^-1
(17)       ``ProjectorChain.mu``, ``.delta``      transformed Coriolis and linear damping
(23)-(24)  ``_levels.top_down``                  top-down coupling gamma_i = Gamma_i a + Psi_i b
(19)-(20)  ``_levels.level_loop``                tau = g + tau_mu + tau_delta + sum Jbar_i^T F_i
(26)       ``laws.ImpedanceLaw``                  impedance / compliance force
(28)-(31)  ``laws.SlidingLaw``                    sliding-variable force, s_i, xdot_{i,r}
(33)       ``laws.SlidingModeLaw``                sliding mode, sgn(s) ~ s / (|s| + eps)
(41)       ``laws.ControlLaw.lyapunov``           V_i = 1/2 s^T Mbar_i s + 1/2 x~^T K_i x~
Ass. 2     ``TaskPriorityController.__init__``    sum m_i = nv (ControllerError)
Ass. 4     ``projectors.SingularityPolicy``       sigma_min(Jbar_i), cond(Jbar)
=========  ==========================================================================
"""

from controllers.actuation import Actuation
from controllers.controller import StepOptions, TaskPriorityController
from controllers.force_feedback import ExternalForceFeedback
from controllers.gains import LevelGains
from controllers.laws import LAWS, smooth_sign
from controllers.projectors import ProjectorChain, SingularityPolicy, SingularityWarning
from controllers.references import (
    CallableReference,
    ConstantReference,
    PiecewiseQuinticReference,
    QuinticReference,
    Reference,
    ReferenceSample,
    SampledReference,
    as_reference,
)

__all__ = [
    "LAWS",
    "Actuation",
    "CallableReference",
    "ConstantReference",
    "ExternalForceFeedback",
    "LevelGains",
    "PiecewiseQuinticReference",
    "ProjectorChain",
    "QuinticReference",
    "Reference",
    "ReferenceSample",
    "SampledReference",
    "SingularityPolicy",
    "SingularityWarning",
    "StepOptions",
    "TaskPriorityController",
    "as_reference",
    "smooth_sign",
]
