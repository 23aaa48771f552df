"""Task references (controllers/references.py): profiles, continuity, validation.

Derivatives are checked against central differences (h = 1e-5 s, quintic/cubic polynomials:
truncation ~h^2 |x'''| ~ 1e-10, round-off ~eps |x| / h ~ 1e-11), tolerance 1e-7 absolute for
signals of order 1.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.references import (
    CallableReference,
    ConstantReference,
    PiecewiseQuinticReference,
    QuinticReference,
    SampledReference,
    as_reference,
    quintic_coefficients,
)
from eelume.errors import ControllerError

H = 1e-5
FD_ATOL = 1e-7


def _fd_check(ref, t):
    """xdot and xddot of ``ref`` at t against central differences of x and xdot."""
    p, m, c = ref(t + H), ref(t - H), ref(t)
    assert np.allclose((p.x - m.x) / (2 * H), c.xdot, atol=FD_ATOL, rtol=0)
    assert np.allclose((p.xdot - m.xdot) / (2 * H), c.xddot, atol=FD_ATOL * 1e2, rtol=0)


def test_constant():
    ref = ConstantReference([1.0, 2.0])
    s = ref(3.0)
    assert ref.dim == 2
    assert np.array_equal(s.x, [1.0, 2.0]) and not s.xdot.any() and not s.xddot.any()
    s.x[0] = 99.0  # samples are copies
    assert ref(0.0).x[0] == 1.0


def test_quintic_point_to_point():
    x0, x1 = np.array([0.0, 1.0]), np.array([1.0, -1.0])
    ref = QuinticReference(x0, x1, 2.0, 4.0)
    for t, x in ((-1.0, x0), (2.0, x0), (4.0, x1), (9.0, x1)):
        s = ref(t)
        assert np.allclose(s.x, x, atol=1e-15)
        assert np.allclose(s.xdot, 0.0, atol=1e-14) and np.allclose(s.xddot, 0.0, atol=1e-13)
    mid = ref(3.0)
    assert np.allclose(mid.x, 0.5 * (x0 + x1))
    # minimum-jerk peak velocity 15/8 * (x1 - x0) / T at mid-time
    assert np.allclose(mid.xdot, 15 / 8 * (x1 - x0) / 2.0)
    for t in np.linspace(2.01, 3.99, 7):
        _fd_check(ref, t)
    # monotone along the move
    xs = np.array([ref(t).x[0] for t in np.linspace(2, 4, 50)])
    assert np.all(np.diff(xs) >= 0)


def test_study_profile_from_moves_is_c2():
    """The study's end-effector profile: hold 10 s, +1 m over 20 s, back over 20 s, hold."""
    p0 = np.array([3.0, 0.0, -1.0])
    p1 = p0 + np.array([1.0, 0.0, 0.0])
    ref = PiecewiseQuinticReference.from_moves(p0, [(10, p0), (20, p1), (20, p0), (10, p0)])
    assert np.array_equal(ref.times, [0, 10, 30, 50, 60])
    assert np.allclose(ref(30.0).x, p1) and np.allclose(ref(20.0).x, p0 + np.array([0.5, 0, 0]))
    assert np.allclose(ref(5.0).x, p0) and not ref(5.0).xdot.any()
    for t in (10.0, 30.0, 50.0):  # C^2 across the knots
        left, right = ref(t - 1e-9), ref(t + 1e-9)
        assert np.allclose(left.x, right.x, atol=1e-12)
        assert np.allclose(left.xdot, right.xdot, atol=1e-9)
        assert np.allclose(left.xddot, right.xddot, atol=1e-8)
    for t in (12.3, 25.0, 41.7):
        _fd_check(ref, t)


def test_quintic_hermite_boundary_conditions():
    rng = np.random.default_rng(0)
    b = rng.normal(size=(6, 3))
    T = 1.7
    c = quintic_coefficients(T, *b)
    for tau, (x, v, a) in ((0.0, b[:3]), (T, b[3:])):
        pw = tau ** np.arange(6)
        assert np.allclose(pw @ c, x)
        assert np.allclose((np.arange(1, 6) * pw[:5]) @ c[1:], v)
        assert np.allclose((np.array([2.0, 6, 12, 20]) * pw[:4]) @ c[2:], a)


@settings(max_examples=25, deadline=None)
@given(
    x0=st.floats(-10, 10),
    x1=st.floats(-10, 10),
    t0=st.floats(-5, 5),
    duration=st.floats(0.1, 50),
)
def test_quintic_property(x0, x1, t0, duration):
    """Any move: ends reached at rest, and the profile stays between the end points."""
    ref = QuinticReference([x0], [x1], t0, t0 + duration)
    scale = max(1.0, abs(x0), abs(x1))
    assert ref(t0 + duration).x[0] == pytest.approx(x1, abs=1e-12 * scale)
    assert ref(t0 + duration).xdot[0] == 0.0
    xs = np.array([ref(t0 + f * duration).x[0] for f in np.linspace(0, 1, 11)])
    assert np.all(xs >= min(x0, x1) - 1e-12 * scale) and np.all(xs <= max(x0, x1) + 1e-12 * scale)


