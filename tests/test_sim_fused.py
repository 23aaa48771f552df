"""The fused closed loop (eelume.sim._fused) equals the step-by-step loop of the simulator.

Both evaluate the same compiled functions (controller step, allocation, plant RKMK4 step) with the
same flags, so their trajectories agree to the last bits: the tolerances below (1e-12 on q and v,
1e-12 relative on forces) only leave room for a compiler that orders the same operations
differently in the two libraries. Flagged periods (Assumption-4 pivots, a non-finite tau, an
allocation the allocator would hand to lstsq) are redone step by step, so the NumPy fallback
warns and counts exactly as without fusion.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from controllers.projectors import SingularityPolicy, SingularityWarning
from eelume.errors import ParameterError
from eelume.model.actuators import Allocator
from eelume.sim._fused import FusedLoop
from eelume.sim.sensing import Sensing
from eelume.sim.simulator import Simulator
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup


@pytest.fixture(scope="module")
def setup():
    return build_setup(load_scenario())


def _sim(setup, law, *, loop, saturation="scale", controller=None, **options):
    plant = setup.plant
    ctl = controller if controller is not None else setup.controller(law)
    return Simulator(
        plant,
        ctl,
        dt=1e-3,
        allocator=Allocator(
            plant.actuator_limits, names=plant.actuator_names, saturation=saturation
        ),
        loop=loop,
        **options,
    )


def _assert_same(fused, step):
    assert fused.metadata["loop"] == "fused" and step.metadata["loop"] == "stepwise"
    assert len(fused.t) == len(step.t)
    assert np.abs(fused.q - step.q).max() <= 1e-12
    assert np.abs(fused.v - step.v).max() <= 1e-12
    for name in ("tau_cmd", "tau_applied", "u", "u_cmd"):
        a, b = getattr(fused, name), getattr(step, name)
        assert np.abs(a - b).max() <= 1e-12 * max(1.0, np.abs(b).max()), name
    assert np.array_equal(fused.saturated, step.saturated)
    assert fused.diagnostics.keys() == step.diagnostics.keys()
    for key, b in step.diagnostics.items():
        a = fused.diagnostics[key]
        assert a.shape == b.shape, key
        assert np.abs(a - b).max() <= 1e-12 * max(1.0, np.abs(b).max()), key


@pytest.mark.parametrize(
    ("law", "options"),
    [
        ("sliding_mode", {}),  # the study's loop: 1 ms, scale saturation, saturated at start
        ("sliding", {"control_period": 2e-3, "saturation": "clip"}),  # zero-order hold of 2 dt
        ("impedance", {"actuation": "direct"}),  # tau applied as is
        ("sliding_mode", {"continuous": True}),  # the controller at every RKMK4 stage
    ],
    ids=["sliding_mode-scale", "sliding-2ms-clip", "impedance-direct", "continuous"],
)
def test_fused_loop_equals_stepwise(setup, law, options):
    duration = 0.35  # 350 steps: three full compiled chunks, then the tail period by period
    fused_sim = _sim(setup, law, loop="fused", **options)
    fused = fused_sim.run(setup.q0, setup.v0, duration, progress=False)
    step_sim = _sim(setup, law, loop="stepwise", **options)
    step = step_sim.run(setup.q0, setup.v0, duration, progress=False)
    _assert_same(fused, step)
    if options.get("actuation") != "direct":
        assert fused.saturated.any()  # the start of the study saturates: that path is covered
    # the controllers are left with the same last command (the last sample's, step by step)
    last_fused, last_step = fused_sim.controller.diagnostics(), step_sim.controller.diagnostics()
    assert last_fused.keys() == last_step.keys()
    for key, b in last_step.items():
        assert np.abs(last_fused[key] - b).max() <= 1e-12 * max(1.0, np.abs(b).max()), key


def test_callbacks_see_the_last_fused_command(setup):
    """A run callback (every 100 steps) reads the controller's diagnostics: with the fused
    loop they are those of the last command before the callback, as step by step."""
    seen: dict[str, list[float]] = {"fused": [], "stepwise": []}
    for loop, times in seen.items():
        sim = _sim(setup, "sliding", loop=loop)

        def record(t, sim=sim, times=times):
            times.append(float(sim.controller.diagnostics()["t"]))

        sim.run(setup.q0, setup.v0, 0.3, progress=False, callback=record)
    assert seen["fused"] == seen["stepwise"] == pytest.approx([0.099, 0.199, 0.299])


def test_flagged_periods_run_step_by_step(setup):
    """A singularity threshold inside the range of sigma_min(Jbar_i) along the run flags some
    periods and not others: the fused loop redoes exactly those step by step (the NumPy
    fallback warns there), and the result equals the step-by-step loop's."""
    probe = setup.controller("sliding", checks="exact")
    run = _sim(setup, "sliding", loop="stepwise", controller=probe)
    sig = run.run(setup.q0, setup.v0, 0.35, progress=False).diagnostics["sigma_min"].min(axis=1)
    # the threshold in the widest gap between the sorted samples of the middle half: no step
    # is within rounding of it (the two loops' states differ by rounding, and a step at the
    # threshold could warn in one and not the other)
    s = np.sort(sig)
    lo, hi = len(s) // 4, 3 * len(s) // 4
    i = lo + int(np.argmax(np.diff(s[lo:hi])))
    threshold = float(0.5 * (s[i] + s[i + 1]))
    assert sig.min() < threshold < sig.max() and s[i + 1] - s[i] > 1e-9 * threshold
    policy = SingularityPolicy(action="warn", min_singular_value=threshold)
    results, fallbacks, warned = [], [], []
    for loop in ("fused", "stepwise"):
        ctl = setup.controller("sliding", singularity=policy)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", SingularityWarning)
            sim = _sim(setup, "sliding", loop=loop, controller=ctl)
            results.append(sim.run(setup.q0, setup.v0, 0.35, progress=False))
        fallbacks.append(ctl.fallbacks)
        warned.append(sum(issubclass(w.category, SingularityWarning) for w in caught))
    _assert_same(*results)
    assert fallbacks[0] == fallbacks[1] > 0
    assert fallbacks[0] < len(results[0].t)  # some periods were fused
    assert warned[0] == warned[1] == fallbacks[0]  # one warning per flagged step, as without


