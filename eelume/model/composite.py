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
  supports the other; a serial chain is required, a model with branches is refused): one
  (n x 6)(6 x n) product and a mask;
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

from eelume.errors import ParameterError

if TYPE_CHECKING:
    from eelume.model.vehicle import VehicleModel

__all__ = ["CompositeTerms"]


# S(a) (a x b = S(a) b) as (row, column, component of a, sign), for one-shot batched fills
_SKEW = np.array(
    [[0, 1, 2, -1], [0, 2, 1, 1], [1, 0, 2, 1], [1, 2, 0, -1], [2, 0, 1, -1], [2, 1, 0, 1]]
)


def _skew_blocks(blocks: list[tuple[int, int, int, float]]) -> tuple[np.ndarray, ...]:
    """Index arrays filling sign * S(w[:, o:o+3]) into rows r0.., columns c0.. of a (K, 6, 6)
    array, for every (r0, c0, o, sign) of ``blocks``: out[:, R, C] = w[:, K] * G."""
    R, C, K, G = [], [], [], []
    for r0, c0, o, sign in blocks:
        R += list(r0 + _SKEW[:, 0])
        C += list(c0 + _SKEW[:, 1])
        K += list(o + _SKEW[:, 2])
        G += list(sign * _SKEW[:, 3])
    return np.array(R), np.array(C), np.array(K), np.array(G, dtype=float)


# Fossen's C(nu) with a = M nu: [[0, -S(a1)], [-S(a1), -S(a2)]]
_CORIOLIS = _skew_blocks([(0, 3, 0, -1.0), (3, 0, 0, -1.0), (3, 3, 3, -1.0)])
# ad(V) of a motion V = [v; w]: [[S(w), S(v)], [0, S(w)]]
_AD = _skew_blocks([(0, 0, 3, 1.0), (0, 3, 0, 1.0), (3, 3, 3, 1.0)])


def _fill(spec: tuple[np.ndarray, ...], w: np.ndarray) -> np.ndarray:
    R, C, K, G = spec
    out = np.zeros((w.shape[0], 6, 6))
    out[:, R, C] = w[:, K] * G
    return out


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
        if not np.all(self.upper | self.lower):  # a branch: some columns unrelated
            raise ParameterError(
                f"composite_terms: model {model.name!r} has branches (joints neither supporting "
                "nor supported by each other); it covers serial chains (a free-flyer and one "
                "chain of joints) -- use VehicleModel.terms"
            )
        self.triu = np.triu(np.ones((model.nv, model.nv), dtype=bool))  # crba fills a <= b
        # per joint, in its frame: added mass, symmetrised linear damping, buoyancy wrench data
        I_a = np.zeros((nj, 6, 6))
        D_s = np.zeros((nj, 6, 6))
        # buoyancy per joint: sum of rho g V_k and of rho g V_k c_k (c_k in the joint frame)
        F_b = np.zeros(nj)
        Fc_b = np.zeros((nj, 3))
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
                F = fluid.density * fluid.gravity * vm._volume[k]
                F_b[j] += F
                Fc_b[j] += F * frame.placement.act(vm._cob[k])
        self.F_b, self.Fc_b = F_b, Fc_b
        self.I_joint, self.D_joint = I_a, D_s
        self.joints = list(range(1, nj))

    def terms(
        self, q: np.ndarray, v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(M, C, D_L, g) at (q, v), as ``VehicleModel.terms`` (module doc)."""
        model, data, vm = self.model, self.data, self.vm
        s = vm.inertia_scale
        M_rb = pin.crba(model, data, q)
        M_rb = np.where(self.triu, M_rb, M_rb.T)
        C_rb = pin.computeCoriolisMatrix(model, data, q, v)
        g = pin.computeGeneralizedGravity(model, data, q).copy()
        pin.computeJointJacobiansTimeVariation(model, data, q, v)  # data.J, data.dJ
        Jw, dJw = data.J, data.dJ
        nj = model.njoints
        # world <- joint: X_j = Ad(oMi_j^-1); world velocity V^w_j = sum of supporting columns
        X = np.array([oMi.actionInverse for oMi in data.oMi])  # (nj, 6, 6)
        Vw = ((Jw * v) @ self.col_supports).T  # (nj, 6)
        XT = X.transpose(0, 2, 1)
        Iw = XT @ self.I_joint @ X
        Dw = XT @ self.D_joint @ X
        # N^w = C(I^w, V^w) - I^w ad(V^w)
        h = (Iw @ Vw[:, :, None])[:, :, 0]
        Nw = _fill(_CORIOLIS, h) - Iw @ _fill(_AD, Vw)
        # buoyancy: rho g V up (R_j^T e_z = X_j[:3, 2]) at the centre of buoyancy, joint frame
        u = X[:, :3, 2]
        f = np.concatenate([self.F_b[:, None] * u, np.cross(self.Fc_b, u)], axis=1)
        fw = (XT @ f[:, :, None])[:, :, 0]  # world wrench at the origin
        # subtree sums (composite) of all four at once, gathered per column
        Z = self.desc @ np.concatenate(
            [Iw.reshape(nj, 36), Nw.reshape(nj, 36), Dw.reshape(nj, 36), fw], axis=1
        )
        Z = Z[self.col_joint]
        n = Z.shape[0]
        Ic = Z[:, :36].reshape(n, 6, 6)
        Nc = Z[:, 36:72].reshape(n, 6, 6)
        Dc = Z[:, 72:108].reshape(n, 6, 6)
        JwT = Jw.T  # (n, 6)
        Jcol, dJcol = JwT[:, :, None], dJw.T[:, :, None]
        g -= np.einsum("ab,ab->a", JwT, Z[:, 108:])
        P = JwT @ (Ic @ Jcol)[:, :, 0].T  # [a, b] = J_a^T Ic_b J_b
        PD = JwT @ (Dc @ Jcol)[:, :, 0].T
        PC = JwT @ (Ic @ dJcol + Nc @ Jcol)[:, :, 0].T
        GH = np.concatenate(  # [Ic_a^T J_a, Nc_a^T J_a] (n, 12)
            [(Ic.transpose(0, 2, 1) @ Jcol)[:, :, 0], (Nc.transpose(0, 2, 1) @ Jcol)[:, :, 0]],
            axis=1,
        )
        PC2 = GH @ np.vstack([dJw, Jw])
        up = self.upper  # serial: every other pair has the joint of a deeper
        M_a = np.where(up, P, P.T)
        D_l = np.where(up, PD, PD.T)
        C_a = np.where(up, PC, PC2)
        return s * (M_rb + M_a), s * (C_rb + C_a), D_l, g
