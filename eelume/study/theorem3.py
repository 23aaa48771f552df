"""Theorem 3 checked on a run: the lumped disturbance f_i of (46a), Assumption 5, the bound on s_i.

From the logged state and commands of a run (:class:`~eelume.sim.result.SimulationResult`:
``q``, ``v``, ``tau_cmd``, ``tau_applied`` and the controller's diagnostics ``s_i``,
``x_tilde_i``), at every logged row at or after ``start`` (the study: the end of the initial
transient, ``motion_start_s``):

* the plant's true acceleration a = zeta_dot from ITS model (eq. 1: the plant's M, C, D_L,
  d_N, g, current, with the applied force ``tau_applied`` and the external force ``tau_ext``
  of the run);
* the lumped disturbance of the controller's closed loop (46a), per level i [task force units:
  N for position rows, N m for angle and joint rows],

      f_i = (Jbar^-T (tau_cmd - Mhat a - Chat zeta - Dhat_L zeta - ghat))_i,

  hats the controller's model (the terms its law (19) uses), Jbar^-T the decoupling of
  (12)-(16), (25) of that model: what the true motion departs from the closed loop (34) the
  controller designs, so that (34a) with ``+ f_i`` on the left is (46a). It lumps the model
  error, the external force, the actuation shortfall ``tau_cmd - tau_applied`` (saturation,
  allocation, actuator lag) and the zero-order hold; ``f_plant`` is the same with
  ``tau_applied`` for ``tau_cmd`` (model error and external force only). The top-down coupling
  gamma_i of (23)-(24) is not in f_i: (46a) is written for y in A_(i-1), the higher levels
  converged (Remark 9);
* per level, L_i,j = max over the rows of |f_i,j| (Assumption 5 on the logged rows), against
  K_S,i,j: the premise holds when K_S,i,j > L_i,j on every axis j; the margin is
  min_j (K_S,i,j - L_i,j);
* the bound of docs/control.md ("Theorem 3 checked on a run"), from V_i of (41) and (47)-(48)
  with the smoothed sign s / (|s| + eps) of the simulation: V_i(t) <= V_i(t0) e^(-alpha (t - t0))
  + (C_i / alpha_i) (1 - e^(-alpha (t - t0))), C_i = sum_j eps K_S,i,j (1 - sqrt(1 - L_i,j /
  K_S,i,j))^2, alpha_i = 2 min(lambda_min(D_i + delta_ii) / lambda_max(Mbar_i), lambda_i);
  hence ||s_i|| <= sqrt(2 V / lambda_min(Mbar_i)) and |s_i,j| <= sqrt(2 V (Mbar_i^-1)_jj), and the
  ultimate bound with V = C_i / alpha_i. ``within``: every logged s_i of the window inside the
  ultimate bound (norm and every axis); ``within_envelope``: every row inside the time-resolved
  bound (V_i's decay from its value at the first row, with the row's Mbar_i) -- stricter early
  in the window, where a sampled loop's step-to-step chattering or the top-down coupling of
  levels not yet converged shows.

Cost: one compiled call per logged row (the plant's acceleration, the controller model's terms
and the stack's Jacobians in one generated function, compiled once per structure) and the
decoupling vectorised over the rows with NumPy (about half each): for the study's 10 s window
logged at 1 ms (10^4 rows) 0.68 s of a 2.3 s sweep row of a 20 s run (medians,
``benchmarks/sweep_rate.py --duration 20 --samples 2`` on this project's 2-core machine at load
average 8). The estimate is as
fine as the log: L is the largest value at the logged rows. Within a step the held command and
the moving state make f vary, which no log sees; a decimated log (``log_period_s``) misses the
peaks between its rows too (e.g. the step-to-step chattering of the sliding-mode law against
the limits), so L can only be underestimated.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from eelume.errors import ParameterError, ShapeError
from eelume.sim.result import SimulationResult

if TYPE_CHECKING:
    from controllers import TaskPriorityController
    from eelume.model.vehicle import VehicleModel
    from tasks import TaskStack

__all__ = [
    "LevelCheck",
    "LumpedDisturbance",
    "check_theorem3",
    "decoupling",
    "lumped_disturbance",
    "ultimate_bound",
]

#: Relative slack of the ``within`` test (the logged s_i, x~_i are float32: 6e-8).
WITHIN_TOLERANCE = 1e-6


def decoupling(
    M: np.ndarray, J: np.ndarray, dims: Sequence[int]
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per level i, over a batch of states: Mbar_i (16) and W_i, the level-i rows of Jbar^-T
    (12)-(16), so that F_i = W_i tau is the level-i decoupled force of tau (25).

    ``M`` (R, n, n): the model's inertia; ``J`` (R, n, n): the stacked task Jacobians J_1..J_r
    (their rows in priority order, ``dims`` the task sizes). Jbar_i = J_i N_i^T with
    N_i^T = I - (J^aug_(i-1))^(M+) J^aug_(i-1), (J^aug)^(M+) = M^-1 J^aug^T (J^aug M^-1
    J^aug^T)^-1 (11)-(12); Mbar_i = (Jbar_i M^-1 Jbar_i^T)^-1 (16); W_i = Mbar_i Jbar_i M^-1
    (the transposed column block M^-1 Jbar_i^T Mbar_i of Jbar^-1). The same quantities as
    :class:`controllers.ProjectorChain` (tests: to 1e-9), batched, without the chain's
    derivatives and checks."""
    M = np.asarray(M, dtype=float)
    J = np.asarray(J, dtype=float)
    n = M.shape[-1]
    if M.ndim != 3 or M.shape[1:] != (n, n) or J.shape != M.shape or sum(dims) != n:
        raise ShapeError(
            f"decoupling: M and J must be (rows, n, n) with n = sum(dims) = {sum(dims)}, got "
            f"M {M.shape}, J {J.shape}"
        )
    Minv = np.linalg.inv(M)
    Mbar, W = [], []
    start = 0
    for m in dims:
        Ji = J[:, start : start + m]
        if start:
            Ja = J[:, :start]
            A = Ja @ Minv @ Ja.transpose(0, 2, 1)
            Jbar = Ji - (Ji @ Minv @ Ja.transpose(0, 2, 1)) @ np.linalg.solve(A, Ja)
        else:
            Jbar = Ji
        G = Jbar @ Minv @ Jbar.transpose(0, 2, 1)
        Mb = np.linalg.inv(G)
        Mb = 0.5 * (Mb + Mb.transpose(0, 2, 1))
        Mbar.append(Mb)
        W.append(Mb @ Jbar @ Minv)
        start += m
    return Mbar, W


