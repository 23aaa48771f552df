"""The plant's two backends in simulation: the compiled RKMK4 step (eelume.sim._compiled, the
integrator's one scheme traced with CasADi) equals the NumPy integrator and the simulator's stage
loop; closed-loop runs on both backends agree."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from eelume.model.actuators import Allocation, Allocator
from eelume.model.vehicle import VehicleModel
from eelume.sim._compiled import symbolic_integrate, symbolic_tangent_rate
from eelume.sim.integrator import RKMK4, PinocchioLieGroup, rkmk4_step
from eelume.sim.simulator import Simulator


@pytest.fixture(scope="module")
def eelume(eelume: VehicleModel) -> VehicleModel:
    """The NumPy oracle."""
    return eelume.replace(backend="numpy")


@pytest.fixture(scope="module")
def fast_eelume(eelume: VehicleModel) -> VehicleModel:
    # the CasADi virtual machine runs the same expression graph as the generated C code
    return eelume.replace(backend="compiled", build="function")


def _states(vm, seed, count=3):
    rng = np.random.default_rng(seed)
    for k in range(count):
        q = pin.integrate(vm.model, pin.neutral(vm.model), rng.uniform(-1.5, 1.5, vm.nv))
        v = np.zeros(vm.nv) if k == 0 else rng.uniform(-1, 1, vm.nv)  # at rest: theta = 0
        yield q, v, rng.uniform(-30, 30, vm.n_u)


def test_terms_and_zeta_dot(eelume, fast_eelume):
    for q, v, u in _states(eelume, 0):
        ref = eelume.terms(q, v)
        fast = fast_eelume.terms(q, v)
        for name in ("M", "C", "D_L", "d_N", "g", "tau_current", "B"):
            a, b = getattr(fast, name), getattr(ref, name)
            assert np.abs(a - b).max() <= 1e-10 * max(1.0, np.abs(b).max()), name
        a_ref = eelume.forward_dynamics(q, v, ref.B @ u, terms=ref)
        scale = max(1.0, np.abs(a_ref).max())
        assert np.abs(fast_eelume.zeta_dot(q, v, u) - a_ref).max() <= 1e-10 * scale
        tau_ext = np.linspace(-1, 1, eelume.nv)
        a_ext = eelume.forward_dynamics(q, v, ref.B @ u, tau_ext, terms=ref)
        assert np.abs(fast_eelume.forward_dynamics(q, v, ref.B @ u, tau_ext) - a_ext).max() <= (
            1e-10 * scale
        )
        assert np.abs(fast_eelume.zeta_dot(q, v, u, tau_ext) - a_ext).max() <= 1e-10 * scale


def test_rkmk4_step_matches_simulator_step(eelume, fast_eelume):
    """The compiled step (one call) and the NumPy integrator against the simulator's stages."""
    dt = 1e-3
    sim = Simulator(eelume, None, dt=dt)
    direct = Simulator(eelume, None, dt=dt, actuation="direct")
    compiled, numeric = RKMK4(fast_eelume), RKMK4(eelume)
    for q, v, u in _states(eelume, 1):
        terms = eelume.terms(q, v)
        tau = terms.B @ u
        held = Allocation(u, u, tau, np.zeros(eelume.n_u, dtype=bool), 0.0)
        a1 = eelume.forward_dynamics(q, v, tau, terms=terms)
        q_ref, v_ref = sim.step(0.0, q, v, held, a1)
        q_new, v_new, B_new = compiled.step(q, v, u, dt)
        assert np.abs(q_new - q_ref).max() < 1e-12
        assert np.abs(v_new - v_ref).max() < 1e-10
        assert np.abs(B_new - eelume.terms(q_ref, v_ref).B).max() < 1e-12
        q_np, v_np, B_np = numeric.step(q, v, u, dt)  # the same scheme, the same numbers
        assert np.array_equal(q_np, q_ref) and np.array_equal(v_np, v_ref)
        assert np.array_equal(B_np, eelume.terms(q_ref, v_ref).B)
        held_tau = Allocation(tau, np.zeros(eelume.n_u), tau, np.zeros(eelume.n_u, bool), 0.0)
        q_ref, v_ref = direct.step(0.0, q, v, held_tau, a1)
        q_new, v_new = compiled.step_tau(q, v, tau, dt)
        assert np.abs(q_new - q_ref).max() < 1e-12
        assert np.abs(v_new - v_ref).max() < 1e-10
        q_np, v_np = numeric.step_tau(q, v, tau, dt)
        assert np.array_equal(q_np, q_ref) and np.array_equal(v_np, v_ref)
        # the simulator's stage loop on the compiled plant (what tau_ext / continuous use)
        q_st, v_st = Simulator(fast_eelume, None, dt=dt).step(0.0, q, v, held, a1)
        q_ref, v_ref = sim.step(0.0, q, v, held, a1)
        assert np.abs(q_st - q_ref).max() < 1e-12
        assert np.abs(v_st - v_ref).max() < 1e-10


