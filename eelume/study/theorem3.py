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

Cost: on the compiled backend one generated function evaluates the logged rows in batches
(the plant's acceleration, the controller model's terms, the stack's Jacobians and the
decoupling written out by :func:`decoupling_terms`: about 51,000 operations a row for the paper's
Eelume), no Python per row; the sweep compiles it with its fused loop's optimisation flags.
The estimate is as fine as the log: L is the largest value at the logged rows. Within a step
the held command and the moving state make f vary, which no log sees; a decimated log
(``log_period_s``) misses the peaks between its rows too (e.g. the step-to-step chattering of
the sliding-mode law against the limits), so L can only be underestimated.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypedDict

import numpy as np

from eelume.errors import ParameterError, ShapeError
from eelume.sim.result import SimulationResult

if TYPE_CHECKING:
    from typing_extensions import Unpack

    from controllers import TaskPriorityController
    from eelume.model.vehicle import VehicleModel
    from tasks import TaskStack

__all__ = [
    "LevelCheck",
    "LumpedDisturbance",
    "RunWindow",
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


class RunWindow(TypedDict, total=False):
    """What :func:`lumped_disturbance` and :func:`check_theorem3` read of a run besides its
    result, controller and plant (every key optional).

    ``start`` [s]: the first logged row used (default 0: every row); ``tau_ext``: the run's
    external generalized force (t, q, v) -> (nv,) [N, N m] (the scenario's ``[disturbance]``;
    default None: there was none); ``optimisation``: the compiler flags of the compiled row
    function (default None: the project's, :func:`eelume.codegen.default_flags`)."""

    start: float
    tau_ext: ExternalForce | None
    optimisation: Sequence[str] | None


def lumped_disturbance(
    result: SimulationResult,
    controller: TaskPriorityController,
    plant: VehicleModel,
    **window: Unpack[RunWindow],
) -> LumpedDisturbance:
    """f_i of (46a) at every logged row with t >= ``start`` (module doc; ``window``:
    :class:`RunWindow`).

    ``controller``: the run's :class:`~controllers.TaskPriorityController` (its ``model`` is the
    controller's model, its ``stack`` the tasks); ``plant``: the run's
    :class:`~eelume.model.vehicle.VehicleModel` (the true model). ParameterError if no row is
    at or after ``start``."""
    start = window.get("start", 0.0)
    tau_ext = window.get("tau_ext")
    rows = np.flatnonzero(result.t >= start - 1e-12)
    if not rows.size:
        raise ParameterError(
            f"lumped_disturbance: no logged row at or after start = {start} s (the run ends at "
            f"{float(result.t[-1])} s)"
        )
    dims = [int(m) for m in controller.stack.dims]
    ext = _external_forces(result, rows, plant.nv, tau_ext)
    terms = _level_terms(plant, controller.model, controller.stack, window.get("optimisation"))
    f, f_plant, Mbar, delta = terms(result, rows, ext, dims)
    return LumpedDisturbance(
        rows=rows, t=result.t[rows].astype(float), f=f, f_plant=f_plant, Mbar=Mbar, delta=delta
    )


def _external_forces(
    result: SimulationResult, rows: np.ndarray, nv: int, tau_ext: ExternalForce | None
) -> np.ndarray | None:
    """tau_ext at the rows (R, nv) [N, N m], None without an external force."""
    if tau_ext is None:
        return None
    out = np.empty((rows.size, nv))
    for k, row in enumerate(rows.tolist()):
        out[k] = np.asarray(tau_ext(float(result.t[row]), result.q[row], result.v[row]), float)
    return out


#: (result, rows, tau_ext at the rows or None, dims) -> per level (f_i, f_plant_i, Mbar_i,
#: delta_ii), each (R, m_i) or (R, m_i, m_i).
_LevelTerms = Callable[
    [SimulationResult, np.ndarray, "np.ndarray | None", Sequence[int]],
    tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray], list[np.ndarray]],
]

#: Rows per call of the compiled batch function (a CasADi serial map: one copy of the row's
#: code in a loop; the last batch is padded with copies of its last row).
BATCH_ROWS = 512


