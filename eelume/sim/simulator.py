"""Fixed-step simulation of eq. (1) on the configuration manifold, closed by a controller.

The integrator is the one Runge-Kutta-Munthe-Kaas scheme of order 4 of
:mod:`eelume.sim.integrator` (fourth order for the free-flyer's SE(3) part as well).

Control, chosen per simulation:

* ``control_period = n * dt`` (default ``dt``): the controller is sampled at t_k and its
  actuator commands u are held (zero-order hold) over the period, as on a real vehicle; the
  generalized force of each stage is B(q_s) u;
* ``continuous=True``: the controller is evaluated at every integrator stage (the
  continuous-time control of the paper's analysis; strict-priority tests need it).

Actuation: ``"allocate"`` (default when the plant has actuators) maps the controller's tau to
thrusts and joint torques by least squares and saturates them; ``"direct"`` applies tau as is
(ideal actuators, no limits). With ``Allocator(saturation="priority")`` the levels of the
command are the controller's diagnostics ``tau_g``, ``tau_level_1..r`` and the per-level scales
are logged as the diagnostic ``level_scale`` (r + 1,) (1.0 = kept whole), with the null-space
shift ``null_shift`` (1,) and the actuators at a limit ``at_limit`` (n_u,).

Actuator dynamics (``actuator_dynamics=``,
:class:`~eelume.model.actuator_dynamics.ActuatorDynamics`, e.g. the sidecar's
``plant.actuator_dynamics``; default off, as in the paper): the allocated, saturated commands
become the setpoints of first-order lags with rate limits; the actuator outputs are part of the
simulated state (zero at t = 0: the actuators start at rest), advanced by the exact solution
over each step, and each RKMK4 step holds their exact mean over the step. The log ``u`` is then
the actuator output at each sample, ``tau_applied`` = B u, and the diagnostic ``u_setpoint``
the allocated command the actuators follow. It needs allocated
actuators and a sampled controller (not ``continuous=True``). With a propeller map the
thrusters' state is their propeller speed (diagnostic ``propeller_speed`` [rev/s]); with joint
speed limits the torque-speed line is evaluated at each sample's actuator speeds B^T v (the
diagnostic ``speed_limited`` (n_u,) marks the actuators it cut).

The plant computes by its own backend (``VehicleModel(..., backend=...)``): with zero-order hold
and no ``tau_ext`` every step is one :meth:`RKMK4.step <eelume.sim.integrator.RKMK4.step>` with
the commands held, which returns B(q_{k+1}) for the next allocation (for the compiled backend ONE
compiled call); otherwise (continuous control, or an external force that is a callback of the
state) the stages run here, with the same scheme and the model's terms and dynamics. The default
allocator follows the plant's backend. Both backends give the same results to rounding
(tests/test_sim_backends.py).

Loop: where the plant, the controller (``fusion()``) and the allocator all run compiled and
nothing in the loop is Python (no ``tau_ext``, ideal sensing, saturation ``"clip"`` or
``"scale"``), ``loop="auto"`` runs a long enough run (:data:`FUSE_MIN_STEPS`, or any after
:meth:`Simulator.prepare`) as ONE compiled call per 100 control periods
(:mod:`eelume.sim._fused`: the same three compiled functions, the same checks; a flagged period
is redone step by step here). Same results as the step-by-step loop to rounding
(tests/test_sim_fused.py); ``result.metadata["loop"]`` and ``["loop_reason"]`` say which ran.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Collection
from typing import Protocol, runtime_checkable

import numpy as np

from eelume.errors import (
    DivergenceError,
    ParameterError,
    ShapeError,
    SingularityError,
    StateError,
)
from eelume.model.actuator_dynamics import ActuatorDynamics
from eelume.model.actuators import Allocation, Allocator
from eelume.model.vehicle import VehicleModel
from eelume.progress import Progress
from eelume.sim._fused import FusedLoop, unfusable
from eelume.sim.integrator import RKMK4
from eelume.sim.logs import RunLog
from eelume.sim.result import SimulationResult
from eelume.sim.sensing import Sensing, Sensor

__all__ = ["FUSE_MIN_STEPS", "LOOPS", "Controller", "Simulator"]

#: How :meth:`Simulator.run` advances (module doc, "Loop").
LOOPS: tuple[str, ...] = ("auto", "fused", "stepwise")
#: ``loop="auto"`` fuses a run of at least this many steps (or any run after ``prepare()``):
#: building the fused library takes ~10-20 s on a cold cache (then it is loaded from the disk
#: cache in ~1 s), saving ~80 us of Python per step of the Eelume study.
FUSE_MIN_STEPS = 10_000

ExternalForce = Callable[[float, np.ndarray, np.ndarray], np.ndarray]


@runtime_checkable
class RecordedExternalForce(Protocol):
    """A ``tau_ext`` with a state and logs (e.g. :class:`eelume.sim.contact.Interaction`):
    ``reset()`` at the start of a run; ``record(t, q, v, **held)`` once per step, with the
    true state, before the controller is sampled there; it advances the force's state (friction
    anchors, sensor filters) and returns arrays logged in the result's diagnostics. ``held`` is
    the actuators' input held until t (:meth:`Simulator.held_input`: ``u`` the actuator outputs
    when allocating, else ``tau``; nothing before the first command), which a force sensor's
    inertial loads need."""

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray: ...

    def reset(self) -> None: ...

    def record(
        self,
        t: float,
        q: np.ndarray,
        v: np.ndarray,
        *,
        u: np.ndarray | None = None,
        tau: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]: ...


@runtime_checkable
class Controller(Protocol):
    """What the simulator needs of a controller: tau (nv,) [N, N m] at (t, q, v).

    A controller may also offer ``diagnostics() -> dict[str, np.ndarray]`` describing its
    last ``command``; the simulator logs it at every sample.
    """

    def command(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray: ...


class Simulator:
    """Simulate ``plant`` under ``controller`` with a fixed step ``dt`` [s] (see module doc).

    ``control_period``: the zero-order-hold period (a multiple of dt; default dt);
    ``continuous``: evaluate the controller at every stage instead; ``actuation``:
    ``"allocate"`` or ``"direct"``; ``allocator``: default ``Allocator(plant.actuator_limits,
    names=plant.actuator_names, backend=plant.backend)``; ``tau_ext(t, q, v)``: an external
    generalized force (nv,) -- one with ``reset()`` and ``record(t, q, v, **held)``
    (:class:`RecordedExternalForce`, e.g. :class:`eelume.sim.contact.Interaction`) is also
    advanced and logged once per sample; ``sensing``: what the controller sees
    (:class:`~eelume.sim.sensing.Sensing`: noise and delay; default the true state; the logs
    are always the true state); ``actuator_dynamics``: lag and rate limits of the actuators
    (default None: ideal actuators; see the module doc).

    ``loop``: ``"auto"`` (default: the fused compiled loop where :func:`~eelume.sim._fused.
    unfusable` finds nothing against it and the run pays for building it -- at least
    :data:`FUSE_MIN_STEPS` steps, or after :meth:`prepare` -- else step by step; the result's
    ``metadata["loop_reason"]`` says why not), ``"fused"`` (ParameterError with the reason if
    it cannot) or ``"stepwise"``.

    ``log_period``: the logging period [s], a multiple of dt (default dt: every step). A longer
    period logs every m-th step and keeps, per logged interval, the min and max of v and of the
    actuator signals and the count of saturated steps (:mod:`eelume.sim.logs`,
    ``result.intervals``); a run's duration must then be a whole number of logging periods.
    ``log_diagnostics``: the names of the controller's diagnostics to log (default None: all).

    ``max_log_bytes``: the most memory a run's logs may take (default 8 GiB); a longer run is
    refused before anything is allocated.
    """

    max_log_bytes: int = 8 * 2**30

    def __init__(
        self,
        plant: VehicleModel,
        controller: Controller | None = None,
        *,
        dt: float = 1e-3,
        control_period: float | None = None,
        continuous: bool = False,
        actuation: str | None = None,
        allocator: Allocator | None = None,
        tau_ext: ExternalForce | None = None,
        sensing: Sensing | None = None,
        loop: str = "auto",
        actuator_dynamics: ActuatorDynamics | None = None,
        log_period: float | None = None,
        log_diagnostics: Collection[str] | None = None,
    ) -> None:
        dt = _seconds(dt, "time step dt")
        if not (math.isfinite(dt) and dt > 0):
            raise ParameterError(f"time step dt must be a positive number of seconds, got {dt}")
        n_hold = _steps(control_period, dt, "control_period")
        self.log_every = _steps(log_period, dt, "log_period")
        if log_diagnostics is not None and (
            isinstance(log_diagnostics, str)
            or not all(isinstance(name, str) for name in log_diagnostics)
        ):
            raise ParameterError(
                f"log_diagnostics must be a collection of diagnostic names, got {log_diagnostics!r}"
            )
        self.log_diagnostics = None if log_diagnostics is None else tuple(log_diagnostics)
        if continuous and n_hold != 1:
            raise ParameterError("continuous control evaluates every stage: no control_period")
        if sensing is not None and not isinstance(sensing, Sensing):
            raise ParameterError(f"sensing must be an eelume.sim.sensing.Sensing, got {sensing!r}")
        if sensing is not None and sensing.delay_samples and continuous:
            raise ParameterError(
                "a sensing delay counts control samples: it needs a sampled controller, not "
                "continuous=True"
            )
        if actuation is None:
            actuation = "allocate" if plant.n_u else "direct"
        if actuation not in ("allocate", "direct"):
            raise ParameterError(f"actuation must be 'allocate' or 'direct', got {actuation!r}")
        if actuation == "allocate" and plant.n_u == 0:
            raise ParameterError(f"plant {plant.name!r} has no actuators to allocate to")
        self.actuator_dynamics = _check_actuator_dynamics(
            actuator_dynamics, plant, actuation, continuous
        )
        self.plant = plant
        self.controller = controller
        self.dt = float(dt)
        self.n_hold = n_hold
        self.continuous = bool(continuous)
        self.actuation = actuation
        self.allocator = allocator or (
            Allocator(plant.actuator_limits, names=plant.actuator_names, backend=plant.backend)
            if plant.n_u
            else None
        )
        self.tau_ext = tau_ext
        self.sensing = sensing if sensing is not None else Sensing()
        self._sensor: Sensor | None = None  # one per run (seeded), made by run()
        self.integrator = RKMK4(plant)
        # zero-order hold without a state-dependent external force: one held-input step each
        self._held_steps = not self.continuous and tau_ext is None
        if loop not in LOOPS:
            raise ParameterError(f"loop must be one of {LOOPS}, got {loop!r}")
        self.loop = loop
        #: why this simulator runs step by step ("" if it runs as a fused loop)
        self.unfused_reason = "loop='stepwise'" if loop == "stepwise" else unfusable(self)
        if loop == "fused" and self.unfused_reason:
            raise ParameterError(
                f"loop='fused' cannot compile this closed loop: {self.unfused_reason} "
                "(loop='auto' runs it step by step)"
            )
        self._fused: FusedLoop | None = None  # built on the first run that uses it

    # ---------------------------------------------------------------- actuation
    def _command(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        if self.controller is None:
            return np.zeros(self.plant.nv)
        if self._sensor is not None:  # the controller sees the measured state
            q, v = self._sensor.measure(q, v)
        tau = np.asarray(self.controller.command(t, q, v), dtype=float)
        if tau.shape != (self.plant.nv,):
            raise ShapeError(
                f"controller returned tau of shape {tau.shape}, expected ({self.plant.nv},)"
            )
        if not np.isfinite(tau).all():
            raise StateError(f"controller returned non-finite tau at t = {t:.6f} s: {tau}")
        return tau

    def _actuate(self, B: np.ndarray, tau: np.ndarray) -> Allocation:
        if self.actuation == "direct":
            n_u = B.shape[1]
            return Allocation(tau, np.zeros(n_u), tau, np.zeros(n_u, dtype=bool), 0.0)
        assert self.allocator is not None  # "allocate" was checked to have actuators
        if self.allocator.saturation == "priority":
            return self.allocator.allocate(B, tau, levels=self._levels(tau))
        return self.allocator.allocate(B, tau)

    def _levels(self, tau: np.ndarray) -> list[np.ndarray]:
        """[tau_g, tau_level_1, ..., tau_level_r] of the controller's last command (its
        diagnostics), for ``Allocator(saturation="priority")``; [tau] without a controller."""
        if self.controller is None:
            return [tau]
        get = getattr(self.controller, "diagnostics", None)
        diag = dict(get()) if callable(get) else {}
        r = 0
        while f"tau_level_{r + 1}" in diag:
            r += 1
        lacking = [key for key in ("tau_g", "tau_level_1") if key not in diag]
        if lacking:
            raise ParameterError(
                'saturation="priority" needs the priority levels of the command in the '
                f"controller's diagnostics(): missing {lacking} (tau = tau_g + sum_i tau_level_i; "
                "a TaskPriorityController gives them, except with diagnostics=False)"
            )
        return [np.asarray(diag["tau_g"], dtype=float)] + [
            np.asarray(diag[f"tau_level_{i + 1}"], dtype=float) for i in range(r)
        ]

    def held_input(self, held: Allocation | None, u_state: np.ndarray) -> dict[str, np.ndarray]:
        """The actuators' input held until a sample, for a recorded ``tau_ext``'s sensors: ``u``
        (n_u,) when allocating (the actuator outputs: with actuator dynamics their state
        ``u_state``, at rest at t = 0; else the previous period's commands ``held``), else
        ``tau`` (nv,) applied directly; nothing before the first command (``held`` None)
        without actuator dynamics: the input before t = 0 is unknown."""
        if self.actuation == "allocate" and self.actuator_dynamics is not None:
            return {"u": u_state}
        if held is None:
            return {}
        if self.actuation == "allocate":
            return {"u": held.u_sat}
        return {"tau": held.tau_applied}

    def _external(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray | None:
        if self.tau_ext is None:
            return None
        return self.plant.check_tau(np.asarray(self.tau_ext(t, q, v), dtype=float), "tau_ext")

    def _acceleration(
        self, t: float, q: np.ndarray, v: np.ndarray, held: Allocation | None
    ) -> np.ndarray:
        """zeta_dot at one stage (eq. 1): with the ``held`` commands, or (None) with the
        controller evaluated at this stage."""
        plant = self.plant
        if held is not None:
            ext = self._external(t, q, v)
            if self.actuation == "allocate":
                return plant.zeta_dot(q, v, held.u_sat, ext)
            return plant.forward_dynamics(q, v, held.tau_applied, ext)
        terms = plant.terms(q, v)
        alloc = self._actuate(terms.B, self._command(t, q, v))
        tau = terms.B @ alloc.u_sat if self.actuation == "allocate" else alloc.tau_applied
        return plant.forward_dynamics(q, v, tau, self._external(t, q, v), terms=terms)

    # ---------------------------------------------------------------- integration
    def step(
        self, t: float, q: np.ndarray, v: np.ndarray, held: Allocation | None, a1: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """One RKMK4 step of length dt from (q, v) at time t, the stages evaluated here
        (:meth:`RKMK4.stages <eelume.sim.integrator.RKMK4.stages>`).

        ``held``: the zero-order-hold commands, or None to evaluate the controller at every
        stage; ``a1``: zeta_dot at (t, q, v), which the caller has already computed.
        """
        return self.integrator.stages(
            q, v, self.dt, lambda s, qs, vs: self._acceleration(t + s, qs, vs, held), a1
        )

    def run(
        self,
        q0: np.ndarray,
        v0: np.ndarray,
        duration: float,
        *,
        progress: bool | None = None,
        label: str = "simulate",
        callback: Callable[[float], None] | None = None,
    ) -> SimulationResult:
        """Simulate from (q0, v0) for ``duration`` seconds; log every step (t_0 .. t_N).

        ``progress``: show a bar (None: only on a terminal); ``callback(t)`` is called every
        100 steps with the simulated time (e.g. to report progress from a worker process).
        """
        q, v = self.plant.check_state(q0, v0)
        duration = _seconds(duration, "duration")
        self._sensor = None if self.sensing.ideal else self.sensing.sensor(self.plant.model)
        if not (math.isfinite(duration) and duration > 0):
            raise ParameterError(f"duration must be a positive number of seconds, got {duration}")
        n_steps = round(duration / self.dt)
        if n_steps < 1:
            raise ParameterError(f"duration {duration} s is shorter than one step dt = {self.dt}")
        nv, n_u = self.plant.nv, self.plant.n_u if self.actuation == "allocate" else self.plant.nv
        if n_steps % self.log_every:
            raise ParameterError(
                f"duration {duration} s is not a whole number of logging periods "
                f"{self.log_every * self.dt:g} s (log_period)"
            )
        base = {
            "q": ((self.plant.nq,), float),
            "v": ((nv,), float),
            "tau_cmd": ((nv,), float),
            "tau_applied": ((nv,), float),
            "u_cmd": ((n_u,), float),
            "u": ((n_u,), float),
            "saturated": ((n_u,), bool),
        }
        need = [0]  # bytes reserved so far

        def reserve(size: int) -> None:
            need[0] += size
            self._check_log_size(need[0], "the logs")

        log = RunLog(n_steps, self.log_every, base, reserve, self.log_diagnostics)
        no_saturation = np.zeros(n_u, dtype=bool)  # direct actuation
        loop_reason = self.unfused_reason
        if not loop_reason and self.loop == "auto" and self._fused is None:
            if n_steps < FUSE_MIN_STEPS:
                loop_reason = (
                    f"loop='auto': {n_steps} steps < FUSE_MIN_STEPS = {FUSE_MIN_STEPS} and not "
                    "prepare()d (building the fused library would cost more than it saves)"
                )
        fused = None if loop_reason else self._fused_loop()
        bar = Progress(n_steps * self.dt, label, enabled=progress)
        wall = time.perf_counter()
        held: Allocation  # sampled at k = 0
        applied: Allocation | None = None  # the commands held until this sample (none at k = 0)
        tau_cmd = np.zeros(nv)
        held_steps, integrator = self._held_steps, self.integrator
        rows_called = 0  # callback: the last multiple of 100 steps reported
        # B at the current state: from the held-input step, else from the terms in the loop
        B = integrator.actuator_matrix(q) if held_steps else np.empty((nv, 0))
        dynamics = self.actuator_dynamics
        u_state = np.zeros(self.plant.n_u)  # with dynamics: the actuator state (at rest at t=0)
        k = rows = 0  # rows: samples logged so far (all finite)
        recorder = self.tau_ext if isinstance(self.tau_ext, RecordedExternalForce) else None
        if recorder is not None:
            recorder.reset()
        try:
            while k <= n_steps:
                t = k * self.dt
                periods = (n_steps - k) // self.n_hold  # whole periods before the last sample
                if fused is not None and k % self.n_hold == 0 and (periods > 0 or k == n_steps):
                    block = fused.advance(k, q, v, B, max(periods, 1))
                    if block.periods and periods == 0:  # the last sample: logged, not advanced
                        self._log_block(k, block.first_step(), log)
                        k += 1
                        bar.update(n_steps * self.dt)
                        continue
                    if block.periods:  # else: the flagged period runs step by step below
                        k_new = k + block.periods * self.n_hold
                        self._log_block(k, block, log)
                        q, v, B = block.q_next, block.v_next, block.B_next
                        rows = k = k_new
                        bar.update(k * self.dt)
                        if callback is not None and k // 100 > rows_called:
                            rows_called = k // 100
                            callback(k * self.dt)
                        continue
                extra = (  # contacts, sensors
                    {}
                    if recorder is None
                    else recorder.record(t, q, v, **self.held_input(applied, u_state))
                )
                if not held_steps:  # a held-input step returns B at the new state
                    terms = self.plant.terms(q, v)
                    B = terms.B
                if k % self.n_hold == 0 or self.continuous:
                    tau_cmd = self._command(t, q, v)
                    held = applied = self._actuate(B, tau_cmd)
                    diag = self._diagnostics()
                    if held.level_scale is not None:  # "priority": which levels were scaled
                        diag["level_scale"] = held.level_scale
                        diag["null_shift"] = np.array([held.null_shift])
                        if held.at_limit is not None:
                            diag["at_limit"] = held.at_limit
                    if dynamics is not None:  # what the actuators follow
                        diag["u_setpoint"] = held.u_sat
                if dynamics is None:
                    u_out = u_step = held.u_sat
                else:  # the outputs now, and their mean over the coming step
                    # the actuator speeds B^T v (joint motor j's column selects its velocity)
                    speed = B.T @ v if dynamics.speed_limited else None
                    act = dynamics.sample(u_state, held.u_sat, self.dt, speed)
                    u_out, u_next, u_step = act.u, act.state_next, act.u_mean
                    if act.diagnostics:  # propeller speeds, torque cut by the speed limits
                        extra = {**extra, **act.diagnostics}
                if self.actuation == "allocate":
                    tau = B @ u_out
                    u_log, u_cmd_log, sat_log = u_out, held.u, held.saturated
                else:
                    tau = u_log = u_cmd_log = held.tau_applied
                    sat_log = no_saturation
                # with the controller's diagnostics (and the contacts' and sensors'), every step
                log.write(
                    k,
                    {
                        "q": q,
                        "v": v,
                        "tau_cmd": tau_cmd,
                        "tau_applied": tau,
                        "u_cmd": u_cmd_log,
                        "u": u_log,
                        "saturated": sat_log,
                    },
                    {**diag, **extra} if extra else diag,
                    t,
                )
                rows = k + 1
                if k == n_steps:
                    break
                if held_steps and self.actuation == "allocate":
                    q, v, B = integrator.step(q, v, u_step, self.dt)
                elif held_steps:
                    q, v = integrator.step_tau(q, v, held.tau_applied, self.dt)
                else:
                    ext = self._external(t, q, v)
                    stage = held  # the stages hold the outputs' mean over the step (the
                    if dynamics is not None:  # setpoint, held.u_sat, stays for the period)
                        stage = dataclasses.replace(held, u_sat=u_step)
                        tau = terms.B @ u_step
                    a1 = self.plant.forward_dynamics(q, v, tau, ext, terms=terms)
                    q, v = self.step(t, q, v, None if self.continuous else stage, a1)
                if dynamics is not None:
                    u_state = u_next
                if not (np.isfinite(q).all() and np.isfinite(v).all()):
                    raise StateError(
                        f"simulation diverged: non-finite state at t = {t + self.dt:.6f} s "
                        f"(step {k + 1} of {n_steps}, dt = {self.dt} s)"
                    )
                bar.update((k + 1) * self.dt)
                if callback is not None and (k + 1) % 100 == 0:
                    rows_called = (k + 1) // 100
                    callback((k + 1) * self.dt)
                k += 1
        except (StateError, SingularityError, np.linalg.LinAlgError, FloatingPointError) as exc:
            bar.close()
            partial = self._result(log, time.perf_counter() - wall, loop_reason)
            last = f"up to t = {(rows - 1) * self.dt:.6f} s" if rows else "(empty)"
            raise DivergenceError(
                f"{exc} -- the result {last} is in the error's `result` ({rows} samples)",
                partial,
            ) from exc
        bar.close()
        return self._result(log, time.perf_counter() - wall, loop_reason)

    def prepare(self) -> Simulator:
        """Build now what :meth:`run` would build on first use (the fused loop's library:
        seconds on a cold cache), e.g. before worker processes fork; returns self."""
        self._fused_loop()
        return self

    def _fused_loop(self) -> FusedLoop | None:
        """The fused loop of this simulator (built on first use), or None (step by step)."""
        if self.unfused_reason:
            return None
        if self._fused is None:
            self._fused = FusedLoop(self)
        return self._fused

    def _log_block(self, k0: int, block, log: RunLog) -> None:
        """The steps of a fused block, from step k0 on."""
        values = {
            name: getattr(block, name)
            for name in ("q", "v", "tau_cmd", "tau_applied", "u_cmd", "u", "saturated")
        }
        log.write_block(k0, values, block.diagnostics, k0 * self.dt)

    def _result(self, log: RunLog, wall: float, loop_reason: str) -> SimulationResult:
        """The samples logged so far as a result."""
        base, diagnostics, intervals = log.arrays()
        metadata = {
            "model": self.plant.name,
            "dt": self.dt,
            "control_period": self.n_hold * self.dt,
            "continuous": self.continuous,
            "actuation": self.actuation,
            "actuator_names": list(self.plant.actuator_names)
            if self.actuation == "allocate"
            else [],
            "wall_time_s": wall,
            "log_every": self.log_every,
            "log_period": self.log_every * self.dt,
            "plant_backend": self.plant.backend,
            "loop": "stepwise" if loop_reason else "fused",
            "loop_reason": loop_reason,
            "sensing": dataclasses.asdict(self.sensing),
            "actuator_dynamics": None
            if self.actuator_dynamics is None
            else self.actuator_dynamics.metadata(),
        }
        t = np.arange(len(base["q"])) * (self.log_every * self.dt)
        return SimulationResult(
            t=t, **base, diagnostics=diagnostics, metadata=metadata, intervals=intervals
        )

    def _check_log_size(self, need: int, what: str) -> None:
        """ParameterError, before anything is allocated, if the run's logs would take more
        than :attr:`max_log_bytes` (``need`` bytes)."""
        if need > self.max_log_bytes:
            raise ParameterError(
                f"the run would need {need / 2**30:.3g} GiB for {what} (limit "
                f"{self.max_log_bytes / 2**30:.3g} GiB, Simulator.max_log_bytes): shorten the "
                "duration, enlarge dt or the log_period"
            )

    def _diagnostics(self) -> dict[str, np.ndarray]:
        get = getattr(self.controller, "diagnostics", None)
        return dict(get()) if callable(get) else {}


def _seconds(value: object, name: str) -> float:
    """``value`` as a float number of seconds; ParameterError naming ``name`` for anything that
    is no real number (a string, a complex number, None, a bool)."""
    real = (int, float, np.integer, np.floating)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, real):
        raise ParameterError(
            f"{name} must be a number of seconds, got {value!r} ({type(value).__name__})"
        )
    return float(value)


def _steps(period: float | None, dt: float, name: str) -> int:
    """A period [s] (None: dt) as a whole number of steps dt; ParameterError otherwise."""
    period = dt if period is None else _seconds(period, name)
    n = round(period / dt) if math.isfinite(period) else 0
    if n < 1 or abs(n * dt - period) > 1e-9 * period:
        raise ParameterError(
            f"{name} ({period} s) must be a positive integer multiple of dt ({dt} s)"
        )
    return n


def _check_actuator_dynamics(
    dynamics: ActuatorDynamics | None, plant: VehicleModel, actuation: str, continuous: bool
) -> ActuatorDynamics | None:
    """The simulator's actuator dynamics, validated against the plant and the control mode."""
    if dynamics is None:
        return None
    if not isinstance(dynamics, ActuatorDynamics):
        raise ParameterError(
            "actuator_dynamics must be an eelume.model.actuator_dynamics.ActuatorDynamics (e.g. "
            f"plant.actuator_dynamics, from the sidecar's [actuators.dynamics]), got {dynamics!r}"
        )
    if actuation != "allocate":
        raise ParameterError(
            'actuator_dynamics act on allocated actuators: it needs actuation="allocate", got '
            f"{actuation!r}"
        )
    if dynamics.n_u != plant.n_u:
        raise ShapeError(
            f"actuator_dynamics has {dynamics.n_u} actuators, plant {plant.name!r} has "
            f"{plant.n_u} ({list(plant.actuator_names)})"
        )
    if continuous:
        raise ParameterError(
            "actuator_dynamics are integrated per step with the held commands: they need a "
            "sampled controller, not continuous=True"
        )
    return dynamics
