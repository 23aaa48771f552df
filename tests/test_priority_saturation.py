"""Priority-preserving saturation: ``Allocator(saturation="priority")`` applies sum_l s_l tau_l
of the levels tau = tau_g + sum_i tau_level_i with the scales s the lexicographic optimum
(docs/control.md, "Actuator saturation"), checked against an independent LP in the actuator
space on random infeasible states of the Eelume and the BlueVolta; the controller's level
diagnostics, both allocator backends, the simulator and the errors."""

from __future__ import annotations

import numpy as np
import pytest

from eelume.errors import ParameterError
from eelume.model._compiled_priority import unpack
from eelume.model.actuators import SATURATION_MODES, Allocator, priority_scales
from eelume.sim.simulator import Simulator

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)


@pytest.fixture(scope="module")
def start():
    """The Eelume study's start state: setup, B, the initial (infeasible) tau and its levels."""
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    setup = build_setup(load_scenario())
    ctl = setup.controller("sliding", backend="numpy")
    tau = ctl.command(0.0, setup.q0, setup.v0)
    d = ctl.diagnostics()
    levels = [d["tau_g"]] + [d[f"tau_level_{i + 1}"] for i in range(ctl.r)]
    B = setup.plant.terms(setup.q0, setup.v0).B
    return setup, B, tau, levels


def _allocator(setup, mode: str, backend: str = "numpy") -> Allocator:
    plant = setup.plant
    return Allocator(
        plant.actuator_limits, names=plant.actuator_names, saturation=mode, backend=backend
    )


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(1.0, float(np.abs(b).max())))


def test_priority_is_a_scenario_mode():
    assert "priority" in SATURATION_MODES


def test_levels_sum_to_tau_on_both_backends(start):
    setup, _, tau, levels = start
    assert _rel(sum(levels), tau) < 1e-12
    ctl = setup.controller("sliding", backend="compiled", build="function")
    tau_c = ctl.command(0.0, setup.q0, setup.v0)
    d = ctl.diagnostics()
    levels_c = [d["tau_g"]] + [d[f"tau_level_{i + 1}"] for i in range(ctl.r)]
    assert _rel(sum(levels_c), tau_c) < 1e-12
    for a, b in zip(levels, levels_c, strict=True):
        assert _rel(b, a) < 1e-8


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
@pytest.mark.parametrize("mode", SATURATION_MODES)
def test_feasible_command_unchanged_by_every_mode(start, mode, backend):
    setup, B, _, levels = start
    small = [0.01 * x for x in levels]
    tau = sum(small)
    a = _allocator(setup, mode, backend).allocate(B, tau, levels=small)
    assert not a.any_saturated
    assert np.abs(a.u_sat - a.u).max() <= 1e-12 * max(1.0, float(np.abs(a.u).max()))
    assert _rel(a.tau_applied, tau) < 1e-12
    if mode == "priority":
        assert a.level_scale is not None and np.all(a.level_scale == 1.0)
    else:
        assert a.level_scale is None


def _lexicographic_lp(B, levels, lim, shift: bool = True) -> np.ndarray:
    """Independent oracle of the optimality criterion (docs/control.md, "Actuator
    saturation"), with SciPy's HiGHS in the actuator space: variables (s (L), u (n_u)),
    B u = sum_l s_l tau_l, |u| <= lim, s in [0, 1]; maximise s_0, fix it, maximise s_1, ...
    (no minimum-norm commands, no null direction; HiGHS's default options). A scale comes back
    within HiGHS's feasibility tolerance of its bounds (e.g. -1.9e-9 for s in [0, 1]): it is
    taken clipped to [0, 1], the value the criterion defines. ``shift=False``:
    u = sum_l s_l B^+ tau_l (variables s only)."""
    from scipy.optimize import linprog

    T = np.asarray(levels)
    L = T.shape[0]
    if shift:
        A_eq, b_eq = np.hstack([-T.T, B]), np.zeros(B.shape[0])
        box = [(-x, x) if np.isfinite(x) else (None, None) for x in lim]
        A_ub = b_ub = None
    else:
        P = np.linalg.pinv(B) @ T.T  # column l: B^+ tau_l
        fin = np.isfinite(lim)
        A_ub, b_ub = np.vstack([P[fin], -P[fin]]), np.concatenate([lim[fin], lim[fin]])
        A_eq = b_eq = None
        box = []
    bounds = [(0.0, 1.0)] * L + box
    s = np.zeros(L)
    for lv in range(L):
        c = np.zeros(len(bounds))
        c[lv] = -1.0
        res = linprog(c, A_ub, b_ub, A_eq, b_eq, bounds=bounds, method="highs")
        assert res.status == 0, res.message
        s[lv] = min(max(res.x[lv], 0.0), 1.0)
        bounds[lv] = (s[lv], s[lv])
    return s


