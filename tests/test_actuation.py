"""The fused actuation (controllers.actuation.Actuation: controller step + allocation +
saturation in one compiled call) equals the readable composition controller.command ->
allocator.allocate, on random seeded states of the Eelume study, saturated or not, flagged or not.

Both evaluate the same CasADi functions (the controller's step, the allocator's normal equations
and priority step), so they agree to rounding: 1e-12 relative (a compiler may order the same
operations differently in the two libraries). Flagged steps (Assumption-4 pivots, a badly
conditioned B, non-finite or non-unit inputs) are handed to the readable composition, so they
warn, fall back and raise exactly as it does.
"""

from __future__ import annotations

import warnings

import numpy as np
import pinocchio as pin
import pytest

from controllers.actuation import Actuation
from controllers.projectors import SingularityPolicy, SingularityWarning
from eelume.errors import ParameterError, ShapeError, StateError
from eelume.model.actuators import Allocator
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

TOL = 1e-12


@pytest.fixture(scope="module")
def setup():
    return build_setup(load_scenario())


@pytest.fixture(scope="module")
def states(setup):
    """Random states around the start pose (seeded), the start state first; B of the plant."""
    rng = np.random.default_rng(11)
    model = setup.plant.model
    out = [(0.0, setup.q0, setup.v0)]
    for _ in range(24):
        q = pin.integrate(model, setup.q0, 0.05 * rng.normal(size=model.nv))
        out.append((float(rng.uniform(0, 60)), q, 0.1 * rng.normal(size=model.nv)))
    return [(t, q, v, setup.plant.terms(q, v).B) for t, q, v in out]


def _allocator(setup, mode):
    plant = setup.plant
    return Allocator(plant.actuator_limits, names=plant.actuator_names, saturation=mode)


def _pair(setup, law, mode, **ctl_options):
    """(fused, readable) actuations of two controllers with the same arguments."""
    ctl = setup.controller(law, **ctl_options)
    fused = Actuation(ctl, _allocator(setup, mode), fused=True)
    readable = Actuation(ctl.replace(), _allocator(setup, mode), fused=False)
    return fused, readable


def _close(a, b, what):
    if a is None or b is None:
        assert a is None and b is None, what
        return
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, what
    assert np.abs(a - b).max(initial=0.0) <= TOL * max(1.0, float(np.abs(b).max())), what


def _assert_same_step(fused, readable, u_f, u_r):
    _close(u_f, u_r, "u_sat returned")
    a, b = fused.allocation(), readable.allocation()
    for field in ("u", "u_sat", "tau_applied", "level_scale"):
        _close(getattr(a, field), getattr(b, field), field)
    assert np.array_equal(a.saturated, b.saturated)
    assert a.priority_fallback == b.priority_fallback
    assert abs(a.null_shift - b.null_shift) <= TOL * max(1.0, abs(b.null_shift))
    assert abs(a.residual - b.residual) <= 1e-9
    if b.at_limit is None:
        assert a.at_limit is None
    else:
        assert a.at_limit is not None and np.array_equal(a.at_limit, b.at_limit)
    _close(fused.tau, readable.tau, "tau")
    da, db = fused.controller.diagnostics(), readable.controller.diagnostics()
    assert da.keys() == db.keys()
    for key in db:
        _close(da[key], db[key], key)


@pytest.mark.parametrize(
    ("law", "mode", "mixed"),
    [
        ("sliding", "scale", True),
        ("sliding", "priority", True),
        ("impedance", "clip", True),
        ("sliding_mode", "scale", False),  # saturated at every one of these states
    ],
)
def test_fused_equals_readable_on_random_states(setup, states, law, mode, mixed):
    fused, readable = _pair(setup, law, mode)
    assert fused.fused and not fused.reason and not readable.fused
    reference = setup.controller(law, backend="numpy")
    saturated = 0
    for t, q, v, B in states:
        _assert_same_step(fused, readable, fused.command(t, q, v, B), readable.command(t, q, v, B))
        saturated += fused.allocation().any_saturated
        tau_ref = reference.command(t, q, v)  # the readable NumPy step: tau to 1e-8 relative
        assert np.abs(fused.tau - tau_ref).max() <= 1e-8 * max(1.0, np.abs(tau_ref).max())
    assert fused.fallbacks == 0
    assert saturated > 0
    if mixed:  # both the saturated and the feasible path are exercised
        assert saturated < len(states)


