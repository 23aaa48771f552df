"""One-step checks of the closed loop: the controller's tau applied to the exact rigid-body
dynamics a = M^-1 (tau - C v - D_L v - g) (controller model = plant, no external force).

At that instant the level dynamics (18)/(22) Mbar_i vdot_i + (mu_ii + delta_ii) v_i = F_i must hold
with vdot = Jbardot v + Jbar a, their task-space form (23) with gamma_i of (23)-(24), and the
closed loops of the three laws, (27)/(38) for "impedance", (32)/(40) for "sliding", (34) for
"sliding_mode", with the top-down term -gamma_i(x~dot^aug, x~ddot^aug) ("desired" feedforward)
or -gamma_i(xdot^aug, xddot^aug) ("off").

Tolerance: 1e-8 relative to the size of the terms of each equation. All of it is algebra on the
same matrices; the observed residuals are 1e-16 .. 1e-11 (the worst on bluevolta, cond(M) ~ 2e5,
where the solve for `a` alone loses ~eps cond(M) ~ 5e-11).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_controller_support import CASES

from controllers import LevelGains, QuinticReference, TaskPriorityController, smooth_sign

RTOL = 1e-8
LAWS = ["impedance", "sliding", "sliding_mode"]


def _residual(lhs: np.ndarray, rhs: np.ndarray, *terms: np.ndarray) -> float:
    scale = max(np.linalg.norm(lhs), np.linalg.norm(rhs), *(np.linalg.norm(t) for t in terms))
    return float(np.linalg.norm(lhs - rhs) / scale)


def _gains(dims):
    rng = np.random.default_rng(11)
    out = []
    for m in dims:
        A = rng.normal(size=(m, m))
        out.append(
            LevelGains(
                K=A @ A.T + m * np.eye(m),  # a full SPD stiffness, not only diagonal
                D=np.diag(rng.uniform(1.0, 10.0, m)),
                Lambda=rng.uniform(0.2, 2.0),
                K_S=rng.uniform(1.0, 20.0, m),
            )
        )
    return out


def _controller(case, law, feedforward):
    rest = case.stack.evaluate(case.q0, np.zeros(case.pin_model.nv))
    # every task moves (x, xdot, xddot all non-zero at t = 0.7): exercises gamma_d fully
    refs = [QuinticReference(x - 0.05, x + 0.1, 0.0, 2.0) for x in rest.x]
    return TaskPriorityController(
        case.model,
        case.stack,
        _gains(case.stack.dims),
        refs,
        law=law,
        feedforward=feedforward,
        backend="numpy",
    )


@pytest.mark.parametrize("feedforward", ["desired", "off"])
@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("robot", list(CASES))
def test_one_step_closed_loop(robot, law, feedforward):
    case = CASES[robot]()
    ctl = _controller(case, law, feedforward)
    t = 0.7
    q, v, _ = case.random_state(3)
    tau = ctl.command(t, q, v)
    terms = case.model.terms(q, v)
    a = np.linalg.solve(terms.M, tau - terms.C @ v - terms.D_L @ v - terms.g)

    ch, diag = ctl.chain, ctl.diagnostics()
    state = case.stack.evaluate(q, v)
    vdot = ch.Jbardot @ v + ch.Jbar @ a  # (14)
    xdot = [J @ v for J in state.J]
    xddot = [Jd @ v + J @ a for J, Jd in zip(state.J, state.Jdot, strict=True)]
    refs = [r.evaluate(t) for r in ctl.references]
    for k in range(ch.r):
        Mb, h, F = ch.Mbar_blocks[k], ch.mu_block(k, k) + ch.delta_block(k, k), diag[f"F_{k + 1}"]
        # (18)/(22): Mbar_i vdot_i + (mu_ii + delta_ii) v_i = F_i
        lhs = Mb @ vdot[ch.slices[k]] + h @ ch.v_levels[k]
        assert _residual(lhs, F, Mb @ vdot[ch.slices[k]]) <= RTOL, (k, "22")

        # (23): Mbar_i xddot_i + (mu_ii + delta_ii) xdot_i + gamma_i(xdot^aug, xddot^aug) = F_i
        gam = ch.gamma(
            k, np.concatenate([np.zeros(0), *xdot[:k]]), np.concatenate([np.zeros(0), *xddot[:k]])
        )
        lhs = Mb @ xddot[k] + h @ xdot[k] + gam
        assert _residual(lhs, F, Mb @ xddot[k], gam) <= RTOL, (k, "23")

        # closed loops: top-down term from the higher levels' errors ("desired") or motion ("off")
        e_dot = [xdot[j] - refs[j].xdot for j in range(k)]
        e_ddot = [xddot[j] - refs[j].xddot for j in range(k)]
        if feedforward == "desired":
            top_down = -ch.gamma(
                k, np.concatenate([np.zeros(0), *e_dot]), np.concatenate([np.zeros(0), *e_ddot])
            )
        else:
            top_down = -gam
        g = ctl.law.gains[k]
        x_t, x_t_dot = diag[f"x_tilde_{k + 1}"], diag[f"x_tilde_dot_{k + 1}"]
        x_t_ddot = xddot[k] - refs[k].xddot
        if law == "impedance":  # (27)/(38)
            lhs = Mb @ x_t_ddot + (h + g.D) @ x_t_dot + g.K @ x_t
        else:  # (32)/(40), (34)
            s, s_dot = x_t_dot + g.Lambda * x_t, x_t_ddot + g.Lambda * x_t_dot
            assert np.allclose(diag[f"s_{k + 1}"], s, rtol=1e-14, atol=0)
            lhs = Mb @ s_dot + (h + g.D) @ s + g.K @ x_t
            if law == "sliding_mode":
                lhs = lhs + g.K_S * smooth_sign(s, 0.01)
        assert _residual(lhs, top_down, Mb @ x_t_ddot, g.K @ x_t) <= RTOL, (k, law)


def test_tau_matrix_form_and_diagnostics():
    """(19)-(20) in matrix form, tau = g + Jbar^T (F + offdiag(mu + delta) v); V_i of (41);
    compute is deterministic and does not modify its inputs."""
    case = CASES["eelume"]()
    ctl = _controller(case, "sliding_mode", "desired")
    q, v, _ = case.random_state(4)
    q0, v0 = q.copy(), v.copy()
    tau = ctl.command(1.3, q, v)
    assert np.array_equal(q, q0) and np.array_equal(v, v0)
    assert np.array_equal(ctl.command(1.3, q, v), tau)  # bitwise deterministic

    ch, diag = ctl.chain, ctl.diagnostics()
    H = ch.mu + ch.delta
    off = H - np.block(
        [[H[si, sj] if i == j else np.zeros_like(H[si, sj]) for j, sj in enumerate(ch.slices)]
         for i, si in enumerate(ch.slices)]
    )  # fmt: skip
    F = np.concatenate([diag[f"F_{k + 1}"] for k in range(ch.r)])
    expected = case.model.terms(q, v).g + ch.Jbar.T @ (F + off @ ch.v)
    assert np.allclose(tau, expected, rtol=1e-12, atol=1e-12 * np.abs(tau).max())
    assert np.array_equal(diag["tau"], tau)

    for k in range(ch.r):
        s, x_t = diag[f"s_{k + 1}"], diag[f"x_tilde_{k + 1}"]
        V = 0.5 * s @ ch.Mbar_blocks[k] @ s + 0.5 * x_t @ ctl.law.gains[k].K @ x_t
        assert diag[f"V_{k + 1}"] == pytest.approx(V, rel=1e-14)
        assert diag["V"][k] == diag[f"V_{k + 1}"]
        assert diag[f"sigma_min_{k + 1}"] == ch.sigma_min[k]
    assert diag["cond_Jbar"] == ch.cond
    # diagnostics are copies
    diag["tau"][:] = 0.0
    assert np.array_equal(ctl.diagnostics()["tau"], tau)


def test_impedance_sliding_variable_without_lambda():
    """For "impedance" without Lambda, s_i = x~dot_i and V_i is the energy of (38)."""
    case = CASES["panda"]()
    dims = case.stack.dims
    gains = [{"K": 10.0, "D": 5.0} for _ in dims]
    rest = case.stack.evaluate(case.q0, np.zeros(7))
    ctl = TaskPriorityController(
        case.model,
        case.stack,
        gains,
        [x + 0.1 for x in rest.x],
        law="impedance",
        backend="numpy",
    )
    q, v, _ = case.random_state(0)
    ctl.command(0.0, q, v)
    d = ctl.diagnostics()
    for k in range(3):
        assert np.array_equal(d[f"s_{k + 1}"], d[f"x_tilde_dot_{k + 1}"])