def _level_terms(
    plant: VehicleModel, model: VehicleModel, stack: TaskStack, optimisation: Sequence[str] | None
) -> _LevelTerms:
    """The per-level terms of :func:`lumped_disturbance` at the rows of a result.

    Both models on the compiled backend: ONE compiled function of a batch of rows (the plant's
    forward dynamics, the controller model's terms, the stack's Jacobians and the decoupling
    of :func:`decoupling_terms`; traced and compiled once per structure of the three,
    :func:`eelume.codegen.memo`, the numbers its parameter inputs), no Python per row.
    Otherwise the models' and the stack's own evaluation row by row and the batched NumPy
    :func:`decoupling` (the oracle)."""
    if plant.backend == "compiled" and model.backend == "compiled":
        return _compiled_level_terms(plant, model, stack, optimisation)

    def oracle(
        result: SimulationResult, rows: np.ndarray, ext: np.ndarray | None, dims: Sequence[int]
    ) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
        nv, R = plant.nv, rows.size
        M, D_L, J = (np.empty((R, nv, nv)) for _ in range(3))
        rhs_cmd, rhs_app = np.empty((R, nv)), np.empty((R, nv))
        for k, row in enumerate(rows.tolist()):
            q, v = result.q[row], result.v[row]
            tau_app = np.asarray(result.tau_applied[row], dtype=float)
            a = plant.forward_dynamics(q, v, tau_app, np.zeros(nv) if ext is None else ext[k])
            hat = model.terms(q, v)  # what the controller's law (19) assumes
            predicted = hat.M @ a + hat.C @ v + hat.D_L @ v + hat.g
            rhs_cmd[k] = np.asarray(result.tau_cmd[row], dtype=float) - predicted
            rhs_app[k], M[k], D_L[k] = tau_app - predicted, hat.M, hat.D_L
            J[k] = np.concatenate(stack.evaluate(q, v).J, axis=0)
        Mbar, W = decoupling(M, J, dims)
        f = [np.einsum("rmn,rn->rm", Wi, rhs_cmd) for Wi in W]
        f_plant = [np.einsum("rmn,rn->rm", Wi, rhs_app) for Wi in W]
        delta = [Wi @ D_L @ Wi.transpose(0, 2, 1) for Wi in W]
        return f, f_plant, Mbar, [0.5 * (d + d.transpose(0, 2, 1)) for d in delta]

    return oracle