def test_priority_fused_scales_the_lowest_levels(setup, states):
    """The fused priority path is the allocator's: limits hold, the applied force is the kept
    levels, and it agrees with the NumPy backends of controller and allocator to 1e-8."""
    fused, _ = _pair(setup, "sliding", "priority")
    ctl_np = setup.controller("sliding", backend="numpy")
    alloc_np = _allocator(setup, "priority").replace(backend="numpy")
    lim = setup.plant.actuator_limits
    active = 0
    for t, q, v, B in states:
        u = fused.command(t, q, v, B)
        a = fused.allocation()
        assert np.all(np.abs(u) <= lim * (1 + 1e-12))
        tau = ctl_np.command(t, q, v)
        d = ctl_np.diagnostics()
        levels = [d["tau_g"]] + [d[f"tau_level_{i + 1}"] for i in range(ctl_np.r)]
        ref = alloc_np.allocate(B, tau, levels=levels)
        assert np.abs(a.u_sat - ref.u_sat).max() <= 1e-8 * max(1.0, np.abs(ref.u_sat).max())
        assert a.level_scale is not None and ref.level_scale is not None
        assert np.abs(a.level_scale - ref.level_scale).max() <= 1e-8
        if a.any_saturated:
            active += 1
            s = a.level_scale
            kept = sum(x * lv for x, lv in zip(s, levels, strict=True))
            assert np.abs(B @ a.u_sat - kept).max() <= 1e-8 * max(1.0, np.abs(kept).max())
        else:
            assert np.all(a.level_scale == 1.0) and np.array_equal(a.u_sat, a.u)
    assert active > 0


@pytest.mark.parametrize("mode", ["scale", "clip", "priority"])
def test_changed_limit_and_weights_need_no_compiler_run(setup, states, mode):
    """The allocation's numbers (W^-1/2, the finite limits) are an input of the fused step and
    of its priority step: an allocator with a lower thrust limit and other weights is new
    numbers of the same code (no compiler run), equal to a fresh build (traced again from
    scratch, the memo cleared) and to the readable composition to 1e-12, to the NumPy backends
    to 1e-8, and it differs from the step with the original limits."""
    from eelume import codegen

    plant = setup.plant
    law = "sliding"
    Actuation(setup.controller(law), _allocator(setup, mode), fused=True)  # this structure
    thrusters = np.arange(plant.n_u) < len(plant.thruster_names)  # u = [thrusts; torques]
    assert 0 < thrusters.sum() < plant.n_u
    limits = np.where(thrusters, 0.6 * plant.actuator_limits, plant.actuator_limits)
    weights = np.random.default_rng(21).uniform(0.5, 2.0, plant.n_u)

    def allocator(**options):
        return Allocator(limits, weights, plant.actuator_names, saturation=mode, **options)

    runs = codegen.COUNTERS["compiler_runs"]
    changed = Actuation(setup.controller(law), allocator(), fused=True)
    assert codegen.COUNTERS["compiler_runs"] == runs, "a changed limit ran the compiler"
    original = Actuation(setup.controller(law), _allocator(setup, mode), fused=True)
    codegen.clear_memo()
    fresh = Actuation(setup.controller(law), allocator(), fused=True)
    readable = Actuation(setup.controller(law), allocator(), fused=False)
    ctl_np = setup.controller(law, backend="numpy")
    alloc_np = allocator(backend="numpy")
    differ = 0
    for t, q, v, B in states:
        u = changed.command(t, q, v, B)
        assert np.all(np.abs(u) <= limits * (1 + 1e-12))
        _assert_same_step(changed, fresh, u, fresh.command(t, q, v, B))
        _assert_same_step(changed, readable, u, readable.command(t, q, v, B))
        tau = ctl_np.command(t, q, v)
        d = ctl_np.diagnostics()
        levels = [d["tau_g"]] + [d[f"tau_level_{i + 1}"] for i in range(ctl_np.r)]
        ref = alloc_np.allocate(B, tau, levels=levels).u_sat
        assert np.abs(u - ref).max() <= 1e-8 * max(1.0, np.abs(ref).max())
        differ += not np.allclose(u, original.command(t, q, v, B), rtol=1e-6, atol=1e-9)
    assert changed.fallbacks == 0
    assert differ > 0


def test_flagged_steps_are_the_readable_ones(setup, states):
    """An Assumption-4 threshold inside the range of the states' sigma_min flags some steps:
    those are redone by the readable composition (the controller's NumPy fallback warns there),
    the rest are fused, and every step equals the readable one."""
    probe = setup.controller("sliding", backend="numpy")
    sig = []
    for t, q, v, _ in states:
        probe.command(t, q, v)
        sig.append(float(probe.diagnostics()["sigma_min"].min()))
    threshold = float(np.quantile(sig, 0.5))
    policy = SingularityPolicy(action="warn", min_singular_value=threshold)
    fused, readable = _pair(setup, "sliding", "priority", singularity=policy)
    warned = []
    for run in (fused, readable):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", SingularityWarning)
            for t, q, v, B in states:
                run.command(t, q, v, B)
        warned.append(sum(issubclass(w.category, SingularityWarning) for w in caught))
    assert 0 < fused.fallbacks < len(states)
    assert warned[0] == warned[1] > 0
    assert fused.controller.fallbacks == readable.controller.fallbacks
    with warnings.catch_warnings(record=True):  # counted above
        for t, q, v, B in states:
            u_f, u_r = fused.command(t, q, v, B), readable.command(t, q, v, B)
            _assert_same_step(fused, readable, u_f, u_r)


