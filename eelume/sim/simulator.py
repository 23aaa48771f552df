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
(ideal actuators, no limits). Each sample is the control sample
:class:`controllers.actuation.Actuation` of the controller and the allocator
(:attr:`Simulator.control`): its readable composition in the step-by-step loop, traced into
the fused loop. With ``Allocator(saturation="priority")`` the levels of the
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
The two loops are :meth:`Simulator._run_fused` and :meth:`Simulator._run_stepwise`; both write
the run's one log (:class:`~eelume.sim.logs.RunLog`: :data:`BASE_COLUMNS` and the
diagnostics).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Collection, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from controllers.actuation import Actuation, Controller
from eelume import interrupt
from eelume.codegen import check_optimisation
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
from eelume.sim._fused import Block, FusedLoop, unfusable
from eelume.sim.integrator import RKMK4
from eelume.sim.logs import RunLog
from eelume.sim.result import SimulationResult
from eelume.sim.sensing import Sensing, Sensor

__all__ = ["BASE_COLUMNS", "FUSE_MIN_STEPS", "LOOPS", "Controller", "PlantState", "Simulator"]

#: How :meth:`Simulator.run` advances (module doc, "Loop").
LOOPS: tuple[str, ...] = ("auto", "fused", "stepwise")
#: ``loop="auto"`` fuses a run of at least this many steps (or any run after ``prepare()``):
#: building the fused library takes ~10-20 s on a cold cache (then it is loaded from the disk
#: cache in ~1 s), saving ~80 us of Python per step of the Eelume study.
FUSE_MIN_STEPS = 10_000

#: The quantities logged at every step besides the diagnostics, in :class:`RunLog` order.
BASE_COLUMNS: tuple[str, ...] = ("q", "v", "tau_cmd", "tau_applied", "u_cmd", "u", "saturated")

ExternalForce = Callable[[float, np.ndarray, np.ndarray], np.ndarray]


@dataclasses.dataclass(frozen=True)
class PlantState:
    """The plant at one step, as a recorded ``tau_ext`` is given it: the TRUE time ``t`` [s],
    configuration ``q`` (nq,) and velocity ``v`` (nv,), and the actuators' input held until t
    (:meth:`Simulator.held_input`): ``u`` (n_u,) the actuator outputs when allocating, else
    ``tau`` (nv,) the generalized force applied directly; neither before the first command
    (the input before t = 0 is unknown). A force sensor's inertial loads need that input
    (:meth:`eelume.sim.force_sensor.ForceTorqueSensor.sample`)."""

    t: float
    q: np.ndarray
    v: np.ndarray
    u: np.ndarray | None = None
    tau: np.ndarray | None = None


@runtime_checkable
class RecordedExternalForce(Protocol):
    """A ``tau_ext`` with a state and logs (e.g. :class:`eelume.sim.contact.Interaction`):
    ``reset()`` at the start of a run; ``record(state)`` once per step with the plant's
    :class:`PlantState` (the true state and the actuators' held input), before the controller
    is sampled there; it advances the force's state (friction anchors, sensor filters) and
    returns arrays logged in the result's diagnostics."""

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray: ...

    def reset(self) -> None: ...

    def record(self, state: PlantState) -> dict[str, np.ndarray]: ...


