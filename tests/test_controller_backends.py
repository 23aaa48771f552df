"""One controller, two backends: ``backend="compiled"`` gives the NumPy backend's tau (1e-8) and
diagnostics for every registered law, user laws, user task errors and every reference kind;
what the compiled backend cannot take is refused by name (BackendError)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import scipy.special

from controllers import (
    LAWS,
    PiecewiseQuinticReference,
    SampledReference,
    SingularityPolicy,
    SingularityWarning,
    TaskPriorityController,
)
from controllers._compiled import chain_step
from controllers.laws import ControlLaw
from eelume.errors import BackendError, ControllerError, ShapeError, SingularityError, StateError
from eelume.ops import NUMPY, ops_for
from tasks import FrameOrientationRPYTask, FramePositionTask, JointTask, TaskStack

STUDY_LAWS = ("impedance", "sliding", "sliding_mode")
TOL = 1e-8  # relative to max(1, |tau|_inf); measured differences are ~1e-11 (rounding)


@pytest.fixture(scope="module")
def setup():
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    return build_setup(load_scenario())


def _random_states(model, q0, count, seed):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        q = pin.integrate(model, q0, 0.3 * rng.normal(size=model.nv))
        yield float(rng.uniform(-5, 65)), q, 0.5 * rng.normal(size=model.nv)


def _assert_same(ref, fast, states, tol=TOL):
    count = 0
    for t, q, v in states:
        a = ref.command(t, q, v)
        b = fast.command(t, q, v)
        scale = max(1.0, float(np.abs(a).max()))
        assert np.abs(a - b).max() <= tol * scale, f"tau differs by {np.abs(a - b).max():.3e}"
        da, db = ref.diagnostics(), fast.diagnostics()
        for key, value in db.items():
            s = max(1.0, float(np.abs(da[key]).max()))
            assert np.abs(da[key] - value).max() <= tol * s, key
        count += 1
    assert count > 0
    assert fast.fallbacks == 0


def _random_references(setup, rng):
    """Random references of every kind the study's tasks can take: piecewise quintics through
    random knots (traced), a cubic spline through random samples (SciPy: sampled in Python) and
    a constant."""
    x0 = setup.stack.evaluate(setup.q0, setup.v0).x
    times = np.sort(rng.uniform(0, 60, 4))
    ee = PiecewiseQuinticReference(times, x0[0] + rng.uniform(-0.3, 0.3, (4, 3)))
    ts = np.linspace(0, 60, 7)
    orient = SampledReference(ts, x0[1] + rng.uniform(-0.1, 0.1, (7, 3)))
    joints = x0[2] + rng.uniform(-0.2, 0.2, 8)
    return {"ee_position": ee, "ee_orientation": orient, "joints": joints}


@pytest.mark.parametrize("law", sorted(LAWS))
def test_every_registered_law_same_tau_on_both_backends(setup, law):
    """Every entry of LAWS x both backends x 20 random states with random references (and the
    study's): the same tau and diagnostics to 1e-8. build="function" evaluates, with CasADi's
    virtual machine, the same expression graph that the generated C code runs (the C build is
    covered by test_panda_compiled_c and by the study)."""
    rng = np.random.default_rng(sorted(LAWS).index(law))
    numpy_ctl = setup.controller(law, backend="numpy")
    refs = _random_references(setup, rng)
    for controller in (numpy_ctl, numpy_ctl.replace(references=refs)):
        compiled = controller.replace(backend="compiled", build="function")
        assert compiled.build == "function" and controller.build is None
        states = _random_states(setup.plant.model, setup.q0, 10, seed=rng.integers(1 << 30))
        _assert_same(controller, compiled, states)
        assert "sigma_min" not in compiled.diagnostics()  # checks="fast" logs no singular values


def _study_tasks(setup, joint_task_class):
    """The study's three tasks with the joint task of the given class."""
    frame = setup.scenario.tasks.end_effector_frame
    return [
        FramePositionTask(frame, name="ee_position"),
        FrameOrientationRPYTask(frame, R_ref=setup.R_ref, name="ee_orientation"),
        joint_task_class(list(setup.stack.tasks[2].joints), name="joints"),
    ]


def _example_law() -> type[ControlLaw]:
    """The user law of examples/custom_task_and_law.py, impedance (26) with a saturating
    damper, D tanh(x~dot), via terms.ops; loaded without the registration in LAWS that the
    example's import does (a test that needs it registers it with monkeypatch)."""
    path = Path(__file__).resolve().parent.parent / "examples" / "custom_task_and_law.py"
    spec = importlib.util.spec_from_file_location("custom_task_and_law", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    registered = dict(LAWS)
    try:
        spec.loader.exec_module(module)
    finally:
        LAWS.clear()
        LAWS.update(registered)
    return module.TanhImpedance


TanhImpedanceLaw = _example_law()


class SineJointTask(JointTask):
    """A user task error: sin(theta - theta_d) (periodic), written with eelume.ops."""

    def error(self, x, x_d):
        e = super().error(x, x_d)
        return ops_for(e).sin(e)


def test_user_law_registered_in_laws(setup, monkeypatch):
    monkeypatch.setitem(LAWS, "tanh_impedance", TanhImpedanceLaw)
    ref = setup.controller("tanh_impedance", backend="numpy")
    assert isinstance(ref.law, TanhImpedanceLaw)
    compiled = ref.replace(backend="compiled", build="function")
    _assert_same(ref, compiled, _random_states(setup.plant.model, setup.q0, 20, seed=21))
    # and it is really the user's law, not a built-in one substituted silently
    sliding = ref.replace(law="sliding")
    t, q, v = next(_random_states(setup.plant.model, setup.q0, 1, seed=2))
    assert np.abs(compiled.command(t, q, v) - sliding.command(t, q, v)).max() > 1e-3


def test_user_task_error_on_both_backends(setup):
    tasks = _study_tasks(setup, SineJointTask)
    stack = TaskStack(setup.controller_model.model, tasks, build="function")
    base = setup.controller("sliding", backend="numpy")
    ref = base.replace(stack=stack)
    compiled = ref.replace(backend="compiled", build="function")
    _assert_same(ref, compiled, _random_states(setup.plant.model, setup.q0, 20, seed=22))
    d = compiled.diagnostics()
    x = stack.evaluate(*next(_random_states(setup.plant.model, setup.q0, 1, seed=0))[1:]).x[2]
    assert np.allclose(tasks[2].error(x, x + 0.3), np.sin(-0.3))
    assert "x_tilde_3" in d


def _other_stacks(setup):
    """Stacks of every task type of the library (sum m_i = 14 on the Eelume)."""
    from tasks import (
        BaseOrientationTask,
        BasePositionTask,
        CenterOfMassTask,
        CustomTask,
        FrameOrientationLogTask,
    )

    frame = setup.scenario.tasks.end_effector_frame
    joints = list(setup.stack.tasks[2].joints)
    return {
        "base rpy": [BasePositionTask(), BaseOrientationTask(), JointTask(joints)],
        "base log, com": [
            CenterOfMassTask(),
            BaseOrientationTask(representation="log", name="base_log"),
            JointTask(joints),
        ],
        "frame log, custom": [
            CustomTask("tip_height", lambda kin: kin.frame_position(frame)[2], 1),
            FrameOrientationLogTask(frame, R_ref=setup.R_ref),
            BasePositionTask(),
            JointTask(joints[1:]),
        ],
    }


@pytest.mark.parametrize("which", ["base rpy", "base log, com", "frame log, custom"])
def test_every_task_type_same_tau_on_both_backends(setup, which):
    tasks = _other_stacks(setup)[which]
    model = setup.controller_model.replace(backend="numpy")
    stack = TaskStack(model.model, tasks, build="function")
    x0 = stack.evaluate(setup.q0, setup.v0).x
    rng = np.random.default_rng(len(which))
    refs = [x + rng.uniform(-0.05, 0.05, x.size) for x in x0]
    gains = [{"K": 10.0, "D": 5.0, "lambda": 0.4, "K_S": 2.0} for _ in tasks]
    for law in ("impedance", "sliding_mode"):
        ref = TaskPriorityController(model, stack, gains, refs, law=law, backend="numpy")
        compiled = ref.replace(backend="compiled", build="function")
        _assert_same(ref, compiled, _random_states(setup.plant.model, setup.q0, 5, seed=4))


class ExpitLaw(TanhImpedanceLaw):
    name = "expit"

    def force(self, k, terms):
        return -self.gains[k].K @ scipy.special.expit(terms.x_tilde)


class BranchingLaw(TanhImpedanceLaw):
    name = "branching"

    def force(self, k, terms):
        if terms.x_tilde[0] > 0:
            return -self.gains[k].K @ terms.x_tilde
        return super().force(k, terms)


class StatefulLaw(TanhImpedanceLaw):
    """Counts its calls: a trace is not the same function as the NumPy evaluation."""

    name = "stateful"
    calls = 0

    def force(self, k, terms):
        type(self).calls += 1
        return super().force(k, terms) + float(type(self).calls)


@pytest.mark.parametrize(
    ("cls", "match"),
    [
        (ExpitLaw, r"cannot trace law 'expit' \(ExpitLaw.force\) at level 1 \('ee_position'\)"),
        (BranchingLaw, r"cannot trace law 'branching'.*truth value"),
        (StatefulLaw, r"law 'stateful'.*differs from the NumPy evaluation"),
    ],
)
def test_untraceable_law_is_refused_by_name(setup, monkeypatch, cls, match):
    monkeypatch.setitem(LAWS, cls.name, cls)
    ref = setup.controller(cls.name, backend="numpy")  # the numpy backend takes it
    ref.command(0.0, setup.q0, setup.v0)
    with pytest.raises(BackendError, match=match):
        ref.replace(backend="compiled", build="function")


def test_untraceable_task_error_is_refused_by_name(setup):
    class ScipyTask(JointTask):
        def error(self, x, x_d):
            return scipy.special.expit(super().error(x, x_d)) - 0.5

    tasks = _study_tasks(setup, ScipyTask)
    stack = TaskStack(setup.controller_model.model, tasks, build="function")
    ref = setup.controller("sliding", backend="numpy").replace(stack=stack)
    with pytest.raises(BackendError, match=r"cannot trace task 'joints' \(ScipyTask.error\)"):
        ref.replace(backend="compiled", build="function")


def test_untraceable_reference_is_refused_or_sampled(setup):
    class BranchingReference(PiecewiseQuinticReference):
        def sample(self, t):
            if t > 30:
                return super().sample(30.0)
            return super().sample(t)

    x0 = setup.stack.evaluate(setup.q0, setup.v0).x[0]
    ref = setup.controller("sliding", backend="numpy")
    bad = {**setup.references, "ee_position": BranchingReference([0, 10], [x0, x0 + 0.1])}
    with pytest.raises(BackendError, match="reference of task 'ee_position'"):
        ref.replace(references=bad, backend="compiled", build="function")
    BranchingReference.traceable = False  # declared: sampled in Python, same values
    numpy_ctl = ref.replace(references=bad)
    compiled = numpy_ctl.replace(backend="compiled", build="function")
    _assert_same(numpy_ctl, compiled, _random_states(setup.plant.model, setup.q0, 4, seed=9))


def test_numpy_chain_variant_and_exact_checks(setup):
    ref = setup.controller("sliding_mode", backend="numpy")
    fast = ref.replace(backend="compiled", build="function", whole_step=False)
    states = list(_random_states(setup.plant.model, setup.q0, 6, seed=11))
    _assert_same(ref, fast, states)
    exact = ref.replace(backend="compiled", build="function", checks="exact")
    _assert_same(ref, exact, states)  # includes sigma_min_i and cond_Jbar


def test_feedforward_off(setup):
    sc = setup.scenario
    gains = {name: sc.gains[name].as_mapping() for name in sc.tasks.order}
    args = (setup.controller_model, setup.stack, gains, setup.references)
    ref = TaskPriorityController(*args, law="sliding", feedforward="off", backend="numpy")
    fast = TaskPriorityController(*args, law="sliding", feedforward="off", build="function")
    _assert_same(ref, fast, _random_states(setup.plant.model, setup.q0, 4, seed=3))


def test_singularity_policy_is_the_numpy_backends(setup):
    """A flagged step is redone by the NumPy backend: same error, same warning, same tau."""
    strict = SingularityPolicy(min_singular_value=1e3)  # every state is "singular"
    ref = setup.controller("sliding", backend="numpy")
    fast = ref.replace(backend="compiled", build="function", singularity=strict)
    with pytest.raises(SingularityError, match="Assumption 4"):
        fast.command(0.0, setup.q0, setup.v0)
    warn = SingularityPolicy(action="warn", min_singular_value=1e3)
    fast = ref.replace(backend="compiled", build="function", singularity=warn)
    with pytest.warns(SingularityWarning):
        tau = fast.command(0.0, setup.q0, setup.v0)
    with pytest.warns(SingularityWarning):
        tau = fast.command(0.0, setup.q0, setup.v0)
    assert fast.fallbacks == 2
    with pytest.warns(SingularityWarning):
        expected = ref.replace(singularity=warn).command(0.0, setup.q0, setup.v0)
    assert np.allclose(tau, expected, rtol=0, atol=1e-12)


def test_panda_compiled_c(tmp_path, monkeypatch):
    """Fixed-base dry arm, generated C code (codegen build, a private cache)."""
    import example_robot_data as erd

    from eelume.codegen import find_compiler
    from eelume.model import VehicleModel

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
    ref = TaskPriorityController(vm, stack, gains, refs, law="sliding_mode", backend="numpy")
    fast = ref.replace(backend="compiled", build="codegen")
    assert fast.build == "codegen"
    _assert_same(ref, fast, _random_states(m, q0, 6, seed=5))


def test_chain_step_numpy_matches_projector_chain(setup):
    """The reorganised chain on NumPy arrays against ProjectorChain's blocks."""
    from controllers.projectors import ProjectorChain

    ctrl = setup.controller("sliding", backend="numpy")
    q, v = setup.q0, 0.2 * np.ones(setup.plant.nv)
    T = setup.controller_model.terms(q, v)
    S = setup.stack.evaluate(q, v)
    chain = ProjectorChain(T.M, T.C, T.D_L, S.J, S.Jdot, v)
    zeros = [np.zeros(m) for m in ctrl.dims]
    out = chain_step(
        NUMPY, T.M, T.C, T.D_L, T.g, S.J, S.Jdot, v, zeros, zeros, zeros, ctrl.law, "desired",
    )  # fmt: skip
    for k in range(ctrl.r):
        assert np.allclose(out["Jbar"][k], chain.Jbar_levels[k], atol=1e-10)
        assert np.allclose(out["x_tilde_dot"][k], chain.xdot[k], atol=1e-10)


@pytest.mark.parametrize("order", [(0, 1, 2), (2, 0, 1)], ids=["selector_last", "general"])
def test_reorganised_chain_levels_match_projector_chain(setup, order):
    """Every level's Mbar_i, mu_ii + delta_ii, B_i, Bdot_i, v_i, coupling and Jbar^-1_i^T of the
    reorganised chain on NumPy arrays against the literal ProjectorChain's: the study's stack,
    whose last level is the joint selector (selector_chain), and the joints first (the
    general chain), on random states."""
    from controllers._compiled import reorganised_chain, selector_rows
    from controllers.projectors import ProjectorChain

    rng = np.random.default_rng(11)
    for _, q, v in _random_states(setup.plant.model, setup.q0, 3, seed=12):
        T = setup.controller_model.terms(q, v)
        S = setup.stack.evaluate(q, v)
        J, Jd = [S.J[k] for k in order], [S.Jdot[k] for k in order]
        assert (selector_rows(J[-1], Jd[-1]) is not None) == (order[-1] == 2)
        levels, Jbar = reorganised_chain(NUMPY, T.M, T.C, T.D_L, J, Jd, v)
        literal = ProjectorChain(T.M, T.C, T.D_L, J, Jd, v).levels()
        tau = rng.normal(size=v.size)
        for k, (got, ref) in enumerate(zip(levels, literal, strict=True)):
            pairs = [(got.Mbar, ref.Mbar), (got.h, ref.h), (got.v, ref.v)]
            pairs += [(got.coupling, ref.coupling), (got.Jbar_inv_T(tau), ref.Jbar_inv_T(tau))]
            w = rng.normal(size=ref.v.size)
            pairs += [(got.JbarT(w), ref.JbarT(w)), (Jbar[k].T @ w, ref.JbarT(w))]
            if k > 0:
                pairs += [(got.B, ref.B), (got.Bdot, ref.Bdot)]
            for a, b in pairs:
                scale = max(1.0, float(np.abs(b).max()))
                assert np.abs(np.asarray(a) - b).max() <= 1e-9 * scale, (order, k)


def test_both_backends_refuse_the_same_states(setup):
    """One set of state checks for both backends (shape, finiteness, time, unit quaternion)."""
    ref = setup.controller("sliding", backend="numpy")
    compiled = ref.replace(backend="compiled", build="function")
    q, v = setup.q0, setup.v0
    long_quat = q.copy()
    long_quat[3:7] *= 1.1  # a quaternion of norm 1.1: tau would be wrong by ~28 %
    bad = [
        ((0.0, q[:-1], v), ShapeError),
        ((0.0, q, v[:-1]), ShapeError),
        ((0.0, q, np.full_like(v, np.nan)), StateError),
        ((float("inf"), q, v), StateError),
        (("abc", q, v), StateError),
        ((0.0, long_quat, v), StateError),
    ]
    for args, error in bad:
        for ctl in (ref, compiled):
            with pytest.raises(error):
                ctl.command(*args)
    assert compiled.fallbacks == 0


def test_invalid_options(setup):
    ref = setup.controller("sliding", backend="numpy")
    with pytest.raises(ControllerError, match="backend"):
        ref.replace(backend="jax")
    with pytest.raises(ControllerError, match="checks"):
        ref.replace(checks="sometimes")
    with pytest.raises(ControllerError, match="unknown argument"):
        ref.replace(fast=True)
    with pytest.raises(BackendError, match="VehicleModel"):
        ref.replace(model=_NumpyOnlyModel(setup.controller_model), backend="compiled")


class _NumpyOnlyModel:
    """A controller model without a symbolic twin: the numpy backend takes it."""

    def __init__(self, vm):
        self.nq, self.nv, self._vm = vm.nq, vm.nv, vm

    def terms(self, q, v):
        return self._vm.terms(q, v)