def test_badly_conditioned_B_takes_the_allocators_lstsq(setup, states):
    """A B whose Gram matrix fails the allocator's pivot-ratio test (two equal rows): the
    fused flag refuses it and the allocator's lstsq answers, as in the readable composition."""
    fused, readable = _pair(setup, "sliding", "scale")
    t, q, v, B = states[1]
    bad = B.copy()
    bad[1] = bad[0]
    n0 = fused.fallbacks
    _assert_same_step(fused, readable, fused.command(t, q, v, bad), readable.command(t, q, v, bad))
    assert fused.fallbacks == n0 + 1


def test_bad_inputs_raise_as_the_readable_composition(setup, states):
    fused, _ = _pair(setup, "sliding", "scale")
    t, q, v, B = states[2]
    bad_q = q.copy()
    bad_q[0] = np.nan
    with pytest.raises(StateError, match="finite"):
        fused.command(t, bad_q, v, B)
    with pytest.raises(StateError, match="finite"):
        fused.command(float("inf"), q, v, B)
    off = q.copy()
    off[3:7] *= 1.01  # the base quaternion off unit norm
    with pytest.raises(StateError, match="unit norm"):
        fused.command(t, off, v, B)
    with pytest.raises(ShapeError, match="q must have shape"):
        fused.command(t, q[:-1], v, B)
    with pytest.raises(ShapeError, match="allocation: B"):
        fused.command(t, q, v, B[:, :-1])
    # lists are coerced by the readable path; the result is the same step
    u = fused.command(t, list(q), list(v), B.tolist())
    assert np.array_equal(u, fused.command(t, q, v, B))


def test_unfusable_is_refused_with_the_reason(setup):
    ctl = setup.controller("sliding", backend="numpy")
    act = Actuation(ctl, _allocator(setup, "scale"))
    assert not act.fused and "backend='numpy'" in act.reason
    with pytest.raises(ParameterError, match="cannot fuse"):
        Actuation(ctl, _allocator(setup, "scale"), fused=True)
    compiled = setup.controller("sliding")
    act = Actuation(compiled, _allocator(setup, "scale").replace(backend="numpy"))
    assert not act.fused and "allocator's backend is 'numpy'" in act.reason
    with pytest.raises(ParameterError, match="no command"):
        Actuation(compiled, _allocator(setup, "scale"), fused=False).allocation()


def test_allocation_and_diagnostics_stay_valid_after_later_steps(setup, states):
    fused, _ = _pair(setup, "sliding", "priority")
    t, q, v, B = states[0]
    u = fused.command(t, q, v, B)
    a, d = fused.allocation(), fused.controller.diagnostics()
    kept = (u.copy(), a.u_sat.copy(), a.level_scale.copy(), d["tau"].copy())
    for t2, q2, v2, B2 in states[1:4]:
        fused.command(t2, q2, v2, B2)
        fused.allocation()
    for x, y in zip((u, a.u_sat, a.level_scale, d["tau"]), kept, strict=True):
        assert np.array_equal(x, y)


def test_without_diagnostics_the_controller_keeps_t_and_tau(setup, states):
    fused, readable = _pair(setup, "sliding", "scale", diagnostics=False)
    assert fused.fused
    for t, q, v, B in states[:4]:
        _assert_same_step(fused, readable, fused.command(t, q, v, B), readable.command(t, q, v, B))
        d = fused.controller.diagnostics()
        assert set(d) == {"t", "tau"} and float(d["t"]) == t


def test_optimisation_flags_replace_only_the_optimisation(monkeypatch):
    """Actuation(optimisation=FAST_FLAGS) builds its one library with these flags, whatever
    $EELUME_TPIC_CFLAGS says; the link flags stay."""
    from controllers.actuation import FAST_FLAGS
    from eelume.codegen import LINK_FLAGS, default_flags

    monkeypatch.setenv("EELUME_TPIC_CFLAGS", "-O0")
    flags = default_flags(None, FAST_FLAGS)
    assert flags[0] == "-O2" and "-O0" not in flags
    assert all(f in flags for f in LINK_FLAGS)
    assert default_flags(None)[0] == "-O0"


class _Plain:
    """A controller with ``command`` only (no diagnostics, no fusion)."""

    def __init__(self, tau):
        self.tau = np.asarray(tau, dtype=float)

    def command(self, t, q, v):
        return self.tau