def _greedy(B, levels, lim) -> np.ndarray:
    """What the issue found the project did: the levels above the scaled one whole, every
    level below it dropped (by the oracle with the lower levels fixed at 0, level by level
    from the lowest)."""
    L = len(levels)
    for k in reversed(range(L)):
        kept = [*levels[:k], levels[k]]  # levels k+1.. dropped
        s = _lexicographic_lp(B, kept, lim)
        if np.all(s[:k] == 1.0) or k == 0:
            return np.concatenate([s, np.zeros(L - k - 1)])
    raise AssertionError("unreachable")


def _random_infeasible(setup, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """n (B, levels (L, nv)) at random states around the study's start (q perturbed by
    N(0, 0.05) per DoF, v ~ N(0, 0.05)): the controller's levels at that state with each task
    level multiplied by a random gain in [0.5, 4], kept where the minimum-norm allocation
    breaks a limit."""
    import pinocchio as pin

    plant = setup.plant
    ctl = setup.controller("sliding", backend="numpy")
    probe = Allocator(plant.actuator_limits, saturation="scale", backend="numpy")
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        q = pin.integrate(plant.model, setup.q0, rng.normal(0.0, 0.05, plant.model.nv))
        v = rng.normal(0.0, 0.05, plant.model.nv)
        ctl.command(0.0, q, v)
        d = ctl.diagnostics()
        T = np.array([d["tau_g"]] + [d[f"tau_level_{i + 1}"] for i in range(ctl.r)])
        T[1:] *= rng.uniform(0.5, 4.0, (len(T) - 1, 1))
        B = plant.terms(q, v).B
        if probe.allocate(B, T.sum(axis=0)).any_saturated:
            out.append((B, T))
    return out


#: random infeasible states per robot: each costs about ten LPs (the oracle and the NumPy path)
STATES = 80


@pytest.fixture(scope="module", params=["eelume", "bluevolta"])
def robot(request):
    """(name, limits, STATES random infeasible (B, levels)) of the Eelume study (L = 4 levels:
    gravity + 3 tasks) and of the BlueVolta intervention (L = 5, three joints without a
    torque limit)."""
    if request.param == "eelume":
        from eelume.study.scenario import load_scenario
        from eelume.study.setup import build_setup

        setup = build_setup(load_scenario())
    else:
        from eelume.study.general import build_stack_setup, load_stack_scenario
        from eelume.study.scenario import DEFAULT_SCENARIO

        path = DEFAULT_SCENARIO.parent / "bluevolta_intervention.toml"
        setup = build_stack_setup(load_stack_scenario(path))
    lim = setup.plant.actuator_limits
    return request.param, lim, _random_infeasible(setup, STATES, 26)


def test_priority_is_the_lexicographic_optimum_on_random_states(robot):
    """On STATES random infeasible states per robot: every level scale of both backends equals
    the independent LP's to 1e-9; the compiled step is the NumPy path's (scales 1e-9, u_sat
    1e-9 relative) and reached the optimum itself (no hand-over to NumPy); the limits hold
    and the applied force is sum_l s_l tau_l to 1e-9 relative. The lower levels do help: in
    some states a level below a scaled one is kept, where the old rule (everything below the
    scaled level dropped) gives a lexicographically smaller result."""
    name, lim, samples = robot
    numpy = Allocator(lim, saturation="priority", backend="numpy")
    compiled = Allocator(lim, saturation="priority", backend="compiled")
    helped = beaten = 0
    for B, T in samples:
        tau = T.sum(axis=0)
        a = numpy.allocate(B, tau, levels=T)
        b = compiled.allocate(B, tau, levels=T)
        assert compiled._compiled_priority is not None
        assert compiled._compiled_priority.allocate(B, T) is not None  # the step's own optimum
        oracle = _lexicographic_lp(B, T, lim)
        for x in (a, b):
            assert x.level_scale is not None
            assert np.abs(x.level_scale - oracle).max() <= 1e-9, (name, x.level_scale, oracle)
            assert np.all(np.abs(x.u_sat) <= lim * (1 + 1e-12))
            kept = x.level_scale @ T
            assert _rel(x.tau_applied, kept) <= 1e-9 and _rel(B @ x.u_sat, kept) <= 1e-9
            assert x.priority_fallback == (x.level_scale[0] < 1.0)
        assert np.abs(b.level_scale - a.level_scale).max() <= 1e-9
        assert _rel(b.u_sat, a.u_sat) <= 1e-9
        s = a.level_scale
        first = np.flatnonzero(s < 1.0)
        if first.size and np.any(s[first[0] + 1 :] > 0.0):
            helped += 1
    for B, T in samples[:20]:  # the old rule against the optimum
        g, s = _greedy(B, list(T), lim), _lexicographic_lp(B, T, lim)
        assert tuple(s) >= tuple(g - 1e-9)
        beaten += bool(np.any(np.abs(s - g) > 1e-6))
    assert helped > 0 and beaten > 0


def test_priority_without_the_null_space_is_its_optimum(robot):
    """``null_space=False``: the optimum over the scales of the minimum-norm commands alone
    (the oracle's u = sum_l s_l B^+ tau_l), both backends, on 30 of the states."""
    _, lim, samples = robot
    numpy = Allocator(lim, saturation="priority", backend="numpy", null_space=False)
    compiled = numpy.replace(backend="compiled")
    for B, T in samples[:30]:
        tau = T.sum(axis=0)
        a, b = numpy.allocate(B, tau, levels=T), compiled.allocate(B, tau, levels=T)
        oracle = _lexicographic_lp(B, T, lim, shift=False)
        assert np.abs(a.level_scale - oracle).max() <= 1e-9
        assert np.abs(b.level_scale - a.level_scale).max() <= 1e-9
        assert a.null_shift == 0.0 and b.null_shift == 0.0
        assert np.all(np.abs(b.u_sat) <= lim * (1 + 1e-12))


def test_a_larger_null_space_is_the_numpy_paths():
    """n_u = nv + 2 (a 2-D null space): the compiled step hands over to the NumPy path (which
    optimises over the whole null space), whose scales are the oracle's; the reported shift is
    the length of u_sat - sum_l s_l P tau_l."""
    rng = np.random.default_rng(4)
    lim = np.full(5, 1.0)
    numpy = Allocator(lim, saturation="priority", backend="numpy")
    compiled = numpy.replace(backend="compiled")
    n = 0
    while n < 10:
        B = rng.normal(size=(3, 5))
        T = rng.normal(0.0, 1.5, (3, 3))
        tau = T.sum(axis=0)
        a = numpy.allocate(B, tau, levels=T)
        if not a.any_saturated:
            continue
        n += 1
        b = compiled.allocate(B, tau, levels=T)
        assert compiled._compiled_priority is not None
        assert compiled._compiled_priority.allocate(B, T) is None  # not its optimum
        oracle = _lexicographic_lp(B, T, lim)
        assert np.abs(a.level_scale - oracle).max() <= 1e-9
        assert np.abs(a.level_scale - b.level_scale).max() <= 1e-9
        assert _rel(b.u_sat, a.u_sat) <= 1e-9
        shift = a.u_sat - a.level_scale @ (T @ np.linalg.pinv(B).T)  # B^+: the minimum norm
        assert a.null_shift == pytest.approx(float(np.linalg.norm(shift)), abs=1e-9)


def test_priority_step_without_finite_limits_is_built():
    """No finite limit (nothing ever saturates): the compiled step still builds and, called
    anyway, keeps every level whole."""
    alloc = Allocator(np.full(3, np.inf), saturation="priority", build="function")
    factor, step = alloc.symbolic_priority(2, 2, factored=True)
    B = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    T = np.array([[1.0, 2.0], [3.0, -4.0]])  # columns: the levels
    p = alloc.parameter_vector()
    packed = np.asarray(step(B.T, T, factor(B.T, p)[0], p)).ravel()
    u_sat, applied, scales, fallback, _, _ = unpack(packed, 2, 2, 3)
    assert np.array_equal(scales, [1.0, 1.0]) and not fallback and packed[-1] == 1.0
    assert np.allclose(applied, T.sum(axis=1), atol=1e-12)
    assert np.allclose(u_sat, np.linalg.pinv(B) @ T.sum(axis=1), atol=1e-12)


def test_compiled_step_is_standalone_c(tmp_path):
    """The compiled step (factor and step, Eelume sizes) generates C that includes only
    <math.h> and, compiled on its own, needs nothing but libm/libc symbols: no solver library,
    exportable without CasADi."""
    import shutil
    import subprocess

    import casadi as ca

    from eelume.codegen import find_compiler

    compiler = find_compiler()
    if compiler is None:
        pytest.skip("no C compiler")
    alloc = Allocator(np.array([60.0] * 7 + [16.0] * 8), saturation="priority")
    cg = ca.CodeGenerator("priority_step.c")
    for f in alloc.symbolic_priority(14, 4, factored=True):
        cg.add(f)
    cg.generate(str(tmp_path) + "/")
    src = tmp_path / "priority_step.c"
    includes = {line for line in src.read_text().splitlines() if line.startswith("#include")}
    assert includes == {"#include <math.h>"}
    obj = tmp_path / "priority_step.o"
    subprocess.run([compiler, "-std=c99", "-O0", "-c", str(src), "-o", str(obj)], check=True)
    nm = shutil.which("nm")
    if nm is not None:
        out = subprocess.run([nm, "-u", str(obj)], check=True, capture_output=True, text=True)
        undefined = {line.split()[-1] for line in out.stdout.splitlines() if line.strip()}
        assert undefined <= {"fabs", "fmax", "fmin", "sqrt", "copysign", "memset", "memcpy"}


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
def test_priority_at_the_start_state(start, backend):
    """The study's start state (~155 N asked of a 60 N thruster): the limits hold, the applied
    force is sum_l s_l tau_l, the scales are the oracle's, and the kept share of level 1 is at
    least the old rule's; "scale" gives up every level alike (B u = alpha tau)."""
    setup, B, tau, levels = start
    lim = setup.plant.actuator_limits
    prio = _allocator(setup, "priority", backend).allocate(B, tau, levels=levels)
    assert prio.any_saturated and np.abs(prio.u).max() > 150.0
    assert np.all(np.abs(prio.u_sat) <= lim * (1 + 1e-12))
    s = prio.level_scale
    assert s is not None and s.shape == (len(levels),) and not prio.priority_fallback
    assert np.abs(s - _lexicographic_lp(B, levels, lim)).max() <= 1e-9
    assert tuple(s) >= tuple(_greedy(B, levels, lim) - 1e-9)
    expect = s @ np.array(levels)
    assert _rel(prio.tau_applied, expect) < 1e-9 and _rel(B @ prio.u_sat, expect) < 1e-9
    sc = _allocator(setup, "scale", backend).allocate(B, tau)
    alpha = float(np.min(lim / np.abs(sc.u)))
    assert alpha < 1.0 and _rel(sc.tau_applied, alpha * tau) < 1e-9
    assert np.all(np.abs(sc.u_sat) <= lim * (1 + 1e-12))


def test_scale_shrinks_every_actuator_by_one_factor(start):
    """ "scale": one joint motor at its torque limit shrinks the thrusters by the same factor
    (module doc of eelume.model.actuators): a command that asks twice a joint's limit and
    little of the thrusters comes out as half of it everywhere."""
    setup, B, _, _ = start
    lim = setup.plant.actuator_limits
    u = 0.1 * lim
    u[-1] = 2.0 * lim[-1]  # the last joint motor: twice its limit
    tau = B @ u
    a = _allocator(setup, "scale").allocate(B, tau)
    factor = a.u_sat / a.u
    assert np.allclose(factor, factor[0], rtol=1e-12, atol=0.0)
    assert np.abs(a.u_sat).max() < np.abs(a.u).max()
    assert np.all(np.abs(a.u_sat[:7]) < 0.1 * lim[:7])  # the thrusters shrank too


def test_backends_give_the_same_priority_allocation(start):
    setup, B, tau, levels = start
    a = _allocator(setup, "priority", "numpy").allocate(B, tau, levels=levels)
    b = _allocator(setup, "priority", "compiled").allocate(B, tau, levels=levels)
    for field in ("u", "u_sat", "tau_applied", "level_scale"):
        assert _rel(getattr(b, field), getattr(a, field)) < 1e-10, field
    assert np.array_equal(a.saturated, b.saturated)
    assert a.priority_fallback == b.priority_fallback
    assert abs(b.null_shift - a.null_shift) <= 1e-9 * max(1.0, abs(a.null_shift))


def test_priority_scales_small_cases():
    """Lexicographic optima worked by hand (limits 1)."""
    lim = np.array([1.0, 1.0])
    # level 2 is the lowest: scaled to 0.5 (u = [0.5, 0] + a [1, 0] <= 1)
    u_levels = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]])
    scales, fallback = priority_scales(u_levels, lim)
    assert np.allclose(scales, [1.0, 1.0, 0.5], atol=1e-12) and not fallback
    # level 1 takes actuator 0 (0.5 + 2 s_1 <= 1: s_1 = 1/4); level 2 only needs actuator 1,
    # kept as far as ITS limit allows (5 s_2 <= 1), not dropped
    u_levels = np.array([[0.5, 0.0], [2.0, 0.0], [0.0, 5.0]])
    scales, fallback = priority_scales(u_levels, lim)
    assert np.allclose(scales, [1.0, 0.25, 0.2], atol=1e-12) and not fallback
    # gravity alone infeasible: gravity scaled (4 s_0 <= 1), level 1 would only add to it
    u_levels = np.array([[4.0, -2.0], [1.0, 0.0]])
    scales, fallback = priority_scales(u_levels, lim)
    assert np.allclose(scales, [0.25, 0.0], atol=1e-12) and fallback
    # a level that only pulls away from the limit is kept whole
    u_levels = np.array([[0.9, 0.0], [-0.5, 0.0], [0.0, 3.0]])
    scales, _ = priority_scales(u_levels, lim)
    assert np.allclose(scales, [1.0, 1.0, 1.0 / 3.0], atol=1e-12)
    # a lower level HELPS a higher one: u_0 = 2 s_1 - s_2 <= 1 and u_1 = 3 s_2 <= 1 give
    # s_1 = (1 + 1/3) / 2 = 2/3 with s_2 = 1/3 (the old rule: s_1 = 1/2, s_2 = 0)
    u_levels = np.array([[0.0, 0.0], [2.0, 0.0], [-1.0, 3.0]])
    scales, _ = priority_scales(u_levels, lim)
    assert np.allclose(scales, [1.0, 2.0 / 3.0, 1.0 / 3.0], atol=1e-12)
    compiled = Allocator(lim, saturation="priority", null_space=False)
    B = np.eye(2)
    a = compiled.allocate(B, u_levels.sum(axis=0), levels=list(u_levels))
    assert np.allclose(a.level_scale, [1.0, 2.0 / 3.0, 1.0 / 3.0], atol=1e-12)
    assert np.allclose(a.u_sat, [1.0, 1.0], atol=1e-12)


