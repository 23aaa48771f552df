"""The projector chain (paper (11)-(18), (23)-(24)) on seeded random states of three robots.

Eelume (free flyer, nv 14: position 3 + angular 3 + joints 8), Panda (fixed base, fingers
locked, nv 7: 3 + 3 + panda_joint3) and bluevolta_bravo7 (free flyer, nv 14: 3 + 3 + 8 joints).
M, C, g from Pinocchio, D_L a random SPD sum_k J_k^T D_k J_k (tests/test_controller_support.py).

Tolerances (eps = 2.2e-16; observed values in brackets, seeds 0-5 of every robot):
- identities without inversions (block-diagonality of Mbar, dynamic consistency, projector
  algebra): 1e-9 relative, the issue's figure [observed <= 250 eps ~ 5e-14];
- identities through inverses (Mbar_i against np.linalg.inv, Jbar^-1 against np.linalg.inv(Jbar),
  Jbar^-1 Jbar = I): round-off scales with cond(M), which reaches 2e5 on bluevolta (a 201 kg base
  next to 1e-3 kg m^2 finger rotors), so 100 eps cond(M) relative [observed <= 29 eps cond(M)];
- time derivatives against central differences with h = 1e-5 (truncation ~h^2, round-off
  ~eps cond / h): 1e-6 relative to the largest entry [observed 6e-11 .. 1.5e-7, the worst being
  Mbar_dot on bluevolta, whose Mbar has eigenvalues 1e-3 .. 3e2].
"""

from __future__ import annotations

import warnings

import numpy as np
import pinocchio as pin
import pytest
from test_controller_support import CASES, chain_at

from controllers.projectors import ProjectorChain, SingularityPolicy, SingularityWarning
from eelume.errors import ControllerError, ShapeError, SingularityError, StateError

ROBOTS = list(CASES)
SEEDS = [0, 1]
H = 1e-5  # central-difference step along the motion [s]
FD_RTOL = 1e-6  # see the module docstring
EXACT_RTOL = 1e-9
EPS = np.finfo(float).eps


def inverse_rtol(ch: ProjectorChain) -> float:
    """100 eps cond(M): the round-off budget of identities computed through inverses."""
    return 100 * EPS * np.linalg.cond(ch.M)


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| relative to max(1e-300, max |b|)."""
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


@pytest.fixture(params=[(r, s) for r in ROBOTS for s in SEEDS], ids=lambda p: f"{p[0]}-{p[1]}")
def setup(request):
    robot, seed = request.param
    case = CASES[robot]()
    q, v, a = case.random_state(seed)
    return case, q, v, a, chain_at(case, q, v)


def test_mbar_is_block_diagonal(setup):
    """(16): Jbar^-T M Jbar^-1 = blockdiag(Mbar_i); off-diagonal blocks <= 1e-9 ||Mbar||."""
    _, _, _, _, ch = setup
    Mbar = ch.Mbar_from_definition()
    scale = np.linalg.norm(Mbar, 2)
    for i in range(ch.r):
        for j in range(ch.r):
            block = Mbar[ch.slices[i], ch.slices[j]]
            if i == j:
                assert np.abs(block - ch.Mbar_blocks[i]).max() <= EXACT_RTOL * scale
            else:
                assert np.linalg.norm(block, 2) <= EXACT_RTOL * scale


def test_dynamic_consistency(setup):
    """J_j M^-1 Jbar_i^T = 0 for j < i: lower levels' forces do not accelerate higher tasks."""
    case, _, _, _, ch = setup
    Minv = np.linalg.inv(ch.M)
    for i in range(ch.r):
        for j in range(i):
            prod = ch.J[j] @ Minv @ ch.Jbar_levels[i].T
            scale = np.linalg.norm(ch.J[j], 2) * np.linalg.norm(Minv, 2)
            scale *= np.linalg.norm(ch.Jbar_levels[i], 2)
            assert np.linalg.norm(prod, 2) <= EXACT_RTOL * scale, (case.name, i, j)


def test_mbar_blocks_and_jbar_inverse(setup):
    """Mbar_i = (Jbar_i M^-1 Jbar_i^T)^-1 (16) and the cheap Jbar^-1 equals np.linalg.inv(Jbar)."""
    _, _, _, _, ch = setup
    Minv = np.linalg.inv(ch.M)
    for i in range(ch.r):
        ref = np.linalg.inv(ch.Jbar_levels[i] @ Minv @ ch.Jbar_levels[i].T)
        assert _rel(ch.Mbar_blocks[i], ref) <= inverse_rtol(ch)
    assert _rel(ch.Jbar_inv, np.linalg.inv(ch.Jbar)) <= inverse_rtol(ch)
    assert _rel(ch.Jbar_inv @ ch.Jbar, np.eye(ch.n)) <= inverse_rtol(ch)
    assert ch.cond == pytest.approx(np.linalg.cond(ch.Jbar), rel=1e-9)


