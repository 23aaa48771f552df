"""Actuator dynamics of the plant: first-order lag and rate limits (issue 12, item 2).

The paper assumes that every actuator produces its command at once ("the spike would be less
prevalent in the real system"). A real thruster's propeller and a real joint motor follow their
command with a lag and a limited rate. Per actuator j (thrusters, then joint motors, the order of
``VehicleModel.actuator_names``), with the actuator output u_j [N | N m], the setpoint
c_j (the allocated, saturated command ``Allocation.u_sat``, held over a step) and the error
e_j = c_j - u_j::

    du_j/dt = sat_{r_j}(e_j / T_j)        (sat_r(x) = max(-r, min(r, x)))

with the time constant T_j [s] (0: no lag) and the rate limit r_j [N/s | N m/s] (inf: none).
Without a rate limit this is the first-order lag u(t) = c + (u_0 - c) exp(-t / T); with it the
output moves at the rate r until |e| = r T and follows the exponential from there (the lag's own
rate |e| / T decreases as e decays, so the rate limit is only active in that first phase).

:meth:`ActuatorDynamics.step` integrates this EXACTLY over one step of length dt with c held
(closed form of both phases), and returns the output at the end of the step and its exact mean
over the step. The simulator holds that mean over the RKMK4 step of the rigid-body plant (so the
impulse of each actuator over the step is exact for the step's B), on either backend of the
plant (the compiled step takes the held commands as an input).
Because the output moves monotonically from u_0 towards c, it never leaves the interval between
them: a setpoint within the actuator limits keeps the output within them.

The parameters of a robot live in its sidecar (``[actuators.dynamics]`` of
``urdf/eelume.hydro.toml``, :class:`ActuatorDynamicsParameters`); the dynamics are OFF unless a
simulation asks for them (``Simulator(actuator_dynamics=plant.actuator_dynamics)``, or a
scenario's ``[actuator_dynamics]`` table), since the paper's study neglects them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from eelume.errors import ParameterError, ShapeError

__all__ = ["ActuatorDynamics", "ActuatorDynamicsParameters"]


def _check_time_constant(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
        raise ParameterError(f"{what} must be a number of seconds >= 0, got {value!r}")
    if not (math.isfinite(value) and value >= 0):
        raise ParameterError(f"{what} must be a finite number of seconds >= 0, got {value!r}")
    return float(value)


def _check_rate_limit(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
        raise ParameterError(f"{what} must be a number > 0 (inf: none), got {value!r}")
    if math.isnan(value) or not value > 0:
        raise ParameterError(f"{what} must be > 0 (inf: none), got {value!r}")
    return float(value)


@dataclass(frozen=True)
class ActuatorDynamicsParameters:
    """The sidecar's actuator dynamics, per group (``[actuators.dynamics]``; SI units).

    ``thruster_time_constant`` [s] and ``thruster_rate_limit`` [N/s] hold for every thruster,
    ``joint_time_constant`` [s] and ``joint_rate_limit`` [N m/s] for every joint motor.
    A time constant 0 means no lag, a rate limit ``inf`` no rate limit.
    """

    thruster_time_constant: float = 0.0
    thruster_rate_limit: float = math.inf
    joint_time_constant: float = 0.0
    joint_rate_limit: float = math.inf
    source: str = "<python>"

    def __post_init__(self) -> None:
        for name in ("thruster_time_constant", "joint_time_constant"):
            object.__setattr__(self, name, _check_time_constant(getattr(self, name), name))
        for name in ("thruster_rate_limit", "joint_rate_limit"):
            object.__setattr__(self, name, _check_rate_limit(getattr(self, name), name))

    def replace(self, **changes: Any) -> ActuatorDynamicsParameters:
        """A copy with some values changed (validated), e.g. a scenario's time constant."""
        unknown = set(changes) - {
            "thruster_time_constant",
            "thruster_rate_limit",
            "joint_time_constant",
            "joint_rate_limit",
        }
        if unknown:
            raise ParameterError(f"ActuatorDynamicsParameters: unknown value(s) {sorted(unknown)}")
        return replace(self, **changes)

    def for_actuators(self, n_thrusters: int, names: tuple[str, ...]) -> ActuatorDynamics:
        """The dynamics of the actuators ``names`` = thrusters (the first ``n_thrusters``), then
        joint motors."""
        n_joints = len(names) - n_thrusters
        if n_joints < 0:
            raise ParameterError(f"{n_thrusters} thrusters but only {len(names)} actuator names")
        return ActuatorDynamics(
            time_constant=np.concatenate(
                [
                    np.full(n_thrusters, self.thruster_time_constant),
                    np.full(n_joints, self.joint_time_constant),
                ]
            ),
            rate_limit=np.concatenate(
                [
                    np.full(n_thrusters, self.thruster_rate_limit),
                    np.full(n_joints, self.joint_rate_limit),
                ]
            ),
            names=tuple(names),
        )


