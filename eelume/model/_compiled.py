"""The compiled backend of :class:`~eelume.model.VehicleModel`.

What only the compiled backend needs lives here (the NumPy backend, the readable oracle, is in
:mod:`eelume.model.vehicle`; the compiled allocator is :mod:`eelume.model._compiled_allocation`):

* :class:`SymbolicDynamics` -- every term of eq. (1) as CasADi SX of symbolic (q, v)
  (``VehicleModel.symbolic()`` returns it; the compiled controller and the compiled RKMK4 step of
  :mod:`eelume.sim._compiled` trace it);
* :class:`CompiledDynamics` -- ``VehicleModel(backend="compiled")``: the terms, zeta_dot and the
  forward dynamics of eq. (1) as generated C code (:mod:`eelume.codegen`).

The ``pin`` wheel has no ``pinocchio.casadi``, so :class:`SymbolicDynamics` rebuilds every term of
:meth:`VehicleModel.terms` from the Pinocchio model (``jointPlacements``, ``inertias``,
``parents``, joint types, ``armature``) and the hydrodynamic parameters, with the world
placements of :class:`tasks.kinematics.SymbolicKinematics`. The result equals the NumPy model to
rounding (tests/test_model_backends.py: ~1e-12 relative).

Method: composite-body recursions in one fixed COMMON frame (the Jacobian column c_j of
joint j in it is the same for every body it moves), so that every term costs O(n^2) SX
operations on a chain instead of the O(K n^2) of sum_k J_k^T X_k J_k. "World" below means that
common frame: the free-flyer root's frame at the current instant when the model has one
(``SymbolicKinematics.root_placements``: the placements then hold no product with the root's
pose, the root's column is the identity and its inertia a constant; only gravity, buoyancy and
the current are rotated into it), else the world frame. M, C, D_L and the generalized forces
are the same in any such frame (spatial cross products are frame-covariant):

* c_j = oX_j S_j (6 x nv_j), ov_j = ov_parent + c_j v_j (spatial velocity),
  dc_j = ov_j x c_j (time derivative of the column in the inertial frame);
* per body k, world 6x6 "inertias" I_k = s (I_RB,k + sum M_A,link), their Coriolis operators
  B_k (Pinocchio's computeCoriolisMatrix: B_RB(I, v) = 1/2 (v x* I - I v x + (I v) xbar); the
  added mass in Fossen's form, which in world coordinates reads B_A = (M_A v) xbar - M_A v x),
  linear damping D_k and world wrenches (gravity - buoyancy, -d_N, tau_current, thrusters).
  The first four are :func:`body_terms` of the body's placement, spatial velocity and constants
  (:func:`joint_bodies`: the links of a joint summed in its frame), the one implementation that
  :class:`eelume.model.composite.MappedCompositeTerms` maps over long chains;
* composites over subtrees Ic_j, Bc_j, Dc_j, W_j; then for i an ancestor of (or equal to) j:
  M_ij = c_i^T Ic_j c_j, C_ij = c_i^T (Ic_j dc_j + Bc_j c_j), C_ji = c_j^T (Ic_j dc_i + Bc_j c_i),
  D_ij = c_i^T Dc_j c_j, and a generalized force sum_k J_k^T w_k = [c_j^T W_j]_j.

Spatial vectors are Pinocchio's: motions [v; w], forces [f; m]. (v x) m = [w x m_v + v x m_w;
w x m_w]; (v x*) = -(v x)^T; (f xbar) v = v x* f.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from eelume.codegen import BufferedFunction, compile_functions
from eelume.errors import ModelFileError
from eelume.library_index import stored
from eelume.model.hydro_params import MatrixDrag, SlenderCylinder
from eelume.parameters import ParameterLayout, Parameters
from eelume.symbolic_linalg import cholesky_solve, motion_cross, skew
from tasks.kinematics import Placement, SymbolicKinematics

__all__ = [
    "BodyTerms",
    "CompiledDynamics",
    "JointBody",
    "SymbolicDynamics",
    "SymbolicTerms",
    "body_terms",
    "joint_bodies",
    "joint_hydrodynamics",
    "model_parameters",
    "model_structure",
    "motion_cross",
    "symbolic_bodies",
]


def _force_bar(f: ca.SX) -> ca.SX:
    """6x6 matrix of v -> v x* f (Fossen's C(nu) with a = f)."""
    Sl, Sa = skew(f[0:3]), skew(f[3:6])
    Z = ca.SX.zeros(3, 3)
    return ca.vertcat(ca.horzcat(Z, -Sl), ca.horzcat(-Sl, -Sa))


def _inv_motion_world(P: Placement) -> ca.SX:
    """oX^-1 (6x6): world motion -> local [R^T (v - p x w); R^T w]."""
    Rt, p = P.R.T, P.p
    Z = ca.SX.zeros(3, 3)
    return ca.vertcat(ca.horzcat(Rt, -ca.mtimes(Rt, skew(p))), ca.horzcat(Z, Rt))


def _local_to_world_wrench(P: Placement, w: ca.SX) -> ca.SX:
    f = ca.mtimes(P.R, w[0:3])
    m = ca.mtimes(P.R, w[3:6])
    return ca.vertcat(f, ca.cross(P.p, f) + m)


def _sx(x: Any) -> ca.SX:
    """An SX of ``x``: SX expressions as they are, numbers as constants (folded into the code)."""
    return x if isinstance(x, ca.SX) else ca.SX(ca.DM(np.asarray(x, dtype=float)))


def _scaled(A: Any, s: float) -> Any:
    """s A: SX as SX, numbers as numbers (so that they stay constants of the code)."""
    return s * A if isinstance(A, ca.SX) else s * np.asarray(A, dtype=float)


def _rotated(R: ca.SX, A: Any, symmetric: bool | None = None) -> ca.SX:
    """R A R^T for a 3x3 A (numbers: constants of the code; or SX); a symmetric A gives a
    symmetric result, each entry once. ``symmetric``: whether A is (None: checked, numbers)."""
    if symmetric is None:
        symmetric = bool(np.array_equal(A, A.T))
    Y = ca.mtimes(R, _sx(A))
    if not symmetric:
        return ca.mtimes(Y, R.T)
    out = ca.SX.zeros(3, 3)
    for a in range(3):
        for b in range(a, 3):
            out[a, b] = ca.dot(Y[a, :].T, R[b, :].T)
            out[b, a] = out[a, b]
    return out


def _sym(A: ca.SX) -> ca.SX:
    """A + A^T of a 3x3 SX, each off-diagonal entry formed once."""
    out = ca.SX.zeros(3, 3)
    for a in range(3):
        for b in range(a, 3):
            out[a, b] = A[a, b] + A[b, a]
            out[b, a] = out[a, b]
    return out


def _world_matrix(P: Placement, A: Any) -> ca.SX:
    """X^-T A X^-1: a local symmetric 6x6 force-per-motion matrix A (added mass, damping;
    motions [v; w], forces [f; m]) in world coordinates, X = oX the motion transform of the
    placement P = (R, p).

    Blockwise, with S = S(p) and Bab = R Aab R^T: W11 = B11, W12 = B12 - W11 S,
    W21 = W12^T, W22 = B22 + S B12 + (S B12)^T - S W11 S, so every symmetric block is formed
    once: the product X^-T A X^-1 of 6x6 SX matrices without the repeats
    (tests/test_model_backends.py). A: numbers (constants of the generated code: their zeros
    vanish from it) or SX (the data of a mapped per-joint function)."""
    if isinstance(A, ca.SX):
        sym_off: bool | None = False
    else:
        A = np.asarray(A, dtype=float)
        sym_off = None  # the constant block checked
    R, S = P.R, skew(P.p)
    W11 = _rotated(R, A[:3, :3], True)
    B12 = _rotated(R, A[:3, 3:], sym_off)
    B22 = _rotated(R, A[3:, 3:], True)
    W12 = B12 - ca.mtimes(W11, S)
    SW = ca.mtimes(S, W11)
    W22 = B22 + _sym(ca.mtimes(S, B12)) - ca.mtimes(SW, S)
    out = ca.vertcat(ca.horzcat(W11, W12), ca.horzcat(W12.T, W22))
    for a in range(3):  # - S W11 S is symmetric: mirror its upper triangle
        for b in range(a + 1, 3):
            out[3 + b, 3 + a] = out[3 + a, 3 + b]
    return out


def _world_inertia(P: Placement, mass: Any, lever: Any, inertia: Any) -> ca.SX:
    """A rigid body's spatial inertia (Pinocchio's parameters: mass m, centre of mass c,
    rotational inertia I_c about it, all LOCAL; numbers or SX) in world coordinates from its
    world parameters, c_w = R c + p and I_w = R I_c R^T, as Pinocchio's ``Inertia.se3Action``:
    [[m 1, -m S(c_w)], [m S(c_w), I_w + m (|c_w|^2 1 - c_w c_w^T)]]."""
    m = mass
    cw = P.act(_sx(lever))
    Iw = _rotated(P.R, inertia, symmetric=True)
    Sc = skew(m * cw)
    cc = ca.dot(cw, cw)
    low = ca.SX.zeros(3, 3)
    for a in range(3):
        for b in range(a, 3):
            low[a, b] = Iw[a, b] + m * ((cc if a == b else 0.0) - cw[a] * cw[b])
            low[b, a] = low[a, b]
    return ca.vertcat(ca.horzcat(m * ca.SX.eye(3), -Sc), ca.horzcat(Sc, low))


def _symmetric(x: Any, n: int) -> Any:
    """The symmetric n x n matrix whose upper triangle (column by column) is ``x``."""
    out = ca.SX.zeros(n, n) if isinstance(x, ca.SX) else np.zeros((n, n))
    k = 0
    for b in range(n):
        for a in range(b + 1):
            out[a, b] = x[k]
            out[b, a] = x[k]
            k += 1
    return out


@dataclass(frozen=True)
class JointBody:
    """The constants of the body carried by one joint, in the joint's LOCAL frame (motions
    [v; w], forces [f; m]), as :func:`body_terms` takes them: numbers (``joint_bodies``:
    :class:`SymbolicDynamics` folds them into its code) or SX symbols of the same layout
    (:func:`symbolic_bodies`: the data of a per-joint function mapped over a chain,
    :class:`eelume.model.composite.MappedCompositeTerms`).

    ``mass``, ``lever``, ``inertia``: Pinocchio's (m [kg], c [m], I_c [kg m^2] about c);
    ``added_mass``, ``damping``: the hydrodynamic links' M_A and D_L summed in the joint frame
    (sum X^T A X, X the joint -> link motion transform; symmetric), None where the model has
    none;
    ``loads``: point forces of fixed world directions (``joint_bodies``' directions), each as
    (F, F c): the force F u [N] at the point c [m] (gravity and buoyancy, summed)."""

    mass: Any
    lever: Any
    inertia: Any
    added_mass: Any | None
    damping: Any | None
    loads: tuple[tuple[Any, Any], ...]

    def scaled(self, s: float) -> JointBody:
        """The body with its inertia scaled by s (``inertia_scale``: mass, rotational inertia
        and added mass; not the damping or the loads, as the NumPy model)."""
        if s == 1.0:
            return self
        added = None if self.added_mass is None else _scaled(self.added_mass, s)
        return dataclasses.replace(
            self, mass=s * self.mass, inertia=_scaled(self.inertia, s), added_mass=added
        )


def symbolic_bodies(bodies: list[JointBody]) -> tuple[JointBody, ca.SX, np.ndarray]:
    """(one :class:`JointBody` of SX symbols standing for each of ``bodies``, the vector x of
    its symbols, the data: column k the values of x for ``bodies[k]``). An entry that is zero
    in every body is a structural zero of the symbolic body (so the generated code of a function
    of it -- mapped over the bodies -- omits what it multiplies); a symmetric matrix is stored
    as its upper triangle. The bodies must have the same layout (None fields, load count)."""
    first = bodies[0]
    symbols: list[ca.SX] = []  # the entries of x
    values: list[np.ndarray] = []  # their values, one per body

    def field(get: Any, symmetric: bool = False) -> Any:
        """The symbolic field of ``get(body)`` (numbers of the same shape in every body)."""
        vals = np.stack([np.asarray(get(b), dtype=float) for b in bodies])  # (K, *shape)
        shape = vals.shape[1:]
        mask = (vals != 0.0).any(axis=0)
        if symmetric:
            mask = np.triu(mask | mask.T)
        flat = vals.reshape(len(bodies), -1)
        positions = np.flatnonzero(mask)
        values.extend(flat[:, k] for k in positions)
        syms = [ca.SX.sym(f"body_{len(symbols) + k}") for k in range(positions.size)]
        symbols.extend(syms)
        if not shape:
            return syms[0] if syms else 0.0
        out = ca.SX.zeros(shape[0], shape[1] if len(shape) == 2 else 1)
        for k, x in zip(positions, syms, strict=True):
            a, b = divmod(int(k), shape[1]) if len(shape) == 2 else (int(k), 0)
            out[a, b] = x
            if symmetric:
                out[b, a] = x
        return out

    mass = field(lambda b: b.mass)
    lever = field(lambda b: b.lever)
    inertia = field(lambda b: b.inertia, symmetric=True)
    added = None
    if first.added_mass is not None:
        added = field(lambda b: b.added_mass, symmetric=True)
    damping = None
    if first.damping is not None:
        damping = field(lambda b: b.damping, symmetric=True)
    loads = tuple(
        (field(lambda b, k=k: b.loads[k][0]), field(lambda b, k=k: b.loads[k][1]))
        for k in range(len(first.loads))
    )
    body = JointBody(mass, lever, inertia, added, damping, loads)
    x = ca.vertcat(*symbols) if symbols else ca.SX(0, 1)
    data = np.array(values).reshape(len(values), len(bodies))
    return body, x, data


def joint_hydrodynamics(vm: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(M_A, D_L, F_b, F_b c_b) per joint (index = joint id), the hydrodynamic links of each
    joint summed in its LOCAL frame: added mass and linear damping sum X^T A X (X the joint ->
    link motion transform; zeros where ``hydrodynamics`` / ``linear_damping`` is off;
    symmetrised exactly, as the NumPy model symmetrises its sums J^T A J), the buoyancy
    rho g V [N] and its moment arm sum rho g V_k c_k [N m] (c_k the centre of buoyancy in the
    joint frame)."""
    model = vm.model
    nj = model.njoints
    MA, DL = np.zeros((nj, 6, 6)), np.zeros((nj, 6, 6))
    F_b, Fc_b = np.zeros(nj), np.zeros((nj, 3))
    if vm.hydro is None:
        return MA, DL, F_b, Fc_b
    fluid = vm.hydro.fluid
    for k, fid in enumerate(vm.link_frame_ids):
        frame = model.frames[fid]
        X = frame.placement.inverse().action  # joint -> link motion transform
        j = frame.parentJoint
        for out, A, on in (
            (MA, vm._MA[k], vm.hydrodynamics),
            (DL, vm._DL[k], vm.hydrodynamics and vm.linear_damping),
        ):
            if on:
                W = X.T @ A @ X
                out[j] += 0.5 * (W + W.T)  # as the NumPy model's sym(J^T A J)
        F = fluid.density * fluid.gravity * vm._volume[k]
        F_b[j] += F
        Fc_b[j] += F * frame.placement.act(vm._cob[k])
    return MA, DL, F_b, Fc_b


def joint_bodies(vm: Any) -> tuple[list[JointBody], list[np.ndarray]]:
    """(the :class:`JointBody` of joints 1, 2, ... (item j - 1: joint j), the world directions
    of their loads). Gravity m a_0 (a_0 = -``model.gravity``) at the centre of mass and buoyancy
    rho g V up (world z) at the centres of buoyancy; when a_0 is vertical (the usual case) the
    two are ONE load per joint along z, F = m a_0z - rho g V (the net weight)."""
    model = vm.model
    MA, DL, F_b, Fc_b = joint_hydrodynamics(vm)
    a0 = -np.asarray(model.gravity.linear, dtype=float)  # Pinocchio's a_0 = -gravity
    up = np.array([0.0, 0.0, 1.0])
    vertical = a0[0] == 0.0 and a0[1] == 0.0
    directions = [up] if vertical else [a0, up]
    added = vm.hydro is not None and vm.hydrodynamics
    damped = added and vm.linear_damping
    bodies: list[JointBody] = []
    for j in range(1, model.njoints):
        inertia = model.inertias[j]
        m, c = float(inertia.mass), np.asarray(inertia.lever, dtype=float)
        if vertical:
            loads: tuple[tuple[Any, Any], ...] = ((m * a0[2] - F_b[j], m * a0[2] * c - Fc_b[j]),)
        else:
            loads = ((m, m * c), (-F_b[j], -Fc_b[j]))
        bodies.append(
            JointBody(
                m,
                c,
                np.asarray(inertia.inertia, dtype=float),
                MA[j] if added else None,
                DL[j] if damped else None,
                loads,
            )
        )
    return bodies, directions


def model_parameters(vm: Any) -> list[tuple[str, Any, bool, bool]]:
    """Every number of the compiled model ``vm`` (a VehicleModel), as blocks (name, value,
    symmetric, dense) of its parameter vector (:mod:`eelume.parameters`): THE numbers
    :class:`SymbolicDynamics` traces with (it reads no other), so a model with other numbers of
    the same structure (:func:`model_structure`) uses the same generated code.

    * ``joint<j>.mass``, ``.lever``, ``.inertia``, ``.added_mass``, ``.damping``,
      ``.load<k>.force``, ``.load<k>.moment`` -- the :class:`JointBody` of joint j
      (:func:`joint_bodies`) with ``inertia_scale`` applied (mass, rotational inertia, added
      mass), in the joint's LOCAL frame [kg, m, kg m^2, N s/m, N, N m];
    * ``armature`` -- the scaled joint armature (nv,) [kg m^2], when the model has one;
    * ``current`` -- the fluid current (world, [m/s]), when it is nonzero;
    * ``link.<name>.linear_damping`` -- D_L,k (LOCAL 6x6) where the damping or the current uses
      it; ``link.<name>.added_mass`` -- s M_A,k where the current uses it;
      ``link.<name>.drag`` -- the nonlinear drag coefficients (:func:`_drag_wrench`): a slender
      cylinder's (-1/2 rho pi r^2 C_d,surge [kg/m], -1/2 rho pi L r^4 C_d,roll [kg m^2],
      rho r C_d,cross [kg/m^3], L [m]), a matrix drag's d (6,)."""
    model = vm.model
    s = vm.inertia_scale
    out: list[tuple[str, Any, bool, bool]] = []
    bodies, _ = joint_bodies(vm)
    for j, body in enumerate(bodies, start=1):
        b = body.scaled(s)
        out += [
            (f"joint{j}.mass", b.mass, False, False),
            (f"joint{j}.lever", b.lever, False, False),
            (f"joint{j}.inertia", b.inertia, True, False),
        ]
        if b.added_mass is not None:
            out.append((f"joint{j}.added_mass", b.added_mass, True, False))
        if b.damping is not None:
            out.append((f"joint{j}.damping", b.damping, True, False))
        for k, (F, Fc) in enumerate(b.loads):
            out += [(f"joint{j}.load{k}.force", F, False, False)]
            out += [(f"joint{j}.load{k}.moment", Fc, False, False)]
    arm = np.asarray(model.armature, dtype=float)
    if np.any(arm):
        out.append(("armature", s * arm, False, False))
    if vm.hydro is None or not vm.hydrodynamics:
        return out
    fluid = vm.hydro.fluid
    current = np.asarray(fluid.current, dtype=float)
    has_current = bool(np.any(current))
    if has_current:
        out.append(("current", current, False, True))
    rho = float(fluid.density)
    for idx, name in enumerate(vm.link_names):
        if vm.linear_damping or has_current:
            out.append((f"link.{name}.linear_damping", vm._DL[idx], False, False))
        if has_current:
            out.append((f"link.{name}.added_mass", s * vm._MA[idx], False, False))
        if vm.nonlinear_drag:
            shape = vm.hydro.links[name].shape
            if isinstance(shape, MatrixDrag):
                coef = np.asarray(shape.quadratic_damping, dtype=float)
            else:
                L, r = float(shape.length), float(shape.radius)
                coef = np.array(
                    [
                        -0.5 * rho * np.pi * r**2 * shape.drag_surge,
                        -0.5 * rho * np.pi * L * r**4 * shape.drag_roll,
                        rho * r * shape.drag_cross,
                        L,
                    ]
                )
            out.append((f"link.{name}.drag", coef, False, True))
    return out


def model_structure(vm: Any) -> str:
    """A digest of everything the compiled model's generated code depends on besides its
    numbers (:func:`model_parameters`): the kinematic tree (joint types, parents, placements,
    frames), the links and thrusters, the switches, the crossflow points, the direction of
    gravity when it is not vertical, and the layout (names, shapes, sparsity) of the numbers.
    Two models with the same digest share their compiled functions (:func:`eelume.codegen.memo`)."""
    model = vm.model
    h = hashlib.sha256()

    def put(*items: Any) -> None:
        for x in items:
            h.update(np.asarray(x).tobytes() if isinstance(x, np.ndarray) else repr(x).encode())
            h.update(b"\0")

    put(model.nq, model.nv, model.njoints, list(model.parents))
    for j in range(1, model.njoints):
        joint = model.joints[j]
        kind = joint.shortname()
        put(kind, joint.idx_q, joint.idx_v, np.asarray(model.jointPlacements[j].homogeneous))
        if kind in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
            put(np.asarray(joint.extract().axis, dtype=float))
    for frame in model.frames:
        put(frame.name, frame.parentJoint, str(frame.type), np.asarray(frame.placement.homogeneous))
    a0 = -np.asarray(model.gravity.linear, dtype=float)
    put("vertical" if a0[0] == 0.0 and a0[1] == 0.0 else a0)
    put(vm.hydro is not None, vm.hydrodynamics, vm.linear_damping, vm.nonlinear_drag)
    put(list(vm.link_frame_ids), list(vm.thruster_frame_ids), vm.joint_actuator_v, vm.n_u)
    if vm.hydro is not None:
        put([type(vm.hydro.links[name].shape).__name__ for name in vm.link_names])
        put(vm._gl_nodes, vm._gl_weights)
    put(model_layout(vm).key())
    return h.hexdigest()[:24]


def model_layout(vm: Any) -> ParameterLayout:
    """The layout (names, shapes, sparsity) of the numbers of ``vm`` (:func:`model_parameters`),
    collected without symbols: the layout of ``SymbolicDynamics(vm).params``, without the
    trace."""
    params = Parameters(f"VehicleModel {vm.name!r}", symbolic=False)
    for name, value, symmetric, dense in model_parameters(vm):
        params.add(name, value, symmetric=symmetric, dense=dense)
    return params.layout


@dataclass(frozen=True)
class BodyTerms:
    """The per-body terms of :func:`body_terms` (common-frame SX)."""

    I_rb: Any  # s I_RB
    B_rb: Any  # s B_RB
    I: Any  # s (I_RB + M_A)
    B: Any  # s (B_RB + B_A)
    D: Any | None  # D_L or None
    w: Any  # the loads' wrench (gravity - buoyancy)


def body_terms(
    P: Placement, ov: Any, body: JointBody, directions: list[Any], scale: float
) -> BodyTerms:
    """The terms of eq. (1) of one body in the common frame (module doc), from its placement
    P, its spatial velocity ov and its constants (numbers or SX symbols, :class:`JointBody`):
    the inertia s (I_RB + M_A), the Coriolis operator s (B_RB + B_A) with Pinocchio's B_RB(I, v)
    = 1/2 (v x* I - I v x + (I v) xbar) and Fossen's B_A = (M_A v) xbar - M_A v x, the damping
    D_L and the wrench of the loads [sum F u; sum (R F c + F p) x u] at the origin (``directions``:
    the loads' directions u in the common frame). THE one implementation of these formulas:
    :class:`SymbolicDynamics` (per joint, constants folded into the code) and
    :class:`eelume.model.composite.MappedCompositeTerms` (one per-joint function, mapped)."""
    # s scales the constants (JointBody.scaled), not the results: I and B are linear in them,
    # and numbers are scaled before they enter the code
    body = body.scaled(scale)
    X = motion_cross(ov)
    Iw = _world_inertia(P, body.mass, body.lever, body.inertia)
    # B_RB with v x* I = -(I v x)^T (I symmetric): one 6x6 product instead of two
    IX = ca.mtimes(Iw, X)
    h = ca.mtimes(Iw, ov)
    I_rb = Iw
    B_rb = 0.5 * (_force_bar(h) - IX - IX.T)
    I, B = I_rb, B_rb
    if body.added_mass is not None:
        # B_RB + B_A = (h / 2 + M_A v) xbar - 1/2 (I v x + (I v x)^T) - M_A v x, the symmetric
        # part formed entry by entry once
        MAw = _world_matrix(P, body.added_mass)
        half = ca.SX.zeros(6, 6)
        for a in range(6):
            for b in range(a, 6):
                half[a, b] = 0.5 * (IX[a, b] + IX[b, a])
                half[b, a] = half[a, b]
        I = Iw + MAw
        B = _force_bar(0.5 * h + ca.mtimes(MAw, ov)) - half - ca.mtimes(MAw, X)
    D = None
    if body.damping is not None:
        D = _world_matrix(P, body.damping)
    f: Any = ca.SX.zeros(3, 1)
    moment: Any = ca.SX.zeros(3, 1)
    for (F, Fc), u in zip(body.loads, directions, strict=True):
        f = f + F * u
        moment = moment + ca.cross(ca.mtimes(P.R, _sx(Fc)) + F * P.p, u)
    return BodyTerms(I_rb, B_rb, I, B, D, ca.vertcat(f, moment))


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
    #: the parameter input: every number of the expressions (``VehicleModel.parameter_vector``)
    p: ca.SX

    @property
    def bias(self) -> ca.SX:
        """h = C v + D_L v + d_N + g - tau_current."""
        v = self.v
        return ca.mtimes(self.C, v) + ca.mtimes(self.D_L, v) + self.d_N + self.g - self.tau_current


class SymbolicDynamics:
    """Every term of :meth:`VehicleModel.terms` as CasADi SX of symbolic (q, v).

    ``SymbolicDynamics(vehicle_model)`` (usually through ``vehicle_model.symbolic()``, which
    caches it); attributes ``kin`` (the symbolic kinematics, whose ``q``, ``v`` are the inputs)
    and ``terms`` (:class:`SymbolicTerms`); :meth:`rigid_body` and :meth:`link_twists` give the
    remaining fields of :class:`~eelume.model.DynamicsTerms`. Honours the model's
    ``inertia_scale``, ``hydrodynamics``, ``linear_damping``, ``nonlinear_drag``, the fluid
    current and the armature of the Pinocchio model.
    """

    def __init__(self, vm: Any, kin: SymbolicKinematics | None = None) -> None:
        self.vm = vm  # a VehicleModel (not imported: the model imports this module)
        model = vm.model
        self.kin = kin if kin is not None else SymbolicKinematics(model)
        self.nv = vm.nv
        self._rigid: tuple[ca.SX, ca.SX] | None = None
        self._functions: dict[str, ca.Function] | None = None
        # every number of the code is a parameter (model_parameters): the input p
        self.params = Parameters(f"VehicleModel {vm.name!r}")
        self.p: dict[str, Any] = {
            name: self.params.add(name, value, symmetric=symmetric, dense=dense)
            for name, value, symmetric, dense in model_parameters(vm)
        }
        # the common frame of every spatial quantity below (module doc): the free-flyer
        # root's LOCAL frame if the model has one, else the world; its joint columns, body
        # velocities and column rates are the kinematics' (shared with the frame Jacobians)
        mc = self.kin.motion_columns()
        self.oMi, self.oMf, self._R_root = mc.oMi, mc.oMf, mc.R_root
        self.cols, self.dcols, self.ov, self.ancestors = mc.cols, mc.dcols, mc.ov, mc.ancestors
        self._bodies()
        self.terms = self._assemble()

    def _world_vector(self, vec: Any) -> ca.SX:
        """A world vector (a load's direction, the current) in the common frame."""
        w = _sx(vec)
        return w if self._R_root is None else ca.mtimes(self._R_root.T, w)

    # ------------------------------------------------------------------ bodies
    def _bodies(self) -> None:
        vm, model = self.vm, self.vm.model
        nj = model.njoints
        zero6 = ca.SX.zeros(6, 6)
        self.I: list[Any] = [zero6] * nj  # s (I_RB + M_A) per body (world)
        self.Bm: list[Any] = [zero6] * nj  # s (B_RB + B_A)
        self.D: list[Any] = [None] * nj  # linear damping (world) or None
        self.w_g: list[Any] = [ca.SX.zeros(6, 1)] * nj  # gravity - buoyancy wrench (world)
        self.w_n: list[Any] = [None] * nj  # -d_N contribution: drag wrench (world)
        self.w_c: list[Any] = [None] * nj  # tau_current contribution (world)
        # linear damping as (joint, link placement, LOCAL D_L, LOCAL twist): D ov in world
        # coordinates is X^-T (D_L nu), two vector transforms instead of a world 6x6 matrix
        self.damping_local: list[tuple[int, Placement, ca.SX, ca.SX]] = []
        bodies, directions = joint_bodies(vm)
        dirs = [self._world_vector(u) for u in directions]
        self.I_rb, self.B_rb = list(self.I), list(self.Bm)  # the rigid-body parts alone
        p = self.p
        for j, body in enumerate(bodies, start=1):
            sym = JointBody(  # the body's numbers as parameters (model_parameters)
                p[f"joint{j}.mass"],
                p[f"joint{j}.lever"],
                p[f"joint{j}.inertia"],
                p.get(f"joint{j}.added_mass") if body.added_mass is not None else None,
                p.get(f"joint{j}.damping") if body.damping is not None else None,
                tuple(
                    (p[f"joint{j}.load{k}.force"], p[f"joint{j}.load{k}.moment"])
                    for k in range(len(body.loads))
                ),
            )
            t = body_terms(self.oMi[j], self.ov[j], sym, dirs, 1.0)  # scaled in the numbers
            self.I_rb[j], self.B_rb[j], self.I[j], self.Bm[j] = t.I_rb, t.B_rb, t.I, t.B
            self.D[j], self.w_g[j] = t.D, t.w
        if vm.hydro is None or not vm.hydrodynamics:
            return
        has_current = "current" in p
        nodes, weights = vm._gl_nodes, vm._gl_weights  # the NumPy model's crossflow points
        for name, fid in zip(vm.link_names, vm.link_frame_ids, strict=True):
            shape = vm.hydro.links[name].shape
            frame = model.frames[fid]
            j = frame.parentJoint
            Pf = self.oMf[fid]
            nu = ca.mtimes(_inv_motion_world(Pf), self.ov[j])  # LOCAL twist of the link
            vc = ca.SX.zeros(6, 1)
            if has_current:
                vc[0:3] = ca.mtimes(Pf.R.T, self._world_vector(p["current"]))
            nu_r = nu - vc
            if vm.linear_damping:
                DL = p[f"link.{name}.linear_damping"]
                self.damping_local.append((j, Pf, DL, nu))
                if has_current:
                    wc = _local_to_world_wrench(Pf, ca.mtimes(DL, vc))
                    self.w_c[j] = wc if self.w_c[j] is None else self.w_c[j] + wc
            if vm.nonlinear_drag:
                fn = _drag_wrench(shape, p[f"link.{name}.drag"], nu_r, nodes, weights)
                wn = _local_to_world_wrench(Pf, fn)
                self.w_n[j] = wn if self.w_n[j] is None else self.w_n[j] + wn
            if has_current:
                MAs = p[f"link.{name}.added_mass"]  # s M_A,k
                acc = ca.vertcat(ca.cross(nu[3:6], vc[0:3]), ca.SX.zeros(3))
                ca_r = ca.mtimes(_force_bar(ca.mtimes(MAs, nu_r)), nu_r)
                ca_0 = ca.mtimes(_force_bar(ca.mtimes(MAs, nu)), nu)
                added = ca.mtimes(MAs, acc) + ca_r - ca_0
                wc = -_local_to_world_wrench(Pf, added)
                self.w_c[j] = wc if self.w_c[j] is None else self.w_c[j] + wc

    # ------------------------------------------------------------------ assembly
    def _composite(self, items: list[Any]) -> list[Any]:
        """Subtree sums of per-body SX (None = zero), children before parents."""
        model = self.vm.model
        out = list(items)
        for j in range(model.njoints - 1, 0, -1):
            p = model.parents[j]
            if p > 0 and out[j] is not None:
                out[p] = out[j] if out[p] is None else out[p] + out[j]
        return out

    def _generalized(self, wrenches: list[Any]) -> ca.SX:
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

    def _mass_coriolis(
        self, I: list[Any], Bm: list[Any], damping: list[Any]
    ) -> tuple[ca.SX, ca.SX, ca.SX]:
        """(M, C, D_L) from per-body world inertias, Coriolis operators and dampings."""
        model, nv = self.vm.model, self.nv
        Ic = self._composite(I)
        Bc = self._composite(Bm)
        Dc = self._composite(damping)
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
        return M, C, D

    def _armature(self, M: ca.SX) -> ca.SX:
        """M plus the (scaled) joint armature of the Pinocchio model, as Pinocchio's CRBA."""
        arm = self.p.get("armature")  # scaled (model_parameters)
        return M if arm is None else M + ca.diag(arm)

    def _assemble(self) -> SymbolicTerms:
        vm, model, kin = self.vm, self.vm.model, self.kin
        nv = self.nv
        M, C, D = self._mass_coriolis(self.I, self.Bm, self.D)
        M = self._armature(M)
        g = self._generalized(self.w_g)
        d_N = -self._generalized(self.w_n) if any(w is not None for w in self.w_n) else None
        tau_c = self._generalized(self.w_c) if any(w is not None for w in self.w_c) else None
        zeros = ca.SX.zeros(nv, 1)
        B = ca.SX.zeros(nv, vm.n_u)
        for col, fid in enumerate(vm.thruster_frame_ids):
            Pf = self.oMf[fid]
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
            p=self.params.sx,
        )

    def recursive_bias(self) -> ca.SX:
        """h = C v + D_L v + d_N + g - tau_current (eq. 1) by one pass over the bodies, O(n):
        with the world-frame body velocities ov_b = sum_{k in anc(b)} c_k v_k and velocity-product
        accelerations a_b = sum_{k in anc(b)} cdot_k v_k, C v + D_L v = sum over joints j of
        c_j^T sum_{b in sub(j)} (I_b a_b + B_b ov_b + D_b ov_b) -- the same sums as the nv x nv
        C and D_L of :meth:`_mass_coriolis` times v, regrouped (no matrix is formed). The
        forward dynamics needs only this vector; the controller needs the matrices.

        Neither B_b nor D_b is formed here: B_b ov_b = ov_b x* (I_b ov_b) for the rigid body
        (Pinocchio's operator) and for the added mass (Fossen's, B_A v = (M_A v) xbar v -
        M_A (v x v)) alike, and D_b ov_b = X_b^-T (D_L,b nu_b) from the link's LOCAL twist."""
        model, v = self.vm.model, self.kin.v
        nj = model.njoints
        acc: list[Any] = [ca.SX.zeros(6, 1)] * nj
        wrenches: list[Any] = [None] * nj
        for j in range(1, nj):
            jm = model.joints[j]
            acc[j] = acc[model.parents[j]] + ca.mtimes(
                self.dcols[j], v[jm.idx_v : jm.idx_v + jm.nv]
            )
            ovj = self.ov[j]
            w = ca.mtimes(self.I[j], acc[j]) + ca.mtimes(_force_bar(ca.mtimes(self.I[j], ovj)), ovj)
            wrenches[j] = w
        for j, Pf, DL, nu in self.damping_local:
            wrenches[j] = wrenches[j] + _local_to_world_wrench(Pf, ca.mtimes(DL, nu))
        t = self.terms
        return self._generalized(wrenches) + t.d_N + t.g - t.tau_current

    def rigid_body(self) -> tuple[ca.SX, ca.SX]:
        """(M_RB, C_RB): the rigid-body parts of M and C (armature in M_RB, both scaled by
        ``inertia_scale``), as ``DynamicsTerms.M_RB`` / ``C_RB``. Built on first call."""
        if self._rigid is None:
            M, C, _ = self._mass_coriolis(self.I_rb, self.B_rb, [None] * self.vm.model.njoints)
            self._rigid = (self._armature(M), C)
        return self._rigid

    def link_twists(self) -> ca.SX:
        """(K, 6) LOCAL twists nu_k = J_k zeta = [v; w] of the hydrodynamic links, as
        ``DynamicsTerms.link_twists``."""
        model = self.vm.model
        rows = [
            ca.mtimes(_inv_motion_world(self.oMf[f]), self.ov[model.frames[f].parentJoint]).T
            for f in self.vm.link_frame_ids
        ]
        return ca.vertcat(*rows) if rows else ca.SX(0, 6)

    # ------------------------------------------------------------------ functions
    def functions(self) -> dict[str, ca.Function]:
        """The SX building blocks of the compiled backends (built once, then cached).

        * ``terms(q, v) -> (M, C, D_L, d_N, g, tau_current, B_T, h)``;
        * ``rigid_body_and_twists(q, v) -> (M_RB, C_RB, link_twists^T)``;
        * ``chol_solve(M, rhs) -> M^-1 rhs`` (symbolic Cholesky);
        * ``actuator_matrix(q) -> B_T``;
        * ``forward_terms(q, v) -> (M, B_T, h)``: only what the forward dynamics needs, h by
          :meth:`recursive_bias` (no C or D_L matrix: ~40 % fewer instructions than ``terms``).

        ``B_T`` (n_u x nv; one zero column when the model has no actuators) and the twists
        (6 x K) are transposed: their column-major buffers are the row-major B and (K, 6).
        Larger graphs call these blocks (MX), so that their generated code holds them once.
        """
        if self._functions is None:
            t, nv, p = self.terms, self.nv, self.params.sx
            B = t.B if self.vm.n_u else ca.SX.zeros(nv, 1)
            d = ca.densify
            M_RB, C_RB = self.rigid_body()
            Ms, rhs = ca.SX.sym("M", nv, nv), ca.SX.sym("rhs", nv)
            self._functions = {
                "terms": ca.Function(
                    "plant_terms",
                    [t.q, t.v, p],
                    ca.cse(
                        [d(x) for x in (t.M, t.C, t.D_L, t.d_N, t.g, t.tau_current, B.T, t.bias)]
                    ),
                    ["q", "v", "p"],
                    ["M", "C", "D_L", "d_N", "g", "tau_current", "B_T", "h"],
                ),
                "rigid_body_and_twists": ca.Function(
                    "plant_rigid_body_and_twists",
                    [t.q, t.v, p],
                    ca.cse([d(M_RB), d(C_RB), d(self.link_twists().T)]),
                    ["q", "v", "p"],
                    ["M_RB", "C_RB", "link_twists_T"],
                ),
                "chol_solve": ca.Function("chol_solve", [Ms, rhs], [cholesky_solve(Ms, rhs)]),
                "actuator_matrix": ca.Function(
                    "plant_actuator_matrix", [t.q], [d(B.T)], ["q"], ["B_T"]
                ),
                "forward_terms": ca.Function(
                    "plant_forward_terms",
                    [t.q, t.v, p],
                    ca.cse([d(t.M), d(B.T), d(self.recursive_bias())]),
                    ["q", "v", "p"],
                    ["M", "B_T", "h"],
                ),
            }
        return self._functions

    def call_zeta_dot(self, q: Any, v: Any, u: Any, tau: Any, p: Any) -> Any:
        """M^-1 (B u + tau - h) (eq. 1) at symbolic (MX or SX) arguments through the blocks of
        :meth:`functions` (``u``: max(n_u, 1) entries, ``tau``: nv, ``p``: the parameter
        vector, :meth:`VehicleModel.parameter_vector`)."""
        blocks = self.functions()
        M, B_T, h = blocks["forward_terms"](q, v, p)
        return blocks["chol_solve"](M, ca.mtimes(B_T.T, u) - h + tau)

    def zeta_dot(self, u: ca.SX, tau_ext: ca.SX | None = None) -> ca.SX:
        """M^-1 (B u + tau_ext - h) (eq. 1) by a symbolic Cholesky solve."""
        t = self.terms
        rhs = ca.mtimes(t.B, u) - self.recursive_bias()
        if tau_ext is not None:
            rhs = rhs + tau_ext
        return cholesky_solve(t.M, rhs)