@dataclass(frozen=True)
class LumpedDisturbance:
    """The estimate of :func:`lumped_disturbance` at the rows ``rows`` of a result (module doc).

    ``t`` (R,) [s]; per level i (lists in priority order): ``f[i]`` (R, m_i) the lumped f_i,
    ``f_plant[i]`` (R, m_i) the same with the applied force, ``Mbar[i]`` (R, m_i, m_i) and
    ``delta[i]`` (R, m_i, m_i) the controller model's Mbar_i (16) and delta_ii (17)."""

    rows: np.ndarray
    t: np.ndarray
    f: list[np.ndarray]
    f_plant: list[np.ndarray]
    Mbar: list[np.ndarray]
    delta: list[np.ndarray]


ExternalForce = Callable[[float, np.ndarray, np.ndarray], np.ndarray]


def lumped_disturbance(
    result: SimulationResult,
    controller: TaskPriorityController,
    plant: VehicleModel,
    *,
    start: float = 0.0,
    tau_ext: ExternalForce | None = None,
) -> LumpedDisturbance:
    """f_i of (46a) at every logged row with t >= ``start`` (module doc).

    ``controller``: the run's :class:`~controllers.TaskPriorityController` (its ``model`` is the
    controller's model, its ``stack`` the tasks); ``plant``: the run's
    :class:`~eelume.model.vehicle.VehicleModel` (the true model); ``tau_ext``: the run's external
    generalized force (t, q, v) -> (nv,) [N, N m] (the scenario's ``[disturbance]``), None if
    there was none. ParameterError if no row is at or after ``start``."""
    rows = np.flatnonzero(result.t >= start - 1e-12)
    if not rows.size:
        raise ParameterError(
            f"lumped_disturbance: no logged row at or after start = {start} s (the run ends at "
            f"{float(result.t[-1])} s)"
        )
    model, stack = controller.model, controller.stack
    nv = plant.nv
    R = rows.size
    M = np.empty((R, nv, nv))
    D_L = np.empty((R, nv, nv))
    J = np.empty((R, nv, nv))
    rhs_cmd = np.empty((R, nv))
    rhs_app = np.empty((R, nv))
    evaluate = _row_evaluator(plant, model, stack)
    for k, row in enumerate(rows.tolist()):
        t, q, v = float(result.t[row]), result.q[row], result.v[row]
        ext = np.zeros(nv) if tau_ext is None else np.asarray(tau_ext(t, q, v), dtype=float)
        rhs_cmd[k], rhs_app[k], M[k], D_L[k], J[k] = evaluate(
            q, v, result.tau_cmd[row], result.tau_applied[row], ext
        )
    dims = [int(m) for m in stack.dims]
    Mbar, W = decoupling(M, J, dims)
    f = [np.einsum("rmn,rn->rm", Wi, rhs_cmd) for Wi in W]
    f_plant = [np.einsum("rmn,rn->rm", Wi, rhs_app) for Wi in W]
    delta = [Wi @ D_L @ Wi.transpose(0, 2, 1) for Wi in W]
    delta = [0.5 * (d + d.transpose(0, 2, 1)) for d in delta]
    return LumpedDisturbance(
        rows=rows, t=result.t[rows].astype(float), f=f, f_plant=f_plant, Mbar=Mbar, delta=delta
    )