class Simulator:
    """Simulate ``plant`` under ``controller`` with a fixed step ``dt`` [s] (see module doc).

    ``control_period``: the zero-order-hold period (a multiple of dt; default dt);
    ``continuous``: evaluate the controller at every stage instead; ``actuation``:
    ``"allocate"`` or ``"direct"``; ``allocator``: default ``Allocator(plant.actuator_limits,
    names=plant.actuator_names, backend=plant.backend)``; ``tau_ext(t, q, v)``: an external
    generalized force (nv,) -- one with ``reset()`` and ``record(state)``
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

    ``optimisation``: the C compiler's optimisation flags of the fused closed loop's library
    (default None: the project's, :func:`eelume.codegen.default_flags`; e.g.
    :data:`controllers.actuation.FAST_FLAGS`, -O2: a step about a quarter faster for a first
    compile about five times as long -- for sweeps of many runs of one structure). Rounding may
    differ between flags (-O2 forms fused multiply-adds), nothing else.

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
        optimisation: Sequence[str] | None = None,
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
        self.optimisation = check_optimisation(optimisation, "Simulator optimisation")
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
        self.dt = float(dt)
        self.n_hold = n_hold
        self.continuous = bool(continuous)
        self.actuation = actuation
        self._allocator = allocator or (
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
        self._controller = controller
        self._configure()
        if loop == "fused" and self.unfused_reason:
            raise ParameterError(
                f"loop='fused' cannot compile this closed loop: {self.unfused_reason} "
                "(loop='auto' runs it step by step)"
            )

    # ---------------------------------------------------------------- actuation
    @property
    def controller(self) -> Controller | None:
        """The controller (None: tau = 0); setting it rebuilds :attr:`control`."""
        return self._controller

    @controller.setter
    def controller(self, controller: Controller | None) -> None:
        self._controller = controller
        self._configure()

    @property
    def allocator(self) -> Allocator | None:
        """The allocator of ``actuation="allocate"`` (None without actuators); setting it
        rebuilds :attr:`control`."""
        return self._allocator

    @allocator.setter
    def allocator(self, allocator: Allocator | None) -> None:
        self._allocator = allocator
        self._configure()

    def _configure(self) -> None:
        """The control sample of the controller and the allocator, and whether the loop fuses."""
        allocate = self.actuation == "allocate"
        #: the control sample (:class:`controllers.actuation.Actuation`): controller step,
        #: allocation and saturation; its readable composition at every sample of the
        #: step-by-step loop, traced into the fused loop
        self.control = Actuation(
            self._controller, self._allocator if allocate else None, nv=self.plant.nv, fused=False
        )
        #: why this simulator runs step by step ("" if it runs as a fused loop)
        self.unfused_reason = "loop='stepwise'" if self.loop == "stepwise" else unfusable(self)
        self._fused: FusedLoop | None = None  # built on the first run that uses it

    def _sample(self, t: float, q: np.ndarray, v: np.ndarray, B: np.ndarray) -> Allocation:
        """The control sample at (t, q, v) with B = B(q): the controller sees the measured
        state (sensing), the allocation of its tau (or tau itself, ``"direct"``)."""
        if self._sensor is not None and self._controller is not None:
            q, v = self._sensor.measure(q, v)
        self.control.command(t, q, v, B)
        return self.control.allocation()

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
        alloc = self._sample(t, q, v, terms.B)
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
        The fused loop (:meth:`_run_fused`) or the step-by-step loop (:meth:`_run_stepwise`)
        advances the run; both write to its one log (:class:`~eelume.sim.logs.RunLog`).
        """
        q, v = self.plant.check_state(q0, v0)
        duration = _seconds(duration, "duration")
        self._sensor = None if self.sensing.ideal else self.sensing.sensor(self.plant.model)
        if not (math.isfinite(duration) and duration > 0):
            raise ParameterError(f"duration must be a positive number of seconds, got {duration}")
        n_steps = round(duration / self.dt)
        if n_steps < 1:
            raise ParameterError(f"duration {duration} s is shorter than one step dt = {self.dt}")
        if n_steps % self.log_every:
            raise ParameterError(
                f"duration {duration} s is not a whole number of logging periods "
                f"{self.log_every * self.dt:g} s (log_period)"
            )
        log = self._new_log(n_steps)
        loop_reason = self._loop_reason(n_steps)
        fused = None if loop_reason else self._fused_loop()
        recorder = self.tau_ext if isinstance(self.tau_ext, RecordedExternalForce) else None
        # B at the current state: from the held-input step, else from the terms in the loop
        B = self.integrator.actuator_matrix(q) if self._held_steps else np.empty((self.plant.nv, 0))
        n_u = self.plant.n_u if self.actuation == "allocate" else self.plant.nv
        state = _Run(
            n_steps=n_steps,
            log=log,
            bar=Progress(n_steps * self.dt, label, enabled=progress),
            callback=callback,
            recorder=recorder,
            q=q,
            v=v,
            B=B,
            u_state=np.zeros(self.plant.n_u),  # with dynamics: at rest at t = 0
            no_saturation=np.zeros(n_u, dtype=bool),  # direct actuation
        )
        if recorder is not None:
            recorder.reset()
        wall = time.perf_counter()
        try:
            if fused is None:
                self._run_stepwise(state, n_steps)
            else:
                self._run_fused(fused, state)
        except (StateError, SingularityError, np.linalg.LinAlgError, FloatingPointError) as exc:
            state.bar.close()
            partial = self._result(log, time.perf_counter() - wall, loop_reason)
            rows = state.rows
            last = f"up to t = {(rows - 1) * self.dt:.6f} s" if rows else "(empty)"
            raise DivergenceError(
                f"{exc} -- the result {last} is in the error's `result` ({rows} samples)",
                partial,
            ) from exc
        state.bar.close()
        return self._result(log, time.perf_counter() - wall, loop_reason)

    def _new_log(self, n_steps: int) -> RunLog:
        """The run's one log: the base columns (:data:`BASE_COLUMNS`) and the diagnostics,
        refused before anything is allocated if it would exceed :attr:`max_log_bytes`."""
        nq, nv = self.plant.nq, self.plant.nv
        n_u = self.plant.n_u if self.actuation == "allocate" else nv
        sizes = {"q": nq, "v": nv, "tau_cmd": nv, "tau_applied": nv, "u_cmd": n_u, "u": n_u}
        base = {name: ((sizes.get(name, n_u),), float) for name in BASE_COLUMNS}
        base["saturated"] = ((n_u,), bool)
        need = [0]  # bytes reserved so far

        def reserve(size: int) -> None:
            need[0] += size
            self._check_log_size(need[0], "the logs")

        return RunLog(n_steps, self.log_every, base, reserve, self.log_diagnostics)

    def _loop_reason(self, n_steps: int) -> str:
        """Why this run goes step by step ("" if it runs fused): the simulator's reason, or
        for ``loop="auto"`` a run too short to pay for building the fused library."""
        if self.unfused_reason or self.loop != "auto" or self._fused is not None:
            return self.unfused_reason
        if n_steps < FUSE_MIN_STEPS:
            return (
                f"loop='auto': {n_steps} steps < FUSE_MIN_STEPS = {FUSE_MIN_STEPS} and not "
                "prepare()d (building the fused library would cost more than it saves)"
            )
        return ""

    # ---------------------------------------------------------------- the two loops
    def _run_fused(self, fused: FusedLoop, s: _Run) -> None:
        """The fused loop from step ``s.k``: up to :data:`~eelume.sim._fused.CHUNK` control
        periods per compiled call from each sampling instant, written to the log as blocks; a
        flagged period, and a tail shorter than a period, run step by step."""
        n_steps, n_hold, dt = s.n_steps, self.n_hold, self.dt
        while not s.done:
            interrupt.check()
            periods = (n_steps - s.k) // n_hold  # whole periods before the last sample
            stop = n_steps  # the tail shorter than a period: step by step to the end
            if periods > 0 or s.k == n_steps:
                block = fused.advance(s.k, s.q, s.v, s.B, max(periods, 1))
                if block.periods and periods == 0:  # the last sample: logged, not advanced
                    self._log_block(s.k, block.first_step(), s.log)
                    s.bar.update(n_steps * dt)
                    s.done = True
                    return
                if block.periods:
                    self._log_block(s.k, block, s.log)
                    s.q, s.v, s.B = block.q_next, block.v_next, block.B_next
                    s.rows = s.k = s.k + block.periods * n_hold
                    s.bar.update(s.k * dt)
                    if s.callback is not None and s.k // 100 > s.reported:
                        s.reported = s.k // 100
                        s.callback(s.k * dt)
                    continue
                stop = min(s.k + n_hold - 1, n_steps)  # the flagged period
            self._run_stepwise(s, stop)

    def _run_stepwise(self, s: _Run, stop: int) -> None:
        """The step-by-step loop from step ``s.k`` through step ``stop`` (then advanced to
        ``stop + 1``), or through the run's last sample (``s.done``): each step's sample
        (:meth:`_write_step`), then the RKMK4 step (:meth:`_advance`)."""
        dt = self.dt
        while True:
            if s.k % 256 == 0:
                interrupt.check()
            t = s.k * dt
            self._write_step(s, t)
            s.rows = s.k + 1
            if s.k == s.n_steps:
                s.done = True
                return
            self._advance(s, t)
            s.bar.update((s.k + 1) * dt)
            if s.callback is not None and (s.k + 1) % 100 == 0:
                s.reported = (s.k + 1) // 100
                s.callback((s.k + 1) * dt)
            s.k += 1
            if s.k > stop:
                return

    def _write_step(self, s: _Run, t: float) -> None:
        """Step ``s.k`` at time t: the recorded force's logs (contacts, sensors), the control
        sample at a sampling instant (or every step with ``continuous=True``), the actuators'
        outputs; one row of the log."""
        extra = (
            {}
            if s.recorder is None
            else s.recorder.record(PlantState(t, s.q, s.v, **self.held_input(s.held, s.u_state)))
        )
        if not self._held_steps:  # a held-input step returns B at the new state
            s.terms = self.plant.terms(s.q, s.v)
            s.B = s.terms.B
        dynamics = self.actuator_dynamics
        if s.k % self.n_hold == 0 or self.continuous:
            s.held = self._sample(t, s.q, s.v, s.B)
            s.tau_cmd = self.control.tau
            s.diag = self.control.diagnostics()
            if dynamics is not None:  # what the actuators follow
                s.diag["u_setpoint"] = s.held.u_sat
        held = s.held
        assert held is not None  # sampled at k = 0
        if dynamics is None:
            u_out = s.u_step = held.u_sat
        else:  # the outputs now, and their mean over the coming step
            # the actuator speeds B^T v (joint motor j's column selects its velocity)
            speed = s.B.T @ s.v if dynamics.speed_limited else None
            act = dynamics.sample(s.u_state, held.u_sat, self.dt, speed)
            u_out, s.u_next, s.u_step = act.u, act.state_next, act.u_mean
            if act.diagnostics:  # propeller speeds, torque cut by the speed limits
                extra = {**extra, **act.diagnostics}
        if self.actuation == "allocate":
            s.tau = s.B @ u_out
            u_log, u_cmd_log, sat_log = u_out, held.u, held.saturated
        else:
            s.tau = u_log = u_cmd_log = held.tau_applied
            sat_log = s.no_saturation
        values = {  # BASE_COLUMNS
            "q": s.q,
            "v": s.v,
            "tau_cmd": s.tau_cmd,
            "tau_applied": s.tau,
            "u_cmd": u_cmd_log,
            "u": u_log,
            "saturated": sat_log,
        }
        # with the controller's diagnostics (and the contacts' and sensors'), every step
        s.log.write(s.k, values, {**s.diag, **extra} if extra else s.diag, t)

    def _advance(self, s: _Run, t: float) -> None:
        """The RKMK4 step from (s.q, s.v) at time t with the commands held (one compiled or
        NumPy step), or its stages evaluated here (an external force, continuous control);
        StateError if the new state is not finite."""
        held, u_step = s.held, s.u_step
        assert held is not None and u_step is not None  # written by _write_step
        dynamics = self.actuator_dynamics
        if self._held_steps and self.actuation == "allocate":
            s.q, s.v, s.B = self.integrator.step(s.q, s.v, u_step, self.dt)
        elif self._held_steps:
            s.q, s.v = self.integrator.step_tau(s.q, s.v, held.tau_applied, self.dt)
        else:
            terms: Any = s.terms
            ext = self._external(t, s.q, s.v)
            stage, tau = held, s.tau  # tau: the force applied at this step, from _write_step
            assert tau is not None
            # the stages hold the outputs' mean over the step (the setpoint, held.u_sat, stays
            # for the period)
            if dynamics is not None:
                stage = dataclasses.replace(held, u_sat=u_step)
                tau = terms.B @ u_step
            a1 = self.plant.forward_dynamics(s.q, s.v, tau, ext, terms=terms)
            s.q, s.v = self.step(t, s.q, s.v, None if self.continuous else stage, a1)
        if dynamics is not None:
            assert s.u_next is not None  # the actuators' next state, from _write_step
            s.u_state = s.u_next
        if not (np.isfinite(s.q).all() and np.isfinite(s.v).all()):
            raise StateError(
                f"simulation diverged: non-finite state at t = {t + self.dt:.6f} s "
                f"(step {s.k + 1} of {s.n_steps}, dt = {self.dt} s)"
            )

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

    def _log_block(self, k0: int, block: Block, log: RunLog) -> None:
        """The steps of a fused block, from step k0 on."""
        values = {name: getattr(block, name) for name in BASE_COLUMNS}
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