def test_numpy_integrator_reuses_the_terms_of_its_last_state_safely(eelume):
    """The NumPy integrator keeps the terms at the state it returned (the next step's a_1 and
    B): consecutive steps equal the simulator's stages exactly, also after the caller changed
    the returned arrays in place."""
    dt = 1e-3
    sim, integrator = Simulator(eelume, None, dt=dt), RKMK4(eelume)
    (q, v, u), *_ = _states(eelume, 4, count=1)
    v = np.full(eelume.nv, 0.2)

    def reference(q, v):
        terms = eelume.terms(q, v)
        held = Allocation(u, u, terms.B @ u, np.zeros(eelume.n_u, dtype=bool), 0.0)
        a1 = eelume.forward_dynamics(q, v, terms.B @ u, terms=terms)
        return sim.step(0.0, q, v, held, a1)

    q1, v1, _ = integrator.step(q, v, u, dt)
    q2_ref, v2_ref = reference(q1, v1)
    q2, v2, B2 = integrator.step(q1, v1, u, dt)  # from the kept terms
    assert np.array_equal(q2, q2_ref) and np.array_equal(v2, v2_ref)
    assert np.array_equal(B2, eelume.terms(q2, v2).B)
    v2[0] += 0.1  # changed in place by the caller: the kept terms no longer apply
    q3_ref, v3_ref = reference(q2, v2)
    q3, v3, _ = integrator.step(q2, v2, u, dt)
    assert np.array_equal(q3, q3_ref) and np.array_equal(v3, v3_ref)


def test_one_scheme_for_numbers_and_symbols(eelume):
    """rkmk4_step is one function: evaluated on NumPy arrays and traced with CasADi MX it gives
    the same step (here on the linear test problem q' = v, v' = -q of a revolute joint)."""
    lin = lambda q0, th: q0 + th  # noqa: E731
    rate = lambda q0, th, v: v  # noqa: E731
    acc = lambda s, q, v: -q  # noqa: E731
    q, v, dt = np.array([0.3]), np.array([-0.2]), 0.1
    qn, vn = rkmk4_step(lin, rate, acc, q, v, dt)
    qs, vs, ds = ca.MX.sym("q"), ca.MX.sym("v"), ca.MX.sym("dt")
    f = ca.Function("step", [qs, vs, ds], list(rkmk4_step(lin, rate, acc, qs, vs, ds)))
    qc, vc = (float(x) for x in f(q, v, dt))
    assert abs(qc - qn[0]) < 1e-15 and abs(vc - vn[0]) < 1e-15
    exact = np.array([0.3 * np.cos(dt) - 0.2 * np.sin(dt), -0.3 * np.sin(dt) - 0.2 * np.cos(dt)])
    assert np.abs(np.array([qn[0], vn[0]]) - exact).max() < 1e-6  # fourth order: ~dt^5


def test_lie_group_parts_match_pinocchio(eelume, fast_eelume):
    model = eelume.model
    q0s, ths, vs = ca.SX.sym("q0", model.nq), ca.SX.sym("th", model.nv), ca.SX.sym("v", model.nv)
    integ = ca.Function("integrate", [q0s, ths], [symbolic_integrate(model, q0s, ths)])
    rate = ca.Function("rate", [ths, vs], [symbolic_tangent_rate(model, ths, vs)])
    numeric = PinocchioLieGroup(model)
    rng = np.random.default_rng(2)
    for scale in (0.0, 1e-9, 1e-3, 0.3, 2.0):  # both sides of the series threshold
        q0 = pin.integrate(eelume.model, pin.neutral(eelume.model), rng.uniform(-2, 2, eelume.nv))
        theta = scale * rng.uniform(-1, 1, eelume.nv)
        v = rng.uniform(-1, 1, eelume.nv)
        q_ref = pin.integrate(eelume.model, q0, theta)
        assert np.abs(np.asarray(integ(q0, theta)).ravel() - q_ref).max() < 1e-13
        J = pin.dIntegrate(eelume.model, q0, theta, pin.ARG1)
        r_ref = np.linalg.solve(J, v)
        assert np.array_equal(numeric.integrate(q0, theta), q_ref)
        assert np.array_equal(numeric.tangent_rate(q0, theta, v), r_ref)
        # Pinocchio's series of Jexp6 is good to ~1e-10 around |theta| ~ 1e-3 (ours to ~1e-13,
        # checked against an extended-precision right Jacobian); elsewhere both agree to 1e-12
        assert np.abs(np.asarray(rate(ca.DM(theta), ca.DM(v))).ravel() - r_ref).max() < 5e-10