def test_accepted_periods_stop_at_the_first_flag(setup):
    """The acceptance rule on synthetic blocks: a period is taken only if it and every
    period before it pass every check."""
    loop = FusedLoop.__new__(FusedLoop)  # only the rule, no compiled function needed
    loop.nv, loop.n_u, loop.n_diag, loop.n_piv = 2, 3, 1, 2
    loop.check_pivots, loop.allocate, loop.n_stages = True, True, 1
    loop.min_pivot_ratio = Allocator(np.ones(3)).min_pivot_ratio  # the allocator's bound
    m = 5
    per = np.ones((m, 2 + 3 * 3 + 1 + 2 + 2))
    steps, q_out, v_out = np.ones((m, 1, 4)), np.ones((m, 3)), np.ones((m, 2))
    assert loop._accepted(per, steps, q_out, v_out).all()
    cases = {
        "tau not finite": (per, 0, np.nan),
        "controller pivot": (per, 2 + 9 + 1, -1.0),
        "allocation pivot ratio": (per, 2 + 9 + 1 + 2, 1e-14),
        "u not finite": (per, 2, np.inf),
    }
    for what, (base, col, value) in cases.items():
        bad = base.copy()
        bad[2, col] = value
        ok = loop._accepted(bad, steps, q_out, v_out)
        assert ok.tolist() == [True, True, False, False, False], what
    bad_state = v_out.copy()
    bad_state[1, 0] = np.nan
    assert loop._accepted(per, steps, q_out, bad_state).tolist() == [True] + [False] * 4


def test_fused_loop_is_refused_with_the_reason(setup):
    """loop="fused" raises, naming every reason; loop="auto" runs step by step and says why."""
    cases = {
        "sensing noise or delay": {"sensing": Sensing(velocity_std=0.01)},
        "backend='numpy'": {"controller": setup.controller("sliding", backend="numpy")},
        'saturation="priority"': {"saturation": "priority"},
        "an external force tau_ext": {"tau_ext": lambda t, q, v: np.zeros(setup.plant.nv)},
    }
    for reason, options in cases.items():
        with pytest.raises(ParameterError, match=reason.replace("(", r"\(").replace(")", r"\)")):
            _sim(setup, "sliding", loop="fused", **options)
        assert reason in _sim(setup, "sliding", loop="auto", **options).unfused_reason
    with pytest.raises(ParameterError, match="loop must be one of"):
        _sim(setup, "sliding", loop="compiled")


def test_auto_fuses_long_runs_or_after_prepare(setup, monkeypatch):
    """loop="auto": a short run goes step by step (building the library would cost more than
    it saves) and says so; after prepare() the same simulator runs fused."""
    import eelume.sim.simulator as simulator_module

    sim = _sim(setup, "sliding", loop="auto")
    short = sim.run(setup.q0, setup.v0, 0.05, progress=False)
    assert short.metadata["loop"] == "stepwise"
    assert "FUSE_MIN_STEPS" in short.metadata["loop_reason"]
    monkeypatch.setattr(simulator_module, "FUSE_MIN_STEPS", 40)  # "long" without a long run
    long = _sim(setup, "sliding", loop="auto").run(setup.q0, setup.v0, 0.05, progress=False)
    assert long.metadata["loop"] == "fused" and long.metadata["loop_reason"] == ""
    monkeypatch.setattr(simulator_module, "FUSE_MIN_STEPS", 10_000)
    prepared = sim.prepare().run(setup.q0, setup.v0, 0.05, progress=False)
    assert prepared.metadata["loop"] == "fused"
    assert np.abs(prepared.q - short.q).max() <= 1e-12