def test_sampled_cubic_hermite_quintic():
    t = np.linspace(0.0, 2.0, 21)
    x = np.stack([np.sin(t), np.cos(2 * t)], axis=1)
    xd = np.stack([np.cos(t), -2 * np.sin(2 * t)], axis=1)
    xdd = np.stack([-np.sin(t), -4 * np.cos(2 * t)], axis=1)
    for ref in (
        SampledReference(t, x),
        SampledReference(t, x, xd),
        SampledReference(t, x, xd, xdd),
    ):
        assert ref.dim == 2
        for k in (0, 7, 20):
            assert np.allclose(ref(t[k]).x, x[k], atol=1e-14)
        s = ref(1.03)
        assert np.allclose(s.x, [np.sin(1.03), np.cos(2.06)], atol=1e-4)
        assert np.allclose(s.xdot, [np.cos(1.03), -2 * np.sin(2.06)], atol=5e-3)
        _fd_check(ref, 0.55)
    quintic = SampledReference(t, x, xd, xdd)
    assert np.allclose(quintic(t[5]).xdot, xd[5]) and np.allclose(quintic(t[5]).xddot, xdd[5])
    hold = SampledReference(t, x)(5.0)
    assert np.array_equal(hold.x, x[-1]) and not hold.xdot.any()
    with pytest.raises(ControllerError, match="outside"):
        SampledReference(t, x, extrapolate="error")(2.5)
    one_d = SampledReference([0.0, 1.0, 2.0], [0.0, 1.0, 4.0])
    assert one_d.dim == 1


def test_callable_and_as_reference():
    ref = as_reference(lambda t: ([t, 0.0], [1.0, 0.0], [0.0, 0.0]), 2, name="ee")
    assert isinstance(ref, CallableReference)
    assert np.array_equal(ref(2.0).x, [2.0, 0.0])
    assert isinstance(as_reference([1.0, 2.0, 3.0], 3), ConstantReference)
    q = QuinticReference([0.0], [1.0], 0, 1)
    assert as_reference(q, 1) is q


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: ConstantReference([1.0, np.nan]), "finite"),
        (lambda: ConstantReference([[1.0, 2.0]]), "1-D"),
        (lambda: ConstantReference("abc"), "numbers"),
        (lambda: QuinticReference([0.0], [1.0], 2.0, 2.0), "after start"),
        (lambda: QuinticReference([0.0], [1.0, 2.0], 0.0, 1.0), r"shape \(1,\)"),
        (lambda: QuinticReference([0.0], [1.0], 0.0, np.inf), "finite"),
        (
            lambda: PiecewiseQuinticReference([0.0, 2.0, 1.0], [[0], [1], [2]]),
            "strictly increasing",
        ),
        (lambda: PiecewiseQuinticReference([0.0, 1.0], [[0], [1], [2]]), r"shape \(2, dim\)"),
        (lambda: PiecewiseQuinticReference([0.0], [[0]]), "at least two"),
        (lambda: PiecewiseQuinticReference.from_moves([0.0], [(-1.0, [1.0])]), "positive"),
        (lambda: PiecewiseQuinticReference.from_moves([0.0], []), "at least one"),
        (lambda: PiecewiseQuinticReference.from_moves([0.0], [(1.0,)]), "pair"),
        (lambda: SampledReference([0.0, 1.0], [[0.0], [np.nan]]), "finite"),
        (lambda: SampledReference([0.0, 1.0], [0.0, 1.0], xddot=[0.0, 0.0]), "without xdot"),
        (lambda: SampledReference([0.0, 1.0], [0.0, 1.0], extrapolate="wrap"), "extrapolate"),
        (lambda: SampledReference([0.0, 0.0], [0.0, 1.0]), "strictly increasing"),
        (lambda: as_reference([1.0, 2.0], 3, name="joints"), "'joints'.*dimension 2"),
        (lambda: as_reference([np.nan], 1, name="joints"), "'joints'.*finite"),
        (lambda: CallableReference(42, 2), "not callable"),
        (lambda: CallableReference(lambda t: t, 0), "dim"),
        (lambda: ConstantReference([1.0])(np.nan), "finite"),
        (lambda: ConstantReference([1.0])("now"), "real number"),
        (lambda: CallableReference(lambda t: [t], 1, name="f")(0.0), "'f' must return a tuple"),
        (lambda: CallableReference(lambda t: ([t], [0, 0], [0]), 1, name="f")(0.0), "xdot_d"),
    ],
)
def test_invalid_references(build, match):
    with pytest.raises(ControllerError, match=match):
        build()
