"""Run the study: one law of a :class:`~eelume.study.setup.StudySetup` through the simulator.

One runner for both backends: ``backend="compiled"`` (default) uses the compiled controller,
plant (one compiled RKMK4 call per step) and allocation; ``backend="numpy"`` the readable NumPy
implementations of the same three concepts. The results agree to rounding (smooth laws 1e-13,
the chattering sliding mode 5e-3 after 3 s: tests/test_study.py).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from eelume.errors import ParameterError, ScenarioError, ShapeError, StateError
from eelume.model.actuator_dynamics import ActuatorDynamics
from eelume.model.actuators import Allocator
from eelume.model.vehicle import VehicleModel
from eelume.sim.result import SimulationResult
from eelume.sim.simulator import Controller, ExternalForce, Simulator
from eelume.study.scenario import Scenario
from eelume.study.setup import StudySetup

__all__ = ["BACKENDS", "actuator_dynamics", "run_law", "simulator", "warm_cache"]

BACKENDS: tuple[str, ...] = ("compiled", "numpy")


def _plant(setup: StudySetup, backend: str) -> VehicleModel:
    if backend not in BACKENDS:
        raise ParameterError(f"backend must be one of {BACKENDS}, got {backend!r}")
    plant = setup.plant
    return plant if plant.backend == backend else plant.replace(backend=backend)


def actuator_dynamics(setup: StudySetup, plant: VehicleModel) -> ActuatorDynamics | None:
    """The plant's actuator dynamics of the scenario: None when its [actuator_dynamics] table is
    absent or off; else the robot sidecar's [actuators.dynamics] with the scenario's values."""
    sc = setup.scenario
    if sc.actuator_dynamics is None:
        return None
    hydro = plant.hydro
    if hydro is None or hydro.actuator_dynamics is None:
        raise ScenarioError(
            f"{sc.source}: [actuator_dynamics] is enabled, but the robot's sidecar "
            f"({hydro.source if hydro else 'none'}) has no [actuators.dynamics] table"
        )
    try:
        return plant.actuator_dynamics_of(hydro.actuator_dynamics.replace(**sc.actuator_dynamics))
    except (ParameterError, ShapeError) as exc:
        raise ScenarioError(f"{sc.source}: [actuator_dynamics]: {exc}") from exc


def simulator(
    setup: StudySetup,
    law: str,
    *,
    backend: str = "compiled",
    plant: VehicleModel | None = None,
    loop: str = "auto",
    controller: Controller | None = None,
    tau_ext: ExternalForce | None = None,
    optimisation: Sequence[str] | None = None,
    **controller_options: Any,
) -> Simulator:
    """The study's :class:`~eelume.sim.simulator.Simulator` for ``law``: the scenario's plant,
    controller, allocator (saturation mode) and time stepping, all on ``backend``.

    ``plant``: a prebuilt plant to share between runs (its backend is used); ``controller``: a
    prebuilt controller of ``law`` to share between runs (e.g. a sweep's samples that differ
    only in what the controller does not see); ``loop``: the simulator's loop (``"auto"``,
    :class:`~eelume.sim.simulator.Simulator`); ``tau_ext``: the study's own external force
    (the interaction studies' contacts; default the scenario's ``[disturbance]``, and both at
    once are a ScenarioError); ``optimisation``: the compiler flags of the fused closed loop
    (:class:`~eelume.sim.simulator.Simulator`; default the project's); ``controller_options``:
    build, checks, diagnostics, whole_step of the controller."""
    sc = setup.scenario
    plant = plant if plant is not None else _plant(setup, backend)
    sim = Simulator(
        plant,
        controller
        if controller is not None
        else setup.controller(law, backend=backend, **controller_options),
        dt=sc.simulation.dt,
        control_period=None if sc.simulation.continuous else sc.simulation.control_period,
        continuous=sc.simulation.continuous,
        allocator=Allocator(
            plant.actuator_limits,
            names=plant.actuator_names,
            saturation=sc.actuators.saturation,
            backend=plant.backend,
        ),
        sensing=sc.sensing,
        loop=loop,
        tau_ext=_external_force(sc, tau_ext),
        actuator_dynamics=actuator_dynamics(setup, plant),
        log_period=sc.simulation.log_period,
        optimisation=optimisation,
    )
    sim.integrator.actuator_matrix(setup.q0)  # builds a compiled plant step now, not in run()
    if (
        sim.allocator is not None and sc.actuators.saturation == "priority"
    ):  # and its saturated step
        sim.allocator.prepare(plant.nv, len(sc.tasks.order) + 1)
    return sim


def _external_force(sc: Scenario, tau_ext: ExternalForce | None) -> ExternalForce | None:
    """The simulator's external force: ``tau_ext`` or the scenario's active [disturbance]."""
    disturbance = sc.disturbance.callback() if sc.disturbance and sc.disturbance.active else None
    if tau_ext is not None and disturbance is not None:
        raise ScenarioError(
            f"{sc.source}: a [disturbance] cannot be combined with this study's own external "
            "force (contacts)"
        )
    return tau_ext if tau_ext is not None else disturbance


def run_law(
    setup: StudySetup,
    law: str,
    *,
    backend: str = "compiled",
    progress: bool | None = None,
    callback: Callable[[float], None] | None = None,
    sim: Simulator | None = None,
    **simulator_options: Any,
) -> tuple[SimulationResult, float]:
    """Simulate the scenario under ``law``; returns the result and the wall time [s].

    ``sim``: a prebuilt simulator (default :func:`simulator` with ``backend`` and
    ``simulator_options``). The result's metadata records the law, the scenario, the task
    order and the backends of the controller and the plant."""
    sc = setup.scenario
    sim = sim if sim is not None else simulator(setup, law, backend=backend, **simulator_options)
    start = time.perf_counter()
    result = sim.run(
        setup.q0,
        setup.v0,
        sc.simulation.duration,
        progress=progress,
        label=f"{law:>12}",
        callback=_watch_divergence(sc, sim, callback),
    )
    wall = time.perf_counter() - start
    controller_backend = getattr(sim.controller, "backend", "external")
    result.metadata.update(
        {
            "law": law,
            "scenario": sc.name,
            "tasks": list(sc.tasks.order),
            "backend": {"controller": controller_backend, "plant": sim.plant.backend},
        }
    )
    return result, wall


def _watch_divergence(
    sc: Scenario, sim: Simulator, callback: Callable[[float], None] | None
) -> Callable[[float], None] | None:
    """``callback``, and with the scenario's ``divergence_error_m`` a check (every 100 steps,
    where the simulator calls back) that the top task's error ||x~_1|| of the controller's last
    command stays below it: else a StateError, which the simulator reports as a DivergenceError
    with the result up to there (a loop that lost its top task, not a NaN)."""
    bound = sc.simulation.divergence_error
    if bound is None:
        return callback
    get = getattr(sim.controller, "diagnostics", None)
    if not callable(get):
        raise ParameterError(
            f"{sc.source}: divergence_error_m needs a controller with diagnostics (x_tilde_1)"
        )
    task = sc.tasks.order[0]

    def check(t: float) -> None:
        if callback is not None:
            callback(t)
        error = float(np.linalg.norm(get()["x_tilde_1"]))
        if not error <= bound:
            raise StateError(
                f"the loop lost its top task {task!r}: ||x~_1|| = {error:.3g} m at "
                f"t = {t:.2f} s exceeds the scenario's divergence_error_m = {bound:g} m "
                f"(saturation {sc.actuators.saturation!r})"
            )

    return check


def warm_cache(setup: StudySetup, laws: Sequence[str] | None = None) -> float:
    """Build the compiled plant step and every law's compiled controller once (compiling on a
    cold cache, e.g. in the parent process before per-law workers fork); returns the seconds."""
    start = time.perf_counter()
    for law in laws or setup.scenario.controller.laws:
        # the law's compiled controller, the plant's step and the fused closed loop
        simulator(setup, law).prepare()
    return time.perf_counter() - start
