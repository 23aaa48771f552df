"""Task-priority impedance control of the paper (Sections III-IV), NumPy reference implementation.

- :mod:`controllers.projectors` -- the projector chain (11)-(18), (23)-(24), Assumption 4 checks.
- :mod:`controllers.references` -- desired task trajectories x_d, xdot_d, xddot_d.
- :mod:`controllers.gains` -- per-level gains K_i, D_i, Lambda_i, K_S,i and their validation.
- :mod:`controllers.laws` -- the task forces F_i: impedance (26), sliding (28), sliding mode (33).
- :mod:`controllers.controller` -- :class:`TaskPriorityController`, the control law (19)-(20).
"""

from controllers.controller import TaskPriorityController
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
    "CallableReference",
    "ConstantReference",
    "LevelGains",
    "PiecewiseQuinticReference",
    "ProjectorChain",
    "QuinticReference",
    "Reference",
    "ReferenceSample",
    "SampledReference",
    "SingularityPolicy",
    "SingularityWarning",
    "TaskPriorityController",
    "as_reference",
    "smooth_sign",
]
