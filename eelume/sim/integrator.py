"""The RKMK4 integrator of eq. (1) on the configuration manifold, written once.

Runge-Kutta-Munthe-Kaas of order 4 (H. Munthe-Kaas, "High order Runge-Kutta methods on
manifolds", Appl. Numer. Math. 29, 1999): every stage configuration is q_s = integrate(q_k,
theta_s) with a tangent increment theta in R^nv, and the stage velocity (body-fixed, Pinocchio's
v = zeta of eq. (1)) is mapped to theta_dot = dIntegrate_dv(q_k, theta)^-1 v, so the scheme is
fourth order for the free-flyer's SE(3) part as well (no frozen-frame error):

    a_1 = zeta_dot(t, q, v)
    theta_2 = dt/2 v,          v_2 = v + dt/2 a_1,  a_2 = zeta_dot(t + dt/2, q (+) theta_2, v_2)
    theta_3 = dt/2 r(2),       v_3 = v + dt/2 a_2,  a_3 = zeta_dot(t + dt/2, q (+) theta_3, v_3)
    theta_4 = dt r(3),         v_4 = v + dt a_3,    a_4 = zeta_dot(t + dt, q (+) theta_4, v_4)
    q_next = q (+) dt/6 (v + 2 r(2) + 2 r(3) + r(4))
    v_next = v + dt/6 (a_1 + 2 a_2 + 2 a_3 + a_4)

with (+) = integrate and r(s) = dIntegrate_dv(q, theta_s)^-1 v_s, the tangent rate.

:func:`rkmk4_step` is that scheme, written against three callables and the arithmetic NumPy
arrays and CasADi matrices share. It is evaluated

* with numbers: :class:`PinocchioLieGroup` (``pin.integrate`` and a solve of ``pin.dIntegrate``
  ARG1) and the model's ``zeta_dot`` / ``forward_dynamics`` (or the simulator's stage callback,
  which may evaluate the controller), and
* traced with CasADi MX (:class:`eelume.sim._compiled.CompiledPlantStep`: the symbolic integrate,
  tangent rate and zeta_dot) into ONE compiled function per plant.

:class:`RKMK4` is the integrator of one plant with its inputs held over the step, by the plant's
backend: ``"numpy"`` evaluates :func:`rkmk4_step` with numbers, ``"compiled"`` calls the
compiled step. Same results to rounding (tests/test_sim_backends.py).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from eelume.errors import StateError
from eelume.model.vehicle import DynamicsTerms, VehicleModel

if TYPE_CHECKING:
    from eelume.sim._compiled import (
        CompiledPlantStep,
    )  # the compiled backend (it imports nothing here)

__all__ = ["RKMK4", "PinocchioLieGroup", "rkmk4_step"]

Integrate = Callable[[Any, Any], Any]
"""integrate(q0, theta) -> q: the configuration reached from q0 along the tangent theta."""
TangentRate = Callable[[Any, Any, Any], Any]
"""tangent_rate(q0, theta, v) -> theta_dot = dIntegrate_dv(q0, theta)^-1 v."""
Acceleration = Callable[[Any, Any, Any], Any]
"""acceleration(s, q, v) -> zeta_dot at the time offset s (0, dt/2 or dt) into the step."""


def rkmk4_step(
    integrate: Integrate,
    tangent_rate: TangentRate,
    acceleration: Acceleration,
    q: Any,
    v: Any,
    dt: Any,
    a1: Any = None,
) -> tuple[Any, Any]:
    """One RKMK4 step of length ``dt`` from (q, v): (q_next, v_next) (module doc).

    The callables are evaluated in the order of the stages (acceleration before tangent rate
    within a stage), so that a callback with side effects (a controller evaluated at every
    stage) sees the stages in time order. ``a1``: zeta_dot at (q, v) if the caller already has
    it. Works on NumPy arrays and on CasADi MX/SX alike.
    """
    if a1 is None:
        a1 = acceleration(0.0 * dt, q, v)
    th2 = 0.5 * dt * v
    v2 = v + 0.5 * dt * a1
    a2 = acceleration(0.5 * dt, integrate(q, th2), v2)
    r2 = tangent_rate(q, th2, v2)
    th3 = 0.5 * dt * r2
    v3 = v + 0.5 * dt * a2
    a3 = acceleration(0.5 * dt, integrate(q, th3), v3)
    r3 = tangent_rate(q, th3, v3)
    th4 = dt * r3
    v4 = v + dt * a3
    a4 = acceleration(dt, integrate(q, th4), v4)
    r4 = tangent_rate(q, th4, v4)
    theta = dt / 6.0 * (v + 2 * r2 + 2 * r3 + r4)
    q_new = integrate(q, theta)
    v_new = v + dt / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
    return q_new, v_new


class PinocchioLieGroup:
    """The numeric Lie-group maps of :func:`rkmk4_step` for a Pinocchio model."""

    def __init__(self, model: pin.Model) -> None:
        self.model = model

    def integrate(self, q0: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """``pin.integrate(model, q0, theta)``."""
        return pin.integrate(self.model, q0, theta)

    def tangent_rate(self, q0: np.ndarray, theta: np.ndarray, v: np.ndarray) -> np.ndarray:
        """theta_dot with q(t) = integrate(q0, theta(t)) moving at body velocity v:
        dIntegrate_dv(q0, theta)^-1 v.

        dIntegrate is singular only for a rotation increment of 2 pi within one step: the
        simulation has diverged (or dt is far too large), which is reported as such."""
        J = pin.dIntegrate(self.model, q0, theta, pin.ARG1)
        try:
            rate = np.linalg.solve(J, v)
        except np.linalg.LinAlgError:
            rate = np.full_like(v, np.nan)
        if not np.all(np.isfinite(rate)):
            raise StateError(
                f"simulation diverged: the step's rotation increment |theta| = "
                f"{np.linalg.norm(theta):.3g} makes dIntegrate singular (the time step is far "
                "too large for the motion)"
            )
        return rate


class RKMK4:
    """The RKMK4 integrator of ``plant`` with the inputs held over the step (zero-order hold),
    by the plant's backend (module doc).

    * :meth:`step` ``(q, v, u, dt) -> (q_next, v_next, B(q_next))``: actuator commands u held,
      the generalized force of every stage B(q_s) u; B at the new state comes with it, so that
      the next allocation needs no other call;
    * :meth:`step_tau` ``(q, v, tau, dt) -> (q_next, v_next)``: a generalized force held;
    * :meth:`stages`: the scheme with any acceleration callback (numeric, either backend).

    The compiled step is built on first use (~5-10 s on a cold cache, then loaded from the disk
    cache) and shared by every integrator of the same plant object; not re-entrant: one plant
    per thread. The NumPy backend keeps the terms at the state a step returned, so that the next
    step from that (unchanged) state starts from them: four evaluations of the terms per step.
    """

    def __init__(self, plant: VehicleModel) -> None:
        self.plant = plant
        self.lie_group = PinocchioLieGroup(plant.model)
        self._compiled_step: CompiledPlantStep | None = None
        # NumPy backend: the terms at the state the last step returned, so that the next step
        # from that state starts without recomputing them (its a_1 and B come from them)
        self._last: tuple[np.ndarray, np.ndarray, DynamicsTerms] | None = None

    def _compiled(self) -> CompiledPlantStep:
        if self._compiled_step is None:
            from eelume.sim._compiled import compiled_plant_step

            self._compiled_step = compiled_plant_step(self.plant, rkmk4_step)
        return self._compiled_step

    def stages(
        self,
        q: np.ndarray,
        v: np.ndarray,
        dt: float,
        acceleration: Acceleration,
        a1: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """:func:`rkmk4_step` with Pinocchio's Lie-group maps and ``acceleration(s, q, v)``."""
        lg = self.lie_group
        return rkmk4_step(lg.integrate, lg.tangent_rate, acceleration, q, v, dt, a1)

    def step(
        self, q: np.ndarray, v: np.ndarray, u: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One step with the actuator commands u (n_u,) held: (q_next, v_next, B(q_next)).

        ShapeError / StateError for a bad state (the plant's ``check_state``, both backends)."""
        q, v = self.plant.check_state(q, v)
        if self.plant.backend == "compiled":
            return self._compiled().step(q, v, u, None, dt)
        plant = self.plant
        u = np.asarray(u, dtype=float)

        def acceleration(s: float, qs: np.ndarray, vs: np.ndarray) -> np.ndarray:
            terms = plant.terms(qs, vs)  # zeta_dot with tau = B(q_s) u, as plant.zeta_dot
            return plant.forward_dynamics(qs, vs, terms.B @ u, terms=terms)

        a1 = None
        if self._last is not None and np.array_equal(self._last[0], q):
            if np.array_equal(self._last[1], v):
                terms = self._last[2]
                a1 = plant.forward_dynamics(q, v, terms.B @ u, terms=terms)
        q_new, v_new = self.stages(q, v, dt, acceleration, a1)
        terms = plant.terms(q_new, v_new)
        self._last = (q_new.copy(), v_new.copy(), terms)
        return q_new, v_new, terms.B

    def step_tau(
        self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """One step with the generalized force tau (nv,) held: (q_next, v_next)."""
        q, v = self.plant.check_state(q, v)
        tau = self.plant.check_tau(tau)
        if self.plant.backend == "compiled":
            q_new, v_new, _ = self._compiled().step(q, v, None, tau, dt)
            return q_new, v_new
        plant = self.plant
        return self.stages(q, v, dt, lambda s, qs, vs: plant.forward_dynamics(qs, vs, tau))

    def actuator_matrix(self, q: np.ndarray) -> np.ndarray:
        """B(q), as :meth:`step` returns it (the compiled backend takes it from the step's own
        library, so that integrating builds nothing else)."""
        if self.plant.backend == "compiled":
            return self._compiled().actuator_matrix(q)
        return self.plant.actuator_matrix(q)