class CompiledDynamics:
    """The compiled backend of :class:`~eelume.model.VehicleModel` (module doc).

    One library (built once, cached on disk by :mod:`eelume.codegen`) from the SX blocks of
    :meth:`SymbolicDynamics.functions`, holding the dynamics once: ``vehicle_terms(q, v)`` (every
    field of ``DynamicsTerms``), ``vehicle_zeta_dot(q, v, u, tau)`` = M^-1 (B u + tau - h)
    (eq. 1, symbolic Cholesky solve) and ``vehicle_actuator_matrix(q)`` = B(q). ``build``: see
    :func:`eelume.codegen.compile_functions`; the build actually used is :attr:`build`. Inputs
    are not validated here (the model does it). Not re-entrant (preallocated buffers): one model
    per thread.
    """

    def __init__(self, vm: Any, build: str = "auto") -> None:
        nv, n_u = vm.nv, vm.n_u
        self.nv, self.n_u = nv, n_u
        self.n_links = len(vm.link_frame_ids)
        functions, self.build = stored(
            ("VehicleModel", vm.structure(), build), lambda: self._make(vm, build)
        )
        self._terms, self._zeta, self._B = (BufferedFunction(f) for f in functions)
        p = vm.parameter_vector()
        self._terms.args[2][:] = p  # the model's numbers: written once
        self._zeta.args[4][:] = p

    @staticmethod
    def _make(vm: Any, build: str) -> tuple[tuple[ca.Function, ...], str]:
        sd = vm.symbolic()
        nv, n_u = vm.nv, vm.n_u
        blocks = sd.functions()
        q, v = ca.MX.sym("q", vm.nq), ca.MX.sym("v", nv)
        u, tau = ca.MX.sym("u", max(n_u, 1)), ca.MX.sym("tau", nv)
        p = ca.MX.sym("p", sd.params.layout.size)
        core = blocks["terms"](q, v, p)
        extras = blocks["rigid_body_and_twists"](q, v, p)
        terms = ca.Function("vehicle_terms", [q, v, p], [*core[:7], *extras])
        zeta = ca.Function(
            "vehicle_zeta_dot", [q, v, u, tau, p], [sd.call_zeta_dot(q, v, u, tau, p)]
        )
        built = compile_functions(
            [terms, zeta, blocks["actuator_matrix"]], build, what="VehicleModel"
        )
        return built.functions, built.build

    def terms(self, q: np.ndarray, v: np.ndarray) -> dict[str, np.ndarray]:
        """The fields of ``DynamicsTerms`` at (q, v) as fresh arrays (``q``, ``v`` excepted)."""
        f = self._terms
        f.args[0][:] = q
        f.args[1][:] = v
        f()
        nv, res = self.nv, f.res
        out = {
            name: res[i].reshape(nv, nv).T.copy()  # column-major buffers
            for i, name in ((0, "M"), (1, "C"), (2, "D_L"), (7, "M_RB"), (8, "C_RB"))
        }
        out |= {"d_N": res[3].copy(), "g": res[4].copy(), "tau_current": res[5].copy()}
        out["B"] = res[6].reshape(nv, -1)[:, : self.n_u].copy()
        out["link_twists"] = res[9].reshape(-1, 6).copy()
        return out

    def zeta_dot(
        self, q: np.ndarray, v: np.ndarray, u: np.ndarray | None, tau: np.ndarray | None
    ) -> np.ndarray:
        """M^-1 (B u + tau - h) (eq. 1) in one call; None for u or tau: zero."""
        f = self._zeta
        f.args[0][:] = q
        f.args[1][:] = v
        f.args[2][:] = 0.0
        if u is not None:
            f.args[2][: self.n_u] = u
        f.args[3][:] = 0.0 if tau is None else tau
        f()
        return f.res[0].copy()

    def actuator_matrix(self, q: np.ndarray) -> np.ndarray:
        """B(q) (nv, n_u)."""
        f = self._B
        f.args[0][:] = q
        f()
        return f.res[0].reshape(self.nv, -1)[:, : self.n_u].copy()