def test_readable_sample_of_any_controller_is_the_composition(setup, states):
    """A plain controller: the sample is exactly allocate(B, command(t, q, v)); no fusion,
    with the reason; "priority" needs the levels in the diagnostics and says which are
    missing; a tau of the wrong shape or not finite is refused naming it and the time."""
    t, q, v, B = states[1]
    nv = setup.plant.nv
    tau = np.random.default_rng(5).normal(size=nv) * 50.0
    alloc = _allocator(setup, "scale")
    act = Actuation(_Plain(tau), alloc, nv=nv)
    assert not act.fused and "offers no fusion()" in act.reason and act.trace_reason
    u = act.command(t, q, v, B)
    ref = alloc.allocate(B, tau)
    assert np.array_equal(u, ref.u_sat) and np.array_equal(act.allocation().u, ref.u)
    assert np.array_equal(act.tau, tau) and act.diagnostics() == {}
    with pytest.raises(ParameterError, match=r"missing \['tau_g', 'tau_level_1'\]"):
        Actuation(_Plain(tau), _allocator(setup, "priority"), nv=nv).command(t, q, v, B)
    with pytest.raises(ShapeError, match=rf"tau of shape \({nv - 1},\), expected \({nv},\)"):
        Actuation(_Plain(tau[:-1]), alloc, nv=nv).command(t, q, v, B)
    with pytest.raises(StateError, match="non-finite tau at t = "):
        Actuation(_Plain(tau * np.nan), alloc, nv=nv).command(t, q, v, B)
    for controller in (None, _Plain(tau)):
        with pytest.raises(ParameterError, match="needs nv"):
            Actuation(controller, alloc)
    with pytest.raises(ParameterError, match="trace: the controller"):
        act.trace(*(ca_sym(n) for n in (setup.plant.nq, nv, 1, 1, 1, 1)))


def ca_sym(n):
    import casadi as ca

    return ca.SX.sym("x", n)


def test_no_controller_and_direct_actuation(setup, states):
    """Without a controller tau = 0 (allocated as such, levels [tau] for "priority");
    without an allocator tau is applied as it is (the allocation: u = tau_applied = tau)."""
    t, q, v, B = states[1]
    nv, n_u = setup.plant.nv, setup.plant.n_u
    none = Actuation(None, _allocator(setup, "priority"), nv=nv)
    assert not none.fused and "no controller" in none.reason
    assert np.array_equal(none.command(t, q, v, B), np.zeros(n_u))
    assert np.array_equal(none.tau, np.zeros(nv))
    assert np.array_equal(none.diagnostics()["level_scale"], [1.0])
    ctl = setup.controller("sliding")
    direct = Actuation(ctl, None)
    assert not direct.fused and "direct actuation" in direct.reason
    assert not direct.trace_reason  # the fused loop traces it (u = u_sat = tau)
    tau = direct.command(t, q, v, B)
    a = direct.allocation()
    assert np.array_equal(tau, ctl.command(t, q, v)) and np.array_equal(a.tau_applied, tau)
    assert a.u_sat.shape == (n_u,) and not a.saturated.any()


@pytest.mark.parametrize("mode", ["scale", "priority"])
def test_trace_is_the_readable_composition(setup, states, mode):
    """Actuation.trace on SX symbols, evaluated by CasADi's virtual machine (nothing
    compiled), gives the readable composition's tau, u and the base allocation's u_sat
    ("priority": the "scale" allocation its priority step starts from) to 1e-12 relative."""
    import casadi as ca

    ctl = setup.controller("sliding")
    act = Actuation(ctl, _allocator(setup, mode), fused=False)
    nq, nv, n_u = setup.plant.nq, setup.plant.nv, setup.plant.n_u
    spec = ctl.fusion()
    syms = [ca.SX.sym("q", nq), ca.SX.sym("v", nv), ca.SX.sym("t"), ca.SX.sym("B_T", n_u, nv)]
    syms += [ca.SX.sym("p", spec.parameters.size)]
    syms += [ca.SX.sym("pa", act.allocator.parameter_vector().size)]
    c = act.trace(*syms)
    f = ca.Function("f", syms, [c["tau"], c["u"], c["u_sat"], c["applied"]])
    base = _allocator(setup, "scale").replace(backend="numpy")
    for t, q, v, B in states[:3]:
        out = f(q, v, t, B.T, spec.parameters, act.allocator.parameter_vector())
        tau, u, u_sat, applied = (np.asarray(x).ravel() for x in out)
        act.command(t, q, v, B)
        ref = base.allocate(B, act.tau)
        _close(tau, act.tau, "tau")
        _close(u, act.allocation().u, "u")
        _close(u_sat, ref.u_sat, "u_sat (scale)")
        _close(applied, ref.tau_applied, "B u_sat")
