"""M, C, D_L, g of eq. (1) in O(n^2) for long chains: composite (subtree-summed) 6x6 inertias
in the world frame, the hydrodynamic layer folded in as the rigid body is in the CRBA.

The NumPy backend of :class:`~eelume.model.vehicle.VehicleModel` sums the hydrodynamic layer
over the links, M_A = sum_k J_k^T M_A,k J_k with J_k the (6 x n) LOCAL Jacobian of link k: O(K
n^2) = O(n^3) for a snake of K ~ n links. Here (docs/model.md, "Composite evaluation"):

* J_k = X_k J^w S_k: X_k = Ad(oMf_k^-1) (world -> link motion transform), J^w Pinocchio's
  world-frame joint Jacobian (``data.J``, columns expressed at the world origin), S_k the
  columns of the joints supporting link k. So J_k^T M_A,k J_k = S_k J^w^T I^w_k J^w S_k with
  I^w_k = X_k^T M_A,k X_k, and entry (a, b) of the sum is J^w_a^T Ic_d J^w_b, Ic_d the sum of
  I^w_k over the subtree of d, the deeper of the joints of columns a and b (zero if neither
  supports the other): one (n x 6)(6 x n) product and a mask;
* the links of one joint are summed once, in that joint's frame (constant); per step only the
  joints' placements oMi (one 6x6 action matrix per joint) are read;
* C_A = sum_k J_k^T (M_A,k Jdot_k + C_A,k(nu_k) J_k) with Jdot_k = X_k Jdot^w - ad(nu_k) J_k:
  entry (a, b) = J^w_a^T (Ic_d Jdot^w_b + Nc_d J^w_b), N^w = C^w(I^w, V^w) - I^w ad(V^w) of the
  joint's world spatial velocity V^w (Fossen's C(nu) x = x x* (M nu) is frame-covariant, so the
  per-link sum is a per-joint one);
* D_L (symmetrised, as the NumPy backend does) as M_A with sym(D_L,k); buoyancy as world
  wrenches summed over subtrees; the rigid body by Pinocchio (crba, Coriolis matrix, gravity).

M, C, D_L, g are what the controller uses (d_N and the current's tau_current are not computed;
neither changes these four); they equal :meth:`VehicleModel.terms` to rounding
(tests/test_long_snake.py).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

if TYPE_CHECKING:
    from eelume.model.vehicle import VehicleModel

__all__ = ["CompositeTerms"]


def _skew_rows(a: np.ndarray) -> np.ndarray:
    """S(a) for a of shape (K, 3): (K, 3, 3)."""
    s = np.zeros((a.shape[0], 3, 3))
    s[:, 0, 1], s[:, 0, 2] = -a[:, 2], a[:, 1]
    s[:, 1, 0], s[:, 1, 2] = a[:, 2], -a[:, 0]
    s[:, 2, 0], s[:, 2, 1] = -a[:, 1], a[:, 0]
    return s


class CompositeTerms:
    """M, C, D_L, g of a :class:`VehicleModel` in O(n^2) (module doc)."""

    def __init__(self, vm: VehicleModel) -> None:
        self.vm = vm
        model = vm.model
        self.model, self.data = model, model.createData()
        nj = model.njoints
        # column -> joint, joint subtree indicator Desc[i, j] = 1 if j in subtree(i)
        col_joint = np.zeros(model.nv, dtype=int)
        for j in range(1, nj):
            jm = model.joints[j]
            col_joint[jm.idx_v : jm.idx_v + jm.nv] = j
        desc = np.zeros((nj, nj))
        for j in range(1, nj):
            i = j
            while i > 0:
                desc[i, j] = 1.0
                i = model.parents[i]
        self.col_joint = col_joint
        self.desc = desc
        self.col_supports = desc[col_joint].copy()  # (nv, nj): column a supports joint j
        supports = desc[np.ix_(col_joint, col_joint)]  # [a, b]: joint of a supports joint of b
        self.upper = supports.astype(bool)  # the joint of b is the deeper one (or the same)
        self.lower = supports.T.astype(bool) & ~self.upper  # the joint of a is deeper
        # per joint, in its frame: added mass, symmetrised linear damping, buoyancy wrench data
        I_a = np.zeros((nj, 6, 6))
        D_s = np.zeros((nj, 6, 6))
        self.buoy: list[tuple[int, np.ndarray]] = []  # (joint, centre of buoyancy in it) per link
        self.buoy_force = np.zeros(0)
        forces = []
        if vm.hydro is not None:
            fluid = vm.hydro.fluid
            for k, f in enumerate(vm.link_frame_ids):
                frame = model.frames[f]
                X = frame.placement.inverse().action  # joint -> link motion transform
                j = frame.parentJoint
                if vm.hydrodynamics:
                    I_a[j] += X.T @ vm._MA[k] @ X
                    if vm.linear_damping:
                        DL = vm._DL[k]
                        D_s[j] += X.T @ (0.5 * (DL + DL.T)) @ X
                self.buoy.append((j, frame.placement.act(vm._cob[k])))
                forces.append(fluid.density * fluid.gravity * vm._volume[k])
        self.buoy_force = np.array(forces)
        self.buoy_joint = np.array([j for j, _ in self.buoy], dtype=int)
        self.buoy_point = np.array([p for _, p in self.buoy]).reshape(-1, 3)
        self.I_joint, self.D_joint = I_a, D_s
        self.joints = list(range(1, nj))

    def terms(
        self, q: np.ndarray, v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(M, C, D_L, g) at (q, v), as ``VehicleModel.terms`` (module doc)."""
        model, data, vm = self.model, self.data, self.vm
        s = vm.inertia_scale
        M_rb = pin.crba(model, data, q)
        M_rb = np.triu(M_rb) + np.triu(M_rb, 1).T
        C_rb = pin.computeCoriolisMatrix(model, data, q, v)
        g = pin.computeGeneralizedGravity(model, data, q).copy()
        pin.computeJointJacobiansTimeVariation(model, data, q, v)  # data.J, data.dJ, data.ov
        Jw, dJw = data.J, data.dJ
        nj = model.njoints
        # world <- joint: X_j = Ad(oMi_j^-1); world velocity V^w_j = sum of supporting columns
        X = np.array([oMi.actionInverse for oMi in data.oMi])  # (nj, 6, 6)
        Vw = ((Jw * v) @ self.col_supports).T  # (nj, 6)
        XT = X.transpose(0, 2, 1)
        Iw = XT @ self.I_joint @ X
        Dw = XT @ self.D_joint @ X
        # N^w = C(I^w, V^w) - I^w ad(V^w): Fossen's C(nu) = [[0, -S(a1)], [-S(a1), -S(a2)]]
        h = (Iw @ Vw[:, :, None])[:, :, 0]
        S1, S2 = _skew_rows(h[:, :3]), _skew_rows(h[:, 3:])
        Nw = np.zeros((nj, 6, 6))
        Nw[:, :3, 3:] = -S1
        Nw[:, 3:, :3] = -S1
        Nw[:, 3:, 3:] = -S2
        adV = np.zeros((nj, 6, 6))
        Sw = _skew_rows(Vw[:, 3:])
        adV[:, :3, :3] = Sw
        adV[:, :3, 3:] = _skew_rows(Vw[:, :3])
        adV[:, 3:, 3:] = Sw
        Nw -= Iw @ adV
        # subtree sums (composite), gathered per column
        desc, cj = self.desc, self.col_joint
        Ic = (desc @ Iw.reshape(nj, 36)).reshape(nj, 6, 6)[cj]
        Nc = (desc @ Nw.reshape(nj, 36)).reshape(nj, 6, 6)[cj]
        Dc = (desc @ Dw.reshape(nj, 36)).reshape(nj, 6, 6)[cj]
        JwT = Jw.T  # (n, 6)
        Jcol, dJcol = JwT[:, :, None], dJw.T[:, :, None]
        up, lo = self.upper, self.lower
        P = JwT @ (Ic @ Jcol)[:, :, 0].T  # [a, b] = J_a^T Ic_b J_b
        M_a = np.where(up, P, 0.0) + np.where(lo, P.T, 0.0)
        PD = JwT @ (Dc @ Jcol)[:, :, 0].T
        D_l = np.where(up, PD, 0.0) + np.where(lo, PD.T, 0.0)
        F1 = (Ic @ dJcol + Nc @ Jcol)[:, :, 0].T
        GH = np.concatenate(  # [Ic_a^T J_a, Nc_a^T J_a] (n, 12)
            [(Ic.transpose(0, 2, 1) @ Jcol)[:, :, 0], (Nc.transpose(0, 2, 1) @ Jcol)[:, :, 0]],
            axis=1,
        )
        C_a = np.where(up, JwT @ F1, 0.0) + np.where(lo, GH @ np.vstack([dJw, Jw]), 0.0)
        if self.buoy_force.size:  # rho g V up at the centre of buoyancy, in the joint frame
            jb = self.buoy_joint
            f = np.zeros((len(jb), 6))
            f[:, :3] = self.buoy_force[:, None] * X[jb, :3, 2]  # R_j^T e_z (X_j[:3, :3] = R^T)
            f[:, 3:] = np.cross(self.buoy_point, f[:, :3])
            fw = (XT[jb] @ f[:, :, None])[:, :, 0]  # world wrench at the origin
            fj = np.zeros((nj, 6))
            np.add.at(fj, jb, fw)
            fc = (desc @ fj)[cj]  # subtree wrench per column
            g -= np.einsum("ab,ab->a", JwT, fc)
        return s * (M_rb + M_a), s * (C_rb + C_a), D_l, g
