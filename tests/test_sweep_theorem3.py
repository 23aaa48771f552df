"""Theorem 3 checked on a run (eelume.study.theorem3): the lumped disturbance f_i of (46a), the
premise of Assumption 5 against K_S and the bound on s_i (docs/control.md, "Theorem 3 checked on
a run").

The cases are those of tests/test_theorem3.py: the Eelume with an exact controller model,
continuous control, at rest at the reference under a constant generalized force tau_d injected
in the plant whose level-i decoupled force is known, -f_i = (Jbar^-T tau_d)_i = size K_S,i
DIRECTIONS[i] at the reference (every |entry| of DIRECTIONS below 1): size 0.5 satisfies
Assumption 5 with K_S, size 1.5 violates it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_theorem3 import DIRECTIONS, EPS, _chain, _run, _setup

from controllers import ConstantReference, TaskPriorityController
from eelume.errors import ParameterError, ShapeError
from eelume.study.theorem3 import check_theorem3, decoupling, lumped_disturbance, ultimate_bound
from eelume.study.variations import Disturbance

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

SPEC = Path(__file__).resolve().parent.parent / "eelume" / "sweeps" / "robustness.toml"


def _controller(law: str) -> TaskPriorityController:
    plant, stack, q_ref, gains, _ = _setup()
    x_ref = stack.evaluate(q_ref, np.zeros(plant.nv)).x
    return TaskPriorityController(
        plant,
        stack,
        gains,
        [ConstantReference(np.array(x)) for x in x_ref],
        law=law,
        eps=EPS,
        backend="numpy",
    )


def _check(law: str, size: float):
    plant, *_ = _setup()
    res, _, tau_d, K_S = _run(law, size)
    ext = Disturbance(force=tau_d, amplitude=np.zeros(plant.nv)).callback()
    ctl = _controller(law)
    return res, ctl, ext, tau_d, K_S


def test_decoupling_equals_the_projector_chain() -> None:
    """Mbar_i, the rows of Jbar^-T and delta_ii of the batched decoupling against
    controllers.ProjectorChain at random states (the chain is the oracle)."""
    plant, stack, q_ref, _, _ = _setup()
    rng = np.random.default_rng(7)
    Ms, Js, chains, Ds = [], [], [], []
    for _ in range(6):
        q = q_ref.copy()
        q[7:] += rng.uniform(-0.4, 0.4, 8)
        v = rng.normal(scale=0.3, size=plant.nv)
        terms = plant.terms(q, v)
        Ms.append(terms.M)
        Ds.append(terms.D_L)
        Js.append(np.concatenate(stack.evaluate(q, v).J, axis=0))
        chains.append(_chain(plant, stack, q, v))
    Mbar, W = decoupling(np.array(Ms), np.array(Js), stack.dims)
    for k, ch in enumerate(chains):
        for i, sl in enumerate(stack.slices):
            scale = np.abs(ch.Mbar_blocks[i]).max()
            assert np.abs(Mbar[i][k] - ch.Mbar_blocks[i]).max() < 1e-9 * scale
            JinvT = ch.Jbar_inv.T[sl]
            assert np.abs(W[i][k] - JinvT).max() < 1e-9 * np.abs(JinvT).max()
            delta = W[i][k] @ Ds[k] @ W[i][k].T
            assert np.abs(delta - ch.delta_block(i, i)).max() < 1e-9 * scale
    with pytest.raises(ShapeError, match="decoupling"):
        decoupling(np.array(Ms), np.array(Js)[:, :, :5], stack.dims)


def test_decoupling_terms_equal_the_batched_decoupling() -> None:
    """The SX decoupling of the compiled row function (block LDL^T of J M^-1 J^T) against
    the batched NumPy decoupling, at random symmetric positive definite M, random full-rank J
    and a random D_L, for the Eelume stack's levels (CasADi's virtual machine: no compile)."""
    import casadi as ca

    from eelume.study.theorem3 import decoupling_terms

    n, dims = 14, [3, 3, 8]
    Ms, Js, Ds = ca.SX.sym("M", n, n), ca.SX.sym("J", n, n), ca.SX.sym("D", n, n)
    rhs = ca.SX.sym("r", n)
    Mbar_s, delta_s, (f_s,) = decoupling_terms(Ms, Js, Ds, [rhs], dims)
    fn = ca.Function("d", [Ms, Js, Ds, rhs], [*Mbar_s, *delta_s, *f_s])
    rng = np.random.default_rng(11)
    for _ in range(5):
        A = rng.normal(size=(n, n))
        M = A @ A.T + n * np.eye(n)
        J = rng.normal(size=(n, n))
        D = rng.normal(size=(n, n))
        D = D @ D.T
        r = rng.normal(size=n)
        out = [np.array(x) for x in fn(M, J, D, r)]
        Mbar, W = decoupling(M[None], J[None], dims)
        for i in range(len(dims)):
            scale = np.abs(Mbar[i][0]).max()
            assert np.abs(out[i] - Mbar[i][0]).max() < 1e-10 * scale
            delta = W[i][0] @ D @ W[i][0].T
            assert np.abs(out[len(dims) + i] - delta).max() < 1e-10 * np.abs(delta).max()
            f = W[i][0] @ r
            assert np.abs(out[2 * len(dims) + i].ravel() - f).max() < 1e-10 * np.abs(f).max()


def test_ultimate_bound_is_the_largest_disturbance_share_of_48() -> None:
    """C = sum_j eps K_j (1 - sqrt(1 - L_j/K_j))^2 is the maximum over |s_j| >= 0 of
    sum_j |s_j| (L_j - K_j |s_j| / (|s_j| + eps)), found here on a fine grid."""
    K = np.array([20.0, 5.0, 1.0])
    L = np.array([15.0, 0.5, 0.999])
    a = np.linspace(0.0, 2.0, 2_000_001)[:, None]
    grid = (a * (L - K * a / (a + EPS))).max(axis=0).sum()
    assert ultimate_bound(K, L, EPS) == pytest.approx(grid, rel=1e-8)
    assert ultimate_bound(K, np.array([15.0, 5.0, 0.5]), EPS) == np.inf  # K_S,j = L_j: none


def test_lumped_disturbance_is_the_injected_force() -> None:
    """Exact model, continuous control, direct actuation: f = -Jbar^-T tau_d at every row (the
    estimate sees the injected force through the plant's acceleration only)."""
    plant, stack, *_ = _setup()
    res, ctl, ext, tau_d, _ = _check("sliding_mode", 0.5)
    est = lumped_disturbance(res, ctl, plant, start=0.0, tau_ext=ext)
    assert est.rows.size == len(res.t)
    worst = 0.0
    for k in range(0, len(res.t), 40):
        F = _chain(plant, stack, res.q[k], res.v[k]).Jbar_inv.T @ tau_d  # (25)
        for i, sl in enumerate(stack.slices):
            worst = max(worst, np.abs(est.f[i][k] + F[sl]).max() / np.abs(F[sl]).max())
            assert np.allclose(est.f_plant[i][k], est.f[i][k], rtol=0, atol=1e-9)
    print(f"\nlargest relative error of f against -Jbar^-T tau_d: {worst:.1e}")
    assert worst < 1e-8
    with pytest.raises(ParameterError, match="no logged row"):
        lumped_disturbance(res, ctl, plant, start=res.t[-1] + 1.0, tau_ext=ext)


def test_premise_fails_when_K_S_is_below_the_injected_disturbance() -> None:
    """Size 1.5: on every level some |f_i,j| exceeds K_S (at t = 0, at the reference, f_i is the
    injected -1.5 K_S DIRECTIONS[i]; later the state moves and Jbar^-T tau_d with it): the
    premise fails, the margin is negative and no bound is claimed."""
    plant, *_ = _setup()
    res, ctl, ext, _, K_S = _check("sliding_mode", 1.5)
    checks = check_theorem3(res, ctl, plant, start=0.0, tau_ext=ext)
    for i, c in enumerate(checks):
        injected = 1.5 * K_S[i] * np.abs(DIRECTIONS[i])
        assert np.all(c.L >= injected * (1 - 1e-9))
        assert not c.premise
        assert c.margin == pytest.approx(float(np.min(c.K_S - c.L)))
        assert c.margin < -0.3 * K_S[i]
        assert c.ratio == pytest.approx(float(np.max(c.L / c.K_S))) and c.ratio > 1.3
        assert np.isnan(c.bound) and not c.within and not c.within_envelope


def test_premise_holds_and_s_stays_within_the_bound() -> None:
    """Size 0.5: the premise holds on every level and, after the transient (1 s), every logged
    s_i stays inside the bound of V_i (its decay from t0 = 1 s towards C_i / alpha_i) and below
    the ultimate bound. From t = 0 all stay below the ultimate bound, but only level 1 inside
    the time-resolved one: the step of tau_d at t = 0 moves level 1, whose motion reaches the
    lower levels through the top-down coupling gamma_i that (46a) leaves out (it holds for y in
    A_(i-1), Remark 9) -- the check tells the two apart. The
    sliding law at the same disturbance has no K_S: its premise fails."""
    plant, *_ = _setup()
    res, ctl, ext, _, K_S = _check("sliding_mode", 0.5)
    checks = check_theorem3(res, ctl, plant, start=1.0, tau_ext=ext)
    for i, c in enumerate(checks):
        assert c.premise and c.margin > 0.05 * K_S[i]
        assert c.ratio == pytest.approx(float(np.max(c.L / c.K_S))) and c.ratio < 1
        assert c.within and c.within_envelope
        assert 0.005 * c.bound < c.observed <= c.bound
        assert np.all(c.bound_axes <= c.bound * (1 + 1e-12))
        s_last = np.abs(res.diagnostics[f"s_{i + 1}"][-1])
        assert np.all(s_last <= c.bound_axes)
        print(
            f"\nlevel {i + 1}: L / K_S <= {np.max(c.L / c.K_S):.2f}, max ||s|| "
            f"{c.observed:.3e} <= bound {c.bound:.3e} (alpha {c.alpha:.3f} 1/s)"
        )
    from_start = check_theorem3(res, ctl, plant, start=0.0, tau_ext=ext)
    assert [c.premise for c in from_start] == [True, True, True]
    assert [c.within_envelope for c in from_start] == [True, False, False]
    assert [c.within for c in from_start] == [True, True, True]  # V_2, V_3 < C_i / alpha_i
    res_s, ctl_s, ext_s, _, _ = _check("sliding", 0.5)
    for c in check_theorem3(res_s, ctl_s, plant, start=1.0, tau_ext=ext_s):
        assert not c.premise and not c.within and np.all(c.K_S == 0.0)
        assert c.ratio == np.inf and np.isnan(c.bound)


def test_report_counts_the_premise_and_the_bound() -> None:
    """The report's Theorem 3 section counts, per law and level, the rows whose premise holds and
    among them those within the bound; a run that failed counts in neither."""
    from eelume.study.robustness import _theorem3_section
    from eelume.study.sweep_spec import load_sweep_spec

    spec = load_sweep_spec(SPEC)
    laws = np.array(["sliding_mode"] * 4 + ["sliding"] * 4)
    cols: dict[str, np.ndarray] = {
        "law": laws,
        "status": np.array(["ok"] * 7 + ["failed"]),
        "theorem3_wall_time_s": np.full(8, 0.5),
    }
    premise = np.array([True, True, True, False, False, False, False, False])
    within = np.array([True, False, True, False, False, False, False, False])
    for k, task in enumerate(("ee_position", "ee_orientation", "joints")):
        cols[f"{task}.theorem3_premise"] = premise if k else np.ones(8, dtype=bool)
        cols[f"{task}.theorem3_within"] = within
        cols[f"{task}.theorem3_within_envelope"] = within & (np.arange(8) > 0)
        for name in ("L", "L_plant", "ratio", "margin", "bound", "observed"):
            cols[f"{task}.theorem3_{name}"] = np.linspace(1.0, 2.0, 8)
    text = "\n".join(_theorem3_section(spec, cols, ["ee_position", "ee_orientation", "joints"]))
    assert "| sliding_mode | 2 ee_orientation | 3 of 4 | 2 of 3 | 1 of 3 |" in text
    assert "| sliding | 1 ee_position | 3 of 3 | 0 of 3 | 0 of 3 |" in text  # failed: not counted
    assert (
        "premise holds on every level in 3 of 7 runs (impedance: 0, sliding: 0, sliding_mode: 3)"
        in text
    )
    assert "s stays within the bound on every level in 2 of 3 (within the time-resolved" in text
    assert "bound in 1)" in text
    assert "Not in this table" in "\n".join(_theorem3_section(spec, cols, []))


def test_compiled_rows_equal_the_numpy_oracle() -> None:
    """The compiled row function (both models compiled) against the models' NumPy evaluation,
    on the paper's scenario with a current the controller does not model (0.3 s, every row)."""
    from eelume.study.runner import run_law, simulator
    from eelume.study.setup import build_setup
    from eelume.study.sweep_spec import load_sweep_spec

    sc = load_sweep_spec(SPEC).scenario(9).with_overrides(duration=0.3)  # 1.1, 0.1 m/s
    setup = build_setup(sc)
    sim = simulator(setup, "sliding_mode")
    res, _ = run_law(setup, "sliding_mode", progress=False, sim=sim)
    compiled = lumped_disturbance(res, sim.controller, sim.plant)
    numpy_ctl = setup.controller("sliding_mode", backend="numpy")
    oracle = lumped_disturbance(res, numpy_ctl, sim.plant.replace(backend="numpy"))
    assert compiled.rows.size == 301
    for name in ("f", "f_plant", "Mbar", "delta"):
        for a, b in zip(getattr(compiled, name), getattr(oracle, name), strict=True):
            assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max(), name
