"""Test helpers: the Eelume of the paper's study pushing against its environment.

An exact model (no d_N on either side, the controller's model = the plant), continuous control
(the controller at every RK stage), ideal actuators: what the closed-loop claims (38)/(40) are
about. The BlueVolta is not used here (it is shipped on another branch).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from controllers import TaskPriorityController
from controllers.references import CallableReference, ConstantReference
from eelume.sim.contact import Interaction
from eelume.sim.result import SimulationResult
from eelume.sim.simulator import Simulator
from eelume.study.scenario import load_scenario
from eelume.study.setup import StudySetup, build_setup

DT = 4e-3


@dataclass
class Scene:
    setup: StudySetup
    p_ref: np.ndarray  # the end-effector's reference position [m]

    @property
    def plant(self):
        return self.setup.plant

    @property
    def model(self) -> pin.Model:
        return self.setup.plant.model

    def gains(self, task: str = "ee_position") -> Any:
        return self.setup.scenario.gains[task]

    def controller(
        self,
        law: str,
        ee_reference: Callable[[float], tuple],
        *,
        backend: str = "compiled",
        **options: Any,
    ):
        """The study's controller of ``law`` with the end-effector position following
        ``ee_reference(t) -> (x_d, xdot_d, xddot_d)``, the other tasks held at their set points."""
        setup, sc = self.setup, self.setup.scenario
        references = dict(setup.references)
        references["ee_position"] = CallableReference(ee_reference, 3)
        references["joints"] = ConstantReference(sc.reference_configuration.joints)
        model = setup.controller_model.replace(backend=backend)
        options = {
            "feedforward": sc.controller.feedforward,
            "eps": sc.controller.sign_epsilon,
            **options,
        }
        gains = {name: sc.gains[name].as_mapping() for name in sc.tasks.order}
        return TaskPriorityController(
            model, setup.stack, gains, references, law=law, backend=backend, **options
        )

    def run(
        self,
        controller,
        env: Interaction,
        duration: float,
        v0: np.ndarray | None = None,
        **kw: Any,
    ) -> SimulationResult:
        """Simulate from the reference configuration (at rest, or with velocity ``v0``)."""
        options = {"dt": DT, "continuous": True, "actuation": "direct", **kw}
        sim = Simulator(self.plant, controller, tau_ext=env, **options)
        v = np.zeros(self.plant.nv) if v0 is None else v0
        return sim.run(self.setup.q_ref, v, duration, progress=False)

    def tip(self, result: SimulationResult) -> tuple[np.ndarray, np.ndarray]:
        """(positions (N, 3), LOCAL_WORLD_ALIGNED linear velocities (N, 3)) of the end-effector."""
        data = self.model.createData()
        fid = self.model.getFrameId("end_effector")
        pos, vel = [], []
        for q, v in zip(result.q, result.v, strict=True):
            pin.forwardKinematics(self.model, data, q, v)
            pin.updateFramePlacements(self.model, data)
            pos.append(data.oMf[fid].translation.copy())
            vel.append(pin.getFrameVelocity(self.model, data, fid, pin.LOCAL_WORLD_ALIGNED).linear)
        return np.array(pos), np.array(vel)


def scene() -> Scene:
    sc = load_scenario()
    setup = build_setup(sc)
    plant = setup.plant.replace(nonlinear_drag=False)
    setup.plant = plant
    setup.controller_model = plant
    return Scene(setup, setup.ee_position_ref.copy())


def ramp(p0: np.ndarray, velocity: np.ndarray, t0: float = 0.0) -> Callable[[float], tuple]:
    """x_d = p0 until t0, then p0 + velocity (t - t0): a constant push velocity [m/s]."""
    velocity = np.asarray(velocity, dtype=float)

    def f(t: float) -> tuple:
        if t < t0:
            return p0, np.zeros(3), np.zeros(3)
        return p0 + velocity * (t - t0), velocity, np.zeros(3)

    return f