def test_projectors(setup):
    """(11): N_i^T annihilates the higher levels, is a projector, and M^-1 N_i = N_i^T M^-1."""
    _, _, _, _, ch = setup
    Minv = np.linalg.inv(ch.M)
    assert np.array_equal(ch.N[0], np.eye(ch.n))
    for i in range(1, ch.r):
        NT = ch.N[i].T
        assert np.abs(ch.J_aug[i - 1] @ NT).max() <= EXACT_RTOL * np.abs(ch.J_aug[i - 1]).max()
        assert np.abs(NT @ NT - NT).max() <= EXACT_RTOL * np.abs(NT).max()
        assert _rel(Minv @ ch.N[i], NT @ Minv) <= inverse_rtol(ch)
        # Jbar_i = J_i N_i^T (12)
        assert _rel(ch.Jbar_levels[i], ch.J[i] @ NT) <= 1e-15


def test_decoupled_velocity_identity(setup):
    """(13): v_i = Jbar_i zeta = xdot_i - B_i xdot^aug_{i-1}."""
    _, _, v, _, ch = setup
    xdot = [Jk @ v for Jk in ch.J]
    for i in range(ch.r):
        rhs = xdot[i] - ch.B[i] @ np.concatenate([np.zeros(0), *xdot[:i]])
        assert _rel(ch.v_levels[i], rhs) <= EXACT_RTOL


def test_time_derivatives_match_finite_differences(setup):
    """Jbardot, Bdot_i (analytic, docs/control.md), Mbar_dot = mu + mu^T (17) and
    vdot = Jbardot zeta + Jbar a (14), against central differences along
    q(t) = integrate(q, t v), v(t) = v + t a, with the chain recomputed at t = +-h."""
    case, q, v, a, ch = setup
    plus = chain_at(case, pin.integrate(case.pin_model, q, H * v), v + H * a)
    minus = chain_at(case, pin.integrate(case.pin_model, q, -H * v), v - H * a)

    def fd(name):
        return (getattr(plus, name) - getattr(minus, name)) / (2 * H)

    # sanity of the test model itself: Mdot = C + C^T
    assert _rel(fd("M"), ch.C + ch.C.T) <= FD_RTOL
    assert _rel(fd("Jbar"), ch.Jbardot) <= FD_RTOL
    assert _rel(fd("Mbar"), ch.mu + ch.mu.T) <= FD_RTOL
    assert _rel(fd("v"), ch.Jbardot @ v + ch.Jbar @ a) <= FD_RTOL
    for i in range(1, ch.r):
        fd_B = (plus.B[i] - minus.B[i]) / (2 * H)
        assert _rel(fd_B, ch.Bdot[i]) <= FD_RTOL, (case.name, i)
        fd_NT = (plus.N[i].T - minus.N[i].T) / (2 * H)
        assert _rel(fd_NT, ch.NT_dot[i]) <= FD_RTOL, (case.name, i)


def test_skew_symmetry_of_level_dynamics(setup):
    """1/2 Mbar_dot_i - mu_ii is skew-symmetric (used by (43)): mu_ii + mu_ii^T = Mbar_dot_i."""
    _, _, _, _, ch = setup
    full = ch.mu + ch.mu.T
    for i in range(ch.r):
        mu_ii = ch.mu_block(i, i)
        assert _rel(mu_ii + mu_ii.T, full[ch.slices[i], ch.slices[i]]) <= 1e-14


def test_gamma_matrices(setup):
    """(23)-(24): Gamma_i = -(Mbar_i Bdot_i + h_ii B_i), Psi_i = -Mbar_i B_i; level 1 has none."""
    _, _, _, _, ch = setup
    assert ch.Gamma[0].shape == (ch.dims[0], 0)
    assert np.array_equal(ch.gamma(0, np.zeros(0), np.zeros(0)), np.zeros(ch.dims[0]))
    rng = np.random.default_rng(5)
    for i in range(1, ch.r):
        p = sum(ch.dims[:i])
        a, b = rng.normal(size=p), rng.normal(size=p)
        h = ch.mu_block(i, i) + ch.delta_block(i, i)
        expected = -(ch.Mbar_blocks[i] @ ch.Bdot[i] + h @ ch.B[i]) @ a
        expected -= ch.Mbar_blocks[i] @ ch.B[i] @ b
        assert _rel(ch.gamma(i, a, b), expected) <= 1e-13
    with pytest.raises(ShapeError, match="level 2"):
        ch.gamma(1, np.zeros(2), np.zeros(3))