def _drag_wrench(shape: Any, coef: Any, nu: ca.SX, nodes: np.ndarray, weights: np.ndarray) -> ca.SX:
    """Nonlinear drag wrench ON one link at relative LOCAL twist nu (eelume.model.hydrodynamics)
    from its coefficients ``coef`` (SX: the ``link.<name>.drag`` parameter of
    :func:`model_parameters`); ``shape`` says which drag model."""
    if isinstance(shape, MatrixDrag):
        return ca.vertcat(*[-coef[i] * ca.fabs(nu[i]) * nu[i] for i in range(6)])
    if not isinstance(shape, SlenderCylinder):  # pragma: no cover - guarded by hydro_params
        raise ModelFileError(f"unknown drag model {type(shape).__name__}")
    k_surge, k_roll, c, length = (coef[i] for i in range(4))
    u, v, w, p, q, r = (nu[i] for i in range(6))
    X = k_surge * ca.fabs(u) * u
    K = k_roll * ca.fabs(p) * p
    a2 = r * r + q * q
    x_min = ca.if_else(a2 > 0, -(v * r - w * q) / ca.if_else(a2 > 0, a2, 1.0), 0.0)
    x_split = ca.fmin(ca.fmax(x_min, 0.0), length)
    # The four integrals of |v_c| v_c, v_c(x) = (v + x r, w - x q), from the moments
    # S_k = int x^k |v_c(x)| dx, k = 0, 1, 2. Each piece is walked FROM the split x_s (the
    # minimum of |v_c|^2, clipped to the link) by x = x_s + sigma span xi (the Gauss-Legendre
    # nodes are symmetric on [0, 1], so the nodes are the same): there |v_c|^2 = P + Q xi + R xi^2
    # with P = |v_c(x_s)|^2 and Q xi >= 0 up to rounding, so no cancellation near the kink.
    A, Cz = v + x_split * r, w - x_split * q  # v_c(x_s)
    P, G = A * A + Cz * Cz, 2 * (A * r - Cz * q)
    S0: Any = 0
    S1: Any = 0
    S2: Any = 0
    for sigma, span in ((-1.0, x_split), (1.0, length - x_split)):
        Q, R = sigma * span * G, span * span * a2
        T0: Any = 0
        T1: Any = 0
        T2: Any = 0
        for xn, wn in zip(nodes, weights, strict=True):
            xi = float(xn)
            ws = float(wn) * ca.sqrt(ca.fabs(P + Q * xi + R * (xi * xi)))
            wsx = ws * xi
            T0, T1, T2 = T0 + ws, T1 + wsx, T2 + wsx * xi
        ss = sigma * span
        S0 = S0 + span * T0
        S1 = S1 + span * (x_split * T0 + ss * T1)
        S2 = S2 + span * (x_split * (x_split * T0 + 2 * ss * T1) + span * span * T2)
    fy, fz = v * S0 + r * S1, w * S0 - q * S1
    fm, fn = w * S1 - q * S2, v * S1 + r * S2
    return ca.vertcat(X, -c * fy, -c * fz, K, c * fm, -c * fn)
