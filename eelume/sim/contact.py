"""Interaction with the environment (the paper's future work): a compliant plane contact.

A frame (e.g. the end-effector) touching a plane {x : n . (x - p0) = 0} with the outward normal n
feels, while it penetrates by d = -n . (x - p0) > 0 (m), the normal force

    F = max(0, k d + c d_dot) n        (N, world frame; it never pulls)

with stiffness k (N/m) and damping c (N s/m). As a generalized force it enters eq. (1) as
tau_ext = J^T F, J the LOCAL_WORLD_ALIGNED linear Jacobian of the frame, through the simulator's
``tau_ext`` hook. With the impedance law (26) the level-1 closed loop (38) settles at
K_1 x~_1 = F, so pushing a reference ``delta`` metres into the plane gives the contact force
|F| = k K_n delta / (k + K_n), K_n = n^T K_1 n (checked in tests/test_contact.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from eelume.errors import ModelFileError, ParameterError

__all__ = ["PlaneContact"]


@dataclass
class PlaneContact:
    """Unilateral spring-damper contact of ``frame`` with a plane; a ``tau_ext`` callable."""

    model: pin.Model
    frame: str
    point: np.ndarray
    normal: np.ndarray
    stiffness: float
    damping: float = 0.0
    data: pin.Data = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.model.existFrame(self.frame):
            raise ModelFileError(
                f"PlaneContact: model {self.model.name!r} has no frame {self.frame!r}"
            )
        self.point = np.asarray(self.point, dtype=float).reshape(3)
        n = np.asarray(self.normal, dtype=float).reshape(3)
        if not np.linalg.norm(n) > 0:
            raise ParameterError("PlaneContact: the normal must be a non-zero 3-vector")
        self.normal = n / np.linalg.norm(n)
        if not (self.stiffness > 0 and self.damping >= 0):
            raise ParameterError(
                f"PlaneContact: stiffness must be > 0 N/m and damping >= 0 N s/m, got "
                f"{self.stiffness}, {self.damping}"
            )
        self.frame_id = self.model.getFrameId(self.frame)
        self.data = self.model.createData()

    def force(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(F in the world frame [N], J the frame's LOCAL_WORLD_ALIGNED linear Jacobian)."""
        J = pin.computeFrameJacobian(
            self.model, self.data, q, self.frame_id, pin.LOCAL_WORLD_ALIGNED
        )[:3]
        x = self.data.oMf[self.frame_id].translation
        depth = -float(self.normal @ (x - self.point))
        rate = -float(self.normal @ (J @ v))
        magnitude = max(0.0, self.stiffness * depth + self.damping * rate) if depth > 0 else 0.0
        return magnitude * self.normal, J

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        F, J = self.force(q, v)
        return J.T @ F
