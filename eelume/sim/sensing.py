"""What the controller sees: the state measured with noise, and a delay.

:class:`Sensing` describes the sensors; :class:`Sensor` is its state during one run (a seeded
random generator and the buffer of the delay). The simulator integrates the TRUE state and logs
it; only the controller's input goes through the sensor.

* Noise on the configuration manifold: q_meas = integrate(q, delta) (``pin.integrate``) with a
  Gaussian tangent increment delta in Pinocchio's LOCAL convention: for the free flyer the body
  position ``position_std`` [m] and attitude ``orientation_std`` [rad] (a rotation of the body
  frame by a random angle-axis vector), for every other joint ``joint_std`` [rad or m]. Velocity
  noise: zeta + N(0, ``velocity_std ** 2``) on every component [m/s, rad/s].
* Delay: the controller evaluated at control sample n sees the measurement of sample
  n - ``delay_samples`` (the first measurement before that: the sensor was on before t = 0).
  It is told the current time (it does not know its measurement is old).

Everything is seeded (``seed``): a run is reproducible; two seeds give different noise.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from eelume.errors import ParameterError

__all__ = ["Sensing", "Sensor"]


@dataclass(frozen=True)
class Sensing:
    """Sensor noise (standard deviations, SI units) and delay (control samples)."""

    position_std: float = 0.0
    orientation_std: float = 0.0
    joint_std: float = 0.0
    velocity_std: float = 0.0
    delay_samples: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("position_std", "orientation_std", "joint_std", "velocity_std"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (
                isinstance(value, (int, float)) and math.isfinite(value) and value >= 0
            ):
                raise ParameterError(f"Sensing.{name} must be a finite number >= 0, got {value!r}")
        for name in ("delay_samples", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ParameterError(f"Sensing.{name} must be an integer >= 0, got {value!r}")

    @property
    def noisy(self) -> bool:
        return any(
            s > 0
            for s in (self.position_std, self.orientation_std, self.joint_std, self.velocity_std)
        )

    @property
    def ideal(self) -> bool:
        """No noise and no delay: the controller sees the true state."""
        return not self.noisy and self.delay_samples == 0

    def sensor(self, model: pin.Model) -> Sensor:
        """A fresh sensor of ``model`` (its own generator and delay buffer)."""
        return Sensor(self, model)


class Sensor:
    """One run's sensor: :meth:`measure` takes the true (q, v) of a control sample and returns
    what the controller sees."""

    def __init__(self, sensing: Sensing, model: pin.Model) -> None:
        self.sensing = sensing
        self.model = model
        self.rng = np.random.default_rng(sensing.seed)
        std = np.full(model.nv, float(sensing.joint_std))
        for j in range(1, model.njoints):
            joint = model.joints[j]
            if joint.shortname() == "JointModelFreeFlyer":
                std[joint.idx_v : joint.idx_v + 3] = sensing.position_std
                std[joint.idx_v + 3 : joint.idx_v + 6] = sensing.orientation_std
        self.tangent_std = std
        self.buffer: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=sensing.delay_samples + 1)

    def measure(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The measurement the controller uses now (noisy, and ``delay_samples`` old)."""
        s = self.sensing
        if s.noisy:
            delta = self.rng.standard_normal(self.model.nv) * self.tangent_std
            q = pin.integrate(self.model, q, delta)
            v = v + self.rng.standard_normal(v.shape) * s.velocity_std
        else:
            q, v = q.copy(), v.copy()
        if not self.buffer:  # the sensor was on before t = 0: the first reading fills the past
            for _ in range(s.delay_samples):
                self.buffer.append((q, v))
        self.buffer.append((q, v))
        return self.buffer[0]
