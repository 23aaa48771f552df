"""The compiled plant: zeta_dot(q, v, u) and a whole RKMK4 step as generated C code.

:class:`FastPlant` wraps a :class:`~eelume.model.VehicleModel` (the readable NumPy model stays
the oracle) and compiles, from :class:`eelume.model._compiled.SymbolicDynamics`:

* ``terms(q, v)``: M, C, D_L, d_N, g, tau_current, B (drop-in :meth:`compute`);
* ``zeta_dot(q, v, u)`` = M^-1 (B u - h) with the Cholesky solve written out in CasADi;
* ``step(q, v, u, dt)``: one Runge-Kutta-Munthe-Kaas step of order 4 exactly as
  :meth:`eelume.sim.simulator.Simulator.step` (stage configurations integrate(q_k, theta), tangent
  rates dIntegrate_dv(q_k, theta)^-1 v) with the commands u held over the step (zero-order
  hold), returning (q_{k+1}, v_{k+1}, B(q_{k+1})) so that the next allocation needs no other
  call. ``step_tau`` is the same with a held generalized force (``actuation="direct"``).

The Lie-group parts are symbolic too: the free-flyer's integrate is q_0 exp6(theta) (position
p_0 + R_0 V(w) rho, quaternion q_0 (x) exp(w / 2), first-order renormalised as Pinocchio does)
and its dIntegrate_dv is the right Jacobian of exp6, obtained by differentiating that map.
Revolute / prismatic joints add theta. The step is one MX function calling the SX dynamics four
times, so the generated C code holds the dynamics once.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from eelume.codegen import BufferedFunction, compile_functions
from eelume.errors import ModelFileError
from eelume.model._compiled import SymbolicDynamics
from eelume.model.vehicle import DynamicsTerms, VehicleModel
from eelume.symbolic_linalg import cholesky_solve, exp6, quat_mul, quat_to_rotation, solve3

__all__ = ["FastPlant", "symbolic_integrate", "symbolic_tangent_rate"]


def _free_flyer_joints(model) -> list[tuple[int, int, str]]:
    out = []
    for j in range(1, model.njoints):
        jm = model.joints[j]
        kind = jm.shortname()
        if kind == "JointModelFreeFlyer":
            out.append((jm.idx_q, jm.idx_v, "ff"))
        elif kind.startswith("JointModelRUB"):
            out.append((jm.idx_q, jm.idx_v, "rub"))
        elif kind.startswith(("JointModelR", "JointModelP")):
            out.append((jm.idx_q, jm.idx_v, "add"))
        else:
            raise ModelFileError(f"fast plant: joint type {kind} is not supported")
    return out


def symbolic_integrate(model, q0: ca.SX, theta: ca.SX) -> ca.SX:
    """pin.integrate(model, q0, theta) as SX."""
    parts = []
    for iq, iv, kind in _free_flyer_joints(model):
        if kind == "ff":
            p0, quat0 = q0[iq : iq + 3], q0[iq + 3 : iq + 7]
            t, dq = exp6(theta[iv : iv + 6])
            R0 = quat_to_rotation(quat0[0], quat0[1], quat0[2], quat0[3])
            quat = quat_mul(quat0, dq)
            quat = ca.if_else(ca.dot(quat, quat0) < 0, -quat, quat)
            quat = quat * (3 - ca.dot(quat, quat)) / 2
            parts += [(iq, p0 + ca.mtimes(R0, t)), (iq + 3, quat)]
        elif kind == "rub":
            c, s, th = q0[iq], q0[iq + 1], theta[iv]
            out = ca.vertcat(c * ca.cos(th) - s * ca.sin(th), s * ca.cos(th) + c * ca.sin(th))
            parts.append((iq, out * (3 - ca.dot(out, out)) / 2))
        else:
            parts.append((iq, q0[iq] + theta[iv]))
    q = ca.SX.zeros(q0.shape[0], 1)
    for iq, expr in parts:
        q[iq : iq + expr.shape[0]] = expr
    return q


def symbolic_tangent_rate(model, theta: ca.SX, v: ca.SX) -> ca.SX:
    """dIntegrate_dv(q0, theta)^-1 v (the simulator's _tangent_rate) as SX."""
    out = ca.SX(v)
    for _iq, iv, kind in _free_flyer_joints(model):
        if kind != "ff":
            continue
        th = ca.SX.sym("th", 6)
        t, quat = exp6(th)
        R = quat_to_rotation(quat[0], quat[1], quat[2], quat[3])
        conj = ca.vertcat(-quat[0], -quat[1], -quat[2], quat[3])
        dq = ca.jacobian(quat, th[3:6])  # 4 x 3
        A3 = ca.horzcat(*[2 * quat_mul(conj, dq[:, k])[0:3] for k in range(3)])
        top = ca.mtimes(R.T, ca.jacobian(t, th))  # 3 x 6
        f = ca.Function("jr", [th], [top[:, 0:3], top[:, 3:6], A3])
        A, Q, A3e = f(theta[iv : iv + 6])
        vl, vw = v[iv : iv + 3], v[iv + 3 : iv + 6]
        rw = solve3(A3e, vw)
        rl = solve3(A, vl - ca.mtimes(Q, rw))
        out[iv : iv + 3] = rl
        out[iv + 3 : iv + 6] = rw
    return out


class FastPlant:
    """Compiled dynamics and RKMK4 step of ``model`` (see the module doc).

    ``backend``: "auto" (generated C, cached on disk; CasADi's VM if no compiler), "codegen" or
    "function". Functions are not re-entrant (preallocated buffers): one FastPlant per thread.
    """

    def __init__(self, model: VehicleModel, *, backend: str = "auto") -> None:
        self.model = model
        self.nq, self.nv, self.n_u = model.nq, model.nv, model.n_u
        nq, nv, n_w = self.nq, self.nv, max(self.n_u, 1)
        pm = model.model
        t = SymbolicDynamics(model).terms
        d = ca.densify
        B = t.B if self.n_u else ca.SX.zeros(nv, 1)
        # one SX core with every term (B transposed: its column-major buffer is row-major B)
        core = ca.Function(
            "plant_terms",
            [t.q, t.v],
            ca.cse([d(x) for x in (t.M, t.C, t.D_L, t.d_N, t.g, t.tau_current, B.T, t.bias)]),
            ["q", "v"],
            ["M", "C", "D_L", "d_N", "g", "tau_current", "B_T", "h"],
        )
        Ms, rs = ca.SX.sym("M", nv, nv), ca.SX.sym("rhs", nv)
        chol = ca.Function("chol_solve", [Ms, rs], [cholesky_solve(Ms, rs)])
        q0s, ths, vs = ca.SX.sym("q0", nq), ca.SX.sym("th", nv), ca.SX.sym("v", nv)
        integ = ca.Function("integrate", [q0s, ths], [symbolic_integrate(pm, q0s, ths)])
        rate = ca.Function("tangent_rate", [ths, vs], [symbolic_tangent_rate(pm, ths, vs)])

        def dyn_u(q, v, u):
            out = core(q, v)
            return chol(out[0], ca.mtimes(out[6].T, u) - out[7])

        def dyn_tau(q, v, tau):
            out = core(q, v)
            return chol(out[0], tau - out[7])

        q, v = ca.MX.sym("q", nq), ca.MX.sym("v", nv)
        u, tau, tau_ext = ca.MX.sym("u", n_w), ca.MX.sym("tau", nv), ca.MX.sym("tau_ext", nv)
        zeta_dot_u = ca.Function("zeta_dot_u", [q, v, u], [dyn_u(q, v, u)])
        zeta_dot_tau = ca.Function(
            "zeta_dot_tau", [q, v, tau, tau_ext], [dyn_tau(q, v, tau + tau_ext)]
        )
        b_next = lambda qn: core(qn, ca.MX.zeros(nv))[6]  # noqa: E731
        self.symbolic = {
            "terms": core,
            "chol_solve": chol,
            "integrate": integ,
            "tangent_rate": rate,
            "zeta_dot_u": zeta_dot_u,
            "zeta_dot_tau": zeta_dot_tau,
        }
        self.symbolic["step_u"] = self._step_function("rkmk4_u", dyn_u, b_next, n_w)
        self.symbolic["step_tau"] = self._step_function("rkmk4_tau", dyn_tau, None, nv)
        names = ["terms", "zeta_dot_u", "zeta_dot_tau", "step_u", "step_tau"]
        built = compile_functions([self.symbolic[k] for k in names], backend, what="plant")
        compiled, self.backend = built.functions, built.build
        self._f = {k: BufferedFunction(f) for k, f in zip(names, compiled, strict=True)}

    def _step_function(self, name, dyn, B_fun, n_w) -> ca.Function:
        nq, nv = self.nq, self.nv
        integ, rate = self.symbolic["integrate"], self.symbolic["tangent_rate"]
        q = ca.MX.sym("q", nq)
        v = ca.MX.sym("v", nv)
        w = ca.MX.sym("w", n_w)
        dt = ca.MX.sym("dt")
        a1 = dyn(q, v, w)
        th2 = 0.5 * dt * v
        v2 = v + 0.5 * dt * a1
        a2 = dyn(integ(q, th2), v2, w)
        r2 = rate(th2, v2)
        th3 = 0.5 * dt * r2
        v3 = v + 0.5 * dt * a2
        a3 = dyn(integ(q, th3), v3, w)
        r3 = rate(th3, v3)
        th4 = dt * r3
        v4 = v + dt * a3
        a4 = dyn(integ(q, th4), v4, w)
        r4 = rate(th4, v4)
        theta = dt / 6.0 * (v + 2 * r2 + 2 * r3 + r4)
        q_new = integ(q, theta)
        v_new = v + dt / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
        outs = [q_new, v_new]
        names = ["q_next", "v_next"]
        if B_fun is not None:
            outs.append(B_fun(q_new))
            names.append("B_T_next")
        return ca.Function(name, [q, v, w, dt], outs, ["q", "v", "w", "dt"], names)

    # ---------------------------------------------------------------- evaluation
    def terms(self, q: np.ndarray, v: np.ndarray) -> DynamicsTerms:
        """The terms of eq. (1), compiled (``M_RB``, ``C_RB``, ``link_twists`` are None)."""
        q, v = self.model.check_state(q, v)
        f = self._f["terms"]
        f.args[0][:] = q
        f.args[1][:] = v
        f()
        nv = self.nv
        M, C, D, dN, g, tc, BT, _h = (r.copy() for r in f.res)
        return DynamicsTerms(
            q=q,
            v=v,
            M=M.reshape(nv, nv).T,
            C=C.reshape(nv, nv).T,
            D_L=D.reshape(nv, nv).T,
            d_N=dN,
            g=g,
            tau_current=tc,
            B=BT.reshape(nv, -1)[:, : self.n_u],
            M_RB=None,
            C_RB=None,
            link_twists=None,
        )

    def forward_dynamics(self, q, v, tau, tau_ext=None, terms=None) -> np.ndarray:
        """zeta_dot for a generalized force tau (and tau_ext), compiled."""
        f = self._f["zeta_dot_tau"]
        f.args[0][:] = q
        f.args[1][:] = v
        f.args[2][:] = tau
        f.args[3][:] = 0.0 if tau_ext is None else tau_ext
        f()
        return f.res[0].copy()

    def zeta_dot(self, q: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        """zeta_dot with actuator commands u (tau = B(q) u)."""
        f = self._f["zeta_dot_u"]
        f.args[0][:] = q
        f.args[1][:] = v
        f.args[2][:] = u
        f()
        return f.res[0].copy()

    def step(self, q, v, u, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One RKMK4 step with u held: (q_next, v_next, B(q_next)) as fresh arrays."""
        f = self._f["step_u"]
        f.args[0][:] = q
        f.args[1][:] = v
        f.args[2][:] = u
        f.args[3][0] = dt
        f()
        return f.res[0].copy(), f.res[1].copy(), f.res[2].reshape(self.nv, -1)[:, : self.n_u].copy()

    def step_tau(self, q, v, tau, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One RKMK4 step with the generalized force tau held: (q_next, v_next)."""
        f = self._f["step_tau"]
        f.args[0][:] = q
        f.args[1][:] = v
        f.args[2][:] = tau
        f.args[3][0] = dt
        f()
        return f.res[0].copy(), f.res[1].copy()

    def actuator_matrix(self, q: np.ndarray) -> np.ndarray:
        """B(q) (nv, n_u)."""
        return self.terms(q, np.zeros(self.nv)).B
