"""M, C, D_L, g of eq. (1) in O(n^2) for long chains: composite (subtree-summed) 6x6 inertias
in the world frame, the hydrodynamic layer folded in as the rigid body is in the CRBA.

The NumPy backend of :class:`~eelume.model.vehicle.VehicleModel` sums the hydrodynamic layer
over the links, M_A = sum_k J_k^T M_A,k J_k with J_k the (6 x n) LOCAL Jacobian of link k: O(K
n^2) = O(n^3) for a snake of K ~ n links. Here (docs/control.md, section 11):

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

Two compiled variants (``VehicleModel(backend="compiled").composite_terms``, chosen by
:func:`compiled_composite_terms`) evaluate the per-joint work as generated code and keep only the
O(n^2) assembly (two BLAS products and a masked copy) in NumPy: :class:`MappedCompositeTerms` (a
free-flyer and axis-aligned revolute joints; code independent of n) and
:class:`CompiledCompositeTerms` (any serial chain; the recursion unrolled, code ~ n).

M, C, D_L, g are what the controller uses (d_N and the current's tau_current are not computed;
neither changes these four); they equal :meth:`VehicleModel.terms` to rounding
(tests/test_long_snake.py).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from eelume.errors import ParameterError

if TYPE_CHECKING:
    from eelume.model.vehicle import VehicleModel

__all__ = [
    "CompiledCompositeTerms",
    "CompositeTerms",
    "MappedCompositeTerms",
    "compiled_composite_terms",
    "mapped_support",
]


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
        # per joint, in its frame (the links summed): added mass, linear damping, buoyancy
        from eelume.model._compiled import joint_hydrodynamics

        I_a, D_s, F_b, Fc_b = joint_hydrodynamics(vm)
        self.F_b, self.Fc_b = F_b, Fc_b
        self.I_joint, self.D_joint = I_a, D_s
        self.joints = list(range(1, nj))
        # per step in few, batched operations (the step is dominated by NumPy's per-call cost):
        # [I_a; D_s] per joint (nj, 2, 6, 6); buoyancy f_j = Bm_j (R_j^T e_z) with the constant
        # Bm_j = [F_b I_3; S(Fc_b)] (nj, 6, 3), as f = [F_b u, Fc_b x u]
        self.ID_joint = np.stack([I_a, D_s], axis=1)
        Bm = np.zeros((nj, 6, 3))
        Bm[:, :3, :] = F_b[:, None, None] * np.eye(3)
        Bm[:, 3:, :] = np.cross(Fc_b[:, None, :], -np.eye(3)[None, :, :])  # S(Fc_b) = -(I x Fc_b)
        self.B_buoy = Bm
        self._JdJ = np.zeros((12, model.nv))  # [dJ^w; J^w], filled per step

    def terms(
        self, q: np.ndarray, v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(M, C, D_L, g) at (q, v), as ``VehicleModel.terms`` (module doc)."""
        model, data, vm = self.model, self.data, self.vm
        s = vm.inertia_scale
        M_rb = pin.crba(model, data, q)  # upper triangle (self.triu)
        C_rb = pin.computeCoriolisMatrix(model, data, q, v)
        g = pin.computeGeneralizedGravity(model, data, q).copy()
        pin.computeJointJacobiansTimeVariation(model, data, q, v)  # data.J, data.dJ
        Jw, dJw = data.J, data.dJ
        nj, n = model.njoints, model.nv
        # world <- joint: X_j = Ad(oMi_j^-1); world velocity V^w_j = sum of supporting columns
        X = np.array([oMi.actionInverse for oMi in data.oMi])  # (nj, 6, 6)
        XT = X.transpose(0, 2, 1)
        Vw = ((Jw * v) @ self.col_supports).T  # (nj, 6)
        IDw = XT[:, None] @ self.ID_joint @ X[:, None]  # [I^w_j, D^w_j] (nj, 2, 6, 6)
        Iw = IDw[:, 0]
        # N^w = C(I^w, V^w) - I^w ad(V^w)
        h = (Iw @ Vw[:, :, None])[:, :, 0]
        Nw = _fill(_CORIOLIS, h) - Iw @ _fill(_AD, Vw)
        # buoyancy: rho g V up (R_j^T e_z = X_j[:3, 2]) at the centre of buoyancy, joint frame;
        # world wrench at the origin fw = X_j^T f_j
        fw = (XT @ (self.B_buoy @ X[:, :3, 2:3]))[:, :, 0]
        # subtree sums (composite) of all four at once, gathered per column: rows of
        # col_supports = Desc[col_joint]
        Z = self.col_supports @ np.concatenate(
            [IDw.reshape(nj, 72), Nw.reshape(nj, 36), fw], axis=1
        )
        IDN = Z[:, :108].reshape(n, 3, 6, 6)  # [Ic, Dc, Nc] per column
        JwT = Jw.T  # (n, 6)
        Jcol = JwT[:, None, :, None]
        g -= np.einsum("ab,ab->a", JwT, Z[:, 108:])
        F = (IDN @ Jcol)[:, :, :, 0]  # [Ic J, Dc J, Nc J]_b (n, 3, 6)
        F[:, 2] += (IDN[:, 0] @ dJw.T[:, :, None])[:, :, 0]  # Ic dJ + Nc J
        P3 = JwT @ F.reshape(3 * n, 6).T  # [a, 3 b + i] = J_a^T F_{b, i}
        P, PD, PC = P3[:, 0::3], P3[:, 1::3], P3[:, 2::3]
        # [Ic_a^T J_a, Nc_a^T J_a] (n, 12) @ [dJ^w; J^w]
        GH = (IDN[:, 0::2].transpose(0, 1, 3, 2) @ Jcol)[:, :, :, 0].reshape(n, 12)
        JdJ = self._JdJ
        JdJ[:6], JdJ[6:] = dJw, Jw
        PC2 = GH @ JdJ
        # serial: the joint of b is the deeper one in the upper triangle (the free-flyer's
        # block, one joint, is symmetric); crba fills a <= b
        tri = self.triu
        MP = M_rb + P
        M = np.where(tri, MP, MP.T)
        D_l = np.where(tri, PD, PD.T)
        C_a = np.where(self.upper, PC, PC2)
        C = C_rb + C_a  # a new array: Pinocchio's data.C is reused by the next call
        if s != 1.0:
            M *= s
            C *= s
        return M, C, D_l, g


