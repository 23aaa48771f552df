"""Test-local stand-ins for the controller's collaborators (no tests here).

The controller codes against two interfaces written elsewhere in the project:

- a model with ``terms(q, v) -> terms`` (``terms.M, .C, .D_L, .g``), ``nq``, ``nv``;
- a task stack with ``evaluate(q, v) -> state`` (``state.x, .J, .Jdot, .Jdot_v``), ``tasks``
  (``.name, .dim, .error(x, x_d)``), ``dims``, ``names``.

Here both are built straight from Pinocchio so that the controller math is tested on its own:
M = crba (symmetrised), C = computeCoriolisMatrix (so Mdot = C + C^T), g = generalized gravity,
D_L = sum_k J_k^T D_k J_k over the links' LOCAL body Jacobians with random SPD D_k (SPD overall).
Tasks: frame position (LOCAL_WORLD_ALIGNED linear rows), frame angular velocity
(LOCAL_WORLD_ALIGNED angular rows; its "x" is log3(R), which is NOT the integral of those rows, so
it is only used where the math does not need x to be consistent with J), joint selector rows.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from types import SimpleNamespace

import example_robot_data as erd
import numpy as np
import pinocchio as pin

from eelume.model.robot import load_eelume_model


class PinModel:
    """Rigid-body terms of a Pinocchio model, with an optional random SPD linear damping."""

    def __init__(self, model: pin.Model, *, damping_seed: int | None = 0, inertia_scale=1.0):
        self.model = model
        self.data = model.createData()
        self.nq, self.nv = model.nq, model.nv
        self.inertia_scale = inertia_scale
        self._D = []
        if damping_seed is not None:
            rng = np.random.default_rng(damping_seed)
            for _ in range(1, model.njoints):
                A = rng.normal(size=(6, 6))
                self._D.append(A @ A.T + 0.5 * np.eye(6))

    def terms(self, q: np.ndarray, v: np.ndarray) -> SimpleNamespace:
        m, d = self.model, self.data
        M = pin.crba(m, d, q)
        M = np.triu(M) + np.triu(M, 1).T
        C = pin.computeCoriolisMatrix(m, d, q, v).copy()
        g = pin.computeGeneralizedGravity(m, d, q).copy()
        D_L = np.zeros((m.nv, m.nv))
        if self._D:
            pin.computeJointJacobians(m, d, q)
            for j, Dj in zip(range(1, m.njoints), self._D, strict=True):
                Jj = pin.getJointJacobian(m, d, j, pin.LOCAL)
                D_L += Jj.T @ Dj @ Jj
        s = self.inertia_scale
        return SimpleNamespace(M=s * M, C=s * C, D_L=D_L, g=g)


@dataclass
class PinTask:
    name: str
    dim: int
    kind: str  # "position" | "angular" | "joints"
    frame: int = -1
    joints: tuple[int, ...] = ()

    def error(self, x: np.ndarray, x_d: np.ndarray) -> np.ndarray:
        return np.asarray(x) - np.asarray(x_d)


class PinStack:
    """Minimal task stack with the interface of tasks/stack.py."""

    def __init__(self, model: pin.Model, tasks: list[PinTask]):
        self.model = model
        self.data = model.createData()
        self.tasks = tasks
        self.dims = tuple(t.dim for t in tasks)
        self.names = tuple(t.name for t in tasks)

    def evaluate(self, q: np.ndarray, v: np.ndarray) -> SimpleNamespace:
        m, d = self.model, self.data
        pin.computeJointJacobiansTimeVariation(m, d, q, v)  # also computes the Jacobians
        pin.updateFramePlacements(m, d)
        xs, Js, Jds = [], [], []
        for t in self.tasks:
            if t.kind in ("position", "angular"):
                rows = slice(0, 3) if t.kind == "position" else slice(3, 6)
                Jf = pin.getFrameJacobian(m, d, t.frame, pin.LOCAL_WORLD_ALIGNED)[rows]
                Jdf = pin.getFrameJacobianTimeVariation(m, d, t.frame, pin.LOCAL_WORLD_ALIGNED)
                Jdf = Jdf[rows]
                oMf = d.oMf[t.frame]
                x = oMf.translation.copy() if t.kind == "position" else pin.log3(oMf.rotation)
            else:
                Jf = np.zeros((t.dim, m.nv))
                x = np.zeros(t.dim)
                for row, jid in enumerate(t.joints):
                    jm = m.joints[jid]
                    Jf[row, jm.idx_v] = 1.0
                    if jm.nq == 2:  # unbounded revolute: (cos, sin)
                        x[row] = np.arctan2(q[jm.idx_q + 1], q[jm.idx_q])
                    else:
                        x[row] = q[jm.idx_q]
                Jdf = np.zeros_like(Jf)
            xs.append(np.array(x, dtype=float))
            Js.append(np.array(Jf))
            Jds.append(np.array(Jdf))
        return SimpleNamespace(x=xs, J=Js, Jdot=Jds, Jdot_v=[Jd @ v for Jd in Jds])


@dataclass
class Case:
    """A robot, its controller model, its 3-level stack and a seeded state sampler."""

    name: str
    pin_model: pin.Model
    model: PinModel
    stack: PinStack
    q0: np.ndarray

    def random_state(self, seed: int, *, spread: float = 0.3, speed: float = 0.5):
        rng = np.random.default_rng(seed)
        m = self.pin_model
        q = pin.integrate(m, self.q0, spread * rng.normal(size=m.nv))
        v = speed * rng.normal(size=m.nv)
        a = rng.normal(size=m.nv)
        return q, v, a


def _three_level_stack(m: pin.Model, frame: str, joint_ids: list[int]) -> PinStack:
    fid = m.getFrameId(frame)
    return PinStack(
        m,
        [
            PinTask("ee_position", 3, "position", frame=fid),
            PinTask("ee_angular", 3, "angular", frame=fid),
            PinTask("joints", len(joint_ids), "joints", joints=tuple(joint_ids)),
        ],
    )


@cache
def eelume_case() -> Case:
    m = load_eelume_model()
    q0 = pin.neutral(m)
    for jid in range(2, m.njoints):
        if m.names[jid] in ("joint_2", "joint_4", "joint_6", "joint_8"):
            q0[m.joints[jid].idx_q] = np.pi / 4
    stack = _three_level_stack(m, "end_effector", list(range(2, m.njoints)))
    return Case("eelume", m, PinModel(m), stack, q0)


@cache
def panda_case() -> Case:
    full = erd.load("panda").model
    lock = [full.getJointId("panda_finger_joint1"), full.getJointId("panda_finger_joint2")]
    m = pin.buildReducedModel(full, lock, pin.neutral(full))
    q0 = np.array([0.0, -0.4, 0.0, -2.0, 0.0, 1.6, 0.8])
    stack = _three_level_stack(m, "panda_hand_tcp", [m.getJointId("panda_joint3")])
    return Case("panda", m, PinModel(m), stack, q0)


@cache
def bluevolta_case() -> Case:
    m = erd.load("bluevolta_bravo7_gripper").model
    # The two gripper fingers are massless in the description (M singular): give their joints a
    # small rotor inertia (armature, constant, so Mdot = C + C^T still holds).
    for name in ("bravo_finger1_joint", "bravo_finger2_joint"):
        m.armature[m.joints[m.getJointId(name)].idx_v] = 1e-3
    q0 = pin.neutral(m)
    for name, angle in (("joint2", 0.6), ("joint3", 0.8), ("joint5", 0.5)):
        jm = m.joints[m.getJointId(name)]
        q0[jm.idx_q] = angle
    stack = _three_level_stack(m, "grasping_poing", list(range(2, m.njoints)))
    return Case("bluevolta", m, PinModel(m), stack, q0)


CASES = {"eelume": eelume_case, "panda": panda_case, "bluevolta": bluevolta_case}


def chain_at(case: Case, q: np.ndarray, v: np.ndarray, **kwargs):
    """The ProjectorChain of ``case`` at (q, v)."""
    from controllers.projectors import ProjectorChain

    terms = case.model.terms(q, v)
    state = case.stack.evaluate(q, v)
    return ProjectorChain(
        terms.M, terms.C, terms.D_L, state.J, state.Jdot, v, names=case.stack.names, **kwargs
    )