def test_priority_fallback_is_reported():
    B = np.eye(2)
    alloc = Allocator(np.ones(2), saturation="priority", backend="numpy")
    levels = [np.array([3.0, 0.0]), np.array([0.1, 0.1])]
    a = alloc.allocate(B, sum(levels), levels=levels)
    # s_0 = 1/3 (3 s_0 + 0.1 s_1 <= 1 at best with s_1 = 0), then s_1 = 0
    assert a.priority_fallback and np.allclose(a.level_scale, [1 / 3, 0.0], atol=1e-12)
    assert np.allclose(a.u_sat, [1.0, 0.0])


@pytest.mark.parametrize("null_space", [True, False])
def test_compiled_fallback_equals_numpy(start, null_space):
    """Gravity alone infeasible (the start state's tau_g is ~0 -- neutral buoyancy -- so the
    gravity level here is B u with u 5x the limits, random signs): s_0 < 1, reported as the
    fallback -- the compiled step as the NumPy path and the oracle, with and without the null
    space."""
    setup, B, _, levels = start
    lim = setup.plant.actuator_limits
    signs = np.random.default_rng(5).choice([-1.0, 1.0], size=lim.size)
    lv = [B @ (5.0 * lim * signs), *levels[1:]]
    tau = sum(lv)
    a, b = (
        _allocator(setup, "priority", be).replace(null_space=null_space).allocate(B, tau, levels=lv)
        for be in ("numpy", "compiled")
    )
    assert a.priority_fallback and b.priority_fallback
    assert a.level_scale is not None and 0.0 < a.level_scale[0] < 1.0
    assert np.abs(a.level_scale - _lexicographic_lp(B, lv, lim, shift=null_space)).max() <= 1e-9
    for field in ("u_sat", "tau_applied", "level_scale"):
        assert _rel(getattr(b, field), getattr(a, field)) < 1e-10, field
    assert abs(b.null_shift - a.null_shift) <= 1e-9 * max(1.0, abs(a.null_shift))
    assert np.array_equal(a.at_limit, b.at_limit)
    assert np.all(np.abs(b.u_sat) <= lim * (1 + 1e-12))