#: (q, v, tau_cmd, tau_applied, tau_ext) -> (rhs_cmd, rhs_applied, Mhat, Dhat_L, J) of one row.
_Evaluator = Callable[
    [np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
]


def _row_evaluator(plant: VehicleModel, model: VehicleModel, stack: TaskStack) -> _Evaluator:
    """The per-row terms of :func:`lumped_disturbance`: tau_cmd - (Mhat a + Chat v + Dhat_L v +
    ghat), the same with tau_applied, Mhat, Dhat_L and the stacked J (views of buffers that the
    next call overwrites), with a = zeta_dot of the plant under tau_applied + tau_ext (eq. 1).

    Both models on the compiled backend: one compiled function of the row (the plant's forward
    dynamics, the controller model's terms and the stack's Jacobians; traced and compiled once
    per structure of the three, :func:`eelume.codegen.memo`, the numbers its parameter inputs),
    about 25 us a row. Otherwise the models' and the stack's own evaluation (the NumPy oracle)."""
    nv = plant.nv
    if plant.backend == "compiled" and model.backend == "compiled":
        from eelume.codegen import BufferedFunction, memo

        key = ("theorem3_rows", plant.structure(), model.structure(), stack.structure())
        fn = BufferedFunction(memo(key, lambda: _rows_function(plant, model, stack)))
        fn.args[5][:] = plant.parameter_vector()
        fn.args[6][:] = model.parameter_vector()
        args, res = fn.args, fn.res

        M, D_L = res[2].reshape(nv, nv).T, res[3].reshape(nv, nv).T  # column-major buffers
        J = res[4].reshape(nv, nv)  # the buffer of J^T is J row-major

        def compiled(
            q: np.ndarray, v: np.ndarray, tau_cmd: np.ndarray, tau_app: np.ndarray, ext: np.ndarray
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
            args[0][:] = q
            args[1][:] = v
            args[2][:] = tau_cmd
            args[3][:] = tau_app
            args[4][:] = ext
            fn()
            return res[0], res[1], M, D_L, J

        return compiled

    def oracle(
        q: np.ndarray, v: np.ndarray, tau_cmd: np.ndarray, tau_app: np.ndarray, ext: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        tau_app = np.asarray(tau_app, dtype=float)
        a = plant.forward_dynamics(q, v, tau_app, ext)  # the plant's true zeta_dot (1)
        hat = model.terms(q, v)  # what the controller's law (19) assumes
        predicted = hat.M @ a + hat.C @ v + hat.D_L @ v + hat.g
        J = np.concatenate(stack.evaluate(q, v).J, axis=0)
        return np.asarray(tau_cmd, dtype=float) - predicted, tau_app - predicted, hat.M, hat.D_L, J

    return oracle


def _rows_function(plant: VehicleModel, model: VehicleModel, stack: TaskStack) -> Any:
    """The compiled row function of :func:`_row_evaluator`: (q, v, tau_cmd, tau_applied,
    tau_ext, p_plant, p_model) -> (rhs_cmd, rhs_applied, Mhat, Dhat_L, J^T)."""
    import casadi as ca

    from eelume.codegen import compile_functions

    sp, sm = plant.symbolic(), model.symbolic()
    nv = plant.nv
    q, v = ca.MX.sym("q", plant.nq), ca.MX.sym("v", nv)
    tau_cmd, tau_app, tau_ext = (ca.MX.sym(n, nv) for n in ("tau_cmd", "tau_applied", "tau_ext"))
    p_plant = ca.MX.sym("p_plant", plant.parameter_vector().size)
    p_model = ca.MX.sym("p_model", model.parameter_vector().size)
    a = sp.call_zeta_dot(q, v, ca.MX.zeros(max(plant.n_u, 1)), tau_app + tau_ext, p_plant)
    M, C, D_L, _, g, *_ = sm.functions()["terms"](q, v, p_model)
    predicted = ca.mtimes(M, a) + ca.mtimes(C, v) + ca.mtimes(D_L, v) + g
    J_T = stack.symbolic(q, v)[1]
    f = ca.Function(
        "theorem3_rows",
        [q, v, tau_cmd, tau_app, tau_ext, p_plant, p_model],
        [tau_cmd - predicted, tau_app - predicted, M, D_L, J_T],
    )
    return compile_functions([f], "auto", what="theorem3").function


def ultimate_bound(K_S: np.ndarray, L: np.ndarray, eps: float) -> float:
    """C_i = sum_j eps K_S,j (1 - sqrt(1 - L_j / K_S,j))^2: the largest value of
    sum_j |s_j| (L_j - K_S,j |s_j| / (|s_j| + eps)) over s (the disturbance's share of (48)
    with the smoothed sign) [W: N m/s]; inf unless K_S,j > L_j on every axis."""
    K_S, L = np.asarray(K_S, dtype=float), np.asarray(L, dtype=float)
    if not np.all(K_S > L):
        return math.inf
    return float(np.sum(eps * K_S * (1.0 - np.sqrt(1.0 - L / K_S)) ** 2))


@dataclass(frozen=True)
class LevelCheck:
    """Theorem 3 on one level of a run (module doc). ``L``, ``K_S`` (m_i,) [N or N m];
    ``L_plant``: L of ``f_plant``; ``premise``: K_S,j > L_j for every j; ``ratio``:
    max_j L_j / K_S,j (inf where a K_S,j is 0 and L_j is not); ``margin``: min_j (K_S,j - L_j);
    ``alpha`` [1/s] and ``C`` [W] of the bound; ``bound``: the ultimate bound on ||s_i|| [m/s
    or rad/s], ``bound_axes`` (m_i,) on |s_i,j| (nan where the premise fails); ``observed``:
    max ||s_i|| over the rows; ``within``: every row inside the ultimate bound (norm and every
    axis); ``within_envelope``: every row inside the time-resolved bound (the decay of V_i from
    the first row); both False where the premise fails."""

    name: str
    L: np.ndarray
    L_plant: np.ndarray
    K_S: np.ndarray
    premise: bool
    ratio: float
    margin: float
    alpha: float
    C: float
    bound: float
    bound_axes: np.ndarray
    observed: float
    within: bool
    within_envelope: bool


def _ratio(L: np.ndarray, K_S: np.ndarray) -> float:
    """max_j L_j / K_S,j: inf where K_S,j = 0 < L_j, 0 where both are 0."""
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(L > 0, L / K_S, 0.0)
    return float(r.max())


def _sym_eigs(A: np.ndarray) -> np.ndarray:
    return np.linalg.eigvalsh(0.5 * (A + A.transpose(0, 2, 1)))


def check_theorem3(
    result: SimulationResult,
    controller: TaskPriorityController,
    plant: VehicleModel,
    *,
    start: float = 0.0,
    tau_ext: ExternalForce | None = None,
) -> list[LevelCheck]:
    """Assumption 5 and the bound on s_i of every level of a run after ``start`` (module doc;
    arguments as :func:`lumped_disturbance`). A law without a sliding-mode gain (impedance,
    sliding) has K_S = 0: its premise fails wherever f_i is not zero."""
    est = lumped_disturbance(result, controller, plant, start=start, tau_ext=tau_ext)
    law = controller.law
    eps = float(getattr(law, "eps", 0.0))
    dt = est.t - est.t[0]
    out = []
    for i, name in enumerate(controller.names):
        g = law.gains[i]
        m = int(controller.dims[i])
        s = np.asarray(result.diagnostics[f"s_{i + 1}"][est.rows], dtype=float).reshape(-1, m)
        x = np.asarray(result.diagnostics[f"x_tilde_{i + 1}"][est.rows], dtype=float)
        x = x.reshape(-1, m)
        K_S = (
            np.broadcast_to(np.asarray(g.K_S, dtype=float), (m,)).copy()
            if law.needs_sliding_gain
            else np.zeros(m)
        )
        L = np.abs(est.f[i]).max(axis=0)
        L_plant = np.abs(est.f_plant[i]).max(axis=0)
        premise = bool(np.all(K_S > L))
        norm = np.linalg.norm(s, axis=1)
        observed = float(norm.max())
        C = ultimate_bound(K_S, L, eps)
        alpha, bound, axes = math.nan, math.nan, np.full(m, math.nan)
        within = within_envelope = False
        if premise and g.Lambda is not None and math.isfinite(C):
            Mbar = est.Mbar[i]
            m_eigs = _sym_eigs(Mbar)
            d_min = float(_sym_eigs(np.asarray(g.D, dtype=float) + est.delta[i])[:, 0].min())
            lam = float(np.min(g.Lambda))
            alpha = 2.0 * min(d_min / float(m_eigs[:, -1].max()), lam)
            Minv_diag = np.diagonal(np.linalg.inv(Mbar), axis1=1, axis2=2)
            V_bar = C / alpha
            bound = math.sqrt(2.0 * V_bar / float(m_eigs[:, 0].min()))
            axes = np.sqrt(2.0 * V_bar * Minv_diag.max(axis=0))
            K = np.asarray(g.K, dtype=float)
            V0 = 0.5 * float(s[0] @ Mbar[0] @ s[0] + x[0] @ K @ x[0])  # (41) at t0
            decay = np.exp(-alpha * dt)
            V_env = V0 * decay + V_bar * (1.0 - decay)
            slack = 1.0 + WITHIN_TOLERANCE
            within = bool(np.all(norm <= slack * bound) and np.all(np.abs(s) <= slack * axes))
            within_envelope = bool(
                np.all(norm <= slack * np.sqrt(2.0 * V_env / m_eigs[:, 0]))
                and np.all(np.abs(s) <= slack * np.sqrt(2.0 * V_env[:, None] * Minv_diag))
            )
        out.append(
            LevelCheck(
                name=name,
                L=L,
                L_plant=L_plant,
                K_S=K_S,
                premise=premise,
                ratio=_ratio(L, K_S),
                margin=float(np.min(K_S - L)),
                alpha=alpha,
                C=C,
                bound=bound,
                bound_axes=axes,
                observed=observed,
                within=within,
                within_envelope=within_envelope,
            )
        )
    return out
