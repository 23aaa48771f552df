"""A six-axis force/torque sensor at a frame (e.g. the end-effector's wrist), measuring contacts.

The sensor at frame S measures the wrench that the given contacts exert on the robot, reduced
to S's origin and expressed in S's LOCAL axes (as a real F/T sensor reports it):

    f_S = R_S^T sum_c f_c,    m_S = R_S^T sum_c (m_c + (p_c - p_S) x f_c)     [N; N m]

with the contacts' world-axes wrenches W_c = [f_c; m_c] at their frames' origins p_c
(:mod:`eelume.sim.contact`). The contacts must act on the part of the robot the sensor carries
rigidly (its link or a frame fixed to it, e.g. the end-effector frame of the sensor's link): then
the generalized force they exert is exactly

    tau_ext = J_S^T W_S,    J_S the sensor frame's LOCAL Jacobian (6 x nv),

which is what :meth:`ForceTorqueSensor.generalized_force` returns from the MEASURED wrench, for
the controller's external-force feedback (Remark 4, docs/control.md section 10).

Measurement model, per component, seeded (``seed``):

    W_meas = y + bias + n,   n ~ N(0, std^2)   (``force_std`` [N], ``torque_std`` [N m])

    y: first-order low-pass T ydot = W - y of the true wrench, time constant
       T = 1 / (2 pi ``bandwidth``) [s], discretised exactly for the input held between samples
       (zero-order hold): y_k = y_{k-1} + (1 - exp(-(t_k - t_{k-1}) / T)) (W_{k-1} - y_{k-1});
       the sensor is at steady state before its first sample (y_0 = W_0).

An ideal sensor (no noise, no bandwidth) is evaluated at the state it is asked about, so a
controller evaluated at every integrator stage sees the exact wrench (plus ``bias``). Otherwise
the sensor is SAMPLED: :meth:`sample` is called once per simulation step with the true state (by
:class:`~eelume.sim.contact.Interaction`, the simulator's ``tau_ext``) and the controller reads
the latest sample (zero-order hold).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from eelume.errors import ModelFileError, ParameterError
from eelume.sim.contact import Contact

__all__ = ["BiasTare", "ForceTorqueSensor", "free_of_plane"]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two 3-vectors (np.cross costs ~10x more for one pair)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _check(name: str, value: Any, unit: str, *, allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.floating, np.integer))
    if not (ok and math.isfinite(value) and value >= 0 and (not allow_none or value > 0)):
        bound = "> 0" if allow_none else ">= 0"
        raise ParameterError(
            f"ForceTorqueSensor: {name} must be {bound} {unit} (a finite number), got {value!r}"
        )
    return float(value)


class ForceTorqueSensor:
    """Six-axis F/T sensor at ``frame`` of ``model`` measuring ``contacts`` (module docstring).

    ``bias`` (6,) [N; N m] in the sensor's axes; ``force_std`` [N], ``torque_std`` [N m];
    ``bandwidth`` [Hz] (None: unfiltered); ``seed`` of the noise; ``name`` labels the log
    ``ft_<name>``.
    """

    def __init__(
        self,
        model: pin.Model,
        frame: str,
        contacts: Sequence[Contact],
        *,
        bias: Any = None,
        force_std: float = 0.0,
        torque_std: float = 0.0,
        bandwidth: float | None = None,
        seed: int = 0,
        name: str = "sensor",
    ) -> None:
        if not isinstance(frame, str) or not model.existFrame(frame):
            raise ModelFileError(f"ForceTorqueSensor: model {model.name!r} has no frame {frame!r}")
        self.contacts = list(contacts)
        if not self.contacts or not all(isinstance(c, Contact) for c in self.contacts):
            raise ParameterError(
                "ForceTorqueSensor: contacts must be a non-empty list of eelume.sim.contact."
                f"Contact, got {contacts!r}"
            )
        for c in self.contacts:
            if c.model is not model:
                raise ParameterError(
                    f"ForceTorqueSensor: contact {c.name!r} belongs to another model "
                    f"({c.model.name!r})"
                )
        self.model, self.frame, self.name = model, frame, str(name)
        self.frame_id = model.getFrameId(frame)
        self.data = model.createData()
        b = np.zeros(6) if bias is None else np.asarray(bias, dtype=float).reshape(-1)
        if b.shape != (6,) or not np.all(np.isfinite(b)):
            raise ParameterError(f"ForceTorqueSensor: bias must be 6 finite numbers, got {bias!r}")
        self.bias = b
        std_f = _check("force_std", force_std, "N")
        std_m = _check("torque_std", torque_std, "N m")
        self.std = np.array([std_f] * 3 + [std_m] * 3, dtype=float)
        self.bandwidth = _check("bandwidth", bandwidth, "Hz", allow_none=True)
        self.time_constant = (
            None if self.bandwidth is None else 1.0 / (2.0 * math.pi * self.bandwidth)
        )
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ParameterError(f"ForceTorqueSensor: seed must be an integer >= 0, got {seed!r}")
        self.seed = int(seed)
        self.reset()

    @property
    def sampled(self) -> bool:
        """True if the sensor has noise or a bandwidth (then it is sampled, see the module doc)."""
        return self.time_constant is not None or bool(self.std.any())

    def reset(self) -> None:
        """A fresh run: the generator re-seeded, the filter and the last sample forgotten."""
        self.rng = np.random.default_rng(self.seed)
        self._y: np.ndarray | None = None
        self._w: np.ndarray | None = None
        self._t: float | None = None
        self.last: np.ndarray | None = None

    def true_wrench(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The contacts' wrench at the sensor's origin in its LOCAL axes (6,) [N; N m]."""
        pin.framesForwardKinematics(self.model, self.data, q)
        oMs = self.data.oMf[self.frame_id]
        f, m = np.zeros(3), np.zeros(3)
        for c in self.contacts:
            W, _ = c.wrench(t, q, v)
            p_c = c.data.oMf[c.frame_id].translation  # the contact's kinematics at q (just run)
            f += W[:3]
            m += W[3:] + _cross(p_c - oMs.translation, W[:3])
        R = oMs.rotation
        return np.concatenate([R.T @ f, R.T @ m])

    def sample(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Take one sample at the true state (t, q, v): filter, bias, noise; stored as
        :attr:`last` and returned (6,). Called once per simulation step."""
        w = self.true_wrench(t, q, v)
        if self._y is None or self._w is None or self.time_constant is None:
            y = w
        else:  # the input held over [t_{k-1}, t_k) is the previous sample's wrench
            elapsed = max(t - (t if self._t is None else self._t), 0.0)
            alpha = 1.0 - math.exp(-elapsed / self.time_constant)
            y = self._y + alpha * (self._w - self._y)
        self._y, self._w, self._t = y, w, float(t)
        noise = self.rng.standard_normal(6) * self.std if self.std.any() else np.zeros(6)
        self.last = y + self.bias + noise
        return self.last.copy()

    def measure(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The measured wrench (6,) a controller sees at (t, q, v): exact (+ bias) for an ideal
        sensor, else the latest :meth:`sample` (a sampled sensor must have been sampled)."""
        if not self.sampled:
            return self.true_wrench(t, q, v) + self.bias
        if self.last is None:
            raise ParameterError(
                f"ForceTorqueSensor {self.name!r} has noise or a bandwidth and is sampled by the "
                "simulation: put it in the simulator's tau_ext Interaction(contacts, sensors=[...])"
            )
        return self.last.copy()

    def generalized_force(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """tau^_ext = J_S(q)^T W_meas (nv,) [N, N m], J_S the sensor frame's LOCAL Jacobian:
        the measured external generalized force, for ``controllers.ExternalForceFeedback``."""
        J = pin.computeFrameJacobian(self.model, self.data, q, self.frame_id, pin.LOCAL)
        return J.T @ self.measure(t, q, v)


FreePredicate = Callable[[float, np.ndarray, np.ndarray], bool]


def free_of_plane(
    model: pin.Model, frame: str, point: Any, normal: Any, margin: float
) -> FreePredicate:
    """``free(t, q, v)``: True while the origin of ``frame`` is more than ``margin`` [m] in
    front of the plane through ``point`` with outward ``normal`` (world): the controller's own
    map of a wall says the tool touches nothing (for :class:`BiasTare`)."""
    if not isinstance(frame, str) or not model.existFrame(frame):
        raise ModelFileError(f"free_of_plane: model {model.name!r} has no frame {frame!r}")
    p0 = np.asarray(point, dtype=float).reshape(-1)
    n = np.asarray(normal, dtype=float).reshape(-1)
    if p0.shape != (3,) or n.shape != (3,) or not np.linalg.norm(n) > 0:
        raise ParameterError("free_of_plane: point and normal must be 3-vectors, normal non-zero")
    _check("margin", margin, "m")
    n = n / np.linalg.norm(n)
    fid, data = model.getFrameId(frame), model.createData()

    def free(t: float, q: np.ndarray, v: np.ndarray) -> bool:
        pin.framesForwardKinematics(model, data, q)
        return bool(n @ (data.oMf[fid].translation - p0) > margin)

    return free


class BiasTare:
    """A sensor's constant bias estimated in free motion and removed (the bias-robust source
    of Remark 4 (b), docs/control.md section 10).

    While ``free(t, q, v)`` (the controller's belief that the tool touches nothing, e.g.
    :func:`free_of_plane`) every new measurement (one per distinct, increasing t) enters the
    running mean b^ of the measured wrench, so b^ -> bias (+ the mean of the noise, zero); in
    contact b^ is frozen (an automatic tare before contact). The corrected wrench is W_meas - b^
    (nothing subtracted before the first free sample). A time that goes back (a new run) starts
    the estimate afresh. :meth:`generalized_force` is ``J_S^T (W_meas - b^)`` [N, N m], the
    source for ``controllers.ExternalForceFeedback``.
    """

    def __init__(self, sensor: ForceTorqueSensor, free: FreePredicate) -> None:
        if not isinstance(sensor, ForceTorqueSensor):
            raise ParameterError(f"BiasTare: sensor must be a ForceTorqueSensor, got {sensor!r}")
        if not callable(free):
            raise ParameterError(
                f"BiasTare: free must be a callable (t, q, v) -> bool, got {free!r}"
            )
        self.sensor, self.free = sensor, free
        self.reset()

    def reset(self) -> None:
        """Forget the estimate."""
        self.estimate = np.zeros(6)
        self.samples = 0
        self._t: float | None = None

    def measure(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The measured wrench minus the bias estimate (6,) [N; N m], the sensor's axes."""
        w = self.sensor.measure(t, q, v)
        if self._t is not None and t < self._t:
            self.reset()
        if (self._t is None or t > self._t) and self.free(t, q, v):
            self.samples += 1
            self.estimate = self.estimate + (w - self.estimate) / self.samples
        if self._t is None or t > self._t:
            self._t = float(t)
        return w - self.estimate

    def generalized_force(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """tau^_ext = J_S(q)^T (W_meas - b^) (nv,) [N, N m]."""
        s = self.sensor
        J = pin.computeFrameJacobian(s.model, s.data, q, s.frame_id, pin.LOCAL)
        return J.T @ self.measure(t, q, v)
