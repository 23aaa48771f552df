"""Long snakes on the compiled backend: ``TaskPriorityController(backend="compiled",
projectors="structured")`` (controllers._compiled_chain) is the SAME controller as the literal
chain (controllers._numpy, ``projectors="dense"``): tau and every diagnostic to 1e-8 (relative)
on seeded states for the three laws at n = 8, 16, 32 joints and on a 4-level stack; a step whose
sufficient Assumption-4 conditions fail but whose exact numbers pass is kept, one within the
margin is the literal chain's; NaN terms fall back; clear errors. The same Assumption-4 errors
and warnings as the literal chain: tests/test_long_snake.py (both backends).

The scenes compile nothing (NumPy model terms; the task stack and the step on CasADi's virtual
machine, ``build="function"``): the generated code is the same function.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from test_long_snake import (
    LAWS,
    RTOL,
    _close,
    assert_remark4_equals_the_literal_chain,
    assert_same_step,
    four_level_scene,
)
from test_long_snake import _pair as structured_pair

from controllers import SingularityPolicy, SingularityWarning
from controllers._compiled_chain import CompiledStructuredStep
from controllers.controller import STRUCTURED_MIN_NV
from eelume.errors import ControllerError

# the benchmark scenes live with the harness in benchmarks/ (benchmarks/harness.py)
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
from harness import _states, snake_setup

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)


@pytest.fixture(scope="module", params=(8, 16, 32))
def scene(request, tmp_path_factory):
    n = request.param
    plant, ref, q0 = snake_setup(
        n, tmp_path_factory.mktemp(f"snake{n}"), model_backend="numpy", build="function"
    )
    return ref, _states(plant.model, q0, 3, 17 + n, 10.0)


def _pair(ref, law: str, **changes):
    """The literal chain and the compiled structured step of the same configuration."""
    return structured_pair(ref, law, "compiled", **changes)


@pytest.mark.parametrize("law", LAWS)
def test_tau_and_diagnostics_equal_the_literal_chain(scene, law):
    ref, states = scene
    dense, fast = _pair(ref, law)
    assert isinstance(fast._step, CompiledStructuredStep) and fast.projectors == "structured"
    for t, q, v in states:
        assert_same_step(dense, fast, t, q, v)
    assert fast.fallbacks == 0


def test_feedforward_off_and_exact_checks_equal_the_literal_chain(scene):
    ref, states = scene
    dense, fast = _pair(ref, "sliding", feedforward="off")
    exact = fast.replace(checks="exact")
    for t, q, v in states:
        tau_d = dense.command(t, q, v)
        assert _close(tau_d, fast.command(t, q, v)) < RTOL
        assert _close(tau_d, exact.command(t, q, v)) < RTOL
    assert fast.fallbacks == exact.fallbacks == 0


def test_four_levels_equal_the_literal_chain(tmp_path):
    """EE position > EE orientation > joints 1-4 > joints 5-10 (test_long_snake's
    four_level_scene): p = 10 higher rows, two levels k < r with B_k."""
    dense, states = four_level_scene(tmp_path)
    fast = dense.replace(backend="compiled", projectors="structured", build="function")
    for t, q, v in states:
        assert_same_step(dense, fast, t, q, v)
    assert fast.fallbacks == 0


def test_inconclusive_bounds_are_decided_exactly(scene):
    """A condition limit between the exact cond(Jbar) and the step's Frobenius bound (with the
    margin 1e3): the sufficient test fails, the exact numbers pass, the compiled tau is kept; a
    limit within the margin of the exact number hands the step to the literal chain (which
    does not warn: cond is still below its limit)."""
    ref, states = scene
    t, q, v = states[0]
    dense, fast = _pair(ref, "sliding")
    dense.command(t, q, v)
    fast.command(t, q, v)
    cond = float(fast.diagnostics()["cond_Jbar"])
    assert abs(cond - dense.chain.cond) < 1e-9 * cond
    margin = fast._step._post.res[2][-1]  # (cond_lim / 1e3)^2 - bound^2, default policy
    bound = np.sqrt((SingularityPolicy().max_condition / 1e3) ** 2 - margin)
    assert bound > cond  # an upper bound
    between = SingularityPolicy(max_condition=1e3 * 0.5 * (cond + bound))
    d2, f2 = _pair(ref, "sliding", singularity=between)
    assert _close(d2.command(t, q, v), f2.command(t, q, v)) < RTOL
    assert f2._step._post.res[2][-1] <= 0.0 and f2.fallbacks == 0  # inconclusive, kept
    within = SingularityPolicy(max_condition=1e3 * 0.9 * cond)
    d3, f3 = _pair(ref, "sliding", singularity=within)
    with warnings.catch_warnings():
        warnings.simplefilter("error", SingularityWarning)
        assert np.array_equal(f3.command(t, q, v), d3.command(t, q, v))
    assert f3.fallbacks == 1


def test_non_finite_model_terms_fall_back(scene):
    """A NaN in the model's C reaches the literal chain, which names it (StateError), on both
    the NumPy terms and the composite terms the structured step reads."""
    from dataclasses import replace

    ref, states = scene
    t, q, v = states[0]

    class NanModel:
        def __init__(self, inner):
            self.inner, self.nq, self.nv = inner, inner.nq, inner.nv

        def terms(self, q, v):
            T = self.inner.terms(q, v)
            C = T.C.copy()
            C[0, 1] = np.nan
            return replace(T, C=C)

        def composite_terms(self, q, v):
            M, C, D, g = self.inner.composite_terms(q, v)
            C = C.copy()
            C[0, 1] = np.nan
            return M, C, D, g

        def __getattr__(self, name):
            return getattr(self.inner, name)

    dense, fast = _pair(ref.replace(model=NanModel(ref.model)), "sliding")
    with pytest.raises(Exception) as e_dense:
        dense.command(t, q, v)
    with pytest.raises(type(e_dense.value), match=str(e_dense.value)[:20]):
        fast.command(t, q, v)
    assert fast.fallbacks == 1


def test_remark4_equals_the_literal_chain(scene):
    """Remark 4 (a) and (b) on the compiled structured chain (tau^_ext one more input)."""
    ref, states = scene
    assert_remark4_equals_the_literal_chain(ref, states, "compiled")


def test_selection_errors_and_auto(scene):
    ref, _ = scene
    with pytest.raises(ControllerError, match="whole_step=False"):
        ref.replace(backend="compiled", projectors="structured", whole_step=False)
    auto = ref.replace(backend="compiled", projectors="auto", build="function")
    want = "structured" if ref.nv >= STRUCTURED_MIN_NV else "dense"
    assert auto.projectors == want
    assert isinstance(auto._step, CompiledStructuredStep) == (want == "structured")
    _, fast = _pair(ref, "sliding")
    assert fast.build == "function" and fast.fusion().function is None
    assert "structured" in fast.fusion().reason
    # the JointTask's rows of J and Jdot do not depend on (q, v): proven once, not re-checked
    assert fast._step._check_selector is False


def test_diagnostics_off_keeps_t_and_tau(scene):
    ref, states = scene
    dense, fast = _pair(ref, "sliding", diagnostics=False)
    t, q, v = states[0]
    tau = fast.command(t, q, v)
    assert _close(dense.command(t, q, v), tau) < RTOL
    assert set(fast.diagnostics()) == {"t", "tau"}


@pytest.mark.parametrize("kind", ("transpose", "nested"))
def test_laws_it_cannot_take_are_refused_by_name(scene, monkeypatch, kind):
    """The last level's Mbar and h are operators (products with vectors only): a law that
    transposes Mbar, or applies Mbar to a product with h, raises BackendError naming the law;
    the NumPy structured step takes it."""
    from controllers.laws import LAWS, SlidingLaw
    from eelume.errors import BackendError

    class Odd(SlidingLaw):
        name = "odd"

        def force(self, k, terms):
            F = super().force(k, terms)
            if kind == "transpose":
                return F + 1e-3 * (terms.Mbar.T @ terms.x_tilde)
            return F + 1e-3 * (terms.Mbar @ (terms.h @ terms.x_tilde))

    monkeypatch.setitem(LAWS, "odd", Odd)
    ref, states = scene
    dense = ref.replace(law="odd")
    with pytest.raises(BackendError, match="odd"):
        dense.replace(backend="compiled", projectors="structured", build="function")
    t, q, v = states[0]
    numpy_structured = dense.replace(projectors="structured")
    assert _close(dense.command(t, q, v), numpy_structured.command(t, q, v)) < RTOL


def test_references_sampled_in_python(scene):
    """A callable reference (not traceable) for the joints and the orientation: sampled in
    Python at every step and written into the compiled call's inputs; the same tau and
    diagnostics as the literal chain, with the feedforward of the higher level's motion."""
    ref, states = scene
    m = ref.dims[-1]
    q_ref = np.asarray(ref.references[-1].evaluate(0.0).x)

    def joints(t):
        w = np.linspace(0.5, 1.5, m)
        return q_ref + 0.1 * np.sin(w * t), 0.1 * w * np.cos(w * t), -0.1 * w**2 * np.sin(w * t)

    def orientation(t):
        return (
            0.05 * np.sin([t, 2 * t, 3 * t]),
            0.05 * np.array([1.0, 2.0, 3.0]) * np.cos([t, 2 * t, 3 * t]),
            -0.05 * np.array([1.0, 4.0, 9.0]) * np.sin([t, 2 * t, 3 * t]),
        )

    refs = [ref.references[0], orientation, joints]
    dense, fast = _pair(ref, "sliding", references=refs)
    assert len(fast._step._py_refs) == 2
    for t, q, v in states:
        assert_same_step(dense, fast, t, q, v)
    assert fast.fallbacks == 0
