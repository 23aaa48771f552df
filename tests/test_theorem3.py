"""Theorem 3 made visible: a constant generalized force injected in the plant
(the scenario's ``[disturbance]``, :class:`eelume.study.variations.Disturbance`), exact model
otherwise, continuous control. At steady state (at rest, constant references, so mu_ii = 0,
gamma_i = 0 and s_i = lambda_i x~_i) the closed loop (34) of every level i reads

    ((D_i + delta_ii) + K_i / lambda_i) s_i + K_S,i s_i / (|s_i| + eps) = F_ext,i        (46)

with F_ext,i = (Jbar^-T tau_d)_i the level-i part of the disturbance (25) (the issue writes
f_i = -F_ext,i on the left). Below K_S (|F_ext,i,j| < K_S,i,j) s_i stays in the smoothed
sign's boundary layer, |s_i| <~ eps; above it, s_i leaves the layer. The impedance law settles
at K_i x~_i = F_ext,i (38) (not tested: at these gains it is still swinging after 4 s), the
sliding law at ((D_i + delta_ii) + K_i / lambda_i) s_i =
F_ext,i (40). The tests check the predictions to 1 % on every level.

Gains as in tests/test_closed_loop_properties.py ("inertia-shaped": K_i = k_i Mbar_i(q_ref),
D_i = d_i Mbar_i(q_ref), K_S,i = 0.5 lambda_min(Mbar_i(q_ref)), lambda_i = 4 1/s), so that
every mode is resolved by RK4 at dt = 5 ms and the slowest (x~ decaying at lambda = 4 1/s) has
e^-14 of its transient left after 3.5 s.
"""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin
import pytest
import scipy.optimize as so

from controllers import ConstantReference, LevelGains, ProjectorChain, TaskPriorityController
from eelume.model.vehicle import VehicleModel
from eelume.sim.simulator import Simulator
from eelume.study.variations import Disturbance
from tasks import FrameOrientationRPYTask, FramePositionTask, JointTask, TaskStack

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

EPS = 0.01
KAPPA = 2.0
SHAPES = ((4.0, 16.0, 4.0), (4.0, 16.0, 4.0), (4.0, 16.0, 4.0))  # (d_i, k_i, lambda_i)
DT, DURATION = 0.005, 4.0
#: per level, the direction of the injected level force as a share of K_S (|entries| <= 1)
DIRECTIONS = (
    np.array([0.9, -0.6, 0.7]),
    np.array([-0.5, 0.8, 0.6]),
    np.array([0.7, -0.9, 0.5, 0.8, -0.6, 0.9, -0.7, 0.6]),
)


@functools.cache
def _setup() -> tuple:
    plant = VehicleModel.eelume(nonlinear_drag=False, backend="numpy")
    m = plant.model
    q_ref = pin.neutral(m)
    q_ref[7:] = np.where(np.arange(8) % 2 == 1, np.pi / 4, 0.0)
    data = m.createData()
    pin.framesForwardKinematics(m, data, q_ref)
    R_ref = data.oMf[m.getFrameId("end_effector")].rotation.copy()
    stack = TaskStack(
        m,
        [
            FramePositionTask("end_effector", name="position"),
            FrameOrientationRPYTask("end_effector", R_ref=R_ref, name="orientation"),
            JointTask.all_joints(m),
        ],
        build="function",
    )
    chain = _chain(plant, stack, q_ref, np.zeros(plant.nv))
    gains = []
    for Mbar, (d, k, lam) in zip(chain.Mbar_blocks, SHAPES, strict=True):
        M0 = 0.5 * (Mbar + Mbar.T)
        ks = KAPPA * float(np.linalg.eigvalsh(M0)[0])
        gains.append(LevelGains(K=k * M0, D=d * M0, Lambda=lam, K_S=ks))
    return plant, stack, q_ref, gains, chain


def _chain(plant, stack, q, v) -> ProjectorChain:
    terms, state = plant.terms(q, v), stack.evaluate(q, v)
    return ProjectorChain(terms.M, terms.C, terms.D_L, state.J, state.Jdot, v)