class CompiledCompositeTerms(CompositeTerms):
    """The same M, C, D_L, g with the per-joint work compiled (``VehicleModel(backend=
    "compiled")``): ONE generated function of (q, v) gives, per velocity column a of joint j,
    the world column c_a, its rate dc_a and the composite products F_a = Ic_j c_a, G_a = Ic_j
    dc_a + Bc_j c_a, H_a = Bc_j^T c_a, FD_a = Dc_j c_a, and g -- the O(n) recursion of
    :class:`eelume.model._compiled.SymbolicDynamics` (its per-body world inertias I_k, Coriolis
    operators B_k (rigid body as Pinocchio's computeCoriolisMatrix, added mass in Fossen's
    form), dampings D_k and wrenches, summed over subtrees), WITHOUT its O(n^2) assembly, so the
    generated code grows like n (n = 64: ~170 k instructions, ~0.5-1 min to compile with
    gcc -O1, once: the library is cached by eelume.codegen). The O(n^2) assembly is two BLAS
    products and a mask, as the NumPy class: for i an ancestor of (or the same joint as) j,
    M_ij = c_i^T F_j, C_ij = c_i^T G_j, C_ji = F_j^T dc_i + H_j^T c_i, D_ij = c_i^T FD_j.
    No Pinocchio call and no per-joint Python per step. Equal to :meth:`VehicleModel.terms` to
    rounding (tests/test_long_snake.py)."""

    #: the C compiler's optimisation flags of the generated library (None: the default, -O1
    #: or ``$EELUME_TPIC_CFLAGS``; the unrolled code is ~n long and compiles slowly at -O2)
    optimisation: tuple[str, ...] | None = None

    def __init__(self, vm: VehicleModel) -> None:
        super().__init__(vm)
        self.method = "unrolled"
        self._build_unrolled()

    def _build_unrolled(self) -> None:
        """The per-body recursion of SymbolicDynamics, unrolled (any serial chain)."""
        import casadi as ca

        vm = self.vm
        sd = _recursion_only(vm)
        model = vm.model
        Ic, Bc, Dc = sd._composite(sd.I), sd._composite(sd.Bm), sd._composite(sd.D)
        cols, dcols, F, G, H, FD = [], [], [], [], [], []
        for j in range(1, model.njoints):
            c, dc = sd.cols[j], sd.dcols[j]
            cols.append(c)
            dcols.append(dc)
            F.append(ca.mtimes(Ic[j], c))
            G.append(ca.mtimes(Ic[j], dc) + ca.mtimes(Bc[j], c))
            H.append(ca.mtimes(Bc[j].T, c))
            FD.append(ca.mtimes(Dc[j], c) if Dc[j] is not None else ca.SX.zeros(6, c.shape[1]))
        Fm, Hm, cm, dcm = (ca.horzcat(*x) for x in (F, H, cols, dcols))
        outputs = [
            ca.horzcat(Fm, ca.horzcat(*G), ca.horzcat(*FD)),  # (6, 3n): [F | G | FD]
            ca.vertcat(Fm, Hm),  # (12, n)
            ca.vertcat(dcm, cm),  # (12, n)
            sd._generalized(sd.w_g),  # g (n,)
        ]
        f = ca.Function(
            "composite_columns",
            [sd.kin.q, sd.kin.v, sd.params.sx],
            [ca.densify(o) for o in outputs],
            ["q", "v", "p"],
            ["FGD", "FH", "dcc", "g"],
        )
        self._bind(f, sd.params.values)

    def _bind(self, f: Any, p: np.ndarray) -> None:
        """Compile ``f(q, v, p) -> (FGD, FH, dcc, g)`` with the model's build, write its
        parameter input ``p`` (the model's numbers) once and view its outputs."""
        from eelume.codegen import BufferedFunction, compile_functions, default_flags

        opt = self.optimisation
        flags = None if opt is None else default_flags(None, opt)
        compiled = compile_functions(f, self.vm.build, flags, what="composite_terms")
        self.build = compiled.build  # the build actually used ("function" if auto fell back)
        self._call = BufferedFunction(compiled.function)
        self._call.args[2][:] = p
        n = self.model.nv
        res = self._call.res
        # views of the output buffers (column-major): [F | G | FD] as (3, 6, n), the columns
        # c^T (n, 6), [F; H]^T (n, 12) and [dc; c] (12, n)
        self._FGD3 = res[0].reshape(3, n, 6).transpose(0, 2, 1)
        self._FHT = res[1].reshape(n, 12)
        self._dcc = res[2].reshape(n, 12).T
        self._cwT = self._dcc[6:].T
        self._g = res[3]
        self._lower = ~self.upper  # the joint of row a is the deeper one
        self._other = np.empty((3, n, n))  # the lower triangles' sources, per call
        arm = self.vm.inertia_scale * np.asarray(self.model.armature, dtype=float)
        self._armature = arm if np.any(arm) else None

    def terms(
        self, q: np.ndarray, v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(M, C, D_L, g) at (q, v), as ``VehicleModel.terms`` (class doc). The assembly: one
        batched product c^T [F | G | FD] into a fresh (3, n, n) array (its upper triangles are
        M, C, D_L), one product [F; H]^T [dc; c] (the lower triangle of C) and one masked copy
        of the lower triangles (M and D_L: the transposes); M, C, D_L are its three slices."""
        call = self._call
        call.args[0][:] = q
        call.args[1][:] = v
        call()
        out = np.matmul(self._cwT, self._FGD3)  # [c_a^T F_b | c_a^T G_b | c_a^T FD_b]
        other = self._other
        np.matmul(self._FHT, self._dcc, out=other[1])
        other[0::2] = out[0::2].transpose(0, 2, 1)  # M, D_L: symmetric
        np.copyto(out, other, where=self._lower)
        M, C, D = out
        if self._armature is not None:
            M.flat[:: M.shape[0] + 1] += self._armature
        return M, C, D, self._g.copy()


def _recursion_only(vm: VehicleModel) -> Any:
    """:class:`~eelume.model._compiled.SymbolicDynamics` of ``vm`` up to its per-body SX terms
    (world columns, inertias, Coriolis operators, dampings, wrenches: O(n)); its O(n^2) SX
    assembly of the nv x nv matrices is skipped (that is what makes the whole-terms code of a
    long snake ~100x larger)."""
    from eelume.model._compiled import SymbolicDynamics

    class RecursionOnly(SymbolicDynamics):
        def _assemble(self) -> Any:
            return None

    return RecursionOnly(vm)


#: The optimisation flags of :class:`MappedCompositeTerms`' library (its ``optimisation``).
MAPPED_FLAGS: tuple[str, ...] = ("-O3", "-march=native")

_REVOLUTE_AXES = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}


def mapped_support(vm: VehicleModel) -> str | None:
    """Why :class:`MappedCompositeTerms` cannot take ``vm``'s model, or None if it can: a
    free-flyer (joint 1) followed by one serial chain of axis-aligned revolute joints (joint j's
    parent is j - 1, one angle each)."""
    model = vm.model
    if model.njoints < 3 or model.joints[1].shortname() != "JointModelFreeFlyer":
        return "joint 1 is not a free-flyer followed by joints"
    for j in range(2, model.njoints):
        kind = model.joints[j].shortname()
        if kind not in _REVOLUTE_AXES:
            return f"joint {model.names[j]!r} is a {kind}, not an axis-aligned revolute joint"
        if model.parents[j] != j - 1:
            return f"joint {model.names[j]!r} is not the child of joint {j - 1}"
    return None


class MappedCompositeTerms(CompiledCompositeTerms):
    """:class:`CompiledCompositeTerms` for a free-flyer and a serial chain of revolute joints
    (:func:`mapped_support`) with generated code of a size INDEPENDENT of n, in the free-flyer
    root's frame (as :class:`eelume.model._compiled.SymbolicDynamics`: the root's placement is
    the identity, its column c_1 = 1 and dc_1 = ov_1 x with ov_1 = zeta; only the loads'
    directions are rotated into it; M, C, D_L, g are the same in any such frame). Two passes of
    one per-joint SX function each (CasADi ``mapaccum``): down the chain, the joint's
    kinematics (R_j = R_{j-1} R0_j Rot(a_j, q_j), p_j = p_{j-1} + R_{j-1} t0_j, the column
    c_j = [p_j x w_j; w_j] with w_j = R_{j-1} R0_j a_j, ov_j = ov_{j-1} + c_j v_j,
    dc_j = ov_j x c_j; the root a step of axis 0) and then its body's terms
    (:func:`eelume.model._compiled.body_terms`, the one implementation SymbolicDynamics also
    calls: inertia, Coriolis operator, damping, loads' wrench; the constants of
    :func:`eelume.model._compiled.joint_bodies`, links summed in the joint frame, are data of
    the map); up the chain, the subtree sum (symmetric inertia and damping as triangles) and
    the column products F, G, H, FD of :class:`CompiledCompositeTerms`. The unrolled
    recursion's code at n = 64 is ~170 k instructions (1-2 MB of machine code, streamed from
    memory on every call); this one (~2 k instructions a joint) stays in the caches."""

    #: -O3: the mapped code is small (~3 k instructions at any n) and compiles in ~1 s; its
    #: call at n = 64 is ~1/3 faster than at the default -O1 (docs/performance.md)
    optimisation: tuple[str, ...] | None = MAPPED_FLAGS

    def __init__(self, vm: VehicleModel) -> None:
        CompositeTerms.__init__(self, vm)
        self.method = "mapped"
        why = mapped_support(vm)
        if why is not None:
            raise ParameterError(f"MappedCompositeTerms: model {vm.model.name!r}: {why}")
        import casadi as ca

        from eelume.model._compiled import joint_bodies, symbolic_bodies

        model = vm.model
        nj, n = model.njoints, model.nv
        N = nj - 2  # the revolute joints 2 .. nj - 1

        # ---- the bodies' constants: data of the map, one layout for all joints
        # the inertia scale applied to the numbers (no multiplication in the map)
        bodies, directions = joint_bodies(vm)
        bodies = [b.scaled(vm.inertia_scale) for b in bodies]
        body, consts, cst = symbolic_bodies(bodies)
        nd = len(directions)
        down = _mapped_down(body, consts, nd)
        root, v1 = _mapped_root(directions)
        up, root_column = _mapped_up(v1)
        par = _joint_constants(model)
        # ---- one MX function of (q, v)
        qm, vm_ = ca.MX.sym("q", model.nq), ca.MX.sym("v", n)
        st0, dC1, U = root(qm[3:7], vm_[0:6])
        QV = ca.horzcat(ca.MX.zeros(2, 1), ca.vertcat(qm[7:].T, vm_[6:].T))  # (2, N + 1)
        data = ca.MX.sym("p", *cst.shape)  # the bodies' numbers: an input, not code
        _, Y, T = down.mapaccum("composite_down_acc", N + 1)(
            st0, QV, ca.DM(par), ca.repmat(U, 1, N + 1), data
        )
        rev = list(range(N, 0, -1))  # the revolute joints, deepest first
        back = list(range(N - 1, -1, -1))
        sums, Fj, Gj, Hj, FDj, gj = up.mapaccum("composite_up_acc", N)(
            ca.MX.zeros(84, 1), T[:, rev], Y[0:6, rev], Y[6:12, rev]
        )
        F1, G1, H1, FD1, g1 = root_column(sums[:, N - 1], T[:, 0], vm_[0:6])
        Fm, Gm, Hm, FDm = (
            ca.horzcat(a, b[:, back]) for a, b in ((F1, Fj), (G1, Gj), (H1, Hj), (FD1, FDj))
        )
        cm = ca.horzcat(ca.DM.eye(6), Y[0:6, 1:])
        dcm = ca.horzcat(dC1, Y[6:12, 1:])
        f = ca.Function(
            "composite_columns_mapped",
            [qm, vm_, data],
            [
                ca.densify(ca.horzcat(Fm, Gm, FDm)),
                ca.densify(ca.vertcat(Fm, Hm)),
                ca.densify(ca.vertcat(dcm, cm)),
                ca.densify(ca.vertcat(g1, gj[:, back].T)),
            ],
            ["q", "v", "p"],
            ["FGD", "FH", "dcc", "g"],
        )
        self._bind(f, np.asarray(cst, dtype=float).ravel(order="F"))


# The four parts of MappedCompositeTerms' generated function (its class doc), built in this order.
def _mapped_down(body: Any, consts: Any, nd: int) -> Any:
    """The SX function of one step down the chain: a revolute joint's kinematics, then its
    body's terms (:func:`eelume.model._compiled.body_terms` of the symbolic ``body`` and its
    numbers ``consts``; the ``nd`` loads' directions u in the root's frame an input)."""
    import casadi as ca

    from eelume.model._compiled import body_terms, motion_cross
    from eelume.symbolic_linalg import skew
    from tasks.kinematics import Placement

    SX = ca.SX
    u = SX.sym("u", 3, nd)  # the loads' directions in the root's frame
    # ---- one step down the chain: a revolute joint's kinematics, then its body's terms.
    # R_j = R_{j-1} R0_j Rot(a_j, q_j), p_j = p_{j-1} + R_{j-1} t0_j, c_j = [p_j x w_j; w_j]
    # with w_j = R_{j-1} R0_j a_j, ov_j = ov_{j-1} + c_j v_j, dc_j = ov_j x c_j; the root
    # is a step of axis 0 (R0 = 1, t0 = 0: its placement and velocity pass unchanged)
    R, p, ov = SX.sym("R", 3, 3), SX.sym("p", 3), SX.sym("ov", 6)
    qv, R0, t0, ax = SX.sym("qv", 2), SX.sym("R0", 3, 3), SX.sym("t0", 3), SX.sym("a", 3)
    cq, sq = ca.cos(qv[0]), ca.sin(qv[0])
    Rot = cq * SX.eye(3) + sq * skew(ax) + (1 - cq) * ca.mtimes(ax, ax.T)
    RR0 = ca.mtimes(R, R0)
    Rj, pj = ca.mtimes(RR0, Rot), p + ca.mtimes(R, t0)
    wj = ca.mtimes(RR0, ax)
    cj = ca.vertcat(ca.cross(pj, wj), wj)
    ovj = ov + cj * qv[1]
    t = body_terms(Placement(Rj, pj), ovj, body, [u[:, k] for k in range(nd)], 1.0)
    D = t.D if t.D is not None else SX.zeros(6, 6)
    down = ca.Function(
        "composite_down",
        [ca.vertcat(ca.vec(R), p, ov), qv, ca.vertcat(ca.vec(R0), t0, ax), ca.vec(u), consts],
        ca.cse(
            [
                ca.vertcat(ca.vec(Rj), pj, ovj),
                ca.vertcat(cj, ca.mtimes(motion_cross(ovj), cj)),
                ca.vertcat(_triangle(t.I), ca.vec(t.B), _triangle(D), t.w),  # (84,)
            ]
        ),
    )
    return down


def _mapped_root(directions: list[np.ndarray]) -> tuple[Any, Any]:
    """(root, v1): the SX function of the free-flyer (joint 1: the identity placement,
    ov_1 = zeta, the loads' world ``directions`` rotated into the root's frame) and its
    symbolic twist v1 (the root column's input too)."""
    import casadi as ca

    from eelume.model._compiled import motion_cross
    from eelume.symbolic_linalg import quat_to_rotation

    SX = ca.SX
    quat, v1 = SX.sym("quat", 4), SX.sym("v1", 6)
    Rt = quat_to_rotation(quat[0], quat[1], quat[2], quat[3]).T
    root = ca.Function(
        "composite_root",
        [quat, v1],
        [
            ca.vertcat(ca.vec(SX.eye(3)), SX.zeros(3), v1),
            ca.densify(motion_cross(v1)),
            ca.vertcat(*[ca.mtimes(Rt, SX(ca.DM(d))) for d in directions]),
        ],
    )
    return root, v1


def _mapped_up(v1: Any) -> tuple[Any, Any]:
    """(up, root_column): the SX functions of one step up the chain (the subtree sum, then the
    column products F, G, H, FD and the generalized load) and of the root's six columns at the
    root's twist ``v1``."""
    import casadi as ca

    from eelume.model._compiled import _symmetric, motion_cross

    SX = ca.SX
    acc, x = SX.sym("acc", 84), SX.sym("x", 84)
    comp = acc + x
    Ic, Bc = _symmetric(comp[0:21], 6), ca.reshape(comp[21:57], 6, 6)
    Dc, Wc = _symmetric(comp[57:78], 6), comp[78:84]

    def products(c: Any, dc: Any) -> list[Any]:
        return [
            ca.mtimes(Ic, c),
            ca.mtimes(Ic, dc) + ca.mtimes(Bc, c),
            ca.mtimes(Bc.T, c),
            ca.mtimes(Dc, c),
            ca.mtimes(c.T, Wc),
        ]

    c6, dc6 = SX.sym("c", 6), SX.sym("dc", 6)
    up = ca.Function("composite_up", [acc, x, c6, dc6], ca.cse([comp, *products(c6, dc6)]))
    root_column = ca.Function(
        "composite_root_column",
        [acc, x, v1],
        [ca.densify(y) for y in products(SX.eye(6), motion_cross(v1))],
    )
    return up, root_column


def _joint_constants(model: Any) -> np.ndarray:
    """(15, N + 1) per joint: R0 (column-major), t0 and the axis; the root's column is
    (1, 0, 0)."""
    nj = model.njoints
    N = nj - 2
    par = np.zeros((15, N + 1))
    par[0:9, 0] = np.eye(3).ravel()
    for j in range(2, nj):
        M0 = model.jointPlacements[j]
        axis = np.zeros(3)
        axis[_REVOLUTE_AXES[model.joints[j].shortname()]] = 1.0
        par[:, j - 1] = np.concatenate(
            [np.asarray(M0.rotation).ravel("F"), np.asarray(M0.translation), axis]
        )
    return par


def _triangle(A: Any) -> Any:
    """The upper triangle of a symmetric 6x6 SX, column by column (as
    :func:`eelume.model._compiled._symmetric` reads it)."""
    import casadi as ca

    return ca.vertcat(*[A[: b + 1, b] for b in range(6)])


def compiled_composite_terms(vm: VehicleModel) -> CompiledCompositeTerms:
    """The compiled composite terms of ``vm``: :class:`MappedCompositeTerms` (code independent
    of n) where :func:`mapped_support` allows it, else the unrolled
    :class:`CompiledCompositeTerms` (code ~ n); ``.method`` says which."""
    return MappedCompositeTerms(vm) if mapped_support(vm) is None else CompiledCompositeTerms(vm)
