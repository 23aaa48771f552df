"""The paper's study on the fast paths: what :func:`eelume.study.setup.run_law` does, with the
compiled plant (``VehicleModel(backend="compiled")``: one compiled RKMK4 call per step), the
compiled controller
(:class:`controllers.TaskPriorityController`, compiled backend) and the compiled allocation.

``run_law_fast(setup, law)`` returns ``(result, wall_s)`` like ``run_law`` (same logs, same
metadata plus ``"fast": True``); a 60 s law takes ~25-35 s instead of ~3 min on the 2-core
machine. :func:`warm_cache` builds (and, on a cold cache, compiles) every library once, e.g. in
the parent process before the per-law workers are forked, so that the workers do not compile
the same code side by side.
"""

from __future__ import annotations

import time
from collections.abc import Callable

__all__ = ["fast_controller", "fast_simulator", "run_law_fast", "warm_cache"]


def fast_controller(setup, law: str, **options):
    """``setup.controller(law)`` on the compiled backend (options: see TaskPriorityController)."""
    return setup.controller(law, backend="compiled", **options)


def fast_simulator(setup, law: str, *, plant=None, **controller_options):
    """A :class:`~eelume.sim.simulator.Simulator` of the study for ``law`` on the fast paths;
    ``plant``: a compiled-backend plant to share between runs (default ``setup.plant``)."""
    from eelume.model.actuators import Allocator
    from eelume.sim.simulator import Simulator

    sc = setup.scenario
    plant = plant if plant is not None else setup.plant
    return Simulator(
        plant,
        fast_controller(setup, law, **controller_options),
        dt=sc.dt,
        control_period=None if sc.continuous else sc.control_period,
        continuous=sc.continuous,
        allocator=Allocator(
            plant.actuator_limits,
            names=plant.actuator_names,
            saturation=sc.saturation,
            backend=plant.backend,
        ),
    )


def run_law_fast(
    setup,
    law: str,
    *,
    progress: bool | None = None,
    callback: Callable[[float], None] | None = None,
    plant=None,
    **controller_options,
):
    """As :func:`eelume.study.setup.run_law` on the fast paths; returns (result, wall time [s]).
    ``plant``: a compiled-backend plant to share between runs (default ``setup.plant``)."""
    from eelume.study.setup import run_law

    sim = fast_simulator(setup, law, plant=plant, **controller_options)
    return run_law(setup, law, progress=progress, callback=callback, simulator=sim)


def warm_cache(setup, laws=None) -> float:
    """Build the fast plant and every law's fast controller once (compiling on a cold cache);
    returns the seconds it took."""
    from eelume.sim.integrator import RKMK4

    start = time.perf_counter()
    RKMK4(setup.plant).actuator_matrix(setup.q0)  # builds the plant's compiled RKMK4 step
    for law in laws or setup.scenario.laws:
        fast_controller(setup, law)
    return time.perf_counter() - start