@functools.cache
def _run(law: str, size: float):
    """The closed loop at rest at the reference under tau_d = Jbar(q_ref)^T f, f_i = size K_S,i
    DIRECTIONS[i]."""
    plant, stack, q_ref, gains, chain = _setup()
    x_ref = stack.evaluate(q_ref, np.zeros(plant.nv)).x
    ctl = TaskPriorityController(
        plant,
        stack,
        gains,
        [ConstantReference(np.array(x)) for x in x_ref],
        law=law,
        eps=EPS,
        backend="numpy",
    )
    K_S = [float(np.max(ctl.law.gains[i].K_S)) for i in range(3)]
    f = np.concatenate([size * K_S[i] * DIRECTIONS[i] for i in range(3)])
    tau_d = chain.Jbar.T @ f
    disturbance = Disturbance(force=tau_d, amplitude=np.zeros(plant.nv))
    sim = Simulator(
        plant,
        ctl,
        dt=DT,
        continuous=True,
        actuation="direct",
        tau_ext=disturbance.callback(),
    )
    res = sim.run(q_ref, np.zeros(plant.nv), DURATION, progress=False)
    return res, ctl.law.gains, tau_d, K_S


def _steady(law: str, size: float):
    plant, stack, _, _, _ = _setup()
    res, gains, tau_d, K_S = _run(law, size)
    q, v = res.q[-1], res.v[-1]
    ch = _chain(plant, stack, q, v)
    F_ext = ch.Jbar_inv.T @ tau_d  # (25) at the final state
    levels = []
    for i, sl in enumerate(stack.slices):
        s = res.diagnostics[f"s_{i + 1}"][-1]
        x = res.diagnostics[f"x_tilde_{i + 1}"][-1]
        xd = res.diagnostics[f"x_tilde_dot_{i + 1}"][-1]
        levels.append((gains[i], ch.delta_block(i, i), F_ext[sl], s, x, xd))
    assert np.abs(v).max() < 1e-4, np.abs(v).max()  # at rest: mu_ii = 0, gamma_i = 0
    return levels, K_S


def _sliding_mode_s(g, H, F):
    lam = float(np.max(g.Lambda))
    A = H + g.K / lam

    def residual(s):
        return A @ s + g.K_S * s / (np.abs(s) + EPS) - F

    s, _, ok, msg = so.fsolve(residual, np.linalg.solve(A, F), xtol=1e-14, full_output=True)
    assert ok in (1, 3) and np.abs(residual(s)).max() < 1e-10 * max(1.0, np.abs(F).max()), msg
    return s


def _rel(a, b) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.mark.parametrize("size", [0.5, 1.5])
def test_sliding_mode_steady_sliding_variable_matches_46(size: float) -> None:
    levels, K_S = _steady("sliding_mode", size)
    for i, (g, delta, F, s, x, xd) in enumerate(levels):
        lam = float(np.max(g.Lambda))
        assert np.abs(xd).max() < 1e-4 * np.abs(x).max()  # steady (1e-4 of the 1 % asked)
        assert _rel(x, s / lam) < 1e-4  # x~_i = s_i / lambda_i
        predicted = _sliding_mode_s(g, g.D + delta, F)
        err = _rel(s, predicted)
        linear = np.linalg.solve(g.D + delta + g.K / lam, F)  # the same without K_S
        print(
            f"\nlevel {i + 1}, |F_ext| / K_S = {np.abs(F).max() / K_S[i]:.2f}: max |s| = "
            f"{np.abs(s).max():.3e} (eps {EPS}), relative error to (46) {err:.1e}, to the "
            f"prediction without K_S {_rel(s, linear):.2f}"
        )
        assert err < 1e-2  # the 1 %
        assert _rel(s, linear) > 5e-2  # the K_S term is what (46) is about: told apart
        if size < 1:
            # every |F_ext,i,j| < K_S: s_i inside the boundary layer, |s| < eps |F| / (K_S - |F|)
            bound = EPS * np.abs(F).max() / (K_S[i] - np.abs(F).max())
            assert np.abs(s).max() < 1.5 * bound
        else:
            assert np.abs(s).max() > EPS  # beyond K_S: out of the boundary layer


def test_sliding_law_balances_the_disturbance_linearly() -> None:
    """For comparison, the sliding law (28): ((D_i + delta_ii) + K_i / lambda_i) s_i = F_ext,i
    (40) -- larger s_i than the sliding mode's at the same disturbance. (The impedance law at
    these gains, damping ratio 0.5 and no lambda, is still swinging at 0.05 m/s after 4 s.)"""
    levels, _ = _steady("sliding", 0.5)
    smc, _ = _steady("sliding_mode", 0.5)
    for (g, delta, F, s, _x, _xd), (_, _, _, s_smc, _, _) in zip(levels, smc, strict=True):
        lam = float(np.max(g.Lambda))
        assert _rel(s, np.linalg.solve(g.D + delta + g.K / lam, F)) < 1e-2  # (40)
        assert np.linalg.norm(s_smc) < 0.2 * np.linalg.norm(s)  # K_S shrinks s by > 5x
