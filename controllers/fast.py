"""Fast paths of the task-priority controller (19)-(20); the NumPy reference stays the oracle.

:class:`FastTaskPriorityController` computes the same tau as
:class:`controllers.controller.TaskPriorityController` (tests: 1e-8 on random states, every law)
with one of two backends:

* ``"casadi"`` (default): the WHOLE step -- the controller model's M, C, D_L, g
  (:mod:`eelume.model._compiled`), the task stack's x, J, Jdot (:class:`tasks.TaskStack`'s
  symbolic function), the projector chain, the law, tau -- is ONE CasADi SX function of
  (q, zeta, x_d, xdot_d, xddot_d) compiled to C. Python only samples the references and copies
  buffers.
* ``"numpy"``: model terms and tasks in one compiled call, then the projector chain below in
  NumPy (for large n, where the generated code of the whole step would be too big to compile).

Both run the projector chain of :mod:`controllers.projectors` reorganised so that no n x n
projector is ever formed (same equations, only associativity changes):

* M^-1 once (Cholesky inverse); per level, with A = J^aug_{i-1}:
  J^{M+} = M^-1 A^T L, L = (A M^-1 A^T)^-1 and its derivative as in CONTROL.md;
* B_i = J_i J^{M+}, Bdot_i = Jdot_i J^{M+} + J_i d/dt J^{M+};
* Jbar_i = J_i N_i^T = J_i - B_i A, Jbardot_i = Jdot_i - Bdot_i A - B_i Adot;
* Mbar_i = (Jbar_i M^-1 Jbar_i^T)^-1, Jbar^-1 column block M^-1 Jbar_i^T Mbar_i;
* only what (19)-(20) uses of mu and delta: with y = Jbar^-1 v (= zeta),
  (mu v)_i = Jbar^-1_i^T C y - Mbar_i (Jbardot y)_i, (delta v)_i = Jbar^-1_i^T D_L y,
  mu_ii = Jbar^-1_i^T C Jbar^-1_i - Mbar_i Jbardot_i Jbar^-1_i (using Jbar^-T M Jbar^-1 = Mbar),
  so sum_{j != i} (mu_ij + delta_ij) v_j = (mu v + delta v)_i - (mu_ii + delta_ii) v_i;
* gamma_i(a, b) = -Mbar_i (Bdot_i a + B_i b) - (mu_ii + delta_ii) B_i a.

This costs O(n^2 r) per level plus one O(n^3) inverse, against ~30 dense n x n products of the
literal chain. Assumption 4 is checked as in the reference (sigma_min per level, cond(Jbar))
from the returned Jbar, unless ``checks=False``; a non-finite result (a factorisation that
failed inside the compiled code) hands the step to the reference controller, which raises the
reference's SingularityError.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import casadi as ca
import numpy as np

from controllers.controller import TaskPriorityController
from controllers.projectors import SingularityWarning
from eelume.errors import ControllerError, ShapeError, StateError
from eelume.symbolic_linalg import inv_spd, min_pivot

__all__ = ["FastTaskPriorityController", "chain_step"]


# --------------------------------------------------------------------------- array back ends
class _NumpyOps:
    @staticmethod
    def inv_spd(A):
        """(L L^T)^-1 = L^-T L^-1; LinAlgError if A is not positive definite."""
        Li = np.linalg.inv(np.linalg.cholesky(0.5 * (A + A.T)))
        return Li.T @ Li

    vcat = staticmethod(lambda xs: np.concatenate(xs))
    vstack = staticmethod(lambda xs: np.vstack(xs))
    hstack = staticmethod(lambda xs: np.hstack(xs))
    abs = staticmethod(np.abs)
    const = staticmethod(lambda a: np.asarray(a, dtype=float))
    scalar = staticmethod(float)


class _SXOps:
    inv_spd = staticmethod(inv_spd)
    vcat = staticmethod(lambda xs: ca.vertcat(*xs))
    vstack = staticmethod(lambda xs: ca.vertcat(*xs))
    hstack = staticmethod(lambda xs: ca.horzcat(*xs))
    abs = staticmethod(ca.fabs)
    const = staticmethod(lambda a: ca.DM(np.asarray(a, dtype=float)))
    scalar = staticmethod(lambda x: x)


# --------------------------------------------------------------------------- the chain + law
def chain_step(
    ops,
    M,
    C,
    D,
    g,
    J: list,
    Jd: list,
    zeta,
    x_tilde: list,
    xd_dot: list,
    xd_ddot: list,
    gains: list,
    law: str,
    feedforward: str,
    eps: float,
) -> dict[str, Any]:
    """tau of (19)-(20) with the reorganised chain (module doc), for NumPy arrays or SX.

    Vectors are 1-D arrays (NumPy) or columns (SX). Returns a dict with ``tau`` and per level
    lists ``F``, ``s``, ``V``, ``gamma_d``, ``x_tilde_dot``, ``Jbar``.
    """
    r = len(J)
    dims = [Jk.shape[0] for Jk in J]
    Minv = ops.inv_spd(M)
    Mdot = C + C.T
    Jbar, Jbard, Ji, Mbar, Bs, Bds, Jps, Jpds = [], [], [], [], [], [], [], []
    A = Ad = None
    for k in range(r):
        Jk, Jdk = J[k], Jd[k]
        if k == 0:
            Jbar_k, Jbard_k = Jk, Jdk
            Bk = Bdk = Jp = Jp_dot = None
        else:
            W_AT = Minv @ A.T
            L = ops.inv_spd(A @ W_AT)
            Jp = W_AT @ L
            Wdot_AT = -(Minv @ (Mdot @ W_AT))
            W_ATdot = Minv @ Ad.T
            S_dot = Ad @ W_AT + A @ Wdot_AT + A @ W_ATdot
            L_dot = -(L @ S_dot @ L)
            Jp_dot = (Wdot_AT + W_ATdot) @ L + W_AT @ L_dot
            Bk = Jk @ Jp
            Bdk = Jdk @ Jp + Jk @ Jp_dot
            Jbar_k = Jk - Bk @ A
            Jbard_k = Jdk - Bdk @ A - Bk @ Ad
        Minv_JbarT = Minv @ Jbar_k.T
        Mbar_k = ops.inv_spd(Jbar_k @ Minv_JbarT)
        Jbar.append(Jbar_k)
        Jbard.append(Jbard_k)
        Ji.append(Minv_JbarT @ Mbar_k)
        Mbar.append(Mbar_k)
        Bs.append(Bk)
        Bds.append(Bdk)
        Jps.append(Jp)
        Jpds.append(Jp_dot)
        A = Jk if k == 0 else ops.vstack([A, Jk])
        Ad = Jdk if k == 0 else ops.vstack([Ad, Jdk])
    Jbar_all = ops.vstack(Jbar)
    Ji_all = ops.hstack(Ji)
    vlev = Jbar_all @ zeta
    y = Ji_all @ vlev
    Cy, Dy = C @ y, D @ y
    Jbd_y = ops.vstack(Jbard) @ y
    off = np.cumsum([0, *dims])
    tau = g
    out: dict[str, list] = {"F": [], "s": [], "V": [], "gamma_d": [], "x_tilde_dot": []}
    for k in range(r):
        sl = slice(int(off[k]), int(off[k + 1]))
        Jik, Mb = Ji[k], Mbar[k]
        v_k = vlev[sl]
        h_kk = Jik.T @ (C @ Jik) - Mb @ (Jbard[k] @ Jik) + Jik.T @ (D @ Jik)
        coupling = Jik.T @ (Cy + Dy) - Mb @ Jbd_y[sl] - h_kk @ v_k
        xt = x_tilde[k]
        xtd = J[k] @ zeta - xd_dot[k]
        if feedforward == "desired" and k > 0:
            a = ops.vcat(xd_dot[:k])
            b = ops.vcat(xd_ddot[:k])
            Ba = Bs[k] @ a
            gamma = -(Mb @ (Bds[k] @ a + Bs[k] @ b)) - h_kk @ Ba
        else:
            gamma = 0 * xt
        gk = gains[k]
        K, Dg = ops.const(gk.K), ops.const(gk.D)
        lam = gk.Lambda
        if law == "impedance":
            F = Mb @ xd_ddot[k] + h_kk @ xd_dot[k] - Dg @ xtd - K @ xt + gamma
        else:
            xr_dot = xd_dot[k] - lam * xt
            xr_ddot = xd_ddot[k] - lam * xtd
            s_sl = xtd + lam * xt
            F = Mb @ xr_ddot + h_kk @ xr_dot - Dg @ s_sl - K @ xt + gamma
            if law == "sliding_mode":
                F = F - ops.const(gk.K_S) * (s_sl / (ops.abs(s_sl) + eps))
        s = xtd if lam is None else xtd + lam * xt
        V = 0.5 * (s.T @ (Mb @ s)) + 0.5 * (xt.T @ (K @ xt))
        tau = tau + Jbar[k].T @ (F + coupling)
        out["F"].append(F)
        out["s"].append(s)
        out["V"].append(V)
        out["gamma_d"].append(gamma)
        out["x_tilde_dot"].append(xtd)
    out["tau"] = tau
    out["Jbar"] = Jbar
    return out


# --------------------------------------------------------------------------- task errors in SX
def _sx_wrap(a: ca.SX) -> ca.SX:
    """pi - mod(pi - a, 2 pi) (tasks.rotations.wrap_angle) with a floor-based modulo."""
    two_pi = 2 * np.pi
    b = np.pi - a
    return np.pi - (b - two_pi * ca.floor(b / two_pi))


def _sx_task_error(task, x: ca.SX, xd: ca.SX) -> ca.SX:
    from tasks.base import Task
    from tasks.frame_tasks import BaseOrientationTask, FrameOrientationRPYTask
    from tasks.joint_tasks import JointTask

    e = x - xd
    kind = type(task)
    if kind.error is Task.error:
        return e
    if kind is FrameOrientationRPYTask:
        return _sx_wrap(e)
    if kind is BaseOrientationTask:
        return _sx_wrap(e) if task.representation == "rpy" else e
    if kind is JointTask:
        flags = np.asarray(task._continuous, dtype=bool)
        return ca.vertcat(*[_sx_wrap(e[i]) if flags[i] else e[i] for i in range(task.dim)])
    raise ControllerError(
        f"fast controller: task {task.name!r} ({kind.__name__}) overrides error(); "
        "the casadi backend knows the errors of the library's tasks only (use backend='numpy')"
    )


# --------------------------------------------------------------------------- references in SX
def _sx_reference(ref, t: ca.SX) -> list[ca.SX] | None:
    """(x_d, xdot_d, xddot_d) of a constant or piecewise-quintic reference as SX of t, exactly
    as their ``evaluate`` (None for any other reference: it is sampled in Python)."""
    from controllers.references import ConstantReference, PiecewiseQuinticReference

    kind = type(ref)
    if kind is ConstantReference:
        z = ca.DM.zeros(ref.dim)
        return [ca.SX(ca.DM(ref.x)), ca.SX(z), ca.SX(z)]
    if not (
        isinstance(ref, PiecewiseQuinticReference)
        and kind._evaluate is PiecewiseQuinticReference._evaluate
    ):
        return None
    times, points = ref.times, ref.points
    zero = ca.SX.zeros(ref.dim)
    x, xd, xdd = ca.SX(ca.DM(points[-1])), zero, zero
    for k in reversed(range(len(ref._coeffs))):
        c = np.asarray(ref._coeffs[k])
        tau = t - float(times[k])
        pw = [tau**i for i in range(6)]
        xk = sum(pw[i] * ca.DM(c[i]) for i in range(6))
        xdk = sum(i * pw[i - 1] * ca.DM(c[i]) for i in range(1, 6))
        xddk = sum(i * (i - 1) * pw[i - 2] * ca.DM(c[i]) for i in range(2, 6))
        inside = t < float(times[k + 1])
        x = ca.if_else(inside, xk, x)
        xd = ca.if_else(inside, xdk, xd)
        xdd = ca.if_else(inside, xddk, xdd)
    before = t <= float(times[0])
    return [
        ca.if_else(before, ca.DM(points[0]), x),
        ca.if_else(before, zero, xd),
        ca.if_else(before, zero, xdd),
    ]


# --------------------------------------------------------------------------- the controller
class FastTaskPriorityController:
    """Drop-in for :class:`~controllers.controller.TaskPriorityController` (same arguments and
    ``compute(t, q, v) -> tau``, ``diagnostics()``) with a compiled step.

    Extra arguments:
        backend: ``"casadi"`` (whole step compiled) or ``"numpy"`` (compiled model + tasks,
            NumPy chain); see the module doc.
        compile_backend: ``"auto"`` / ``"codegen"`` / ``"function"`` for the CasADi functions.
        checks: Assumption 4. ``"fast"`` (casadi default): a conservative test inside the
            compiled code (LDL^T pivots of Jbar_i Jbar_i^T - sigma_lim^2 I and of
            Jbar Jbar^T - (|Jbar|_F / cond_lim)^2 I must be positive); a flagged step is redone by
            the reference, which decides exactly and raises / warns with its own message.
            ``"exact"``: sigma_min of every Jbar_i and cond(Jbar) by SVD as the reference
            (~40-60 us per step), also logged as the ``sigma_min*`` / ``cond_Jbar``
            diagnostics. ``"off"``: no check.
        diagnostics: ``False`` keeps only ``t`` and ``tau`` in :meth:`diagnostics`.

    The model must be a :class:`~eelume.model.vehicle.VehicleModel` (its symbolic twin is built from
    it) and the stack a :class:`tasks.TaskStack`. ``reference`` is the NumPy controller with the
    same configuration (the oracle, also used when a step's result is not finite).
    """

    def __init__(
        self,
        model,
        stack,
        gains,
        references,
        *,
        law: str = "sliding",
        feedforward: str = "desired",
        eps: float = 0.01,
        singularity=None,
        backend: str = "casadi",
        compile_backend: str = "auto",
        checks: str = "fast",
        diagnostics: bool = True,
    ) -> None:
        if backend not in ("casadi", "numpy"):
            raise ControllerError(f"backend must be 'casadi' or 'numpy', got {backend!r}")
        for attr, owner in (("model", "model"), ("link_names", "model"), ("symbolic", "stack")):
            if not hasattr(model if owner == "model" else stack, attr):
                raise ControllerError(
                    "the fast controller builds its CasADi twin from an eelume VehicleModel and a "
                    f"tasks.TaskStack; the {owner} given has no attribute {attr!r} (use "
                    "TaskPriorityController for other models and stacks)"
                )
        self.reference = TaskPriorityController(
            model,
            stack,
            gains,
            references,
            law=law,
            feedforward=feedforward,
            eps=eps,
            singularity=singularity,
        )
        ref = self.reference
        self.model, self.stack = model, stack
        self.nq, self.nv, self.dims, self.names, self.r = ref.nq, ref.nv, ref.dims, ref.names, ref.r
        self.law_name, self.feedforward, self.policy = law, feedforward, ref.policy
        self.references = ref.references
        self.backend = backend
        if checks not in ("fast", "exact", "off"):
            raise ControllerError(f"checks must be 'fast', 'exact' or 'off', got {checks!r}")
        self.checks = "off" if self.policy.action == "ignore" else checks
        self.keep_diagnostics = bool(diagnostics)
        self._eps = float(getattr(ref.law, "eps", eps))
        self._gains = list(ref.law.gains)
        self._offsets = np.cumsum([0, *self.dims])
        ends = self._offsets
        self._slices = [slice(int(ends[k]), int(ends[k + 1])) for k in range(self.r)]
        self._build(compile_backend)
        self._diag: dict[str, np.ndarray] = {}
        self.fallbacks = 0

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_controller(cls, controller: TaskPriorityController, **options):
        """The fast twin of a reference controller (same model, stack, gains, references)."""
        law = controller.law
        return cls(
            controller.model,
            controller.stack,
            list(law.gains),
            list(controller.references),
            law=controller.law_name,
            feedforward=controller.feedforward,
            eps=getattr(law, "eps", 0.01),
            singularity=controller.policy,
            **options,
        )

    def _sx_checks(self, Jbar: list) -> ca.SX:
        """Pivots that are all > 0 when Assumption 4 holds with margin (see ``checks``)."""
        lim = self.policy.min_singular_value
        piv = []
        for Jk in Jbar:
            G = ca.mtimes(Jk, Jk.T)
            piv.append(min_pivot(G - lim**2 * ca.SX.eye(G.shape[0])))
        Jb = ca.vertcat(*Jbar)
        G = ca.mtimes(Jb, Jb.T)
        frob2 = ca.sum1(ca.diag(G))
        piv.append(min_pivot(G - frob2 / self.policy.max_condition**2 * ca.SX.eye(self.nv)))
        return ca.vertcat(*piv)

    def _build(self, compile_backend: str) -> None:
        from eelume.codegen import BufferedFunction, compile_functions
        from eelume.model._compiled import SymbolicDynamics

        sd = SymbolicDynamics(self.model)
        t = sd.terms
        q, v = t.q, t.v
        x, JT, JdT, _ = self.stack.symbolic.call([q, v])
        J_all, Jd_all = JT.T, JdT.T
        n = self.nv
        d = ca.densify
        if self.backend == "numpy":
            f = ca.Function(
                "tpic_terms",
                [q, v],
                ca.cse([d(t.M), d(t.C), d(t.D_L), d(t.g), d(x), d(JT), d(JdT)]),
            )
        else:
            # references: compiled where their type is known, else sampled in Python (inputs)
            tt = ca.SX.sym("t")
            ext = [ca.SX.sym(name, n) for name in ("x_d", "xdot_d", "xddot_d")]
            parts: list[list[ca.SX]] = [[], [], []]
            self._py_refs = []
            for ref, s_ in zip(self.references, self._slices, strict=True):
                sym = _sx_reference(ref, tt)
                if sym is None:
                    self._py_refs.append((s_, ref))
                    sym = [e[s_] for e in ext]
                for part, expr in zip(parts, sym, strict=True):
                    part.append(expr)
            xd, xdd, xddd = (ca.vertcat(*p) for p in parts)
            sl = self._slices
            J = [J_all[s_, :] for s_ in sl]
            Jd = [Jd_all[s_, :] for s_ in sl]
            x_tilde = [
                _sx_task_error(task, x[s_], xd[s_])
                for task, s_ in zip(self.stack.tasks, sl, strict=True)
            ]
            out = chain_step(
                _SXOps,
                t.M,
                t.C,
                t.D_L,
                t.g,
                J,
                Jd,
                v,
                x_tilde,
                [xdd[s_] for s_ in sl],
                [xddd[s_] for s_ in sl],
                self._gains,
                self.law_name,
                self.feedforward,
                self._eps,
            )
            diag = ca.vertcat(
                xd,
                *x_tilde,
                *out["x_tilde_dot"],
                *out["s"],
                *out["F"],
                *out["gamma_d"],
                *out["V"],
                out["tau"],
            )
            outputs = [
                out["tau"],
                diag,
                ca.vertcat(*out["Jbar"]).T,  # column-major buffer = row-major Jbar
                self._sx_checks(out["Jbar"]),
            ]
            f = ca.Function(
                f"tpic_{self.law_name}",
                [q, v, tt, *ext],
                ca.cse([d(o) for o in outputs]),  # merge the two kinematics passes
                ["q", "v", "t", "x_d", "xdot_d", "xddot_d"],
                ["tau", "diagnostics", "Jbar_T", "pivots"],
            )
        self.symbolic = f
        built = compile_functions([f], compile_backend, what="controller")
        (cf,), self.compile_backend = built.functions, built.build
        self._fn = BufferedFunction(cf)

    # ------------------------------------------------------------------ evaluation
    def _check_state(self, t, q, v):
        t = float(t)
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        if q.shape != (self.nq,) or v.shape != (self.nv,):
            raise ShapeError(
                f"q must have shape ({self.nq},) and v ({self.nv},), got {q.shape}, {v.shape}"
            )
        if not (math.isfinite(t) and np.isfinite(q).all() and np.isfinite(v).all()):
            raise StateError("t, q and v must be finite")
        return t, q, v

    def _samples(self, t: float):
        samples = [ref.evaluate(t) for ref in self.references]
        return (
            np.concatenate([s.x for s in samples]),
            np.concatenate([s.xdot for s in samples]),
            np.concatenate([s.xddot for s in samples]),
        )

    def command(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """tau (nv,) of (19) at time t [s] and state (q, v); see the class doc."""
        t, q, v = self._check_state(t, q, v)
        if self.backend == "numpy":
            return self._compute_numpy(t, q, v, *self._samples(t))
        f = self._fn
        a = f.args
        a[0][:] = q
        a[1][:] = v
        a[2][0] = t
        for sl, ref in self._py_refs:
            sample = ref.evaluate(t)
            a[3][sl], a[4][sl], a[5][sl] = sample.x, sample.xdot, sample.xddot
        f()
        tau, diag, JbT, piv = f.res
        if not math.isfinite(float(tau.sum()) + float(piv.sum())):  # NaN / inf anywhere
            return self._fallback(t, q, v)
        if self.checks == "exact":
            if self._assumption4(JbT.reshape(self.nv, self.nv)):
                return self._fallback(t, q, v)
        elif self.checks == "fast" and piv.min() <= 0.0:
            return self._fallback(t, q, v)
        if self.keep_diagnostics:
            self._views(t, diag.copy())
        else:
            self._diag = {"t": np.array(t), "tau": tau.copy()}
        return tau.copy()

    def _compute_numpy(self, t, q, v, xd, xdd, xddd) -> np.ndarray:
        f = self._fn
        f.args[0][:] = q
        f.args[1][:] = v
        f()
        n, sl = self.nv, self._slices
        M, C, D, g, x, JT, JdT = f.res
        M, C, D = M.reshape(n, n).T, C.reshape(n, n).T, D.reshape(n, n).T
        J_all, Jd_all = JT.reshape(n, n), JdT.reshape(n, n)
        x_t = np.concatenate(
            [task.error(x[s], xd[s]) for task, s in zip(self.stack.tasks, sl, strict=True)]
        )
        try:
            out = chain_step(
                _NumpyOps,
                M,
                C,
                D,
                g.copy(),
                [J_all[s] for s in sl],
                [Jd_all[s] for s in sl],
                v,
                [x_t[s] for s in sl],
                [xdd[s] for s in sl],
                [xddd[s] for s in sl],
                self._gains,
                self.law_name,
                self.feedforward,
                self._eps,
            )
        except np.linalg.LinAlgError:
            return self._fallback(t, q, v)
        tau = out["tau"]
        Jbar = np.vstack(out["Jbar"])
        if not np.all(np.isfinite(tau)):
            return self._fallback(t, q, v)
        if self.checks == "exact" and self._assumption4(Jbar):
            return self._fallback(t, q, v)
        if self.checks == "fast" and not self._numpy_checks(Jbar):
            return self._fallback(t, q, v)
        if self.keep_diagnostics:
            cat = np.concatenate
            self._store(
                t,
                tau.copy(),
                xd,
                x_t,
                cat(out["x_tilde_dot"]),
                cat(out["s"]),
                cat(out["F"]),
                cat(out["gamma_d"]),
                np.array(out["V"], dtype=float),
                Jbar,
            )
        else:
            self._diag = {"t": np.array(t), "tau": tau.copy()}
        return tau

    def _numpy_checks(self, Jbar: np.ndarray) -> bool:
        """The conservative test of ``checks="fast"`` by Cholesky factorisations."""
        lim, kappa = self.policy.min_singular_value, self.policy.max_condition
        try:
            for sl in self._slices:
                G = Jbar[sl] @ Jbar[sl].T
                np.linalg.cholesky(G - lim**2 * np.eye(G.shape[0]))
            G = Jbar @ Jbar.T
            np.linalg.cholesky(G - np.trace(G) / kappa**2 * np.eye(self.nv))
        except np.linalg.LinAlgError:
            return False
        return True

    def _assumption4(self, Jbar: np.ndarray) -> bool:
        """sigma_min per level and cond(Jbar) as the reference; True if the policy is hit
        (the reference then redoes the step and raises or warns with its own message)."""
        sig = [np.linalg.svd(Jbar[s], compute_uv=False) for s in self._slices]
        self._sigma_min = np.array([float(x[-1]) for x in sig])
        full = np.linalg.svd(Jbar, compute_uv=False)
        self._cond = float(full[0] / full[-1]) if full[-1] > 0 else float("inf")
        return bool(
            np.any(self._sigma_min < self.policy.min_singular_value)
            or self._cond > self.policy.max_condition
        )

    def _fallback(self, t, q, v) -> np.ndarray:
        """Redo the step with the NumPy reference (raises or warns as it does)."""
        self.fallbacks += 1
        with warnings.catch_warnings():
            warnings.simplefilter("always", SingularityWarning)
            tau = self.reference.command(t, q, v)
        diag = self.reference._diagnostics
        if self.checks != "exact":  # keep the keys of the fast steps
            diag = {k: v for k, v in diag.items() if not k.startswith(("sigma_min", "cond"))}
        self._diag = diag if self.keep_diagnostics else {"t": diag["t"], "tau": diag["tau"]}
        return tau

    def _store(self, t, tau, xd, x_t, x_td, s, F, gam, V, Jbar) -> None:
        flat = np.concatenate([xd, x_t, x_td, s, F, gam, np.asarray(V, dtype=float), tau])
        self._views(t, flat)

    def _layout(self) -> list[tuple[str, int, int, tuple]]:
        """(key, start, stop, shape) of every diagnostic in the flat block of :meth:`_views`."""
        n, r = self.nv, self.r
        out = []
        names = ("x_d", "x_tilde", "x_tilde_dot", "s", "F", "gamma_d")
        for k, sl in enumerate(self._slices):
            for b, name in enumerate(names[:4]):
                out.append((f"{name}_{k + 1}", b * n + sl.start, b * n + sl.stop, None))
            out.append((f"V_{k + 1}", 6 * n + k, 6 * n + k + 1, ()))
            for b, name in enumerate(names[4:], start=4):
                out.append((f"{name}_{k + 1}", b * n + sl.start, b * n + sl.stop, None))
        out.append(("V", 6 * n, 6 * n + r, None))
        out.append(("tau", 6 * n + r, 7 * n + r, None))
        return out

    def _views(self, t: float, flat: np.ndarray) -> None:
        """Diagnostics as read-only views of one fresh block [x_d | x~ | x~dot | s | F |
        gamma_d | V | tau] (the compiled function's ``diagnostics`` output)."""
        flat.flags.writeable = False
        layout = self.__dict__.get("_layout_cache")
        if layout is None:
            layout = self._layout_cache = self._layout()
        diag: dict[str, np.ndarray] = {"t": np.array(t)}
        for key, a, b, shape in layout:
            diag[key] = flat[a:b] if shape is None else flat[a:b].reshape(shape)
        if self.checks == "exact":
            for k in range(self.r):
                diag[f"sigma_min_{k + 1}"] = np.array(self._sigma_min[k])
            diag["sigma_min"] = self._sigma_min.copy()
            diag["cond_Jbar"] = np.array(self._cond)
        self._diag = diag

    def diagnostics(self) -> dict[str, np.ndarray]:
        """As :meth:`TaskPriorityController.diagnostics` (without ``sigma_min*`` / ``cond_Jbar``
        unless ``checks="exact"``, only ``t`` and ``tau`` when ``diagnostics=False``).

        The arrays are read-only views of a block allocated fresh at every step (later steps
        never change them), so no copy is made."""
        return dict(self._diag)
