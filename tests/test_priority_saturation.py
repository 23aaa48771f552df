"""Priority-preserving saturation (issue 12 item 1): ``Allocator(saturation="priority")`` keeps
the higher priority levels of tau = tau_g + sum_i tau_level_i whole and scales the lowest first;
the controller's level diagnostics, both allocator backends, the simulator and the errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from eelume.errors import ParameterError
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


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
def test_priority_keeps_the_higher_levels_at_the_start_state(start, backend):
    setup, B, tau, levels = start
    lim = setup.plant.actuator_limits
    prio = _allocator(setup, "priority", backend).allocate(B, tau, levels=levels)
    assert prio.any_saturated and np.abs(prio.u).max() > 150.0  # ~155 N against 60 N
    assert np.all(np.abs(prio.u_sat) <= lim * (1 + 1e-12))
    s = prio.level_scale
    assert s is not None and s.shape == (len(levels),) and not prio.priority_fallback
    k = int(np.flatnonzero(s < 1.0)[0])  # the scaled level: above it whole, below it dropped
    assert k >= 1 and np.all(s[:k] == 1.0) and np.all(s[k + 1 :] == 0.0) and 0.0 <= s[k] < 1.0
    expect = sum(levels[:k]) + s[k] * levels[k]
    assert _rel(prio.tau_applied, expect) < 1e-9
    assert _rel(B @ prio.u_sat, expect) < 1e-9
    # the scale is the largest feasible one: a little more violates a limit
    u_levels = np.array([np.linalg.lstsq(B, x, rcond=None)[0] for x in levels])
    more = u_levels[:k].sum(axis=0) + min(1.0, s[k] + 1e-6) * u_levels[k]
    assert np.any(np.abs(more) > lim)
    # "scale" gives up every level alike: B u = alpha tau
    sc = _allocator(setup, "scale", backend).allocate(B, tau)
    alpha = float(np.min(lim / np.abs(sc.u)))
    assert alpha < 1.0 and _rel(sc.tau_applied, alpha * tau) < 1e-9
    assert np.all(np.abs(sc.u_sat) <= lim * (1 + 1e-12))


def test_backends_give_the_same_priority_allocation(start):
    setup, B, tau, levels = start
    a = _allocator(setup, "priority", "numpy").allocate(B, tau, levels=levels)
    b = _allocator(setup, "priority", "compiled").allocate(B, tau, levels=levels)
    for field in ("u", "u_sat", "tau_applied", "level_scale"):
        assert _rel(getattr(b, field), getattr(a, field)) < 1e-10, field
    assert np.array_equal(a.saturated, b.saturated)
    assert a.priority_fallback == b.priority_fallback


def _largest_scale_lp(base, step, null, lim):
    """Independent oracle (SciPy's HiGHS LP): max alpha in [0, 1] such that some z keeps
    |base + alpha step + z null| <= lim; None if infeasible."""
    from scipy.optimize import linprog

    A = np.column_stack([step, null])
    res = linprog(
        c=[-1.0, 0.0],
        A_ub=np.vstack([A, -A]),
        b_ub=np.concatenate([lim - base, lim + base]),
        bounds=[(0.0, 1.0), (None, None)],
        method="highs",
    )
    return float(res.x[0]) if res.status == 0 else None


def _null_direction(B):
    _, _, Vt = np.linalg.svd(B)
    return Vt[-1]


def test_random_infeasible_commands_keep_the_priorities(start):
    """>= 50 random infeasible level sets: limits hold, levels above the scaled one are whole,
    the levels below it are zero, the scale is the largest one that any null-space shift makes
    feasible (LP oracle), and the applied tau is the kept levels to 1e-9 (so, tau_level_i being
    Jbar_i^T F_i, the decoupled level forces of (18) of the kept levels are those of the
    command: B n = 0 adds nothing)."""
    setup, B, _, levels = start
    lim = setup.plant.actuator_limits
    rng = np.random.default_rng(12)
    alloc = {be: _allocator(setup, "priority", be) for be in ("numpy", "compiled")}
    plain = _allocator(setup, "priority", "numpy").replace(null_space=False)
    null = _null_direction(B)
    assert np.abs(B @ null).max() < 1e-12  # 15 actuators, 14 DoF: one null direction
    seen = set()
    n = fixed_by_null = 0
    while n < 60:
        c = [1.0, rng.uniform(0.0, 0.6), rng.uniform(0.0, 20.0), rng.uniform(0.0, 20.0)]
        lv = [ci * x + (ci > 1) * rng.normal(0, 5, x.size) for ci, x in zip(c, levels, strict=True)]
        tau = sum(lv)
        a = alloc["numpy"].allocate(B, tau, levels=lv)
        if not a.any_saturated:
            continue
        n += 1
        b = alloc["compiled"].allocate(B, tau, levels=lv)
        assert _rel(b.u_sat, a.u_sat) < 1e-9 and _rel(b.level_scale, a.level_scale) < 1e-9
        s = a.level_scale
        assert np.all(np.abs(a.u_sat) <= lim * (1 + 1e-12))
        assert a.at_limit is not None and a.at_limit.any()  # something is at a limit
        scaled = np.flatnonzero(s < 1.0)
        u_levels = np.array([np.linalg.lstsq(B, x, rcond=None)[0] for x in lv])
        if scaled.size == 0:  # the null space alone made the command feasible
            fixed_by_null += 1
            assert _rel(a.tau_applied, tau) < 1e-9 and abs(a.null_shift) > 0
            continue
        k = int(scaled[0])
        seen.add(k)
        assert k >= 1 and np.all(s[:k] == 1.0) and np.all(s[k + 1 :] == 0.0)
        kept = sum(lv[:k]) + s[k] * lv[k]
        assert _rel(a.tau_applied, kept) < 1e-9
        # the scale is maximal WITH the null space: the LP oracle agrees, to 1e-7
        oracle = _largest_scale_lp(u_levels[:k].sum(axis=0), u_levels[k], null, lim)
        assert oracle is not None and abs(oracle - s[k]) < 1e-7
        # the null space never keeps less than the minimum-norm commands alone
        p = plain.allocate(B, tau, levels=lv).level_scale
        j = int(np.flatnonzero(p < 1.0)[0])
        assert (k, s[k]) >= (j, p[j] - 1e-12)
    assert seen == {1, 2, 3}  # every level was the scaled one in some commands
    assert fixed_by_null > 0  # and the null space alone fixed some


def test_priority_scales_closed_form():
    lim = np.array([1.0, 1.0])
    # level 2 is the lowest: scaled to 0.5 (u = [0.5, 0] + a [1, 0] <= 1)
    u_levels = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]])
    scales, fallback = priority_scales(u_levels, lim)
    assert np.allclose(scales, [1.0, 1.0, 0.5]) and not fallback
    # level 1 alone is infeasible: level 2 dropped, level 1 scaled
    u_levels = np.array([[0.5, 0.0], [2.0, 0.0], [0.0, 5.0]])
    scales, fallback = priority_scales(u_levels, lim)
    assert np.allclose(scales, [1.0, 0.25, 0.0]) and not fallback
    # gravity alone infeasible: every level dropped, gravity scaled as by "scale"
    u_levels = np.array([[4.0, -2.0], [1.0, 0.0]])
    scales, fallback = priority_scales(u_levels, lim)
    assert np.allclose(scales, [0.25, 0.0]) and fallback
    # a level that only pulls away from the limit is kept whole
    u_levels = np.array([[0.9, 0.0], [-0.5, 0.0], [0.0, 3.0]])
    scales, _ = priority_scales(u_levels, lim)
    assert np.allclose(scales, [1.0, 1.0, 1.0 / 3.0])


def test_priority_fallback_is_reported():
    B = np.eye(2)
    alloc = Allocator(np.ones(2), saturation="priority", backend="numpy")
    levels = [np.array([3.0, 0.0]), np.array([0.1, 0.1])]
    a = alloc.allocate(B, sum(levels), levels=levels)
    assert a.priority_fallback and np.allclose(a.level_scale, [1 / 3, 0.0])
    assert np.allclose(a.u_sat, [1.0, 0.0])


@pytest.mark.parametrize("null_space", [True, False])
def test_compiled_fallback_equals_numpy(start, null_space):
    """Gravity alone infeasible (the start state's tau_g is ~0 -- neutral buoyancy -- so the
    gravity level here is B u with u 5x the limits, random signs): every level dropped, gravity
    scaled, reported as the fallback -- the compiled step (which evaluates gravity's scale only
    in this case, ``Function.if_else``) as the NumPy oracle, with and without the null space."""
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
    assert a.level_scale is not None and np.all(a.level_scale[1:] == 0.0)
    assert 0.0 < a.level_scale[0] < 1.0
    for field in ("u_sat", "tau_applied", "level_scale"):
        assert _rel(getattr(b, field), getattr(a, field)) < 1e-10, field
    assert abs(b.null_shift - a.null_shift) <= 1e-10 * max(1.0, abs(a.null_shift))
    assert np.array_equal(a.at_limit, b.at_limit)
    assert np.all(np.abs(b.u_sat) <= lim * (1 + 1e-12))


def test_closed_loop_priority_run(start):
    from eelume.study.runner import run_law
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    sc = dataclasses.replace(load_scenario(), saturation="priority", duration=0.3)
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