def test_closed_loop_priority_run(start):
    from eelume.study.runner import run_law
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    sc = load_scenario().replace(actuators={"saturation": "priority"}, simulation={"duration": 0.3})
    setup = build_setup(sc)
    result, _ = run_law(setup, "sliding", backend="numpy")
    lim = setup.plant.actuator_limits
    assert np.all(np.isfinite(result.q)) and result.t[-1] == pytest.approx(0.3)
    assert np.all(np.abs(result.u) <= lim * (1 + 1e-12))
    scales = result.diagnostics["level_scale"]
    assert scales.shape == (result.t.size, 4)
    assert np.any(scales < 1.0) and np.all((scales >= 0.0) & (scales <= 1.0))
    assert np.all(scales[result.saturated.any(axis=1) == 0] == 1.0)
    at_limit = result.diagnostics["at_limit"]
    assert at_limit.shape == result.u.shape and at_limit.dtype == bool
    limited = np.abs(result.u) >= lim * (1 - 1e-9)
    assert np.array_equal(at_limit, limited & result.saturated.any(axis=1)[:, None])
    shift = result.diagnostics["null_shift"][:, 0]
    assert np.all(shift[result.saturated.any(axis=1) == 0] == 0.0) and np.any(shift != 0.0)


def test_priority_without_levels_is_an_error(start):
    setup, B, tau, _ = start
    with pytest.raises(ParameterError, match="levels is missing"):
        _allocator(setup, "priority").allocate(B, tau)
    with pytest.raises(ParameterError, match="sum to tau"):
        _allocator(setup, "priority").allocate(B, tau, levels=[tau, tau])


class _NoLevels:
    def __init__(self, tau: np.ndarray) -> None:
        self.tau = tau

    def command(self, t, q, v):
        return self.tau

    def diagnostics(self):
        return {"tau": self.tau}


def test_controller_without_level_diagnostics_is_an_error(start):
    setup, _, tau, _ = start
    sim = Simulator(setup.plant, _NoLevels(tau), allocator=_allocator(setup, "priority"), dt=1e-3)
    with pytest.raises(ParameterError, match=r"missing \['tau_g', 'tau_level_1'\]"):
        sim.run(setup.q0, setup.v0, 0.002)