def test_short_closed_loop_simulation_matches_reference():
    """0.3 s of the study (sliding mode) with the fast plant and fast controller against the
    NumPy plant and controller: same trajectory to rounding."""
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    sc = load_scenario()
    setup = build_setup(sc)
    plants = {
        True: setup.plant.replace(backend="compiled", build="function"),
        False: setup.plant.replace(backend="numpy"),
    }

    def run(fast: bool):
        ctrl = setup.controller("sliding_mode", backend="numpy")
        if fast:
            ctrl = ctrl.replace(backend="compiled", build="function")
        plant = plants[fast]
        sim = Simulator(
            plant,
            ctrl,
            dt=sc.simulation.dt,
            allocator=Allocator(
                plant.actuator_limits,
                names=plant.actuator_names,
                saturation="scale",
                backend=plant.backend,
                build="function",
            ),
        )
        return sim.run(setup.q0, setup.v0, 0.3, progress=False)

    ref, fast = run(False), run(True)
    assert fast.metadata["plant_backend"] == "compiled" and ref.metadata["plant_backend"] == "numpy"
    assert np.abs(fast.q - ref.q).max() < 1e-9
    assert np.abs(fast.v - ref.v).max() < 1e-8
    assert np.abs(fast.tau_applied - ref.tau_applied).max() < 1e-6 * np.abs(ref.tau_applied).max()
    for key in ("x_tilde_1", "x_tilde_2", "x_tilde_3", "x_d_1", "V"):
        assert np.abs(fast.diagnostics[key] - ref.diagnostics[key]).max() < 1e-8, key


def test_compiled_plant_with_external_force_runs_the_stage_loop(eelume, fast_eelume):
    """tau_ext (a callback of the state) runs the stage loop with the compiled terms."""
    q0 = eelume.neutral()

    def push(t, q, v):
        return np.full(eelume.nv, 0.5)

    ref = Simulator(eelume, None, dt=1e-3, tau_ext=push).run(q0, np.zeros(eelume.nv), 0.01)
    fast = Simulator(fast_eelume, None, dt=1e-3, tau_ext=push).run(q0, np.zeros(eelume.nv), 0.01)
    assert np.abs(fast.q - ref.q).max() < 1e-12
    assert np.abs(fast.v - ref.v).max() < 1e-10


@pytest.mark.parametrize(
    "options",
    [{}, {"actuation": "direct"}, {"continuous": True}, {"control_period": 5e-3}],
    ids=["allocate", "direct", "continuous", "zoh-5ms"],
)
def test_both_backends_simulate_alike(eelume, fast_eelume, options):
    """Closed loop (a damping controller), every control mode: same trajectory to rounding;
    the default allocator follows the plant's backend."""

    class Damping:
        def command(self, t, q, v):
            return -20.0 * v

    rng = np.random.default_rng(3)
    q0, v0 = eelume.neutral(), rng.uniform(-0.5, 0.5, eelume.nv)
    sims = [Simulator(p, Damping(), dt=1e-3, **options) for p in (eelume, fast_eelume)]
    assert sims[0].allocator.backend == "numpy" and sims[1].allocator.backend == "compiled"
    ref, fast = (sim.run(q0, v0, 0.03, progress=False) for sim in sims)
    assert np.abs(fast.q - ref.q).max() < 1e-12
    assert np.abs(fast.v - ref.v).max() < 1e-10
    assert np.abs(fast.u - ref.u).max() < 1e-9


def test_simulator_takes_no_backend_switch(eelume):
    """The backend is the plant's: no ``fast=`` argument."""
    with pytest.raises(TypeError):
        Simulator(eelume, None, fast=True)  # type: ignore[call-arg]


def test_run_law_is_one_runner_for_both_backends(tmp_path):
    """eelume.study.runner.run_law: the compiled and the numpy backends (short run)."""

    from eelume.study.runner import run_law, simulator
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    sc = load_scenario().replace(simulation={"duration": 0.05})
    setup = build_setup(sc)
    plant = setup.plant.replace(backend="compiled", build="function")
    sim = simulator(setup, "sliding", plant=plant, build="function")
    fast, wall = run_law(setup, "sliding", progress=False, sim=sim)
    ref, _ = run_law(setup, "sliding", backend="numpy", progress=False)
    assert wall > 0 and fast.metadata["law"] == "sliding"
    assert fast.metadata["backend"] == {"controller": "compiled", "plant": "compiled"}
    assert ref.metadata["backend"] == {"controller": "numpy", "plant": "numpy"}
    assert fast.q.shape == ref.q.shape
    assert np.abs(fast.q - ref.q).max() < 1e-10
    assert np.abs(fast.u - ref.u).max() < 1e-6
    path = fast.save(tmp_path / "sliding.npz")
    assert path.exists()


def test_both_backends_refuse_the_same_states():
    """The RKMK4 step checks the state on both backends (a quaternion of norm 1.1, NaN, shape)."""
    from eelume.errors import ShapeError, StateError
    from eelume.model import VehicleModel
    from eelume.sim.integrator import RKMK4

    for backend in ("numpy", "compiled"):
        plant = VehicleModel.eelume(backend=backend)
        step = RKMK4(plant)
        q, v, u = plant.neutral(), np.zeros(plant.nv), np.zeros(plant.n_u)
        long_quat = q.copy()
        long_quat[3:7] *= 1.1
        with pytest.raises(StateError, match="unit norm"):
            step.step(long_quat, v, u, 1e-3)
        with pytest.raises(StateError):
            step.step(q, np.full(plant.nv, np.nan), u, 1e-3)
        with pytest.raises(ShapeError):
            step.step(q[:-1], v, u, 1e-3)
        with pytest.raises(StateError, match="unit norm"):
            step.step_tau(long_quat, v, np.zeros(plant.nv), 1e-3)
