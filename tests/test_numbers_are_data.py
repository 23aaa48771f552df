"""Numbers are data: a changed number is a new parameter vector, never new generated code.

For the model, the controller (every law and a user law) and the fused closed loop, a changed
number gives the same result as a fresh build (memo cleared: traced again from scratch) to
1e-12, while the process compiles nothing (eelume.codegen.COUNTERS: no compile_functions call,
no compiler run); bad parameter input gets a clear error.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from controllers import TaskPriorityController
from controllers.laws import LAWS, SlidingLaw
from eelume import codegen
from eelume.errors import ParameterError, StructureError
from eelume.model.hydro_params import scale_hydrodynamics
from eelume.model.vehicle import VehicleModel
from eelume.parameters import Parameters, check_parameter_vector
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

RTOL = 1e-12  # same code, same inputs: only the order of evaluation may differ (none here)


@pytest.fixture(scope="module")
def setup():
    return build_setup(load_scenario())


def _state(vm, seed):
    rng = np.random.default_rng(seed)
    q = vm.neutral()
    q[7:] = rng.uniform(-0.6, 0.6, vm.nv - 6)
    return q, rng.uniform(-0.5, 0.5, vm.nv)


def _rel(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / max(1.0, np.abs(b).max()))


def _builds():
    return codegen.COUNTERS["compilations"], codegen.COUNTERS["compiler_runs"]


@pytest.fixture(autouse=True)
def _no_structure_index(monkeypatch):
    """Every build of these tests traces its structure (the structure index is off): a fresh
    build is a new trace, not a library found by its structure key."""
    monkeypatch.setenv("EELUME_TPIC_STRUCTURE_INDEX", "off")


def _fresh(make):
    """``make()`` traced from scratch (no structure remembered; the disk cache may serve the
    library of the same generated source, which is the point)."""
    codegen.clear_memo()
    return make()


# ----------------------------------------------------------------------------- the vector
def test_parameters_keep_structural_zeros_and_symmetry():
    P = Parameters("test")
    K = P.add("K", np.diag([1.0, 2.0, 0.0]), symmetric=True)
    A = P.add("A", np.array([[0.0, 3.0], [4.0, 0.0]]))
    c = P.add("c", [0.0, 0.0], dense=True)
    z = P.add("z", 0.0)
    assert P.layout.size == 2 + 2 + 2

    def symbols(x):
        return sum(not x[k].is_zero() for k in range(x.numel()))

    assert symbols(K) == 2 and symbols(A) == 2 and symbols(c) == 2 and z == 0.0
    np.testing.assert_array_equal(P.values, [1.0, 2.0, 3.0, 4.0, 0.0, 0.0])
    layout = P.layout
    p = layout.vector(
        {"K": np.diag([5.0, 6.0, 0.0]), "A": [[0, 7.0], [8.0, 0]], "c": [1, 2], "z": 0}
    )
    np.testing.assert_array_equal(p, [5.0, 6.0, 7.0, 8.0, 1.0, 2.0])
    with pytest.raises(StructureError, match=r"'K' is nonzero .* structural zero"):
        layout.vector({"K": np.ones((3, 3)), "A": np.eye(2) * 0, "c": [0, 0], "z": 0})
    with pytest.raises(StructureError, match="exactly symmetric"):
        layout.vector({"K": np.triu(np.ones((3, 3))), "A": 0 * np.eye(2), "c": [0, 0], "z": 0})
    with pytest.raises(ParameterError, match=r"'A' must have shape \(2, 2\)"):
        layout.vector({"K": np.diag([1.0, 1, 0]), "A": np.eye(3), "c": [0, 0], "z": 0})
    with pytest.raises(ParameterError, match="missing"):
        layout.vector({"K": np.diag([1.0, 1, 0])})
    with pytest.raises(ParameterError, match="'c' must be finite"):
        layout.vector({"K": np.diag([1.0, 1, 0]), "A": 0 * np.eye(2), "c": [np.nan, 0], "z": 0})
    with pytest.raises(ParameterError, match="complex"):
        P.add("w", np.array([1j]))
    with pytest.raises(ParameterError, match="registered twice"):
        P.add("K", 1.0)


def test_parameter_vector_checks_size_and_values():
    with pytest.raises(ParameterError, match=r"ctl: the parameter vector must have shape \(3,\)"):
        check_parameter_vector(np.zeros(4), 3, "ctl")
    with pytest.raises(ParameterError, match="must be finite"):
        check_parameter_vector([0.0, np.inf, 0.0], 3, "ctl")
    with pytest.raises(ParameterError, match="complex"):
        check_parameter_vector(np.zeros(3, complex), 3, "ctl")


# ----------------------------------------------------------------------------- the model
def test_model_numbers_change_without_a_build(setup):
    plant = setup.plant
    q, v = _state(plant, 1)
    plant.terms(q, v)  # built (or loaded) once
    before = _builds()
    variants = [
        plant.replace(inertia_scale=1.23),
        plant.replace(hydro=scale_hydrodynamics(plant.hydro, added_mass=0.7, nonlinear_drag=2.5)),
        plant.replace(hydro=scale_hydrodynamics(plant.hydro, linear_damping=1.4)),
    ]
    got = [vm.terms(q, v) for vm in variants]
    assert _builds() == before, "a changed number compiled something"
    assert all(vm.structure() == plant.structure() for vm in variants)
    for vm, T in zip(variants, got, strict=True):
        fresh = _fresh(lambda vm=vm: vm.replace()).terms(q, v)
        numpy = vm.replace(backend="numpy").terms(q, v)
        for name in ("M", "C", "D_L", "d_N", "g", "tau_current"):
            assert _rel(getattr(T, name), getattr(fresh, name)) <= RTOL, name
            assert _rel(getattr(T, name), getattr(numpy, name)) <= 1e-10, name
        assert not np.allclose(T.M, got[0].M) or vm is variants[0]


def test_a_new_sparsity_is_a_new_structure(setup):
    """A number that breaks a structural zero (an off-diagonal rotational inertia where the
    description's is diagonal) gets other code: another structure digest, and the terms still
    equal the oracle; the layout of the first refuses the number."""
    import pinocchio as pin

    plant = setup.plant
    model = plant.model.copy()
    I0 = model.inertias[3]
    assert I0.inertia[0, 1] == 0.0  # the Eelume's links: principal axes along the link frame
    I = I0.inertia.copy()
    I[0, 1] = I[1, 0] = 0.1 * I[0, 0]
    model.inertias[3] = pin.Inertia(I0.mass, I0.lever, I)
    other = VehicleModel(model, plant.hydro, build="function")
    assert other.structure() != plant.structure()
    q, v = _state(plant, 2)
    T, N = other.terms(q, v), other.replace(backend="numpy").terms(q, v)
    assert _rel(T.M, N.M) <= 1e-10 and _rel(T.C, N.C) <= 1e-10
    from eelume.model._compiled import model_parameters

    blocks = [(name, value) for name, value, _, _ in model_parameters(other)]
    with pytest.raises(StructureError, match="'joint3.inertia' is nonzero"):
        plant.symbolic().params.layout.vector(blocks)


# ----------------------------------------------------------------------------- the controller
class DoubledDamping(SlidingLaw):
    """A user law: the sliding law with twice the damping term (written once, traced)."""

    name = "doubled_damping"

    def force(self, k, terms):
        g = self.gains[k]
        s = terms.x_tilde_dot + g.Lambda * terms.x_tilde
        return super().force(k, terms) - g.D @ s


def _gains(ctl, factor):
    return [
        {
            "K": factor * g.K,
            "D": factor * g.D,
            **({"Lambda": factor * g.Lambda} if g.Lambda is not None else {}),
            **({"K_S": factor * g.K_S} if g.K_S is not None else {}),
        }
        for g in ctl.law.gains
    ]


@pytest.mark.parametrize("law", [*sorted(LAWS), "user"])
def test_controller_numbers_change_without_a_build(setup, law, monkeypatch):
    if law == "user":
        monkeypatch.setitem(LAWS, "doubled_damping", DoubledDamping)
        law = "doubled_damping"
    ctl = setup.controller(law)
    q, v = _state(setup.plant, 3)
    ctl.command(0.5, q, v)
    before = _builds()
    changed = [
        ctl.replace(gains=_gains(ctl, 1.7)),
        ctl.replace(model=ctl.model.replace(inertia_scale=1.3)),
        ctl.replace(eps=0.05, gains=_gains(ctl, 0.6)),
    ]
    taus = [c.command(0.5, q, v) for c in changed]
    assert _builds() == before, "a changed number compiled something"
    for c, tau in zip(changed, taus, strict=True):
        fresh = _fresh(lambda c=c: c.replace())
        assert _rel(tau, fresh.command(0.5, q, v)) <= RTOL
        assert _rel(tau, c.replace(backend="numpy").command(0.5, q, v)) <= 1e-8
    assert _rel(taus[0], ctl.command(0.5, q, v)) > 1e-3  # the numbers did change the step


def test_controller_parameter_layout_names_every_number(setup):
    from controllers.parameters import controller_parameters

    ctl = setup.controller("sliding_mode")
    names = [name for name, _, _ in controller_parameters(ctl)]
    for task in ctl.names:
        assert {f"gains.{task}.{g}" for g in ("K", "D", "Lambda", "K_S")} <= set(names)
    assert {"law.eps", "singularity.sigma_min_squared"} <= set(names)
    p = ctl._step.parameters
    assert p.size == ctl.model.parameter_vector().size + ctl._step.symbolic.size1_in(6) - (
        ctl.model.parameter_vector().size
    )
    assert np.isfinite(p).all()


# ----------------------------------------------------------------------------- the closed loop
def test_fused_loop_numbers_change_without_a_build(setup):
    from eelume.study.runner import simulator

    def run(st, law="sliding"):
        sim = simulator(st, law, loop="fused")
        return sim.run(setup.q0, setup.v0, 0.2, progress=False)

    run(setup)
    before = _builds()
    sc = setup.scenario

    other = build_setup(
        sc.replace(controller_model={"inertia_scale": 1.25}, controller={"sign_epsilon": 0.02})
    )
    res = run(other)
    assert _builds()[1] == before[1], "a changed number ran the compiler"
    fresh = _fresh(lambda: run(other))
    np.testing.assert_allclose(res.q, fresh.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.tau_cmd, fresh.tau_cmd, rtol=1e-12, atol=1e-9)


def test_controllers_of_one_structure_share_the_compiled_step(setup):
    a = setup.controller("impedance")
    b = TaskPriorityController(
        a.model.replace(inertia_scale=0.9),
        a.stack,
        _gains(a, 2.0),
        a.references,
        law="impedance",
    )
    assert a._step.structure == b._step.structure
    assert a._step.symbolic is b._step.symbolic
    assert not np.array_equal(a._step.parameters, b._step.parameters)


# ----------------------------------------------------------------------------- the allocator
@pytest.mark.parametrize("saturation", ["clip", "scale"])
def test_allocator_numbers_change_without_a_build(setup, saturation):
    from eelume.model.actuators import Allocator

    plant = setup.plant
    q, v = _state(plant, 4)
    B = plant.terms(q, v).B
    tau = np.random.default_rng(5).uniform(-150, 150, plant.nv)  # beyond the limits
    limits = plant.actuator_limits

    def allocator(lim, w=None):
        return Allocator(lim, w, saturation=saturation)

    allocator(limits).allocate(B, tau)
    before = _builds()
    rng = np.random.default_rng(6)
    cases = [(limits * 0.7, None), (limits * 1.3, rng.uniform(0.5, 2.0, limits.size))]
    got = [allocator(lim, w).allocate(B, tau) for lim, w in cases]
    assert _builds() == before, "a changed limit or weight compiled something"
    for (lim, w), a in zip(cases, got, strict=True):
        fresh = _fresh(lambda lim=lim, w=w: allocator(lim, w)).allocate(B, tau)
        numpy = Allocator(lim, w, saturation=saturation, backend="numpy").allocate(B, tau)
        for name in ("u", "u_sat", "tau_applied"):
            assert _rel(getattr(a, name), getattr(fresh, name)) <= RTOL, name
            assert _rel(getattr(a, name), getattr(numpy, name)) <= 1e-9, name
        assert a.saturated.any()
    assert not np.allclose(got[0].u_sat, got[1].u_sat)


def test_priority_allocator_numbers_change_without_a_build(setup):
    """The compiled priority step takes the allocation's numbers as its input p: other limits
    and weights are no compiler run, equal a fresh build to 1e-12 and HiGHS to 1e-8."""
    from eelume.model.actuators import Allocator

    plant = setup.plant
    q, v = _state(plant, 4)
    B = plant.terms(q, v).B
    rng = np.random.default_rng(7)
    levels = [rng.uniform(-60, 60, plant.nv) for _ in range(3)]  # beyond the limits
    tau = np.sum(levels, axis=0)
    limits = plant.actuator_limits

    def allocator(lim, w=None, backend="compiled"):
        return Allocator(lim, w, saturation="priority", backend=backend)

    allocator(limits).allocate(B, tau, levels=levels)
    before = _builds()[1]
    cases = [(limits * 0.7, None), (limits * 1.3, rng.uniform(0.5, 2.0, limits.size))]
    got = [allocator(lim, w).allocate(B, tau, levels=levels) for lim, w in cases]
    assert _builds()[1] == before, "a changed limit or weight ran the compiler"
    for (lim, w), a in zip(cases, got, strict=True):
        fresh = _fresh(lambda lim=lim, w=w: allocator(lim, w)).allocate(B, tau, levels=levels)
        highs = allocator(lim, w, backend="numpy").allocate(B, tau, levels=levels)
        assert a.any_saturated and a.level_scale is not None
        for name in ("u_sat", "tau_applied", "level_scale"):
            assert _rel(getattr(a, name), getattr(fresh, name)) <= RTOL, name
            assert _rel(getattr(a, name), getattr(highs, name)) <= 1e-8, name
        assert np.all(np.abs(a.u_sat) <= lim * (1 + 1e-12))
    assert not np.allclose(got[0].u_sat, got[1].u_sat)


def test_allocator_structure_is_what_the_code_depends_on():
    """Allocator.structure(): the same for other finite limits and weights; another for an
    infinite limit made finite, another mode or (for "priority") another null_space option;
    the parameter layout names W^-1/2 and the finite limits."""
    from eelume.model.actuators import Allocator

    lim = np.array([60.0, 60.0, np.inf, 16.0])
    for mode in ("clip", "scale", "priority"):
        a = Allocator(lim, saturation=mode)
        b = Allocator(lim * 0.5, np.array([1.0, 2.0, 3.0, 4.0]), saturation=mode)
        assert a.structure() == b.structure()
        assert a.structure() != Allocator(np.full(4, 60.0), saturation=mode).structure()
        assert a.parameter_vector().size == b.parameter_vector().size == 4 + 3
    assert (
        Allocator(lim, saturation="clip").structure()
        != Allocator(lim).replace(saturation="scale").structure()
    )
    prio = Allocator(lim, saturation="priority")
    assert prio.structure() != prio.replace(null_space=False).structure()
    w = np.array([1.0, 4.0, 0.25, 1.0])
    alloc = Allocator(lim, w, ("a", "b", "c", "d"))
    layout = alloc.parameter_layout()
    assert layout.names == ("allocation.w_inv_sqrt", "allocation.limits")
    assert alloc.finite_limit_names == ("a", "b", "d")
    np.testing.assert_array_equal(
        layout.vector(
            {"allocation.w_inv_sqrt": 1 / np.sqrt(w), "allocation.limits": lim[[0, 1, 3]]}
        ),
        alloc.parameter_vector(),
    )


# ----------------------------------------------------------------------------- long snakes
def test_structured_step_gains_change_without_a_compiler_run(tmp_path):
    """projectors="structured" on the compiled backend: other gains are another parameter
    vector of the same generated code (traced again, never compiled again)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    from harness import _states, snake_setup  # the benchmark scenes (benchmarks/harness.py)

    plant, ref, q0 = snake_setup(8, tmp_path, model_backend="numpy", build="function")
    (t, q, v), *_ = _states(plant.model, q0, 1, 3, 5.0)
    ctl = ref.replace(law="sliding", backend="compiled", projectors="structured", build="auto")
    ctl.command(t, q, v)
    runs = codegen.COUNTERS["compiler_runs"]
    other = ctl.replace(gains=_gains(ctl, 1.9))
    tau = other.command(t, q, v)
    assert codegen.COUNTERS["compiler_runs"] == runs, "other gains ran the compiler"
    if ctl.build == "codegen":  # one library (its name holds the digest of its source)
        assert other._step._pre.function.name() == ctl._step._pre.function.name()
    oracle = other.replace(backend="numpy", projectors="dense").command(t, q, v)
    assert _rel(tau, oracle) <= 1e-8
    assert _rel(tau, ctl.command(t, q, v)) > 1e-3
