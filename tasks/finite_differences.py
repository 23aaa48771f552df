"""Finite differences on the configuration manifold, to check task derivatives numerically.

Finite differences are taken on the configuration manifold with ``pin.integrate``, so they are
w.r.t. zeta (Pinocchio's v, LOCAL twist for a free-flyer), like the task Jacobians.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
import pinocchio as pin

__all__ = [
    "fd_jacobian",
    "fd_time_derivative",
    "pin_random_configurations",
    "random_configurations",
    "synthetic_model",
]


def random_configurations(
    model: pin.Model, n: int, seed: int, scale: float = np.pi
) -> Iterator[np.ndarray]:
    """``n`` reproducible configurations q = integrate(neutral, u), u ~ U(-scale, scale)^nv.

    Covers every joint type (free-flyer attitudes over all of SO(3) for scale = pi, continuous
    joints around the whole circle); joint limits are ignored (kinematics only).
    """
    rng = np.random.default_rng(seed)
    q0 = pin.neutral(model)
    for _ in range(n):
        yield pin.integrate(model, q0, rng.uniform(-scale, scale, model.nv))


def pin_random_configurations(
    model: pin.Model, n: int, seed: int, box: float = 2.0
) -> Iterator[np.ndarray]:
    """``n`` configurations from pin.randomConfiguration (seeded with pin.seed), with infinite
    position bounds (free-flyer translations) replaced by +-``box`` (m)."""
    lo = np.where(np.abs(model.lowerPositionLimit) < 1e100, model.lowerPositionLimit, -box)
    hi = np.where(np.abs(model.upperPositionLimit) < 1e100, model.upperPositionLimit, box)
    pin.seed(seed)
    for _ in range(n):
        yield pin.randomConfiguration(model, lo, hi)


def fd_jacobian(
    f: Callable[[np.ndarray], np.ndarray], model: pin.Model, q: np.ndarray, h: float = 1e-6
) -> np.ndarray:
    """Central differences (m, nv): column k = (f(q + h e_k) - f(q - h e_k)) / 2h, '+' being
    pin.integrate."""
    cols = []
    for k in range(model.nv):
        e = np.zeros(model.nv)
        e[k] = h
        cols.append((f(pin.integrate(model, q, e)) - f(pin.integrate(model, q, -e))) / (2 * h))
    return np.stack(cols, axis=-1)


def fd_time_derivative(
    f: Callable[[np.ndarray], np.ndarray],
    model: pin.Model,
    q: np.ndarray,
    v: np.ndarray,
    h: float = 1e-6,
) -> np.ndarray:
    """Central difference of f along the motion q(t) = integrate(q, t v) (constant zeta) at t=0."""
    return (f(pin.integrate(model, q, h * v)) - f(pin.integrate(model, q, -h * v))) / (2 * h)


def synthetic_model(seed: int = 0) -> pin.Model:
    """A floating tree using every joint type tasks.kinematics supports, with random (seeded)
    joint placements, inertias and an extra operational frame on every joint."""
    rng = np.random.default_rng(seed)

    def unit(v: np.ndarray) -> np.ndarray:
        return v / np.linalg.norm(v)

    def placement() -> pin.SE3:
        R = pin.exp3(rng.uniform(-np.pi, np.pi, 3) * 0.5)
        return pin.SE3(R, rng.uniform(-0.5, 0.5, 3))

    model = pin.Model()
    model.name = "synthetic"
    kinds = [
        pin.JointModelRX(),
        pin.JointModelRY(),
        pin.JointModelRZ(),
        pin.JointModelRUBX(),
        pin.JointModelRUBY(),
        pin.JointModelRUBZ(),
        pin.JointModelPX(),
        pin.JointModelPY(),
        pin.JointModelPZ(),
        pin.JointModelRevoluteUnaligned(unit(np.array([0.3, -0.5, 0.8]))),
        pin.JointModelPrismaticUnaligned(unit(np.array([-0.6, 0.2, 0.4]))),
    ]
    joints = [model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root_joint")]
    for k, jm in enumerate(kinds):
        # a tree: mostly a chain, every third joint branches off an earlier joint
        parent = joints[-1] if k % 3 else joints[int(rng.integers(0, len(joints)))]
        joints.append(model.addJoint(parent, jm, placement(), f"j{k}_{jm.shortname()[10:]}"))
    for jid in joints:
        mass = float(rng.uniform(0.5, 3.0))
        inertia = pin.Inertia(mass, rng.uniform(-0.2, 0.2, 3), np.diag(rng.uniform(0.1, 0.5, 3)))
        model.appendBodyToJoint(jid, inertia, pin.SE3.Identity())
        fid = model.addJointFrame(jid, -1)
        model.addFrame(
            pin.Frame(f"{model.names[jid]}_tool", jid, fid, placement(), pin.FrameType.OP_FRAME)
        )
    return model
