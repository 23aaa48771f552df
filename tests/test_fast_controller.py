"""The fast controller paths give the NumPy reference's tau (1e-8) and diagnostics."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from controllers import SingularityPolicy, SingularityWarning, TaskPriorityController
from controllers.fast import FastTaskPriorityController, _NumpyOps, chain_step
from eelume.errors import ControllerError, SingularityError

LAWS = ("impedance", "sliding", "sliding_mode")


@pytest.fixture(scope="module")
def setup():
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    return build_setup(load_scenario())


def _random_states(model, q0, count, seed):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        q = pin.integrate(model, q0, 0.3 * rng.normal(size=model.nv))
        yield float(rng.uniform(0, 60)), q, 0.5 * rng.normal(size=model.nv)


def _assert_same(ref, fast, states, tol=1e-8):
    for t, q, v in states:
        a = ref.command(t, q, v)
        b = fast.command(t, q, v)
        scale = max(1.0, float(np.abs(a).max()))
        assert np.abs(a - b).max() <= tol * scale, f"tau differs by {np.abs(a - b).max():.3e}"
        da, db = ref.diagnostics(), fast.diagnostics()
        for key, value in db.items():
            s = max(1.0, float(np.abs(da[key]).max()))
            assert np.abs(da[key] - value).max() <= tol * s, key
    assert fast.fallbacks == 0


@pytest.mark.parametrize("law", LAWS)
def test_whole_step_equals_reference(setup, law):
    """The casadi backend (whole step as one CasADi function; evaluated by CasADi's VM here,
    the same expression graph the generated C code runs)."""
    ref = setup.controller(law)
    fast = FastTaskPriorityController.from_controller(ref, compile_backend="function")
    _assert_same(ref, fast, _random_states(setup.plant.model, setup.q0, 8, seed=len(law)))
    assert "sigma_min" not in fast.diagnostics()  # checks="fast" logs no singular values


def test_numpy_backend_and_exact_checks(setup):
    ref = setup.controller("sliding_mode")
    fast = FastTaskPriorityController.from_controller(
        ref, backend="numpy", compile_backend="function"
    )
    states = list(_random_states(setup.plant.model, setup.q0, 6, seed=11))
    _assert_same(ref, fast, states)
    exact = FastTaskPriorityController.from_controller(
        ref, compile_backend="function", checks="exact"
    )
    _assert_same(ref, exact, states)  # includes sigma_min_i and cond_Jbar


def test_feedforward_off(setup):
    sc = setup.scenario
    gains = {name: sc.gains[name].as_mapping() for name in sc.task_order}
    args = (setup.controller_model, setup.stack, gains, setup.references)
    ref = TaskPriorityController(*args, law="sliding", feedforward="off")
    fast = FastTaskPriorityController(
        *args, law="sliding", feedforward="off", compile_backend="function"
    )
    _assert_same(ref, fast, _random_states(setup.plant.model, setup.q0, 4, seed=3))


def test_singularity_policy_is_the_references(setup):
    """A flagged step is redone by the reference: same error, same warning, same tau."""
    strict = SingularityPolicy(min_singular_value=1e3)  # every state is "singular"
    ref = setup.controller("sliding")
    fast = FastTaskPriorityController.from_controller(ref, compile_backend="function")
    fast.policy = fast.reference.policy = strict
    fast._build("function")  # thresholds are compiled in
    with pytest.raises(SingularityError, match="Assumption 4"):
        fast.command(0.0, setup.q0, setup.v0)
    warn = SingularityPolicy(action="warn", min_singular_value=1e3)
    fast.policy = fast.reference.policy = warn
    fast._build("function")
    with pytest.warns(SingularityWarning):
        tau = fast.command(0.0, setup.q0, setup.v0)
    assert fast.fallbacks == 2
    with pytest.warns(SingularityWarning):
        ref.policy = warn
        assert np.allclose(tau, ref.command(0.0, setup.q0, setup.v0), rtol=0, atol=1e-12)


def test_panda_compiled_c(tmp_path, monkeypatch):
    """Fixed-base dry arm, generated C code (codegen backend, a private cache)."""
    import example_robot_data as erd

    from eelume.codegen import find_compiler
    from eelume.model.vehicle import VehicleModel
    from tasks import FrameOrientationRPYTask, FramePositionTask, JointTask, TaskStack

    if find_compiler() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("EELUME_TPIC_CACHE", str(tmp_path))
    full = erd.load("panda").model
    lock = [full.getJointId("panda_finger_joint1"), full.getJointId("panda_finger_joint2")]
    m = pin.buildReducedModel(full, lock, pin.neutral(full))
    q0 = np.array([0.0, -0.4, 0.0, -2.0, 0.0, 1.6, 0.8])
    stack = TaskStack(
        m,
        [
            FramePositionTask("panda_hand_tcp"),
            FrameOrientationRPYTask("panda_hand_tcp"),
            JointTask(["panda_joint3"]),
        ],
    )
    gains = [
        {"K": [40.0] * 3, "D": [20.0] * 3, "lambda": 0.4, "K_S": [5.0] * 3},
        {"K": [10.0] * 3, "D": [10.0] * 3, "lambda": 0.4, "K_S": [5.0] * 3},
        {"K": [10.0], "D": [5.0], "lambda": 0.4, "K_S": [5.0]},
    ]
    refs = [np.array([0.3, 0.0, 0.5]), np.zeros(3), np.zeros(1)]
    vm = VehicleModel(m, None, name="panda")
    ref = TaskPriorityController(vm, stack, gains, refs, law="sliding_mode")
    fast = FastTaskPriorityController.from_controller(ref, compile_backend="codegen")
    assert fast.compile_backend == "codegen"
    _assert_same(ref, fast, _random_states(m, q0, 6, seed=5))


def test_chain_step_numpy_matches_projector_chain(setup):
    """The reorganised chain on NumPy arrays against ProjectorChain's blocks."""
    from controllers.projectors import ProjectorChain

    ctrl = setup.controller("sliding")
    q, v = setup.q0, 0.2 * np.ones(setup.plant.nv)
    T = setup.controller_model.terms(q, v)
    S = setup.stack.evaluate(q, v)
    chain = ProjectorChain(T.M, T.C, T.D_L, S.J, S.Jdot, v)
    zeros = [np.zeros(m) for m in ctrl.dims]
    out = chain_step(
        _NumpyOps, T.M, T.C, T.D_L, T.g, S.J, S.Jdot, v, zeros, zeros, zeros,
        ctrl.law.gains, "sliding", "desired", 0.01,
    )  # fmt: skip
    for k in range(ctrl.r):
        assert np.allclose(out["Jbar"][k], chain.Jbar_levels[k], atol=1e-10)
        assert np.allclose(out["x_tilde_dot"][k], chain.xdot[k], atol=1e-10)


def test_invalid_options(setup):
    ref = setup.controller("sliding")
    with pytest.raises(ControllerError, match="backend"):
        FastTaskPriorityController.from_controller(ref, backend="jax")
    with pytest.raises(ControllerError, match="checks"):
        FastTaskPriorityController.from_controller(ref, checks="sometimes")
    with pytest.raises(ControllerError, match="VehicleModel"):
        FastTaskPriorityController(
            object(), setup.stack, [], [], law="sliding", compile_backend="function"
        )