# ---------------------------------------------------------------- Assumptions 2 and 4, inputs


def _panda_parts(seed=0):
    case = CASES["panda"]()
    q, v, _ = case.random_state(seed)
    terms = case.model.terms(q, v)
    state = case.stack.evaluate(q, v)
    return terms, list(state.J), list(state.Jdot), v


def test_rank_loss_raises_naming_the_level():
    """Level 2 repeating a row of level 1: Jbar_2 loses rank, SingularityError names level 2."""
    terms, J, Jd, v = _panda_parts()
    J2 = [J[0], np.vstack([J[0][:1], J[1][:2]]), J[1][2:]]
    Jd2 = [Jd[0], np.vstack([Jd[0][:1], Jd[1][:2]]), Jd[1][2:]]
    with pytest.raises(SingularityError, match=r"level 2 \('b'\)"):
        ProjectorChain(terms.M, terms.C, terms.D_L, J2, Jd2, v, names=["a", "b", "c"])
    # 'warn' cannot compute through an exact rank loss: still a SingularityError
    with pytest.raises(SingularityError, match="level 2"), warnings.catch_warnings():
        warnings.simplefilter("ignore", SingularityWarning)
        ProjectorChain(
            terms.M, terms.C, terms.D_L, J2, Jd2, v, policy=SingularityPolicy(action="warn")
        )


def test_threshold_policy_raise_warn_ignore():
    """A threshold above the actual sigma_min: raise names the weakest level, warn warns, ignore
    computes silently; max_condition is checked on cond(Jbar)."""
    terms, J, Jd, v = _panda_parts()
    ch = ProjectorChain(terms.M, terms.C, terms.D_L, J, Jd, v)
    weakest = int(np.argmin(ch.sigma_min))
    between = 0.5 * (sorted(ch.sigma_min)[0] + sorted(ch.sigma_min)[1])
    with pytest.raises(SingularityError, match=f"level {weakest + 1}"):
        ProjectorChain(
            terms.M,
            terms.C,
            terms.D_L,
            J,
            Jd,
            v,
            policy=SingularityPolicy(min_singular_value=between),
        )
    with pytest.warns(SingularityWarning, match=f"level {weakest + 1}"):
        warned = ProjectorChain(
            terms.M,
            terms.C,
            terms.D_L,
            J,
            Jd,
            v,
            policy=SingularityPolicy(action="warn", min_singular_value=between),
        )
    assert np.array_equal(warned.Jbar_inv, ch.Jbar_inv)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ProjectorChain(
            terms.M,
            terms.C,
            terms.D_L,
            J,
            Jd,
            v,
            policy=SingularityPolicy(action="ignore", min_singular_value=between),
        )
    with pytest.raises(SingularityError, match="cond"):
        ProjectorChain(
            terms.M, terms.C, terms.D_L, J, Jd, v, policy=SingularityPolicy(max_condition=2.0)
        )


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"action": "explode"}, "action"),
        ({"min_singular_value": 0.0}, "min_singular_value"),
        ({"max_condition": float("nan")}, "max_condition"),
    ],
)
def test_invalid_policy(kwargs, match):
    with pytest.raises(ControllerError, match=match):
        SingularityPolicy(**kwargs)


def test_chain_input_errors():
    terms, J, Jd, v = _panda_parts()
    M, C, D = terms.M, terms.C, terms.D_L
    with pytest.raises(ControllerError, match="Assumption 2"):
        ProjectorChain(M, C, D, J[:2], Jd[:2], v)
    with pytest.raises(ShapeError, match="C must have shape"):
        ProjectorChain(M, C[:3], D, J, Jd, v)
    with pytest.raises(ShapeError, match="level 3"):
        ProjectorChain(M, C, D, J, [*Jd[:2], Jd[2][:, :3]], v)
    with pytest.raises(StateError, match="zeta"):
        ProjectorChain(M, C, D, J, Jd, np.full_like(v, np.nan))
    with pytest.raises(ControllerError, match="positive definite"):
        ProjectorChain(-M, C, D, J, Jd, v)