def _compiled_level_terms(
    plant: VehicleModel, model: VehicleModel, stack: TaskStack, optimisation: Sequence[str] | None
) -> _LevelTerms:
    """:func:`_level_terms` on the compiled backend (its docstring)."""
    from eelume.codegen import BufferedFunction, check_optimisation
    from eelume.library_index import stored

    flags = check_optimisation(optimisation, "Theorem 3 optimisation")
    key = ("theorem3_rows", plant.structure(), model.structure(), stack.structure(), flags)
    fn = BufferedFunction(stored(key, lambda: _rows_function(plant, model, stack, flags)))
    fn.args[5][:], fn.args[6][:] = plant.parameter_vector(), model.parameter_vector()
    n_out = len(fn.res)

    def compiled(
        result: SimulationResult, rows: np.ndarray, ext: np.ndarray | None, dims: Sequence[int]
    ) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
        R = rows.size
        logged = (result.q, result.v, result.tau_cmd, result.tau_applied)
        # one buffer column (row-major (batch, size) = CasADi's column-major (size, batch)) per row
        ins = [a.reshape(BATCH_ROWS, -1) for a in fn.args[:5]]
        outs = [np.empty((R, r.size // BATCH_ROWS)) for r in fn.res]
        for b in range(0, R, BATCH_ROWS):
            idx = rows[b : b + BATCH_ROWS]
            k = idx.size
            for buf, x in zip(ins, logged, strict=False):
                buf[:k] = x[idx]
                buf[k:] = buf[k - 1]  # the last batch padded with its last row
            ins[4][:k] = 0.0 if ext is None else ext[b : b + k]
            ins[4][k:] = ins[4][k - 1]
            fn()
            for out, r in zip(outs, fn.res, strict=True):
                out[b : b + k] = r.reshape(BATCH_ROWS, -1)[:k]
        n = n_out // 4
        f, f_plant = outs[:n], outs[n : 2 * n]
        Mbar = [c.reshape(R, m, m) for c, m in zip(outs[2 * n : 3 * n], dims, strict=True)]
        delta = [c.reshape(R, m, m) for c, m in zip(outs[3 * n :], dims, strict=True)]
        return f, f_plant, Mbar, delta

    return compiled


def decoupling_terms(
    M: Any, J: Any, D_L: Any, rhs: Sequence[Any], dims: Sequence[int]
) -> tuple[list[Any], list[Any], list[Any]]:
    """The decoupling of :func:`decoupling` written out in CasADi SX for one state: per level
    i, Mbar_i (16), delta_ii = W_i D_L W_i^T (17) and W_i r for each r of ``rhs``.

    By the block LDL^T factorisation of the stacked task-space inverse inertia
    G = J M^-1 J^T = L_b D_b L_b^T (blocks by level): D_i is the Schur complement
    G_ii - G_ia G_aa^-1 G_ai of the higher levels a, i.e. Jbar_i M^-1 Jbar_i^T, so
    Mbar_i = D_i^-1; and with Z = L_b^-1 J M^-1 (block forward substitution),
    Z_i = J_i M^-1 - G_ia G_aa^-1 J_a M^-1 = Jbar_i M^-1, so W_i = D_i^-1 Z_i: the rows of
    Jbar^-T of (12)-(16) without forming any projector (tests: equal to :func:`decoupling`)."""
    import casadi as ca

    from eelume.symbolic_linalg import cholesky_solve, inv_spd

    E = cholesky_solve(M, J.T).T  # J M^-1 (n, n)
    G = ca.mtimes(E, J.T)
    G = 0.5 * (G + G.T)
    ends = np.cumsum([0, *dims])
    blocks = [slice(int(a), int(b)) for a, b in itertools.pairwise(ends)]
    L: dict[tuple[int, int], Any] = {}
    D: list[Any] = []
    Dinv: list[Any] = []
    Z: list[Any] = []
    for i, bi in enumerate(blocks):
        for j in range(i):
            S = G[bi, blocks[j]]
            for k in range(j):
                S = S - ca.mtimes(ca.mtimes(L[i, k], D[k]), L[j, k].T)
            L[i, j] = ca.mtimes(S, Dinv[j])
        Di = G[bi, bi]
        Zi = E[bi, :]
        for k in range(i):
            Di = Di - ca.mtimes(ca.mtimes(L[i, k], D[k]), L[i, k].T)
            Zi = Zi - ca.mtimes(L[i, k], Z[k])
        D.append(0.5 * (Di + Di.T))
        Dinv.append(inv_spd(D[i]))
        Z.append(Zi)
    W = [ca.mtimes(Dinv[i], Z[i]) for i in range(len(blocks))]
    delta = [ca.mtimes(ca.mtimes(Wi, D_L), Wi.T) for Wi in W]
    forces = [[ca.mtimes(Wi, r) for Wi in W] for r in rhs]
    return Dinv, [0.5 * (d + d.T) for d in delta], forces


def _rows_function(
    plant: VehicleModel, model: VehicleModel, stack: TaskStack, flags: tuple[str, ...] | None
) -> Any:
    """The compiled batch function of :func:`_compiled_level_terms`: (q, v, tau_cmd,
    tau_applied, tau_ext) of :data:`BATCH_ROWS` rows as columns, p_plant, p_model -> per level
    f_i, then f_plant_i, then Mbar_i and delta_ii (column-major), each a column per row."""
    import casadi as ca

    from eelume.codegen import compile_functions, default_flags

    sp, sm = plant.symbolic(), model.symbolic()
    nv, dims = plant.nv, [int(m) for m in stack.dims]
    q, v = ca.MX.sym("q", plant.nq), ca.MX.sym("v", nv)
    tau_cmd, tau_app, tau_ext = (ca.MX.sym(n, nv) for n in ("tau_cmd", "tau_applied", "tau_ext"))
    p_plant = ca.MX.sym("p_plant", plant.parameter_vector().size)
    p_model = ca.MX.sym("p_model", model.parameter_vector().size)
    a = sp.call_zeta_dot(q, v, ca.MX.zeros(max(plant.n_u, 1)), tau_app + tau_ext, p_plant)
    M, C, D_L, _, g, *_ = sm.functions()["terms"](q, v, p_model)
    predicted = ca.mtimes(M, a) + ca.mtimes(C, v) + ca.mtimes(D_L, v) + g
    J_T = stack.symbolic(q, v)[1]
    # the decoupling as one SX function of (M, J, D_L, rhs_cmd, rhs_applied)
    Ms, Js, Ds = ca.SX.sym("M", nv, nv), ca.SX.sym("J", nv, nv), ca.SX.sym("D_L", nv, nv)
    rc, ra = ca.SX.sym("rhs_cmd", nv), ca.SX.sym("rhs_applied", nv)
    Mbar, delta, (f, f_app) = decoupling_terms(Ms, Js, Ds, [rc, ra], dims)
    vec = [ca.reshape(X, -1, 1) for X in (*f, *f_app, *Mbar, *delta)]
    decouple = ca.Function("theorem3_decoupling", [Ms, Js, Ds, rc, ra], vec)
    outs = decouple(M, J_T.T, D_L, tau_cmd - predicted, tau_app - predicted)
    row = ca.Function(
        "theorem3_row", [q, v, tau_cmd, tau_app, tau_ext, p_plant, p_model], list(outs)
    )
    batch_fn = row.map("theorem3_rows", "serial", BATCH_ROWS, [5, 6], [])
    cflags = None if flags is None else default_flags(None, flags)
    return compile_functions([batch_fn], "auto", cflags, what="theorem3").function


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
    **window: Unpack[RunWindow],
) -> list[LevelCheck]:
    """Assumption 5 and the bound on s_i of every level of a run after ``start`` (module doc;
    arguments as :func:`lumped_disturbance`). A law without a sliding-mode gain (impedance,
    sliding) has K_S = 0: its premise fails wherever f_i is not zero."""
    est = lumped_disturbance(result, controller, plant, **window)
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
