"""Every invalid gain, stack, reference, option and state raises its documented error
(type and message naming the level / gain / task)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from test_controller_support import CASES, PinStack

from controllers import LevelGains, SingularityPolicy, TaskPriorityController
from controllers.controller import StepOptions
from controllers.gains import validate_gains
from controllers.laws import make_law
from eelume.errors import ControllerError, ShapeError, SingularityError, StateError

DIMS = (3, 3, 1)
NAMES = ("ee_position", "ee_angular", "joints")


def good(m, **changes):
    g = {"K": 10.0, "D": np.diag(np.arange(1.0, m + 1)), "Lambda": 0.4, "K_S": 20.0}
    g.update(changes)
    return g


def gains_with(level, **changes):
    return [good(m, **(changes if k == level else {})) for k, m in enumerate(DIMS)]


@pytest.mark.parametrize(
    ("level", "changes", "match"),
    [
        (0, {"K": -1.0}, r"level 1 \('ee_position'\): gain K must be positive definite"),
        (1, {"K": [[1.0, 2.0, 0], [2.0, 1.0, 0], [0, 0, 1]]}, r"level 2 .*K must be positive def"),
        (1, {"D": [[1.0, 0.5, 0], [0.0, 1.0, 0], [0, 0, 1]]}, r"level 2 .*D must be symmetric"),
        (0, {"D": np.eye(2)}, r"level 1 .*D must be \(3, 3\)"),
        (0, {"K": [1.0, 2.0]}, r"level 1 .*K given as a diagonal must have 3 entries"),
        (2, {"K": np.nan}, r"level 3 \('joints'\): gain K must be finite"),
        (2, {"D": "stiff"}, r"level 3 .*D must be numeric"),
        (0, {"Lambda": 0.0}, r"level 1 .*Lambda = lambda\*I needs lambda > 0"),
        (1, {"Lambda": np.diag([0.4, 0.4, 0.5])}, r"level 2 .*Lambda must be lambda\*I"),
        (1, {"K_S": [[1.0, 0.1, 0], [0.1, 1.0, 0], [0, 0, 1]]}, r"level 2 .*K_S must be diagonal"),
        (2, {"K_S": -5.0}, r"level 3 .*K_S must have positive diagonal"),
        (0, {"K_stiff": 1.0}, r"level 1 .*unknown gain name"),
    ],
)
def test_invalid_gains(level, changes, match):
    with pytest.raises(ControllerError, match=match):
        make_law("sliding_mode", gains_with(level, **changes), DIMS, NAMES)


def test_missing_gains_per_law():
    no_lambda = [{"K": 1.0, "D": 1.0} for _ in DIMS]
    make_law("impedance", no_lambda, DIMS, NAMES)  # Lambda optional for impedance
    with pytest.raises(ControllerError, match=r"level 1 .*'sliding' needs the sliding gain Lambda"):
        make_law("sliding", no_lambda, DIMS, NAMES)
    no_ks = [{"K": 1.0, "D": 1.0, "Lambda": 0.4} for _ in DIMS]
    make_law("sliding", no_ks, DIMS, NAMES)
    with pytest.raises(ControllerError, match=r"'sliding_mode' needs the sliding-mode gain K_S"):
        make_law("sliding_mode", no_ks, DIMS, NAMES)
    with pytest.raises(ControllerError, match="gain D is missing"):
        make_law("impedance", [{"K": 1.0}] * 3, DIMS, NAMES)
    with pytest.raises(ControllerError, match="either Lambda or lambda"):
        make_law("sliding", [{"K": 1.0, "D": 1.0, "Lambda": 1, "lambda": 1}] * 3, DIMS, NAMES)
    with pytest.raises(ControllerError, match="unknown control law 'pid'"):
        make_law("pid", no_ks, DIMS, NAMES)
    with pytest.raises(ControllerError, match="eps"):
        make_law("sliding_mode", gains_with(0), DIMS, NAMES, eps=0.0)


def test_gain_containers():
    with pytest.raises(ControllerError, match="got gains for 2 levels"):
        validate_gains(gains_with(0)[:2], DIMS, NAMES, law="x", need_lambda=0, need_sliding_gain=0)
    with pytest.raises(ControllerError, match=r"unknown \['tip'\], missing \['joints'\]"):
        by_name = {"ee_position": good(3), "ee_angular": good(3), "tip": good(1)}
        validate_gains(by_name, DIMS, NAMES, law="x", need_lambda=0, need_sliding_gain=0)
    with pytest.raises(ControllerError, match=r"level 2 .*LevelGains or a mapping, got float"):
        validate_gains(
            [good(3), 1.0, good(1)], DIMS, NAMES, law="x", need_lambda=0, need_sliding_gain=0
        )
    out = validate_gains(
        {
            n: LevelGains(K=[1.0] * m, D=2.0, Lambda=0.4 * np.eye(m))
            for n, m in zip(NAMES, DIMS, strict=True)
        },
        DIMS,
        NAMES,
        law="sliding",
        need_lambda=True,
        need_sliding_gain=False,
    )
    assert np.array_equal(out[0].K, np.eye(3)) and np.array_equal(out[1].D, 2 * np.eye(3))
    assert out[2].Lambda == 0.4 and out[2].K_S is None


# ------------------------------------------------------------------ controller construction


@pytest.fixture
def panda():
    case = CASES["panda"]()
    refs = [np.zeros(m) for m in case.stack.dims]
    gains = [good(m) for m in case.stack.dims]
    return case, gains, refs


def test_assumption2_at_construction(panda):
    case, gains, refs = panda
    short = PinStack(case.pin_model, case.stack.tasks[:2])
    with pytest.raises(ControllerError, match=r"Assumption 2.*sum to 6.*nv = 7"):
        TaskPriorityController(case.model, short, gains[:2], refs[:2], backend="numpy")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"law": "pid"}, "unknown control law"),
        ({"feedforward": "measured"}, "feedforward must be 'desired', 'off' or 'actual'"),
        ({"eps": -1.0}, "eps"),
        ({"singularity": "raise"}, "SingularityPolicy"),
    ],
)
def test_invalid_options(panda, kwargs, match):
    case, gains, refs = panda
    with pytest.raises(ControllerError, match=match):
        TaskPriorityController(case.model, case.stack, gains, refs, **kwargs, backend="numpy")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"build": "gcc"}, "build must be one of"),
        ({"checks": "sometimes"}, "checks must be 'fast', 'exact' or 'off'"),
        ({"diagnostics": "yes"}, "diagnostics must be True or False"),
        ({"whole_step": 1}, "whole_step must be True or False"),
        ({"options": {"build": "function"}}, "options must be a StepOptions"),
    ],
)
def test_invalid_step_options(panda, kwargs, match):
    """The options that only tune the compiled step are validated once, by name, whichever
    way they are given (StepOptions or the controller's keywords)."""
    case, gains, refs = panda
    with pytest.raises(ControllerError, match=match):
        TaskPriorityController(case.model, case.stack, gains, refs, **kwargs, backend="numpy")
    fields = {k: v for k, v in kwargs.items() if k != "options"}
    if fields:
        with pytest.raises(ControllerError, match=match):
            StepOptions(**fields)


def test_step_options_and_keywords(panda):
    """``options=StepOptions(...)`` and the keywords give the same options; a keyword
    overrides the field of ``options``; ``replace`` takes a field by name and keeps the rest."""
    case, gains, refs = panda
    opts = StepOptions(build="function", checks="exact", diagnostics=False, whole_step=False)
    a = TaskPriorityController(case.model, case.stack, gains, refs, backend="numpy", options=opts)
    b = TaskPriorityController(
        case.model, case.stack, gains, refs, backend="numpy", build="function", checks="exact",
        diagnostics=False, whole_step=False,
    )  # fmt: skip
    assert a.options == b.options == opts
    c = a.replace(checks="off")
    assert c.options == StepOptions(
        build="function", checks="off", diagnostics=False, whole_step=False
    )
    assert c.build_option == "function" and a.replace().options == opts
    d = TaskPriorityController(
        case.model, case.stack, gains, refs, backend="numpy", options=opts, build="auto"
    )
    assert d.options.build == "auto" and d.options.checks == "exact"
    assert TaskPriorityController(case.model, case.stack, gains, refs, backend="numpy").options == (
        StepOptions()
    )


def test_invalid_references_and_collaborators(panda):
    case, gains, refs = panda
    with pytest.raises(ControllerError, match="got 2 references"):
        TaskPriorityController(case.model, case.stack, gains, refs[:2], backend="numpy")
    with pytest.raises(ControllerError, match=r"task 'joints': reference has dimension 2"):
        TaskPriorityController(
            case.model, case.stack, gains, [*refs[:2], np.zeros(2)], backend="numpy"
        )
    with pytest.raises(ControllerError, match=r"missing \['joints'\]"):
        TaskPriorityController(
            case.model,
            case.stack,
            gains,
            dict(zip(NAMES[:2], refs[:2], strict=True)),
            backend="numpy",
        )
    with pytest.raises(ControllerError, match="sequence"):
        TaskPriorityController(case.model, case.stack, gains, "zeros", backend="numpy")
    with pytest.raises(ControllerError, match="model has no attribute 'terms'"):
        TaskPriorityController(object(), case.stack, gains, refs, backend="numpy")
    with pytest.raises(ControllerError, match="stack has no attribute 'evaluate'"):
        TaskPriorityController(case.model, object(), gains, refs, backend="numpy")
    by_name = TaskPriorityController(
        case.model,
        case.stack,
        dict(zip(NAMES, gains, strict=True)),
        dict(zip(NAMES, refs, strict=True)),
        backend="numpy",
    )
    assert [r.dim for r in by_name.references] == [3, 3, 1]


def test_invalid_state(panda):
    case, gains, refs = panda
    ctl = TaskPriorityController(case.model, case.stack, gains, refs, backend="numpy")
    q, v, _ = case.random_state(0)
    assert ctl.diagnostics() == {}
    with pytest.raises(ShapeError, match=r"q must have shape \(7,\)"):
        ctl.command(0.0, q[:6], v)
    with pytest.raises(ShapeError, match=r"v must have shape \(7,\)"):
        ctl.command(0.0, q, np.zeros(8))
    with pytest.raises(StateError, match="finite"):
        ctl.command(0.0, q, np.full(7, np.inf))
    with pytest.raises(StateError, match="time t must be finite"):
        ctl.command(np.nan, q, v)
    with pytest.raises(StateError, match="real number"):
        ctl.command("soon", q, v)


def test_singularity_policy_through_controller(panda):
    case, gains, refs = panda
    ctl = TaskPriorityController(
        case.model,
        case.stack,
        gains,
        refs,
        singularity=SingularityPolicy(min_singular_value=10.0),
        backend="numpy",
    )
    q, v, _ = case.random_state(0)
    with pytest.raises(SingularityError, match=r"level \d \('"):
        ctl.command(0.0, q, v)


def test_model_output_checked(panda):
    case, gains, refs = panda

    class BadG:
        nq, nv = 7, 7

        def terms(self, q, v):
            t = case.model.terms(q, v)
            return SimpleNamespace(M=t.M, C=t.C, D_L=t.D_L, g=np.zeros(6))

    ctl = TaskPriorityController(BadG(), case.stack, gains, refs, backend="numpy")
    q, v, _ = case.random_state(0)
    with pytest.raises(ShapeError, match=r"model g must have shape \(7,\)"):
        ctl.command(0.0, q, v)
