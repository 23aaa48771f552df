"""The RKMK4 simulator: energy conservation and dissipation, determinism, control modes,
external forces, results on disk."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from support import random_state

from eelume.model.vehicle import VehicleModel
from eelume.sim.result import SimulationResult
from eelume.sim.simulator import Simulator

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)


@pytest.fixture(scope="module")
def eelume(eelume: VehicleModel) -> VehicleModel:
    """These tests check the physics on the NumPy backend, the readable oracle."""
    return eelume.replace(backend="numpy")


def _energy(model: VehicleModel, result: SimulationResult) -> np.ndarray:
    return np.array(
        [model.terms(q, v).kinetic_energy() for q, v in zip(result.q, result.v, strict=True)]
    )


def test_free_motion_conserves_kinetic_energy(eelume: VehicleModel) -> None:
    """Damping off, neutral buoyancy, no actuation: 1/2 zeta^T M zeta (rigid body + added
    mass) is a constant of motion. RK4 with dt = 5 ms over 10 s keeps it to <= 1e-6
    relative (measured ~1e-9); a wrong C or a frozen-frame integrator would not."""
    plant = eelume.replace(linear_damping=False, nonlinear_drag=False)
    q0, v0 = random_state(plant.model, np.random.default_rng(0), speed=0.5)
    result = Simulator(plant, dt=5e-3, actuation="direct").run(q0, v0, 10.0)
    energy = _energy(plant, result)
    assert np.abs(energy / energy[0] - 1).max() <= 1e-6
    assert np.abs(result.v[-1] - v0).max() > 1e-2  # the motion is not trivial


def test_damped_motion_loses_energy_monotonically(eelume: VehicleModel) -> None:
    q0, v0 = random_state(eelume.model, np.random.default_rng(1), speed=0.5)
    result = Simulator(eelume, dt=5e-3, actuation="direct").run(q0, v0, 5.0)
    energy = _energy(eelume, result)
    assert np.all(np.diff(energy) < 0)
    assert energy[-1] < 0.5 * energy[0]


def test_rkmk4_is_fourth_order(eelume: VehicleModel) -> None:
    """Halving dt divides the end-point error by ~16 (RKMK4 on SE(3) x R^8)."""
    plant = eelume.replace(linear_damping=False, nonlinear_drag=False)
    q0, v0 = random_state(plant.model, np.random.default_rng(2), speed=1.0)
    v0[3:6] = [1.5, -1.0, 2.0]  # fast base rotation: the Lie-group part matters

    def end(dt: float) -> tuple[np.ndarray, np.ndarray]:
        r = Simulator(plant, dt=dt, actuation="direct").run(q0, v0, 0.4)
        return r.q[-1], r.v[-1]

    q_ref, v_ref = end(2.5e-3)
    errors = []
    for dt in (4e-2, 2e-2):
        q, v = end(dt)
        errors.append(
            np.linalg.norm(pin.difference(plant.model, q_ref, q)) + np.linalg.norm(v - v_ref)
        )
    assert 11 < errors[0] / errors[1] < 22


def test_simulation_is_deterministic(eelume: VehicleModel) -> None:
    q0, v0 = random_state(eelume.model, np.random.default_rng(3), speed=0.3)

    class Pd:
        def command(self, t, q, v):
            return -20.0 * v

    runs = [Simulator(eelume, Pd(), dt=2e-3).run(q0, v0, 0.2) for _ in range(2)]
    for name in ("q", "v", "tau_cmd", "tau_applied", "u_cmd", "u", "saturated"):
        assert np.array_equal(getattr(runs[0], name), getattr(runs[1], name))


def test_zero_order_hold_holds_commands(eelume: VehicleModel) -> None:
    calls = []

    class Recorder:
        def command(self, t, q, v):
            calls.append(t)
            return np.zeros(eelume.nv)

    q0 = eelume.neutral()
    Simulator(eelume, Recorder(), dt=1e-3, control_period=5e-3).run(q0, np.zeros(14), 0.02)
    assert np.allclose(calls, [0.0, 0.005, 0.01, 0.015, 0.02])
    calls.clear()
    Simulator(eelume, Recorder(), dt=1e-3, continuous=True).run(q0, np.zeros(14), 0.002)
    # continuous: at every logged time t_0, t_1, t_2 (= stage 1 of the next step) and at
    # stages 2, 3, 4 of each of the two steps
    assert len(calls) == 3 + 2 * 3
    assert calls[0] == 0.0


def test_constant_external_force_changes_momentum(eelume: VehicleModel) -> None:
    """A constant world force F on the straight vehicle at rest, no damping: after T the base
    moves at F T / (m + surge added mass) along its body axis (all links aligned)."""
    plant = eelume.replace(linear_damping=False, nonlinear_drag=False)
    force = 10.0

    def push(t, q, v):
        return plant.link_wrench_generalized("link_1", np.array([force, 0, 0, 0, 0, 0]), q)

    r = Simulator(plant, dt=1e-2, actuation="direct", tau_ext=push).run(
        plant.neutral(), np.zeros(14), 1.0
    )
    mass = sum(i.mass for i in plant.model.inertias)
    added = sum(link.added_mass[0, 0] for link in plant.hydro.links.values())
    assert r.v[-1, 0] == pytest.approx(force * 1.0 / (mass + added), rel=1e-9)
    assert np.abs(r.v[-1, 1:]).max() < 1e-9


def test_result_round_trip(tmp_path, eelume: VehicleModel) -> None:
    class Pd:
        def command(self, t, q, v):
            return -5.0 * v

        def diagnostics(self):
            return {"gain": np.array([5.0]), "level_error": np.ones(3)}

    q0, v0 = random_state(eelume.model, np.random.default_rng(4), speed=0.2)
    result = Simulator(eelume, Pd(), dt=5e-3).run(q0, v0, 0.05)
    path = result.save(tmp_path / "run.npz")
    back = SimulationResult.load(path)
    for name in ("t", "q", "v", "tau_cmd", "tau_applied", "u_cmd", "u", "saturated"):
        logged = getattr(result, name)  # equal to the stored precision (tests/test_result.py)
        stored = logged.astype(SimulationResult.stored_dtype(name, logged))
        assert getattr(back, name).dtype == stored.dtype
        assert np.array_equal(getattr(back, name), stored)
    assert back.diagnostics["level_error"].shape == (11, 3)
    assert back.metadata["dt"] == 5e-3
    assert back.metadata["actuator_names"][0] == "thruster_1"


def test_saturation_is_logged(eelume: VehicleModel) -> None:
    class Huge:
        def command(self, t, q, v):
            tau = np.zeros(eelume.nv)
            tau[0] = 1e4  # far beyond seven 60 N thrusters
            return tau

    r = Simulator(eelume, Huge(), dt=1e-2).run(eelume.neutral(), np.zeros(14), 0.05)
    assert r.saturated.any(axis=1).all()
    assert r.saturated_fraction == 1.0
    assert np.abs(r.u).max() <= 60.0
    assert np.abs(r.u_cmd).max() > 60.0


def test_divergence_carries_the_partial_result() -> None:
    """A run that fails mid-way raises DivergenceError (a StateError) with the result up to the
    last finite sample; the error pickles with it (multiprocessing workers)."""
    import pickle

    from eelume.errors import DivergenceError, StateError
    from eelume.model import VehicleModel
    from eelume.sim.simulator import Simulator

    plant = VehicleModel.eelume(backend="numpy")

    class Exploding:
        def command(self, t, q, v):
            return np.full(plant.nv, np.inf if t >= 0.0105 else 0.0)

    sim = Simulator(plant, Exploding(), dt=1e-3, actuation="direct")
    with pytest.raises(DivergenceError, match="non-finite tau at t = 0.011") as info:
        sim.run(plant.neutral(), np.zeros(plant.nv), 0.05)
    assert isinstance(info.value, StateError)
    partial = info.value.result
    assert len(partial) == 11 and partial.t[-1] == pytest.approx(0.010)
    assert np.all(np.isfinite(partial.q)) and np.all(np.isfinite(partial.v))
    again = pickle.loads(pickle.dumps(info.value))
    assert type(again) is DivergenceError and len(again.result) == 11
    assert str(again) == str(info.value)


def test_a_run_whose_logs_do_not_fit_is_refused_before_allocating() -> None:
    import tracemalloc

    from eelume.errors import ParameterError
    from eelume.model import VehicleModel
    from eelume.sim.simulator import Simulator

    plant = VehicleModel.eelume(backend="numpy")
    sim = Simulator(plant, None, dt=1e-3, actuation="direct")
    tracemalloc.start()
    try:
        with pytest.raises(ParameterError, match=r"would need 6\.54e\+05 GiB .*max_log_bytes"):
            sim.run(plant.neutral(), np.zeros(plant.nv), 1e9)  # 1e12 steps
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 50e6  # nothing of the logs' size was allocated (NumPy reports to tracemalloc)

    class Chatty:  # 80 kB of diagnostics per sample
        def command(self, t, q, v):
            return np.zeros(plant.nv)

        def diagnostics(self):
            return {"big": np.zeros(10_000)}

    sim = Simulator(plant, Chatty(), dt=1e-3, actuation="direct")
    sim.max_log_bytes = 10 * 2**20  # the state logs of 1 s fit, the diagnostics do not
    with pytest.raises(ParameterError, match=r"GiB for the logs \(limit"):
        sim.run(plant.neutral(), np.zeros(plant.nv), 1.0)
    sim.run(plant.neutral(), np.zeros(plant.nv), 0.05)  # 4 MB: runs


def test_a_singular_model_on_the_numpy_path_is_a_divergence() -> None:
    """The NumPy model's Cholesky (SciPy) fails on a mass matrix that is not positive definite:
    reported as a DivergenceError with the partial result, not a raw SciPy LinAlgError."""
    from eelume.errors import DivergenceError
    from eelume.model import VehicleModel
    from eelume.sim.simulator import Simulator

    plant = VehicleModel.eelume(backend="numpy")
    real_terms = plant.terms
    calls = {"n": 0}

    def terms(q, v):
        t = real_terms(q, v)
        calls["n"] += 1
        if calls["n"] > 20:  # the model turns singular after a few steps
            t.M[:] = 0.0
        return t

    plant.terms = terms  # type: ignore[method-assign]
    sim = Simulator(plant, None, dt=1e-3, actuation="direct", continuous=True)
    with pytest.raises(DivergenceError) as info:
        sim.run(plant.neutral(), np.zeros(plant.nv), 0.1)
    assert isinstance(info.value.__cause__, np.linalg.LinAlgError)
    assert 1 <= len(info.value.result) <= 10