@dataclasses.dataclass
class _Run:
    """A run between the loops of :meth:`Simulator.run`: the step ``k`` and the state at it
    (q, v, B(q)), the commands held, and what one step hands to the next."""

    n_steps: int
    log: RunLog  # the one log both loops write
    bar: Progress
    callback: Callable[[float], None] | None
    recorder: RecordedExternalForce | None
    q: np.ndarray
    v: np.ndarray
    B: np.ndarray  # B(q) (nv, n_u): from the held-input step, else the terms of each step
    u_state: np.ndarray  # with actuator dynamics: their state (at rest at t = 0)
    no_saturation: np.ndarray  # the saturation flags of direct actuation
    k: int = 0
    rows: int = 0  # samples logged so far (all finite)
    reported: int = 0  # callback: the last multiple of 100 steps reported
    done: bool = False  # the last sample is logged
    held: Allocation | None = None  # the commands held since the last sampling instant
    tau_cmd: np.ndarray | None = None  # the controller's tau at the last sampling instant
    diag: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    # one step to the next: the terms at (q, v) (stages evaluated here), the applied force,
    # the actuators' mean output over the step and their next state
    terms: Any = None
    tau: np.ndarray | None = None
    u_step: np.ndarray | None = None
    u_next: np.ndarray | None = None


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
