"""Interaction with the environment (the paper's future work): contact models as external forces.

Every contact acts at one frame of the robot (e.g. the end-effector) with a wrench
W = [f; m] (N, N m): the force f applied at the frame's origin and the torque m, both in WORLD
axes (LOCAL_WORLD_ALIGNED). It enters eq. (1) as the generalized force

    tau_ext = J^T W,   J the frame's LOCAL_WORLD_ALIGNED Jacobian (6 x nv)

through the simulator's ``tau_ext`` hook (a contact is a callable ``(t, q, v) -> tau_ext``).

* :class:`PlaneContact` -- unilateral contact with a plane {x : n . (x - p0) = 0} (outward
  normal n). While the frame penetrates by d = -n . (x - p0) > 0 (m) the normal force is
  F_n = max(0, k d + c d_dot) (N; it never pulls), stiffness k (N/m), damping c (N s/m).
  Optional regularised Coulomb friction, coefficient ``friction`` = mu: an elasto-plastic
  tangential spring ("bristle") of stiffness k_t (N/m) and damping c_t (N s/m) anchored where the
  contact sticks, F_t,trial = -k_t P (x - a) - c_t P x_dot with P = I - n n^T; the tangential force
  is F_t = F_t,trial while |F_t,trial| <= mu F_n (stick: the frame stays put up to the bristle's
  deflection) and mu F_n F_t,trial / |F_t,trial| otherwise (slip: |F_t| = mu F_n exactly). The
  anchor a is the contact's state; it moves only between simulation steps (:meth:`advance`, at
  the accepted state): on slip to where the bristle carries exactly mu F_n, at touch-down to the
  touch-down point. Within a step the force is a continuous function of (q, v).
* :class:`DockingContact` -- bilateral grasp / docking: a 6-D spring-damper pulling the frame to
  a fixed handle pose H = (R_H, p_H): f = -k (x - p_H) - c x_dot,
  m = -k_r log3(R R_H^T) - c_r omega (world axes; log3 the rotation vector, rad).
* :class:`ConstantWrench` -- a given constant wrench at a frame from a start time on (a test
  load, or a tool's reaction).

:class:`Interaction` bundles contacts (summed) and force/torque sensors
(:mod:`eelume.sim.force_sensor`); the simulator calls its :meth:`Interaction.record` once per
logged sample with the TRUE state (friction anchors, sensor filters) and logs the returned
arrays in the result's diagnostics: ``contact_<name>`` (6,) the wrench W of each contact,
``contact_<name>_point`` (3,) where it acts, ``ft_<name>`` (6,) each sensor's measurement; a
meshcat replay draws the contact forces as arrows (:mod:`eelume.viz.viewer`).

With the impedance law (26) the level-1 closed loop (38) settles at K_1 x~_1 = F, so pushing a
reference ``delta`` metres into a frictionless plane of normal n gives |F| = k K_n delta /
(k + K_n) with K_n = 1 / (n^T K_1^-1 n): the wall's spring k in series with the stiffness the
law shows along n, the inverse of the compliance K_1^-1 reduced to n (the force is along n, the
displacement K_1^-1 F is not). It equals n^T K_1 n only when n is an eigenvector of K_1; at a
wall tilted 45 deg between axes of gains 40 and 30 N/m the two are 2.1 % apart
(tests/test_contact.py, tests/test_contact_stiffness.py; the same K_n as
:mod:`eelume.study.interaction`'s prediction).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from eelume.errors import ModelFileError, ParameterError

if TYPE_CHECKING:
    from eelume.sim.simulator import PlantState

__all__ = ["ConstantWrench", "Contact", "DockingContact", "Interaction", "PlaneContact"]


def _nonnegative(owner: str, name: str, value: Any, unit: str, *, positive: bool = False) -> float:
    """``value`` as a finite float >= 0 (> 0 with ``positive``), else ParameterError naming it."""
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.floating, np.integer))
    ok = ok and math.isfinite(value) and (value > 0 if positive else value >= 0)
    if not ok:
        bound = f"{'> 0' if positive else '>= 0'} {unit}".rstrip()
        raise ParameterError(f"{owner}: {name} must be {bound} (a finite number), got {value!r}")
    return float(value)


def _vector(owner: str, name: str, value: Any, size: int) -> np.ndarray:
    x = np.asarray(value, dtype=float).reshape(-1)
    if x.shape != (size,) or not np.all(np.isfinite(x)):
        raise ParameterError(
            f"{owner}: {name} must be {size} finite numbers, got {np.asarray(value).tolist()!r}"
        )
    return x


class Contact(ABC):
    """A contact at ``frame`` of ``model``: an external wrench W(t, q, v) and its tau_ext.

    Subclasses implement :meth:`wrench_world`; stateful ones (friction) also :meth:`advance`
    and :meth:`reset`. ``name`` labels the logs (default: the class's kind).
    """

    kind: str = "contact"

    def __init__(self, model: pin.Model, frame: str, name: str | None = None) -> None:
        owner = type(self).__name__
        if not isinstance(frame, str) or not model.existFrame(frame):
            raise ModelFileError(f"{owner}: model {model.name!r} has no frame {frame!r}")
        self.model = model
        self.frame = frame
        self.frame_id = model.getFrameId(frame)
        self.name = str(name) if name is not None else self.kind
        self.data = model.createData()

    def kinematics(self, q: np.ndarray) -> tuple[pin.SE3, np.ndarray]:
        """(oMf, J): the frame's pose and its LOCAL_WORLD_ALIGNED Jacobian (6, nv) at q."""
        J = pin.computeFrameJacobian(
            self.model, self.data, q, self.frame_id, pin.LOCAL_WORLD_ALIGNED
        )
        return self.data.oMf[self.frame_id], J

    def wrench(self, t: float, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(W (6,) [N; N m] at the frame origin in world axes, J (6, nv) LOCAL_WORLD_ALIGNED)."""
        pose, J = self.kinematics(q)
        return self.wrench_world(t, pose, J @ v), J

    @abstractmethod
    def wrench_world(self, t: float, pose: pin.SE3, twist: np.ndarray) -> np.ndarray:
        """W (6,) from the frame's pose and world-aligned twist [v; omega] (6,)."""

    def advance(self, t: float, q: np.ndarray, v: np.ndarray) -> None:  # noqa: B027 (a hook)
        """Update the contact's state at an accepted sample (default: stateless)."""

    def reset(self) -> None:  # noqa: B027 (a hook)
        """Forget the state of an earlier run (default: stateless)."""

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The generalized force J^T W of the contact at (t, q, v)."""
        W, J = self.wrench(t, q, v)
        return J.T @ W


class PlaneContact(Contact):
    """Unilateral spring-damper plane contact of ``frame``, with optional regularised Coulomb
    friction (module docstring). ``point`` p0 and ``normal`` n (outward, normalised here) in
    world coordinates [m]; ``stiffness`` k > 0 [N/m], ``damping`` c >= 0 [N s/m],
    ``friction`` mu >= 0, ``tangential_stiffness`` k_t > 0 [N/m] (default k),
    ``tangential_damping`` c_t >= 0 [N s/m] (default c)."""

    kind = "plane"

    def __init__(
        self,
        model: pin.Model,
        frame: str,
        point: Any,
        normal: Any,
        stiffness: float,
        damping: float = 0.0,
        *,
        friction: float = 0.0,
        tangential_stiffness: float | None = None,
        tangential_damping: float | None = None,
        name: str | None = None,
    ) -> None:
        super().__init__(model, frame, name)
        owner = "PlaneContact"
        self.point = _vector(owner, "point", point, 3)
        n = _vector(owner, "normal", normal, 3)
        if not np.linalg.norm(n) > 0:
            raise ParameterError("PlaneContact: the normal must be a non-zero 3-vector")
        self.normal = n / np.linalg.norm(n)
        self.stiffness = _nonnegative(owner, "stiffness", stiffness, "N/m", positive=True)
        self.damping = _nonnegative(owner, "damping", damping, "N s/m")
        self.friction = _nonnegative(owner, "friction (Coulomb coefficient mu)", friction, "")
        kt = self.stiffness if tangential_stiffness is None else tangential_stiffness
        ct = self.damping if tangential_damping is None else tangential_damping
        self.tangential_stiffness = _nonnegative(
            owner, "tangential_stiffness", kt, "N/m", positive=True
        )
        self.tangential_damping = _nonnegative(owner, "tangential_damping", ct, "N s/m")
        self.P = np.eye(3) - np.outer(self.normal, self.normal)
        self.anchor: np.ndarray | None = None  # where the bristle is anchored (stick point)

    def depth(self, x: np.ndarray) -> float:
        """Penetration d = -n . (x - p0) [m] of the point x (> 0 inside)."""
        return -float(self.normal @ (x - self.point))

    def normal_force(self, x: np.ndarray, xdot: np.ndarray) -> float:
        """F_n >= 0 [N] at the point x moving with xdot."""
        d = self.depth(x)
        if d <= 0:
            return 0.0
        return max(0.0, self.stiffness * d - self.damping * float(self.normal @ xdot))

    def _tangential(self, x: np.ndarray, xdot: np.ndarray, F_n: float) -> tuple[np.ndarray, bool]:
        """(F_t (3,), slipping) of the friction model at the point x."""
        if self.friction == 0.0 or F_n == 0.0:
            return np.zeros(3), False
        a = x if self.anchor is None else self.anchor
        trial = -self.tangential_stiffness * (self.P @ (x - a)) - self.tangential_damping * (
            self.P @ xdot
        )
        size = float(np.linalg.norm(trial))
        limit = self.friction * F_n
        if size <= limit:
            return trial, False
        return trial * (limit / size), True

    def wrench_world(self, t: float, pose: pin.SE3, twist: np.ndarray) -> np.ndarray:
        """The wall's normal and friction force on the point (world frame), as a wrench."""
        x, xdot = pose.translation, twist[:3]
        F_n = self.normal_force(x, xdot)
        F_t, _ = self._tangential(x, xdot, F_n)
        return np.concatenate([F_n * self.normal + F_t, np.zeros(3)])

    def force(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(F (3,) in the world frame [N], J the frame's LOCAL_WORLD_ALIGNED linear Jacobian)."""
        W, J = self.wrench(0.0, q, v)
        return W[:3], J[:3]

    def advance(self, t: float, q: np.ndarray, v: np.ndarray) -> None:
        """Move the friction anchor at an accepted sample: released off contact, set at
        touch-down, dragged along on slip so that the bristle carries exactly mu F_n."""
        if self.friction == 0.0:
            return
        pose, J = self.kinematics(q)
        x, xdot = pose.translation, (J @ v)[:3]
        F_n = self.normal_force(x, xdot)
        if F_n == 0.0:
            self.anchor = None
            return
        if self.anchor is None:
            self.anchor = x.copy()
            return
        F_t, slipping = self._tangential(x, xdot, F_n)
        if slipping:  # -k_t P (x - a) = F_t, a on the plane through x
            self.anchor = x + F_t / self.tangential_stiffness

    def reset(self) -> None:
        """Forget the stick anchor (a new run)."""
        self.anchor = None


class DockingContact(Contact):
    """Bilateral 6-D spring-damper from ``frame`` to a fixed ``handle`` pose (``pin.SE3``, world):
    f = -k (x - p_H) - c x_dot, m = -k_r log3(R R_H^T) - c_r omega (world axes). ``stiffness``
    k > 0 [N/m], ``damping`` c >= 0 [N s/m], ``rotational_stiffness`` k_r >= 0 [N m/rad],
    ``rotational_damping`` c_r >= 0 [N m s/rad]."""

    kind = "docking"

    def __init__(
        self,
        model: pin.Model,
        frame: str,
        handle: pin.SE3,
        stiffness: float,
        damping: float = 0.0,
        rotational_stiffness: float = 0.0,
        rotational_damping: float = 0.0,
        *,
        name: str | None = None,
    ) -> None:
        super().__init__(model, frame, name)
        owner = "DockingContact"
        if not isinstance(handle, pin.SE3):
            raise ParameterError(f"DockingContact: handle must be a pinocchio.SE3, got {handle!r}")
        self.handle = handle.copy()
        self.stiffness = _nonnegative(owner, "stiffness", stiffness, "N/m", positive=True)
        self.damping = _nonnegative(owner, "damping", damping, "N s/m")
        self.rotational_stiffness = _nonnegative(
            owner, "rotational_stiffness", rotational_stiffness, "N m/rad"
        )
        self.rotational_damping = _nonnegative(
            owner, "rotational_damping", rotational_damping, "N m s/rad"
        )

    def wrench_world(self, t: float, pose: pin.SE3, twist: np.ndarray) -> np.ndarray:
        """The docking spring-damper's wrench towards the handle (world frame)."""
        f = (
            -self.stiffness * (pose.translation - self.handle.translation)
            - self.damping * twist[:3]
        )
        angle = pin.log3(pose.rotation @ self.handle.rotation.T)
        m = -self.rotational_stiffness * angle - self.rotational_damping * twist[3:]
        return np.concatenate([f, m])


class ConstantWrench(Contact):
    """A constant ``wrench`` [f; m] (6,) [N; N m] in world axes at ``frame``, acting for
    t >= ``start`` [s] (zero before)."""

    kind = "wrench"

    def __init__(
        self,
        model: pin.Model,
        frame: str,
        wrench: Any,
        *,
        start: float = 0.0,
        name: str | None = None,
    ) -> None:
        super().__init__(model, frame, name)
        self.value = _vector("ConstantWrench", "wrench", wrench, 6)
        if not (isinstance(start, (int, float)) and math.isfinite(start)):
            raise ParameterError(f"ConstantWrench: start must be a finite time [s], got {start!r}")
        self.start = float(start)

    def wrench_world(self, t: float, pose: pin.SE3, twist: np.ndarray) -> np.ndarray:
        """The constant wrench from ``start`` on, zero before."""
        return self.value.copy() if t >= self.start else np.zeros(6)


class Interaction:
    """Contacts (their tau_ext summed) and the force/torque sensors that measure them: the
    simulator's ``tau_ext``. The simulator calls :meth:`reset` at the start of a run and
    :meth:`record` once per logged sample with the true state (module docstring)."""

    def __init__(self, contacts: Sequence[Contact], sensors: Sequence[Any] = ()) -> None:
        self.contacts = list(contacts)
        self.sensors = list(sensors)
        if not self.contacts:
            raise ParameterError("Interaction: give at least one contact")
        for c in self.contacts:
            if not isinstance(c, Contact):
                raise ParameterError(f"Interaction: {c!r} is not an eelume.sim.contact.Contact")
        names = [c.name for c in self.contacts] + [s.name for s in self.sensors]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ParameterError(
                f"Interaction: the logs need distinct names, {twice} appear more than once "
                "(give name=...)"
            )
        for s in self.sensors:
            foreign = [c.name for c in s.contacts if not any(c is d for d in self.contacts)]
            if foreign:
                raise ParameterError(
                    f"Interaction: sensor {s.name!r} measures contact(s) {foreign} that are not "
                    "among this interaction's contacts (they would not act on the robot)"
                )

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The sum of the contacts' generalized forces at (t, q, v)."""
        return sum((c(t, q, v) for c in self.contacts), np.zeros(self.contacts[0].model.nv))

    def reset(self) -> None:
        """Reset every contact and sensor (a new run)."""
        for c in self.contacts:
            c.reset()
        for s in self.sensors:
            s.reset()

    def record(self, state: PlantState) -> dict[str, np.ndarray]:
        """Advance every contact's and sensor's state to the accepted sample ``state`` (the
        true (t, q, v) and the actuators' input held until t) and return what to log:
        ``contact_<name>`` W (6,) world axes, ``contact_<name>_point`` its point of application
        (3,) [m, world], ``ft_<name>`` the sensor's measured wrench (6,) in its LOCAL frame. The
        held input (``state.u`` or ``state.tau``) with the contacts' tau_ext gives the plant's
        acceleration, hence the sensors' inertial loads
        (:meth:`eelume.sim.force_sensor.ForceTorqueSensor.sample`)."""
        t, q, v = state.t, state.q, state.v
        logs: dict[str, np.ndarray] = {}
        for c in self.contacts:
            c.advance(t, q, v)
            logs[f"contact_{c.name}"] = c.wrench(t, q, v)[0]
            logs[f"contact_{c.name}_point"] = c.data.oMf[c.frame_id].translation.copy()
        if self.sensors:
            ext = self(t, q, v)
            for s in self.sensors:
                logs[f"ft_{s.name}"] = s.sample(state, tau_ext=ext)
        return logs
