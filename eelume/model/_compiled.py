"""Symbolic (CasADi SX) dynamics of a :class:`~eelume.model.VehicleModel`, for compiled C code.

The ``pin`` wheel has no ``pinocchio.casadi``, so this module rebuilds every term of
:meth:`VehicleModel.terms` from the Pinocchio model (``jointPlacements``, ``inertias``,
``parents``, joint types, ``armature``) and the hydrodynamic parameters, with the world
placements of :class:`tasks.kinematics.SymbolicKinematics`. The result equals the NumPy model to
rounding (tests/test_fast_dynamics.py: ~1e-12 relative).

Method: composite-body recursions in the WORLD frame (the world-frame Jacobian column c_j of
joint j is the same for every body it moves), so that every term costs O(n^2) SX operations on
a chain instead of the O(K n^2) of sum_k J_k^T X_k J_k:

* c_j = oX_j S_j (6 x nv_j), ov_j = ov_parent + c_j v_j (world spatial velocity),
  dc_j = ov_j x c_j (time derivative of the world column);
* per body k, world 6x6 "inertias" I_k = s (I_RB,k + sum M_A,link), their Coriolis operators
  B_k (Pinocchio's computeCoriolisMatrix: B_RB(I, v) = 1/2 (v x* I - I v x + (I v) xbar); the
  added mass in Fossen's form, which in world coordinates reads B_A = (M_A v) xbar - M_A v x),
  linear damping D_k and world wrenches (gravity - buoyancy, -d_N, tau_current, thrusters);
* composites over subtrees Ic_j, Bc_j, Dc_j, W_j; then for i an ancestor of (or equal to) j:
  M_ij = c_i^T Ic_j c_j, C_ij = c_i^T (Ic_j dc_j + Bc_j c_j), C_ji = c_j^T (Ic_j dc_i + Bc_j c_i),
  D_ij = c_i^T Dc_j c_j, and a generalized force sum_k J_k^T w_k = [c_j^T W_j]_j.

Spatial vectors are Pinocchio's: motions [v; w], forces [f; m]. (v x) m = [w x m_v + v x m_w;
w x m_w]; (v x*) = -(v x)^T; (f xbar) v = v x* f.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from eelume.errors import ModelFileError
from eelume.model.hydro_params import MatrixDrag, SlenderCylinder
from eelume.model.hydrodynamics import crossflow_gauss_points
from eelume.symbolic_linalg import cholesky_solve, skew
from tasks.kinematics import Placement, SymbolicKinematics

__all__ = ["SymbolicDynamics", "SymbolicTerms", "motion_cross"]

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def motion_cross(v: ca.SX) -> ca.SX:
    """6x6 matrix of m -> v x m for a motion v = [lin; ang]."""
    Sw, Sl = skew(v[3:6]), skew(v[0:3])
    Z = ca.SX.zeros(3, 3)
    return ca.vertcat(ca.horzcat(Sw, Sl), ca.horzcat(Z, Sw))


def _force_bar(f: ca.SX) -> ca.SX:
    """6x6 matrix of v -> v x* f (Fossen's C(nu) with a = f)."""
    Sl, Sa = skew(f[0:3]), skew(f[3:6])
    Z = ca.SX.zeros(3, 3)
    return ca.vertcat(ca.horzcat(Z, -Sl), ca.horzcat(-Sl, -Sa))


def _motion_world(P: Placement) -> ca.SX:
    """oX (6x6): local motion [v; w] -> world [R v + p x R w; R w]."""
    R, p = P.R, P.p
    Z = ca.SX.zeros(3, 3)
    return ca.vertcat(ca.horzcat(R, ca.mtimes(skew(p), R)), ca.horzcat(Z, R))


def _inv_motion_world(P: Placement) -> ca.SX:
    """oX^-1 (6x6): world motion -> local [R^T (v - p x w); R^T w]."""
    Rt, p = P.R.T, P.p
    Z = ca.SX.zeros(3, 3)
    return ca.vertcat(ca.horzcat(Rt, -ca.mtimes(Rt, skew(p))), ca.horzcat(Z, Rt))


def _local_to_world_wrench(P: Placement, w: ca.SX) -> ca.SX:
    f = ca.mtimes(P.R, w[0:3])
    m = ca.mtimes(P.R, w[3:6])
    return ca.vertcat(f, ca.cross(P.p, f) + m)


def _world_matrix(P: Placement, A: np.ndarray) -> ca.SX:
    """X^-T A X^-1: a local 6x6 force-per-motion matrix (inertia, damping) in world coordinates."""
    Xi = _inv_motion_world(P)
    return ca.mtimes([Xi.T, ca.SX(ca.DM(A)), Xi])


@dataclass(frozen=True)
class SymbolicTerms:
    """SX expressions of eq. (1) in (q, v): as :class:`eelume.model.vehicle.DynamicsTerms`."""

    q: ca.SX
    v: ca.SX
    M: ca.SX
    C: ca.SX
    D_L: ca.SX
    d_N: ca.SX
    g: ca.SX
    tau_current: ca.SX
    B: ca.SX

    @property
    def bias(self) -> ca.SX:
        """h = C v + D_L v + d_N + g - tau_current."""
        v = self.v
        return ca.mtimes(self.C, v) + ca.mtimes(self.D_L, v) + self.d_N + self.g - self.tau_current


class SymbolicDynamics:
    """Every term of :meth:`VehicleModel.terms` as CasADi SX of symbolic (q, v).

    ``SymbolicDynamics(vehicle_model)``; attributes ``kin`` (the symbolic kinematics, whose
    ``q``, ``v`` are the inputs) and ``terms`` (:class:`SymbolicTerms`). Honours the model's
    ``inertia_scale``, ``hydrodynamics``, ``linear_damping``, ``nonlinear_drag``, the fluid
    current and the armature of the Pinocchio model.
    """

    def __init__(self, vm, kin: SymbolicKinematics | None = None) -> None:
        self.vm = vm
        model = vm.model
        self.kin = kin if kin is not None else SymbolicKinematics(model)
        self.nv = vm.nv
        self._joints()
        self._bodies()
        self.terms = self._assemble()

    # ------------------------------------------------------------------ joints
    def _joints(self) -> None:
        model, kin = self.vm.model, self.kin
        v = kin.v
        nj = model.njoints
        self.cols: list[ca.SX | None] = [None] * nj
        self.dcols: list[ca.SX | None] = [None] * nj
        self.ov: list[ca.SX] = [ca.SX.zeros(6, 1)] * nj
        self.ancestors: list[list[int]] = [[] for _ in range(nj)]
        for j in range(1, nj):
            joint = model.joints[j]
            kind = joint.shortname()
            iv, nvj = joint.idx_v, joint.nv
            P = kin.oMi[j]
            if kind == "JointModelFreeFlyer":
                c = _motion_world(P)
            else:
                if kind in ("JointModelRX", "JointModelRY", "JointModelRZ"):
                    axis, revolute = np.array(_AXES[kind[-1]]), True
                elif kind in ("JointModelRUBX", "JointModelRUBY", "JointModelRUBZ"):
                    axis, revolute = np.array(_AXES[kind[-1]]), True
                elif kind == "JointModelRevoluteUnaligned":
                    axis, revolute = np.asarray(joint.extract().axis, float), True
                elif kind in ("JointModelPX", "JointModelPY", "JointModelPZ"):
                    axis, revolute = np.array(_AXES[kind[-1]]), False
                elif kind == "JointModelPrismaticUnaligned":
                    axis, revolute = np.asarray(joint.extract().axis, float), False
                else:
                    raise ModelFileError(
                        f"symbolic dynamics: joint {model.names[j]!r} has the unsupported type "
                        f"{kind}"
                    )
                a = ca.mtimes(P.R, ca.SX(ca.DM(axis)))
                c = ca.vertcat(ca.cross(P.p, a), a) if revolute else ca.vertcat(a, ca.SX.zeros(3))
            parent = model.parents[j]
            self.ov[j] = self.ov[parent] + ca.mtimes(c, v[iv : iv + nvj])
            self.cols[j] = c
            self.dcols[j] = ca.mtimes(motion_cross(self.ov[j]), c)
            self.ancestors[j] = [*self.ancestors[parent], j] if parent > 0 else [j]

    # ------------------------------------------------------------------ bodies
    def _bodies(self) -> None:
        vm, model, kin = self.vm, self.vm.model, self.kin
        nj = model.njoints
        s = vm.inertia_scale
        zero6 = ca.SX.zeros(6, 6)
        self.I = [zero6] * nj  # s (I_RB + M_A) per body (world)
        self.Bm = [zero6] * nj  # s (B_RB + B_A)
        self.D = [None] * nj  # linear damping (world) or None
        self.w_g = [ca.SX.zeros(6, 1)] * nj  # gravity - buoyancy wrench (world)
        self.w_n = [None] * nj  # -d_N contribution: drag wrench (world)
        self.w_c = [None] * nj  # tau_current contribution (world)
        a0 = -np.asarray(model.gravity.linear, dtype=float)  # Pinocchio's a_0 = -gravity
        for j in range(1, nj):
            inertia = model.inertias[j]
            if inertia.mass == 0.0 and not np.any(inertia.inertia):
                continue
            P = kin.oMi[j]
            Iw = _world_matrix(P, np.asarray(inertia.matrix()))
            ovj = self.ov[j]
            h = ca.mtimes(Iw, ovj)
            X = motion_cross(ovj)
            Brb = 0.5 * (-ca.mtimes(X.T, Iw) - ca.mtimes(Iw, X) + _force_bar(h))
            self.I[j] = s * Iw
            self.Bm[j] = s * Brb
            m = float(inertia.mass)
            cw = P.act(ca.SX(ca.DM(np.asarray(inertia.lever))))
            f = ca.SX(ca.DM(m * a0))
            self.w_g[j] = ca.vertcat(f, ca.cross(cw, f))
        if vm.hydro is None:
            return
        fluid = vm.hydro.fluid
        current = np.asarray(fluid.current, dtype=float)
        has_current = bool(np.any(current))
        nodes, weights = crossflow_gauss_points(_crossflow_points())
        for idx, (name, fid) in enumerate(zip(vm.link_names, vm.link_frame_ids, strict=True)):
            link = vm.hydro.links[name]
            frame = model.frames[fid]
            j = frame.parentJoint
            Pf = kin.oMf[fid]
            # buoyancy: rho g V upwards at the centre of buoyancy (world)
            fb = ca.SX(ca.DM([0.0, 0.0, fluid.density * fluid.gravity * vm._volume[idx]]))
            pb = Pf.act(ca.SX(ca.DM(vm._cob[idx])))
            self.w_g[j] = self.w_g[j] - ca.vertcat(fb, ca.cross(pb, fb))
            if not vm.hydrodynamics:
                continue
            MA = vm._MA[idx]
            MAw = _world_matrix(Pf, MA)
            ovj = self.ov[j]
            X = motion_cross(ovj)
            BA = _force_bar(ca.mtimes(MAw, ovj)) - ca.mtimes(MAw, X)
            self.I[j] = self.I[j] + s * MAw
            self.Bm[j] = self.Bm[j] + s * BA
            nu = ca.mtimes(_inv_motion_world(Pf), ovj)  # LOCAL twist of the link
            vc = ca.SX.zeros(6, 1)
            if has_current:
                vc[0:3] = ca.mtimes(Pf.R.T, ca.SX(ca.DM(current)))
            nu_r = nu - vc
            if vm.linear_damping:
                DLw = _world_matrix(Pf, vm._DL[idx])
                self.D[j] = DLw if self.D[j] is None else self.D[j] + DLw
                if has_current:
                    wc = _local_to_world_wrench(Pf, ca.mtimes(ca.SX(ca.DM(vm._DL[idx])), vc))
                    self.w_c[j] = wc if self.w_c[j] is None else self.w_c[j] + wc
            if vm.nonlinear_drag:
                fn = _drag_wrench(link, nu_r, fluid.density, nodes, weights)
                wn = _local_to_world_wrench(Pf, fn)
                self.w_n[j] = wn if self.w_n[j] is None else self.w_n[j] + wn
            if has_current:
                MAs = ca.SX(ca.DM(MA))
                acc = ca.vertcat(ca.cross(nu[3:6], vc[0:3]), ca.SX.zeros(3))
                ca_r = ca.mtimes(_force_bar(ca.mtimes(MAs, nu_r)), nu_r)
                ca_0 = ca.mtimes(_force_bar(ca.mtimes(MAs, nu)), nu)
                added = ca.mtimes(MAs, acc) + ca_r - ca_0
                wc = -s * _local_to_world_wrench(Pf, added)
                self.w_c[j] = wc if self.w_c[j] is None else self.w_c[j] + wc

    # ------------------------------------------------------------------ assembly
    def _composite(self, items: list) -> list:
        """Subtree sums of per-body SX (None = zero), children before parents."""
        model = self.vm.model
        out = list(items)
        for j in range(model.njoints - 1, 0, -1):
            p = model.parents[j]
            if p > 0 and out[j] is not None:
                out[p] = out[j] if out[p] is None else out[p] + out[j]
        return out

    def _generalized(self, wrenches: list) -> ca.SX:
        """sum_k J_k^T w_k (world wrenches per body) -> (nv,)."""
        model = self.vm.model
        W = self._composite(wrenches)
        parts = ca.SX.zeros(self.nv, 1)
        for j in range(1, model.njoints):
            if W[j] is None:
                continue
            jm = model.joints[j]
            parts[jm.idx_v : jm.idx_v + jm.nv] = ca.mtimes(self.cols[j].T, W[j])
        return parts

    def _assemble(self) -> SymbolicTerms:
        vm, model, kin = self.vm, self.vm.model, self.kin
        nv = self.nv
        Ic = self._composite(self.I)
        Bc = self._composite(self.Bm)
        Dc = self._composite(self.D)
        M = ca.SX.zeros(nv, nv)
        C = ca.SX.zeros(nv, nv)
        D = ca.SX.zeros(nv, nv)
        for j in range(1, model.njoints):
            cj, dcj = self.cols[j], self.dcols[j]
            jm = model.joints[j]
            sj = slice(jm.idx_v, jm.idx_v + jm.nv)
            F = ca.mtimes(Ic[j], cj)  # Ic_j c_j
            G = ca.mtimes(Ic[j], dcj) + ca.mtimes(Bc[j], cj)
            H = ca.mtimes(Bc[j].T, cj)
            FD = ca.mtimes(Dc[j], cj) if Dc[j] is not None else None
            for i in self.ancestors[j]:
                im = model.joints[i]
                si = slice(im.idx_v, im.idx_v + im.nv)
                ci, dci = self.cols[i], self.dcols[i]
                Mij = ca.mtimes(ci.T, F)
                M[si, sj] = Mij
                C[si, sj] = ca.mtimes(ci.T, G)
                if FD is not None:
                    D[si, sj] = ca.mtimes(ci.T, FD)
                if i != j:
                    M[sj, si] = Mij.T
                    C[sj, si] = ca.mtimes(F.T, dci) + ca.mtimes(H.T, ci)
                    if FD is not None:
                        D[sj, si] = ca.mtimes(FD.T, ci)
        arm = np.asarray(model.armature, dtype=float)
        if np.any(arm):
            M = M + vm.inertia_scale * ca.SX(ca.DM(np.diag(arm)))
        g = self._generalized(self.w_g)
        d_N = -self._generalized(self.w_n) if any(w is not None for w in self.w_n) else None
        tau_c = self._generalized(self.w_c) if any(w is not None for w in self.w_c) else None
        zeros = ca.SX.zeros(nv, 1)
        B = ca.SX.zeros(nv, vm.n_u)
        for col, fid in enumerate(vm.thruster_frame_ids):
            Pf = kin.oMf[fid]
            d = Pf.R[:, 0]
            w = ca.vertcat(d, ca.cross(Pf.p, d))
            j = model.frames[fid].parentJoint
            for i in self.ancestors[j]:
                im = model.joints[i]
                B[im.idx_v : im.idx_v + im.nv, col] = ca.mtimes(self.cols[i].T, w)
        n_t = len(vm.thruster_frame_ids)
        for k, iv in enumerate(vm.joint_actuator_v):
            B[int(iv), n_t + k] = 1.0
        return SymbolicTerms(
            q=kin.q,
            v=kin.v,
            M=M,
            C=C,
            D_L=D,
            d_N=zeros if d_N is None else d_N,
            g=g,
            tau_current=zeros if tau_c is None else tau_c,
            B=B,
        )

    # ------------------------------------------------------------------ functions
    def zeta_dot(self, u: ca.SX, tau_ext: ca.SX | None = None) -> ca.SX:
        """M^-1 (B u + tau_ext - h) (eq. 1) by a symbolic Cholesky solve."""
        t = self.terms
        rhs = ca.mtimes(t.B, u) - t.bias
        if tau_ext is not None:
            rhs = rhs + tau_ext
        return cholesky_solve(t.M, rhs)


def _crossflow_points() -> int:
    from eelume.model.vehicle import CROSSFLOW_POINTS

    return CROSSFLOW_POINTS


def _drag_wrench(link, nu: ca.SX, rho: float, nodes: np.ndarray, weights: np.ndarray) -> ca.SX:
    """Nonlinear drag wrench ON one link at relative LOCAL twist nu (eelume.model.hydrodynamics)."""
    shape = link.shape
    if isinstance(shape, MatrixDrag):
        d = np.asarray(shape.quadratic_damping, dtype=float)
        return ca.vertcat(*[-d[i] * ca.fabs(nu[i]) * nu[i] for i in range(6)])
    if not isinstance(shape, SlenderCylinder):  # pragma: no cover - guarded by hydro_params
        raise ModelFileError(f"link {link.name!r}: unknown drag model {type(shape).__name__}")
    length, radius = float(shape.length), float(shape.radius)
    u, v, w, p, q, r = (nu[i] for i in range(6))
    X = -0.5 * rho * np.pi * radius**2 * shape.drag_surge * ca.fabs(u) * u
    K = -0.5 * rho * np.pi * length * radius**4 * shape.drag_roll * ca.fabs(p) * p
    a2 = r * r + q * q
    x_min = ca.if_else(a2 > 0, -(v * r - w * q) / ca.if_else(a2 > 0, a2, 1.0), 0.0)
    x_split = ca.fmin(ca.fmax(x_min, 0.0), length)
    fy = fz = fm = fn = 0
    for lo, span in ((0.0, x_split), (x_split, length - x_split)):
        for xn, wn in zip(nodes, weights, strict=True):
            x = lo + span * float(xn)
            wx = span * float(wn)
            vy = v + x * r
            vz = w - x * q
            sp = ca.sqrt(vy * vy + vz * vz)
            fy = fy + wx * sp * vy
            fz = fz + wx * sp * vz
            fm = fm + wx * sp * vz * x
            fn = fn + wx * sp * vy * x
    c = rho * radius * shape.drag_cross
    return ca.vertcat(X, -c * fy, -c * fz, K, c * fm, -c * fn)
