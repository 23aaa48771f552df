"""Symbolic (CasADi) forward kinematics built from a Pinocchio model.

The ``pin`` wheels ship without ``pinocchio.casadi``, so this module walks the model itself
(``model.joints``, ``model.jointPlacements``, ``model.parents``, ``model.frames``,
``model.inertias``) and builds CasADi SX expressions of a symbolic configuration ``q``
(nq x 1):

* ``oMi[i]`` -- placement of joint ``i`` in the world (``R`` 3x3, ``p`` 3x1, m),
* ``oMf[k]`` -- placement of frame ``k`` in the world,
* ``com``    -- centre of mass of the bodies supported by joints 1..njoints-1 (m), exactly
  as :func:`pinocchio.centerOfMass` (which ignores ``model.inertias[0]``).

It also builds the velocity map ``Q(q)`` (nq x nv) with ``q_dot = Q(q) v``, where ``v`` is
Pinocchio's generalised velocity (the paper's zeta: body-fixed, i.e. LOCAL, twist of a
free-flyer root, then joint rates). ``Q`` is the derivative of ``pin.integrate(q, v)`` at
``v = 0``:

* free-flyer: ``p_dot = R v_lin`` (world, m/s) and ``quat_dot = 1/2 quat (x) (w_LOCAL, 0)``,
* continuous joints (RUB*, q = (cos, sin)): ``(cos, sin)_dot = (-sin, cos) theta_dot``,
* every other supported joint: identity.

Task Jacobians with respect to zeta (paper eq. (5)-(6), J_i = J'_i T_Theta) then follow as
``J = (df/dq) Q(q)`` by automatic differentiation, see :mod:`tasks.derivatives`.

Supported joint types (anything else raises :class:`~eelume.errors.TaskError` naming the
joint and its type): free-flyer, revolute R{X,Y,Z}, RevoluteUnaligned, revolute unbounded
(continuous) RUB{X,Y,Z}, prismatic P{X,Y,Z}, PrismaticUnaligned, plus fixed frames.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import casadi as ca
import numpy as np
import pinocchio as pin

from eelume.errors import TaskError
from eelume.symbolic_linalg import motion_cross, motion_world, quat_to_rotation, skew

__all__ = ["SUPPORTED_JOINT_TYPES", "MotionColumns", "Placement", "SymbolicKinematics"]

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}

SUPPORTED_JOINT_TYPES: tuple[str, ...] = (
    "JointModelFreeFlyer",
    "JointModelRX",
    "JointModelRY",
    "JointModelRZ",
    "JointModelRevoluteUnaligned",
    "JointModelRUBX",
    "JointModelRUBY",
    "JointModelRUBZ",
    "JointModelPX",
    "JointModelPY",
    "JointModelPZ",
    "JointModelPrismaticUnaligned",
)


class Placement(NamedTuple):
    """A rigid placement as CasADi expressions: rotation ``R`` (3x3) and translation ``p`` (3x1, m).

    ``x_world = R x_local + p`` (Pinocchio's SE3 ``oM*`` convention).
    """

    R: ca.SX
    p: ca.SX

    def compose(self, other: Placement) -> Placement:
        """``self * other`` (first ``self``, then ``other`` expressed in ``self``)."""
        return Placement(ca.mtimes(self.R, other.R), ca.mtimes(self.R, other.p) + self.p)

    def act(self, point: ca.SX) -> ca.SX:
        """Image of a point given in the local frame: ``R point + p``."""
        return ca.mtimes(self.R, point) + self.p


class MotionColumns(NamedTuple):
    """The velocity kinematics in one COMMON frame: the free-flyer root's frame at the current
    instant when the model has one (its placements hold no product with the root's pose),
    else the world.

    ``oMi`` / ``oMf``: the joint and frame placements in the common frame; ``R_root``: the
    root's world rotation (None: no root, the common frame is the world); per joint j (None /
    zero for the universe, index 0) ``cols[j]`` = c_j = X_j S_j (6 x nv_j), the joint's
    Jacobian column of every body it moves, ``ov[j]`` = ov_parent + c_j v_j the body's spatial
    velocity, ``dcols[j]`` = ov_j x c_j the column's rate in the inertial frame that coincides
    with the common frame now, and ``ancestors[j]`` the joints from the root to j. Motions are
    [v; w] at the common frame's origin (Pinocchio's order); the free-flyer's column is the
    identity (its LOCAL twist)."""

    oMi: list[Placement]
    oMf: list[Placement]
    R_root: ca.SX | None
    cols: list[Any]
    dcols: list[Any]
    ov: list[ca.SX]
    ancestors: list[list[int]]


def _const_placement(M: pin.SE3) -> Placement:
    return Placement(ca.SX(ca.DM(np.asarray(M.rotation))), ca.SX(ca.DM(np.asarray(M.translation))))


def _axis_rotation(axis: np.ndarray, c: ca.SX, s: ca.SX) -> ca.SX:
    """Rotation by the angle with cosine ``c`` and sine ``s`` about the unit ``axis`` (Rodrigues).

    Axis-aligned axes give the sparse elementary rotations exactly (no round-off).
    """
    ax = np.asarray(axis, dtype=float)
    K = ca.SX(ca.DM([[0.0, -ax[2], ax[1]], [ax[2], 0.0, -ax[0]], [-ax[1], ax[0], 0.0]]))
    outer = ca.SX(ca.DM(np.outer(ax, ax)))
    eye = ca.SX.eye(3)
    if np.count_nonzero(ax) == 1:  # elementary rotation, written exactly
        i = int(np.flatnonzero(ax)[0])
        sign = float(ax[i])
        R = ca.SX.eye(3)
        j, k = (i + 1) % 3, (i + 2) % 3
        R[j, j] = c
        R[k, k] = c
        R[j, k] = -sign * s
        R[k, j] = sign * s
        return R
    return c * eye + s * K + (1 - c) * outer


def _joint_kind(joint: pin.JointModel) -> str:
    return joint.shortname()


class SymbolicKinematics:
    """CasADi forward kinematics of a Pinocchio model (see the module docstring).

    Attributes:
        model: the Pinocchio model.
        q: SX (nq x 1), symbolic configuration.
        v: SX (nv x 1), symbolic generalised velocity zeta (LOCAL twist for a free-flyer).
        Q: SX (nq x nv), ``q_dot = Q(q) v``.
        oMi: list of :class:`Placement`, world placement of every joint (index 0 = universe).
        oMf: list of :class:`Placement`, world placement of every frame.
        com: SX (3 x 1), world centre of mass (m).
    """

    def __init__(self, model: pin.Model) -> None:
        if not isinstance(model, pin.Model):
            raise TaskError(
                f"SymbolicKinematics: model must be a pinocchio.Model, got {type(model).__name__}"
            )
        self.model = model
        self.nq = int(model.nq)
        self.nv = int(model.nv)
        self.q = ca.SX.sym("q", self.nq)
        self.v = ca.SX.sym("v", self.nv)
        for jid in range(1, model.njoints):
            kind = _joint_kind(model.joints[jid])
            if kind not in SUPPORTED_JOINT_TYPES:
                raise TaskError(
                    f"SymbolicKinematics: joint {model.names[jid]!r} (index {jid}) has the "
                    f"unsupported type {kind}; supported types: {', '.join(SUPPORTED_JOINT_TYPES)}"
                )
        self.Q = self._velocity_map()
        self.oMi = self._joint_placements()
        self.oMf = [
            self.oMi[f.parentJoint].compose(_const_placement(f.placement)) for f in model.frames
        ]
        self.com = self._center_of_mass()
        self._motion: MotionColumns | None = None

    # ------------------------------------------------------------------ name lookup
    @property
    def frame_names(self) -> list[str]:
        """The names of the model's frames."""
        return [f.name for f in self.model.frames]

    @property
    def joint_names(self) -> list[str]:
        """The names of the model's joints."""
        return list(self.model.names)

    def frame_id(self, name: str, *, task: str = "") -> int:
        """Index of the frame ``name``; TaskError listing the valid names if unknown."""
        where = f"task {task!r}: " if task else ""
        if not isinstance(name, str) or not self.model.existFrame(name):
            raise TaskError(
                f"{where}unknown frame {name!r} in model {self.model.name!r}; "
                f"valid frame names: {', '.join(self.frame_names)}"
            )
        return int(self.model.getFrameId(name))

    def joint_id(self, name: str, *, task: str = "") -> int:
        """Index of the joint ``name`` (>= 1); TaskError listing the valid names if unknown."""
        where = f"task {task!r}: " if task else ""
        valid = self.joint_names[1:]
        if not isinstance(name, str) or name not in valid:
            raise TaskError(
                f"{where}unknown joint {name!r} in model {self.model.name!r}; "
                f"valid joint names: {', '.join(valid)}"
            )
        return int(self.model.getJointId(name))

    def frame_placement(self, name: str, *, task: str = "") -> Placement:
        """World placement oMf of the frame ``name``."""
        return self.oMf[self.frame_id(name, task=task)]

    def frame_position(self, name: str, *, task: str = "") -> ca.SX:
        """World position of the frame origin (3x1, m)."""
        return self.frame_placement(name, task=task).p

    def frame_rotation(self, name: str, *, task: str = "") -> ca.SX:
        """Rotation world <- frame (3x3)."""
        return self.frame_placement(name, task=task).R

    def joint_type(self, jid: int) -> str:
        """The kind of joint ``jid`` (free flyer, revolute, ...)."""
        return _joint_kind(self.model.joints[jid])

    # ------------------------------------------------------------------ construction
    def _joint_transform(self, jid: int) -> Placement:
        """Placement parent-joint-frame -> child (jMi(q_j)) of joint ``jid``."""
        joint = self.model.joints[jid]
        kind = _joint_kind(joint)
        iq = joint.idx_q
        q = self.q
        zero3 = ca.SX.zeros(3, 1)
        if kind == "JointModelFreeFlyer":
            R = quat_to_rotation(q[iq + 3], q[iq + 4], q[iq + 5], q[iq + 6])
            return Placement(R, q[iq : iq + 3])
        if kind in ("JointModelRX", "JointModelRY", "JointModelRZ"):
            axis = np.array(_AXES[kind[-1]])
            return Placement(_axis_rotation(axis, ca.cos(q[iq]), ca.sin(q[iq])), zero3)
        if kind == "JointModelRevoluteUnaligned":
            axis = np.asarray(joint.extract().axis, dtype=float)
            return Placement(_axis_rotation(axis, ca.cos(q[iq]), ca.sin(q[iq])), zero3)
        if kind in ("JointModelRUBX", "JointModelRUBY", "JointModelRUBZ"):
            axis = np.array(_AXES[kind[-1]])
            return Placement(_axis_rotation(axis, q[iq], q[iq + 1]), zero3)
        if kind in ("JointModelPX", "JointModelPY", "JointModelPZ"):
            axis = np.array(_AXES[kind[-1]])
            return Placement(ca.SX.eye(3), ca.SX(ca.DM(axis)) * q[iq])
        if kind == "JointModelPrismaticUnaligned":
            axis = np.asarray(joint.extract().axis, dtype=float)
            return Placement(ca.SX.eye(3), ca.SX(ca.DM(axis)) * q[iq])
        raise TaskError(f"joint {self.model.names[jid]!r} has the unsupported type {kind}")

    def _joint_placements(self) -> list[Placement]:
        model = self.model
        oMi = [Placement(ca.SX.eye(3), ca.SX.zeros(3, 1))]
        for jid in range(1, model.njoints):
            parent = oMi[model.parents[jid]]
            M = parent.compose(_const_placement(model.jointPlacements[jid]))
            oMi.append(M.compose(self._joint_transform(jid)))
        return oMi

    def root_placements(self) -> tuple[list[Placement], list[Placement]] | None:
        """(joint placements, frame placements) relative to the free-flyer root (joint 1, child
        of the universe), or None when the model has no such root.

        They depend on the joint coordinates q[7:] only: the root's own placement is the
        identity, so the expressions hold no product with the root's pose (the dynamics
        :class:`eelume.model._compiled.SymbolicDynamics` is written in these coordinates).
        Index 0 (the universe) is the world seen from the root, oMi[1]^-1."""
        model = self.model
        if model.njoints < 2 or model.parents[1] != 0:
            return None
        if _joint_kind(model.joints[1]) != "JointModelFreeFlyer":
            return None
        root = self.oMi[1]
        Rt = root.R.T
        rMi = [Placement(Rt, -ca.mtimes(Rt, root.p)), Placement(ca.SX.eye(3), ca.SX.zeros(3, 1))]
        for jid in range(2, model.njoints):
            parent = rMi[model.parents[jid]]
            M = parent.compose(_const_placement(model.jointPlacements[jid]))
            rMi.append(M.compose(self._joint_transform(jid)))
        rMf = [rMi[f.parentJoint].compose(_const_placement(f.placement)) for f in model.frames]
        return rMi, rMf

    def motion_columns(self) -> MotionColumns:
        """The joints' columns, the bodies' spatial velocities and the columns' rates in the
        common frame (:class:`MotionColumns`; built on first call): what the dynamics of
        :class:`eelume.model._compiled.SymbolicDynamics` and the frame Jacobians of
        :meth:`frame_jacobians` share."""
        if self._motion is None:
            self._motion = self._motion_columns()
        return self._motion

    def _motion_columns(self) -> MotionColumns:
        model, v = self.model, self.v
        root = self.root_placements()
        oMi, oMf = root if root is not None else (self.oMi, self.oMf)
        nj = model.njoints
        cols: list[Any] = [None] * nj
        dcols: list[Any] = [None] * nj
        ov: list[ca.SX] = [ca.SX.zeros(6, 1)] * nj
        ancestors: list[list[int]] = [[] for _ in range(nj)]
        for j in range(1, nj):
            joint = model.joints[j]
            kind = _joint_kind(joint)
            iv, nvj = joint.idx_v, joint.nv
            P = oMi[j]
            if kind == "JointModelFreeFlyer":
                c = motion_world(P.R, P.p)
            else:
                revolute = kind.startswith(("JointModelR", "JointModelRevolute"))
                if kind.endswith("Unaligned"):
                    axis = np.asarray(joint.extract().axis, dtype=float)
                else:
                    axis = np.array(_AXES[kind[-1]])
                a = ca.mtimes(P.R, ca.SX(ca.DM(axis)))
                c = ca.vertcat(ca.cross(P.p, a), a) if revolute else ca.vertcat(a, ca.SX.zeros(3))
            parent = model.parents[j]
            ov[j] = ov[parent] + ca.mtimes(c, v[iv : iv + nvj])
            cols[j] = c
            dcols[j] = ca.mtimes(motion_cross(ov[j]), c)
            ancestors[j] = [*ancestors[parent], j] if parent > 0 else [j]
        R_root = self.oMi[1].R if root is not None else None
        return MotionColumns(oMi, oMf, R_root, cols, dcols, ov, ancestors)

    def frame_jacobians(self, name: str, *, task: str = "") -> tuple[ca.SX, ca.SX]:
        """(J, Jdot) of the frame ``name`` in LOCAL_WORLD_ALIGNED from the common frame's columns.

        J and Jdot are 6 x nv, rows [v; w] (the world velocity of the frame's origin and the
        world angular velocity), as ``pin.getFrameJacobian`` and
        ``pin.getFrameJacobianTimeVariation``; from :meth:`motion_columns`, with r the frame's
        origin in the common frame, column c = [c_v; c_w] of an ancestor joint and dc = [dc_v;
        dc_w] its rate:

            J_k = R_root [c_v - r x c_w ; c_w],
            Jdot_k = R_root [dc_v - rdot x c_w - r x dc_w ; dc_w],  rdot = J_v,common zeta,

        the rates taken in the inertial frame that coincides with the common frame now, whose
        rotation to the world, R_root, is constant (the identity without a root)."""
        fid = self.frame_id(name, task=task)
        mc = self.motion_columns()
        r = mc.oMf[fid].p
        lin = ca.SX.zeros(3, self.nv)
        ang = ca.SX.zeros(3, self.nv)
        dang = ca.SX.zeros(3, self.nv)
        dc_v = ca.SX.zeros(3, self.nv)
        for j in mc.ancestors[self.model.frames[fid].parentJoint]:
            jm = self.model.joints[j]
            sj = slice(jm.idx_v, jm.idx_v + jm.nv)
            c, dc = mc.cols[j], mc.dcols[j]
            lin[:, sj] = c[0:3, :] - ca.mtimes(skew(r), c[3:6, :])
            ang[:, sj] = c[3:6, :]
            dc_v[:, sj] = dc[0:3, :] - ca.mtimes(skew(r), dc[3:6, :])
            dang[:, sj] = dc[3:6, :]
        rdot = ca.mtimes(lin, self.v)
        dlin = dc_v - ca.mtimes(skew(rdot), ang)
        J, Jdot = ca.vertcat(lin, ang), ca.vertcat(dlin, dang)
        if mc.R_root is None:
            return J, Jdot
        R = mc.R_root
        return (
            ca.vertcat(ca.mtimes(R, lin), ca.mtimes(R, ang)),
            ca.vertcat(ca.mtimes(R, dlin), ca.mtimes(R, dang)),
        )

    def _velocity_map(self) -> ca.SX:
        """Q(q) with q_dot = Q(q) v: derivative of pin.integrate(q, v) at v = 0."""
        model = self.model
        Q = ca.SX.zeros(self.nq, self.nv)
        q = self.q
        for jid in range(1, model.njoints):
            joint = model.joints[jid]
            kind = _joint_kind(joint)
            iq, iv = joint.idx_q, joint.idx_v
            if kind == "JointModelFreeFlyer":
                x, y, z, w = q[iq + 3], q[iq + 4], q[iq + 5], q[iq + 6]
                R = quat_to_rotation(x, y, z, w)
                Q[iq : iq + 3, iv : iv + 3] = R  # p_dot = R v_LOCAL
                # quat_dot = 1/2 quat (x) (omega_LOCAL, 0); layout (x, y, z, w)
                G = 0.5 * ca.vertcat(
                    ca.horzcat(w, -z, y),
                    ca.horzcat(z, w, -x),
                    ca.horzcat(-y, x, w),
                    ca.horzcat(-x, -y, -z),
                )
                Q[iq + 3 : iq + 7, iv + 3 : iv + 6] = G
            elif kind.startswith("JointModelRUB"):
                Q[iq, iv] = -q[iq + 1]
                Q[iq + 1, iv] = q[iq]
            else:
                Q[iq, iv] = 1
        return Q

    def _center_of_mass(self) -> ca.SX:
        model = self.model
        total = 0.0
        acc = ca.SX.zeros(3, 1)
        for jid in range(1, model.njoints):
            inertia = model.inertias[jid]
            m = float(inertia.mass)
            if m == 0.0:
                continue
            acc = acc + m * self.oMi[jid].act(ca.SX(ca.DM(np.asarray(inertia.lever))))
            total += m
        if total <= 0.0:
            return acc  # no mass: CoM undefined, CenterOfMassTask rejects this
        return acc / total

    @property
    def total_mass(self) -> float:
        """Mass of the bodies supported by joints 1.. (kg), as pinocchio.computeTotalMass."""
        return float(sum(self.model.inertias[j].mass for j in range(1, self.model.njoints)))
