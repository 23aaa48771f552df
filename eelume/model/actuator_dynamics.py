"""Actuator dynamics of the plant: first-order lag and rate limits .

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

Propeller map (optional, ``propeller_map``). A thruster's physical state is then its propeller
speed n [rev/s] (revolutions per second, as in Fossen's propeller model T = rho D^4 K_T(J_a) |n| n,
Fossen, Handbook of Marine Craft Hydrodynamics and Motion Control, Wiley 2011; the bollard-pull
thrust, advance ratio J_a = 0, of the thruster models of Yoerger, Cooke & Slotine, IEEE J.
Oceanic Eng. 15(3), 1990, and Healey et al., IEEE J. Oceanic Eng. 20(4), 1995), and its thrust
is the map's output::

    T(n) = k_T |n| n   if |n| >= n_0,      T(n) = 0   if |n| < n_0     (dead-band)

with the thrust coefficient k_T = rho D^4 K_T(0) [N / (rev/s)^2] and the dead-band n_0 [rev/s]
(the speed below which the motor drive and the propeller give no usable thrust). The lag and the
rate limit above then act on n (T_j [s] the propeller speed's time constant, r_j [rev/s^2]), the
setpoint is the commanded thrust inverted through the map::

    n_c(c) = sign(c) sqrt(|c| / k_T)   if |c| >= T_0 = k_T n_0^2,      n_c(c) = 0   otherwise

A commanded thrust inside the dead-band's thrust T_0 gives ZERO speed (not the smallest speed
n_0 that leaves the dead-band, the dead-zone inverse of Tao & Kokotovic, Adaptive Control of
Systems with Actuator and Sensor Nonlinearities, Wiley 1996): a small command is lost, as on a
thruster without dead-band compensation, rather than rounded up to T_0 (which would make the
thrust chatter between -T_0 and T_0 around a zero command). The thrust held over a step is the
mean of T(n(t)) over the step by Simpson's rule on the exact n(t) (exact in the rate-limited
phase, where n is linear in t and T quadratic, unless n crosses the dead-band or 0 there).

Joint speed limits (optional, ``joint_speed_limits``): a joint motor is a voltage-limited
permanent-magnet DC motor (quasi-static: tau = (K_m / R)(V - K_b omega), |V| <= V_max; Spong,
Hutchinson & Vidyasagar, Robot Modeling and Control, Wiley 2006, ch. 6, actuator dynamics), so
its torque at the joint speed omega [rad/s] is bounded by the torque-speed line through the stall
torque tau_s at omega = 0 and zero at the no-load speed omega_0::

    -tau_s (1 + omega / omega_0) <= tau <= tau_s (1 - omega / omega_0)

In the driving direction that is tau_s (1 - |omega| / omega_0), zero at |omega| = omega_0 and a
braking torque (back-EMF) beyond; against the motion the bound lies beyond tau_s, which the
current (torque) limit of the allocation already bounds. omega_0 is the joint's URDF
``<limit velocity=...>``, tau_s its torque limit (``<limit effort=...>``). The bound is
evaluated at each sample with the speed there (omega_j = B_j^T v: actuator j's column of B
selects its joint velocity) and held over the step, like the commands; it cuts the actuator's
state (its torque, the motor current: no wind-up) and the torque held over the step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from eelume.errors import ParameterError, ShapeError

__all__ = ["ActuatorDynamics", "ActuatorDynamicsParameters", "ActuatorSample"]


def _check_rate_limit(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
        raise ParameterError(f"{what} must be a number > 0 (inf: none), got {value!r}")
    if math.isnan(value) or not value > 0:
        raise ParameterError(f"{what} must be > 0 (inf: none), got {value!r}")
    return float(value)


def _check_nonnegative(value: Any, what: str, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
        raise ParameterError(f"{what} must be a number >= 0 [{unit}], got {value!r}")
    if not (math.isfinite(value) and value >= 0):
        raise ParameterError(f"{what} must be a finite number >= 0 [{unit}], got {value!r}")
    return float(value)


def _check_flag(value: Any, what: str) -> bool:
    if not isinstance(value, bool):
        raise ParameterError(f"{what} must be true or false, got {value!r}")
    return value


_FIELDS = (
    "thruster_time_constant",
    "thruster_rate_limit",
    "joint_time_constant",
    "joint_rate_limit",
    "propeller_thrust_coefficient",
    "propeller_dead_band",
    "propeller_speed_rate_limit",
    "propeller_map",
    "joint_speed_limits",
)


@dataclass(frozen=True)
class ActuatorDynamicsParameters:
    """The sidecar's actuator dynamics, per group (``[actuators.dynamics]``; SI units).

    ``thruster_time_constant`` [s] and ``thruster_rate_limit`` [N/s] hold for every thruster,
    ``joint_time_constant`` [s] and ``joint_rate_limit`` [N m/s] for every joint motor.
    A time constant 0 means no lag, a rate limit ``inf`` no rate limit.

    The propeller map (``[actuators.dynamics.propeller]``, module doc):
    ``propeller_thrust_coefficient`` k_T [N/(rev/s)^2] (0: none given), ``propeller_dead_band``
    n_0 [rev/s], ``propeller_speed_rate_limit`` [rev/s^2] (inf: none). Used only with
    ``propeller_map=True``: the thrusters' lag (``thruster_time_constant``) and rate limit
    (``propeller_speed_rate_limit``, replacing ``thruster_rate_limit``) then act on the
    propeller speed. ``joint_speed_limits=True``: the joint motors' torque-speed line up to
    the joints' no-load speeds (the URDF's ``<limit velocity>``, given to :meth:`for_actuators`).
    Both are off unless a simulation asks for them (a scenario's ``[actuator_dynamics]``).
    """

    thruster_time_constant: float = 0.0
    thruster_rate_limit: float = math.inf
    joint_time_constant: float = 0.0
    joint_rate_limit: float = math.inf
    source: str = "<python>"
    propeller_thrust_coefficient: float = 0.0
    propeller_dead_band: float = 0.0
    propeller_speed_rate_limit: float = math.inf
    propeller_map: bool = False
    joint_speed_limits: bool = False

    def __post_init__(self) -> None:
        for name in ("thruster_rate_limit", "joint_rate_limit", "propeller_speed_rate_limit"):
            object.__setattr__(self, name, _check_rate_limit(getattr(self, name), name))
        for name, unit in (
            ("thruster_time_constant", "s"),
            ("joint_time_constant", "s"),
            ("propeller_thrust_coefficient", "N/(rev/s)^2"),
            ("propeller_dead_band", "rev/s"),
        ):
            object.__setattr__(self, name, _check_nonnegative(getattr(self, name), name, unit))
        for name in ("propeller_map", "joint_speed_limits"):
            object.__setattr__(self, name, _check_flag(getattr(self, name), name))
        if self.propeller_map and not self.propeller_thrust_coefficient > 0:
            raise ParameterError(
                "propeller_map needs propeller_thrust_coefficient > 0 [N/(rev/s)^2] (the "
                f"sidecar's [actuators.dynamics.propeller] thrust_coefficient; {self.source})"
            )

    def replace(self, **changes: Any) -> ActuatorDynamicsParameters:
        """A copy with some values changed (validated), e.g. a scenario's time constant."""
        unknown = set(changes) - set(_FIELDS)
        if unknown:
            raise ParameterError(f"ActuatorDynamicsParameters: unknown value(s) {sorted(unknown)}")
        return replace(self, **changes)

    def for_actuators(
        self,
        n_thrusters: int,
        names: tuple[str, ...],
        *,
        joint_speed_limit: np.ndarray | None = None,
        joint_torque_limit: np.ndarray | None = None,
    ) -> ActuatorDynamics:
        """The dynamics of the actuators ``names`` = thrusters (the first ``n_thrusters``), then
        joint motors. ``joint_speed_limit`` [rad/s] and ``joint_torque_limit`` [N m] (one per
        joint motor: the URDF's ``<limit velocity>`` and ``<limit effort>``) are needed with
        ``joint_speed_limits``."""
        n_joints = len(names) - n_thrusters
        if n_joints < 0:
            raise ParameterError(f"{n_thrusters} thrusters but only {len(names)} actuator names")
        speed = np.full(len(names), math.inf)
        stall = np.full(len(names), math.inf)
        if self.joint_speed_limits:
            for what, values in (
                ("joint_speed_limit [rad/s]", joint_speed_limit),
                ("joint_torque_limit [N m]", joint_torque_limit),
            ):
                if values is None or np.shape(values) != (n_joints,):
                    raise ShapeError(
                        f"joint_speed_limits needs {what} of each of the {n_joints} joint "
                        f"motors (the URDF's <limit velocity=... effort=...>), got {values!r}"
                    )
            speed[n_thrusters:] = np.asarray(joint_speed_limit, dtype=float)
            stall[n_thrusters:] = np.asarray(joint_torque_limit, dtype=float)
            for j in range(n_thrusters, len(names)):
                for what, value in (("<limit velocity>", speed[j]), ("<limit effort>", stall[j])):
                    if not (math.isfinite(value) and value > 0):
                        raise ParameterError(
                            f"joint_speed_limits: joint motor {names[j]!r} needs a finite URDF "
                            f"{what} > 0 (no-load speed [rad/s], stall torque [N m]), got {value}"
                        )
        mapped = self.propeller_map
        return ActuatorDynamics(
            time_constant=np.concatenate(
                [
                    np.full(n_thrusters, self.thruster_time_constant),
                    np.full(n_joints, self.joint_time_constant),
                ]
            ),
            rate_limit=np.concatenate(
                [
                    np.full(
                        n_thrusters,
                        self.propeller_speed_rate_limit if mapped else self.thruster_rate_limit,
                    ),
                    np.full(n_joints, self.joint_rate_limit),
                ]
            ),
            names=tuple(names),
            thrust_coefficient=np.concatenate(
                [
                    np.full(n_thrusters, self.propeller_thrust_coefficient if mapped else 0.0),
                    np.zeros(n_joints),
                ]
            ),
            dead_band=np.concatenate(
                [
                    np.full(n_thrusters, self.propeller_dead_band if mapped else 0.0),
                    np.zeros(n_joints),
                ]
            ),
            speed_limit=speed,
            stall_torque=stall,
        )


@dataclass(frozen=True)
class ActuatorSample:
    """What :meth:`ActuatorDynamics.sample` gives for one step: the actuator outputs ``u`` at
    the sample [N | N m], their mean ``u_mean`` over the step (held by the plant), the state at
    the next sample ``state_next`` (thrust or propeller speed [rev/s], torque), and the
    diagnostics to log (``propeller_speed`` of the mapped thrusters [rev/s], ``speed_limited``:
    the actuators whose torque the torque-speed line cut in this step)."""

    u: np.ndarray
    u_mean: np.ndarray
    state_next: np.ndarray
    diagnostics: dict[str, np.ndarray]


@dataclass(frozen=True)
class ActuatorDynamics:
    """First-order lag with rate limit of n_u actuators (module doc), optionally with the
    propeller map of the thrusters and the torque-speed line of the joint motors.

    ``time_constant`` (n_u,) [s] >= 0 (0: no lag); ``rate_limit`` (n_u,) [N/s | N m/s; rev/s^2
    for a mapped thruster] > 0 (inf: none); ``names``: the actuators (documentation and error
    messages); ``thrust_coefficient`` (n_u,) k_T [N/(rev/s)^2] >= 0 (0: no propeller map, the
    state is the force itself); ``dead_band`` (n_u,) n_0 [rev/s] >= 0 (only with a map);
    ``speed_limit`` (n_u,) no-load speed omega_0 [rad/s | m/s] > 0 (inf: none; not with a map);
    ``stall_torque`` (n_u,) tau_s [N m | N] > 0 (finite where a speed limit is). Left out (or
    empty): none.
    """

    time_constant: np.ndarray
    rate_limit: np.ndarray
    names: tuple[str, ...] = field(default_factory=tuple)
    thrust_coefficient: np.ndarray = field(default_factory=lambda: np.empty(0))
    dead_band: np.ndarray = field(default_factory=lambda: np.empty(0))
    speed_limit: np.ndarray = field(default_factory=lambda: np.empty(0))
    stall_torque: np.ndarray = field(default_factory=lambda: np.empty(0))
    _mapped: np.ndarray = field(init=False, repr=False, compare=False)
    _limited: np.ndarray = field(init=False, repr=False, compare=False)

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
        k = self._vector("thrust_coefficient", T.size, 0.0)
        n0 = self._vector("dead_band", T.size, 0.0)
        w0 = self._vector("speed_limit", T.size, math.inf)
        ts = self._vector("stall_torque", T.size, math.inf)
        for j in range(T.size):
            if not (math.isfinite(k[j]) and k[j] >= 0):
                raise ParameterError(
                    f"ActuatorDynamics: thrust coefficient of actuator {label(j)} must be a "
                    f"finite number >= 0 [N/(rev/s)^2] (0: no propeller map), got {k[j]}"
                )
            if not (math.isfinite(n0[j]) and n0[j] >= 0) or (n0[j] > 0 and k[j] == 0):
                raise ParameterError(
                    f"ActuatorDynamics: dead band of actuator {label(j)} must be a finite "
                    f"number >= 0 [rev/s], and 0 without a propeller map, got {n0[j]}"
                )
            if math.isnan(w0[j]) or not w0[j] > 0 or (math.isfinite(w0[j]) and k[j] > 0):
                raise ParameterError(
                    f"ActuatorDynamics: speed limit of actuator {label(j)} must be > 0 (inf: "
                    f"none) and inf for a thruster with a propeller map, got {w0[j]}"
                )
            if math.isfinite(w0[j]) and not (math.isfinite(ts[j]) and ts[j] > 0):
                raise ParameterError(
                    f"ActuatorDynamics: actuator {label(j)} has a speed limit ({w0[j]}) and "
                    f"needs a finite stall torque > 0, got {ts[j]}"
                )
        for name, a in (
            ("time_constant", T),
            ("rate_limit", r),
            ("thrust_coefficient", k),
            ("dead_band", n0),
            ("speed_limit", w0),
            ("stall_torque", ts),
        ):
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "_mapped", k > 0)
        object.__setattr__(self, "_limited", np.isfinite(w0))

    def _vector(self, name: str, n: int, default: float) -> np.ndarray:
        a = np.array(getattr(self, name), dtype=float, ndmin=1)
        if a.size == 0:
            return np.full(n, default)
        if a.shape != (n,):
            raise ShapeError(f"ActuatorDynamics: {name} {a.shape} must be ({n},) (per actuator)")
        return a

    @property
    def n_u(self) -> int:
        """The number of actuators."""
        return int(self.time_constant.size)

    @property
    def instantaneous(self) -> bool:
        """No lag and no rate limit on any actuator: the output is the setpoint."""
        return bool(np.all(self.time_constant == 0) and np.all(np.isinf(self.rate_limit)))

    @property
    def mapped(self) -> np.ndarray:
        """(n_u,) bool: the thrusters whose state is a propeller speed (module doc)."""
        return self._mapped

    @property
    def speed_limited(self) -> bool:
        """Some actuator has a torque-speed line: :meth:`sample` needs the actuator speeds."""
        return bool(self._limited.any())

    def thrust(self, n: np.ndarray) -> np.ndarray:
        """The actuator outputs [N | N m] of the states ``n`` (n_u,): T(n) = k_T |n| n outside
        the dead-band |n| < n_0 and 0 inside it for a mapped thruster, the state itself else."""
        n = np.asarray(n, dtype=float)
        if not self.mapped.any():
            return n
        k = self.thrust_coefficient
        t = np.where(np.abs(n) >= self.dead_band, k * np.abs(n) * n, 0.0)
        return np.where(self.mapped, t, n)

    def state_setpoint(self, u: np.ndarray) -> np.ndarray:
        """The state that gives the outputs ``u`` (n_u,): the map inverted for a mapped thruster
        (n_c = sign(c) sqrt(|c| / k_T), 0 for |c| < k_T n_0^2: module doc), ``u`` itself else."""
        u = np.asarray(u, dtype=float)
        if not self.mapped.any():
            return u
        k = np.where(self.mapped, self.thrust_coefficient, 1.0)
        t0 = k * self.dead_band**2
        n = np.where(np.abs(u) >= t0, np.sign(u) * np.sqrt(np.abs(u) / k), 0.0)
        return np.where(self.mapped, n, u)

    def torque_bounds(self, speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) of each actuator's output at the actuator ``speed`` (n_u,) [rad/s]: the
        torque-speed line -tau_s (1 + w / w_0) <= tau <= tau_s (1 - w / w_0) (module doc);
        -inf, inf without a speed limit."""
        w = np.asarray(speed, dtype=float)
        if w.shape != (self.n_u,):
            raise ShapeError(f"ActuatorDynamics: speed {w.shape} must be ({self.n_u},)")
        lim = self._limited
        ts, w0 = self.stall_torque, self.speed_limit
        with np.errstate(invalid="ignore"):
            ratio = np.where(lim, w / w0, 0.0)
            lo = np.where(lim, -ts * (1.0 + ratio), -math.inf)
            hi = np.where(lim, ts * (1.0 - ratio), math.inf)
        return lo, hi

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

    def sample(
        self,
        state: np.ndarray,
        setpoint: np.ndarray,
        dt: float,
        speed: np.ndarray | None = None,
    ) -> ActuatorSample:
        """One step of the actuators from their ``state`` (n_u,) at a sample with the allocated
        ``setpoint`` (n_u,) [N | N m] held over ``dt``; ``speed`` (n_u,): the actuator speeds
        B^T v [rad/s], needed with speed limits (:attr:`speed_limited`). Without a propeller
        map and speed limits this is :meth:`output` and :meth:`step` (the same numbers)."""
        mapped = self.mapped.any()
        c = self.state_setpoint(setpoint) if mapped else np.asarray(setpoint, dtype=float)
        x0 = self.output(state, c)
        diagnostics: dict[str, np.ndarray] = {}
        bounds = None
        if self.speed_limited:
            if speed is None:
                raise ParameterError(
                    "ActuatorDynamics.sample: these actuators have speed limits and need the "
                    "actuator speeds (speed = B^T v)"
                )
            bounds = self.torque_bounds(speed)
            cut = np.clip(x0, *bounds)
            limited = cut != x0
            x0 = cut  # the motor's torque (its current) itself is bounded: no wind-up
        x_next, x_mean = self.step(x0, c, dt)
        if mapped:
            x_mid = self.step(x0, c, 0.5 * dt)[0]
            u0 = self.thrust(x0)
            simpson = (u0 + 4.0 * self.thrust(x_mid) + self.thrust(x_next)) / 6.0
            u_mean = np.where(self.mapped, simpson, x_mean)
            diagnostics["propeller_speed"] = x0[self.mapped]
        else:
            u0, u_mean = x0, x_mean
        if bounds is not None:
            held = np.clip(u_mean, *bounds)
            diagnostics["speed_limited"] = limited | (held != u_mean)
            u_mean = held
        return ActuatorSample(u0, u_mean, x_next, diagnostics)

    def metadata(self) -> dict[str, Any]:
        """The parameters as lists (a result's ``metadata["actuator_dynamics"]``)."""
        out: dict[str, Any] = {
            "time_constant_s": self.time_constant.tolist(),
            "rate_limit": self.rate_limit.tolist(),
        }
        if self.mapped.any():
            out["thrust_coefficient_N_per_rps2"] = self.thrust_coefficient.tolist()
            out["dead_band_rps"] = self.dead_band.tolist()
        if self.speed_limited:
            out["speed_limit_rad_s"] = self.speed_limit.tolist()
            out["stall_torque_Nm"] = self.stall_torque.tolist()
        return out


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
