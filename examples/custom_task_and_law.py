"""A task of your own and a control law of your own, in the Eelume's task stack.

* the task ``base_attitude``: roll, pitch and yaw of the base link (link_1), written once as a
  CasADi expression of the forward kinematics (``tasks.CustomTask``); its Jacobian and its time
  derivative come from automatic differentiation;
* the law ``tanh_impedance``: the impedance law (26) with its damping term through tanh, written
  once against the operations NumPy arrays and CasADi matrices share (``terms.ops``), registered
  in ``controllers.LAWS`` so that every backend and the scenario files know it.

The stack (priority order): end-effector position (3), base attitude (3), the joint angles (8):
14 = nv (Assumption 2). The script prints the command at the start, checks that the
readable NumPy step and the compiled step agree (``--compiled``: it generates and compiles C,
a minute on a cold cache), and simulates 1 s to show the end-effector held while the base
levels out.

Run: ``python examples/custom_task_and_law.py [--compiled]``
"""

from __future__ import annotations

import argparse

import casadi as ca
import numpy as np

from controllers import LAWS, TaskPriorityController
from controllers.laws import ControlLaw
from eelume.model import VehicleModel
from eelume.model.actuators import Allocator
from eelume.sim.simulator import Simulator
from tasks import CustomTask, FramePositionTask, JointTask, TaskStack


def base_attitude(kin):
    """Roll, pitch and yaw [rad] of link_1 (ZYX Euler angles of its rotation in the world)."""
    R = kin.frame_rotation("link_1")
    return ca.vertcat(ca.atan2(R[2, 1], R[2, 2]), -ca.asin(R[2, 0]), ca.atan2(R[1, 0], R[0, 0]))


class TanhImpedance(ControlLaw):
    """The impedance law (26) with a saturating damping term: -D tanh(x~_dot)."""

    name = "tanh_impedance"

    def force(self, k, terms):  # NumPy arrays on one backend, CasADi on the other
        g = self.gains[k]
        return (
            terms.Mbar @ terms.xd_ddot
            + terms.h @ terms.xd_dot
            - g.D @ terms.ops.tanh(terms.x_tilde_dot)
            - g.K @ terms.x_tilde
            + terms.gamma_d
        )


LAWS["tanh_impedance"] = TanhImpedance


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--compiled", action="store_true", help="also build the compiled step and compare"
    )
    args = parser.parse_args(argv)
    np.set_printoptions(precision=3, suppress=True, linewidth=110)

    eelume = VehicleModel.eelume()
    model = eelume.model
    tasks = [
        FramePositionTask("end_effector", name="ee_position"),
        CustomTask("base_attitude", base_attitude, 3, "rad"),
        JointTask.all_joints(model),
    ]
    # build="function": CasADi's virtual machine, no C compiler needed (the default "auto"
    # generates and compiles C code)
    stack = TaskStack(model, tasks, build="function")
    print("stack:", list(zip(stack.names, stack.dims, strict=True)))

    q0 = eelume.neutral()
    q0[3:7] = [np.sin(0.1), 0.0, 0.0, np.cos(0.1)]  # the base rolled by 0.2 rad
    q0[7:] = np.radians([0, 45, 0, 45, 0, 45, 0, 45])  # the y-joints at 45 deg
    zero = np.zeros(eelume.nv)
    x0 = stack.evaluate(q0, zero).x
    print("initial base attitude [rad]:", x0[1])
    gains = {
        "ee_position": dict(K=[40, 30, 30], D=[20, 30, 30]),
        "base_attitude": dict(K=20.0, D=20.0),
        "joints": dict(K=10.0, D=5.0),
    }
    references = {
        "ee_position": x0[0],  # hold the end-effector where it is
        "base_attitude": np.zeros(3),  # level the base, heading 0
        "joints": q0[7:],
    }
    controller = TaskPriorityController(
        eelume, stack, gains, references, law="tanh_impedance", backend="numpy"
    )
    tau = controller.command(0.0, q0, zero)
    print("generalized force at t = 0 [N | N m]:", tau)
    if args.compiled:
        compiled = controller.replace(backend="compiled")
        gap = np.abs(compiled.command(0.0, q0, zero) - tau).max()
        print(f"compiled step: max |tau_compiled - tau_numpy| = {gap:.1e}")
        assert gap < 1e-8 * max(1.0, np.abs(tau).max())

    allocator = Allocator(eelume.actuator_limits, names=eelume.actuator_names, saturation="scale")
    sim = Simulator(eelume.replace(backend="numpy"), controller, dt=0.01, allocator=allocator)
    result = sim.run(q0, zero, 1.0)
    ee = np.linalg.norm(result.diagnostics["x_tilde_1"], axis=1)
    tilt = np.linalg.norm(result.diagnostics["x_tilde_2"], axis=1)
    print(f"base attitude error {tilt[0]:.3f} -> {tilt[-1]:.3f} rad in 1 s; ", end="")
    print(f"end-effector error at most {1e3 * ee.max():.3f} mm")
    assert np.all(np.isfinite(result.q)) and tilt[-1] < tilt[0]


if __name__ == "__main__":
    main()
