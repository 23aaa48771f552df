"""The compiled plant (eelume.sim._compiled) equals the NumPy model and the reference integrator."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from eelume.model.actuators import Allocation, Allocator
from eelume.sim._compiled import FastPlant
from eelume.sim.simulator import Simulator


@pytest.fixture(scope="module")
def fast_eelume(eelume):
    # the CasADi virtual machine runs the same expression graph as the generated C code
    return FastPlant(eelume, backend="function")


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


def test_rkmk4_step_matches_simulator_step(eelume, fast_eelume):
    dt = 1e-3
    sim = Simulator(eelume, None, dt=dt)
    direct = Simulator(eelume, None, dt=dt, actuation="direct")
    for q, v, u in _states(eelume, 1):
        terms = eelume.terms(q, v)
        tau = terms.B @ u
        held = Allocation(u, u, tau, np.zeros(eelume.n_u, dtype=bool), 0.0)
        a1 = eelume.forward_dynamics(q, v, tau, terms=terms)
        q_ref, v_ref = sim.step(0.0, q, v, held, a1)
        q_new, v_new, B_new = fast_eelume.step(q, v, u, dt)
        assert np.abs(q_new - q_ref).max() < 1e-12
        assert np.abs(v_new - v_ref).max() < 1e-10
        assert np.abs(B_new - eelume.terms(q_ref, v_ref).B).max() < 1e-12
        held_tau = Allocation(tau, np.zeros(eelume.n_u), tau, np.zeros(eelume.n_u, bool), 0.0)
        q_ref, v_ref = direct.step(0.0, q, v, held_tau, a1)
        q_new, v_new = fast_eelume.step_tau(q, v, tau, dt)
        assert np.abs(q_new - q_ref).max() < 1e-12
        assert np.abs(v_new - v_ref).max() < 1e-10


def test_lie_group_parts_match_pinocchio(eelume, fast_eelume):
    import casadi as ca

    integ = fast_eelume.symbolic["integrate"]
    rate = fast_eelume.symbolic["tangent_rate"]
    rng = np.random.default_rng(2)
    for scale in (0.0, 1e-9, 1e-3, 0.3, 2.0):  # both sides of the series threshold
        q0 = pin.integrate(eelume.model, pin.neutral(eelume.model), rng.uniform(-2, 2, eelume.nv))
        theta = scale * rng.uniform(-1, 1, eelume.nv)
        v = rng.uniform(-1, 1, eelume.nv)
        q_ref = pin.integrate(eelume.model, q0, theta)
        assert np.abs(np.asarray(integ(q0, theta)).ravel() - q_ref).max() < 1e-13
        J = pin.dIntegrate(eelume.model, q0, theta, pin.ARG1)
        r_ref = np.linalg.solve(J, v)
        # Pinocchio's series of Jexp6 is good to ~1e-10 around |theta| ~ 1e-3 (ours to ~1e-13,
        # checked against an extended-precision right Jacobian); elsewhere both agree to 1e-12
        assert np.abs(np.asarray(rate(ca.DM(theta), ca.DM(v))).ravel() - r_ref).max() < 5e-10


def test_short_closed_loop_simulation_matches_reference():
    """0.3 s of the study (sliding mode) with the fast plant and fast controller against the
    NumPy plant and controller: same trajectory to rounding."""
    from controllers.fast import FastTaskPriorityController
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    sc = load_scenario()
    setup = build_setup(sc)
    plant = FastPlant(setup.plant, backend="function")

    def run(fast: bool):
        ctrl = setup.controller("sliding_mode")
        if fast:
            ctrl = FastTaskPriorityController.from_controller(ctrl, compile_backend="function")
        sim = Simulator(
            setup.plant,
            ctrl,
            dt=sc.dt,
            allocator=Allocator(
                setup.plant.actuator_limits, names=setup.plant.actuator_names, saturation="scale"
            ),
            fast=plant if fast else False,
        )
        return sim.run(setup.q0, setup.v0, 0.3, progress=False)

    ref, fast = run(False), run(True)
    assert fast.metadata["fast_plant"] and not ref.metadata["fast_plant"]
    assert np.abs(fast.q - ref.q).max() < 1e-9
    assert np.abs(fast.v - ref.v).max() < 1e-8
    assert np.abs(fast.tau_applied - ref.tau_applied).max() < 1e-6 * np.abs(ref.tau_applied).max()
    for key in ("x_tilde_1", "x_tilde_2", "x_tilde_3", "x_d_1", "V"):
        assert np.abs(fast.diagnostics[key] - ref.diagnostics[key]).max() < 1e-8, key


def test_fast_simulator_falls_back_with_external_force(eelume, fast_eelume):
    """tau_ext (a callback of the state) runs the stage loop with the compiled terms."""
    q0 = eelume.neutral()

    def push(t, q, v):
        return np.full(eelume.nv, 0.5)

    ref = Simulator(eelume, None, dt=1e-3, tau_ext=push).run(q0, np.zeros(eelume.nv), 0.01)
    fast = Simulator(eelume, None, dt=1e-3, tau_ext=push, fast=fast_eelume).run(
        q0, np.zeros(eelume.nv), 0.01
    )
    assert np.abs(fast.q - ref.q).max() < 1e-12
    assert np.abs(fast.v - ref.v).max() < 1e-10


def test_run_law_fast_is_run_law(tmp_path):
    """eelume.study._fast.run_law_fast: the study's run_law on the fast paths (short run)."""
    import dataclasses

    from eelume.study._fast import run_law_fast
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup, run_law

    sc = dataclasses.replace(load_scenario(), duration=0.05)
    setup = build_setup(sc)
    plant = FastPlant(setup.plant, backend="function")
    fast, wall = run_law_fast(
        setup, "sliding", progress=False, plant=plant, compile_backend="function"
    )
    ref, _ = run_law(setup, "sliding", progress=False)
    assert wall > 0 and fast.metadata["fast"] and fast.metadata["law"] == "sliding"
    assert fast.q.shape == ref.q.shape
    assert np.abs(fast.q - ref.q).max() < 1e-10
    assert np.abs(fast.u - ref.u).max() < 1e-6
    path = fast.save(tmp_path / "sliding.npz")
    assert path.exists()
