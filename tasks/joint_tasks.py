"""Joint-space task: the angles/positions of a subset of 1-DoF joints (paper task 3, eq. (4)).

x_k = theta_k (rad for revolute, m for prismatic). For a continuous joint (RUB*, stored as
(cos, sin)) x_k = atan2(sin, cos) in (-pi, pi] and :meth:`JointTask.error` wraps its difference
to (-pi, pi]. The Jacobian is the joint selector (rows of the identity in v coordinates) and its
time derivative zero, by construction (:meth:`JointTask.derivatives`): for a continuous joint
d/dt atan2(s, c) = (c sdot - s cdot) / (c^2 + s^2) = theta_dot along (cdot, sdot) = (-s, c)
theta_dot, which CasADi's AD would leave as the entry (c^2 + s^2) / (c^2 + s^2), not a constant.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np
import pinocchio as pin

from eelume.errors import TaskError
from eelume.ops import ops_for
from tasks.base import Task
from tasks.derivatives import TaskDerivatives
from tasks.kinematics import SymbolicKinematics
from tasks.rotations import wrap_angle

__all__ = ["ONE_DOF_JOINT_TYPES", "JointTask"]

_REVOLUTE = ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned")
_CONTINUOUS = ("JointModelRUBX", "JointModelRUBY", "JointModelRUBZ")
_PRISMATIC = ("JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned")
ONE_DOF_JOINT_TYPES: tuple[str, ...] = _REVOLUTE + _CONTINUOUS + _PRISMATIC


class JointTask(Task):
    """Positions of the 1-DoF joints ``joints`` (by name, in the given order).

    Units are fixed when the task is compiled against a model ("rad" for revolute and
    continuous, "m" for prismatic); until then they read "rad". Unknown names raise TaskError
    listing the valid joint names; a joint that is not 1-DoF (e.g. the free-flyer) raises
    TaskError naming it and its type.
    """

    def __init__(self, joints: Sequence[str], name: str = "joints") -> None:
        if isinstance(joints, str) or not isinstance(joints, Sequence):
            raise TaskError(
                f"JointTask {name!r}: joints must be a sequence of joint names, got {joints!r}"
            )
        joints = tuple(joints)
        if not joints:
            raise TaskError(f"JointTask {name!r}: joints must name at least one joint")
        bad = [j for j in joints if not isinstance(j, str)]
        if bad:
            raise TaskError(f"JointTask {name!r}: joint names must be strings, got {bad!r}")
        dup = sorted({j for j in joints if joints.count(j) > 1})
        if dup:
            raise TaskError(f"JointTask {name!r}: duplicate joint names {dup}")
        super().__init__(name, len(joints), ("rad",) * len(joints))
        self.joints: tuple[str, ...] = joints
        self._continuous = np.zeros(len(joints), dtype=bool)

    @classmethod
    def all_joints(cls, model: pin.Model, name: str = "joints") -> JointTask:
        """A JointTask on every 1-DoF joint of ``model`` in model order."""
        names = [
            model.names[j]
            for j in range(1, model.njoints)
            if model.joints[j].shortname() in ONE_DOF_JOINT_TYPES
        ]
        return cls(names, name=name)

    def expression(self, kin: SymbolicKinematics) -> ca.SX:
        """The selected joint coordinates (m_i x 1; rad or m per joint)."""
        rows = []
        units = []
        for k, jname in enumerate(self.joints):
            jid = kin.joint_id(jname, task=self.name)
            kind = kin.joint_type(jid)
            if kind not in ONE_DOF_JOINT_TYPES:
                raise TaskError(
                    f"task {self.name!r}: joint {jname!r} has type {kind}, not a 1-DoF joint; "
                    f"JointTask supports {', '.join(ONE_DOF_JOINT_TYPES)}"
                )
            iq = kin.model.joints[jid].idx_q
            if kind in _CONTINUOUS:
                rows.append(ca.atan2(kin.q[iq + 1], kin.q[iq]))
                self._continuous[k] = True
            else:
                rows.append(kin.q[iq])
                self._continuous[k] = False
            units.append("m" if kind in _PRISMATIC else "rad")
        self.units = tuple(units)
        return ca.vertcat(*rows)

    def derivatives(self, kin: SymbolicKinematics) -> TaskDerivatives:
        """x (:meth:`checked_expression`), J = the selector of the joints' velocity entries
        (constant 1.0 entries), Jdot = 0 and Jdot zeta = 0 (module doc): a constant selector
        lets the controller take its selector chain (``controllers._compiled.selector_rows``)."""
        x = self.checked_expression(kin)
        J = ca.SX(self.dim, kin.nv)
        for k, jname in enumerate(self.joints):
            J[k, kin.model.joints[kin.joint_id(jname, task=self.name)].idx_v] = 1.0
        return TaskDerivatives(x, J, ca.SX(self.dim, kin.nv), ca.SX(self.dim, 1))

    def error(self, x: Any, x_d: Any) -> Any:
        """x - x_d, wrapped to (-pi, pi] for continuous joints (both backends, eelume.ops)."""
        e = super().error(x, x_d)
        if not self._continuous.any():
            return e
        return ops_for(e).where(self._continuous, wrap_angle(e), e)