@dataclass(frozen=True)
class ActuatorDynamics:
    """First-order lag with rate limit of n_u actuators (module doc).

    ``time_constant`` (n_u,) [s] >= 0 (0: no lag); ``rate_limit`` (n_u,) [N/s | N m/s] > 0
    (inf: none); ``names``: the actuators (documentation and error messages).
    """

    time_constant: np.ndarray
    rate_limit: np.ndarray
    names: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        T = np.array(self.time_constant, dtype=float, ndmin=1)
        r = np.array(self.rate_limit, dtype=float, ndmin=1)
        if T.ndim != 1 or r.shape != T.shape:
            raise ShapeError(
                f"ActuatorDynamics: time_constant {T.shape} and rate_limit {r.shape} must be "
                "vectors of the same length (one entry per actuator)"
            )
        if self.names and len(self.names) != T.size:
            raise ShapeError(f"ActuatorDynamics: {len(self.names)} names for {T.size} actuators")
        label = (lambda j: repr(self.names[j])) if self.names else (lambda j: str(j))
        for j in range(T.size):
            if not (math.isfinite(T[j]) and T[j] >= 0):
                raise ParameterError(
                    f"ActuatorDynamics: time constant of actuator {label(j)} must be a finite "
                    f"number of seconds >= 0, got {T[j]}"
                )
            if math.isnan(r[j]) or not r[j] > 0:
                raise ParameterError(
                    f"ActuatorDynamics: rate limit of actuator {label(j)} must be > 0 "
                    f"(inf: none), got {r[j]}"
                )
        T.setflags(write=False)
        r.setflags(write=False)
        object.__setattr__(self, "time_constant", T)
        object.__setattr__(self, "rate_limit", r)

    @property
    def n_u(self) -> int:
        return int(self.time_constant.size)

    @property
    def instantaneous(self) -> bool:
        """No lag and no rate limit on any actuator: the output is the setpoint."""
        return bool(np.all(self.time_constant == 0) and np.all(np.isinf(self.rate_limit)))

    def output(self, u: np.ndarray, setpoint: np.ndarray) -> np.ndarray:
        """The output just after a sample (its right limit) from the state ``u`` there: the
        state itself, except that an actuator without lag and rate limit jumps to the setpoint
        at once."""
        jumps = (self.time_constant == 0) & np.isinf(self.rate_limit)
        return np.where(jumps, setpoint, u) if jumps.any() else np.asarray(u, dtype=float)

    def step(self, u: np.ndarray, setpoint: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(u(dt), mean of u over [0, dt]) from the output ``u`` (n_u,) with the ``setpoint``
        (n_u,) held, by the exact solution of the module doc's equation."""
        u = np.asarray(u, dtype=float)
        c = np.asarray(setpoint, dtype=float)
        if u.shape != (self.n_u,) or c.shape != (self.n_u,):
            raise ShapeError(
                f"ActuatorDynamics.step: u {u.shape} and setpoint {c.shape} must be ({self.n_u},)"
            )
        e_end, e_mean = _error_decay(c - u, self.time_constant, self.rate_limit, float(dt))
        return c - e_end, c - e_mean


def _error_decay(
    e0: np.ndarray, T: np.ndarray, r: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """The error e = c - u after dt and its mean over [0, dt], for de/dt = -sat_r(e / T).

    Phase 1 (|e| > r T): |e| decreases at the rate r for t_1 = (|e_0| - r T) / r; phase 2: e
    decays as e_1 exp(-(t - t_1) / T) with |e_1| = r T (T = 0: e is 0 once reached). Entries
    with T = 0 and r = inf give exactly 0 (the output is the setpoint)."""
    sign = np.sign(e0)
    a = np.abs(e0)
    lag = T > 0
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        knee = np.where(lag, r * T, 0.0)  # |e| below which the lag sets the rate (r T; T = 0: 0)
        t1 = np.where(a > knee, (a - knee) / r, 0.0)  # length of the rate-limited phase
        lin = np.minimum(t1, dt)  # of which within this step
        a1 = np.where(lin > 0, a - r * lin, a)  # |e| at the end of phase 1
        area1 = np.where(lin > 0, a * lin - 0.5 * r * lin * lin, 0.0)  # integral of |e|
        rest = dt - lin  # time of phase 2 within the step
        x = -rest / np.where(lag, T, 1.0)
        a_end = np.where(lag, a1 * np.exp(x), np.where(rest > 0, 0.0, a1))
        area2 = np.where(lag, -a1 * T * np.expm1(x), 0.0)
    return sign * a_end, sign * ((area1 + area2) / dt)
