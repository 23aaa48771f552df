"""Worker of the peer benchmark in PlaCo's own virtual environment (protocol: protocol.py).

PlaCo (Rhoban, https://github.com/Rhoban/placo) pins its own Pinocchio (placo 0.10.2:
pin == 3.8.0), so it runs in a separate venv made by setup_venvs.sh; this file imports only
placo, numpy and the standard library (no eelume).

Subject kind ``placo``: one ``DynamicsSolver.solve(False)`` per step on the scene's URDF
(floating base) with the study's three tasks:

* end-effector frame position (world) -- hard task, target x_d, xdot_d, xddot_d of the state's
  time t, gains kp, kd;
* end-effector orientation -- soft task (weight ``w_orientation``), target R_ref (the study
  holds the reference tip orientation);
* joint posture -- soft task (weight ``w_joints``), targets of the state's time t.

The timed step sets the state (``robot.state.q``, ``robot.state.qd``), runs
``robot.update_kinematics()``, sets the task targets and solves the QP. PlaCo's dynamics are
rigid-body only (M qdd + C v + g = tau + J_c^T f): no added mass, no damping, no restoring
forces other than gravity, no current, no thruster allocation. Gravity is set to zero (the
Eelume is neutrally buoyant; the cost of the solve does not depend on it).

Option ``base``: ``"actuated"`` (default) adds a PlaCo puppet contact, an unconstrained
generalized force on every DoF, so that the floating base can be pushed like the thrusters push
the Eelume; ``"free"`` keeps PlaCo's default (tau of the floating base constrained to zero: a
free-floating robot, as for a humanoid without contacts).

Run by the coordinator (coordinator.py) with the venv's python; not for direct use.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from protocol import serve, state_arrays


def build_placo(scene: dict, options: dict):
    """PlaCo's DynamicsSolver on the scene's robot, tasks and gains: the timed step of state i,
    what it is and the probe of state 0 (the worker protocol of :mod:`protocol`).

    Over 80 lines: the solver's tasks are set up and used by the step closure in one scope;
    it runs only in PlaCo's own environment (setup_venvs.sh placo), not in this project's."""
    import numpy as np
    import placo

    frame = options.get("frame", "end_effector")
    base = options.get("base", "actuated")
    if base not in ("actuated", "free"):
        raise ValueError(f"option base = {base!r}: expected 'actuated' or 'free'")
    robot = placo.RobotWrapper(scene["urdf"], placo.Flags.ignore_collisions)
    robot.set_gravity(np.zeros(3))
    model = robot.model
    states = [(t, np.array(q), np.array(v)) for t, q, v in state_arrays(scene, model.nq, model.nv)]
    k = len(states)
    tg = scene["targets"]
    names = list(tg["joint_names"])
    known = set(robot.joint_names())
    if not set(names) <= known:
        raise ValueError(
            f"scene joint names {sorted(set(names) - known)} not in {scene['urdf']} "
            f"(PlaCo sees {sorted(known)})"
        )
    ee = [tuple(np.array(a) for a in row) for row in tg["ee_position"]]  # (x, xdot, xddot)
    jx = [dict(zip(names, row[0], strict=True)) for row in tg["joints"]]
    jv = [dict(zip(names, row[1], strict=True)) for row in tg["joints"]]
    gains = tg["gains"]

    w_orientation = float(options.get("w_orientation", 1.0))
    w_joints = float(options.get("w_joints", 1e-2))
    solver = placo.DynamicsSolver(robot)
    solver.dt = float(options.get("dt", 1e-3))
    if base == "actuated":
        solver.add_puppet_contact()
    position = solver.add_position_task(frame, ee[0][0])
    position.configure("ee_position", "hard", 1.0)
    orientation = solver.add_orientation_task(frame, np.array(tg["R_ref"]))
    orientation.configure("ee_orientation", "soft", w_orientation)
    joints = solver.add_joints_task()
    joints.configure("joints", "soft", w_joints)
    for task, name in (
        (position, "ee_position"),
        (orientation, "ee_orientation"),
        (joints, "joints"),
    ):
        task.kp = float(gains[name]["kp"])
        task.kd = float(gains[name]["kd"])
    state = robot.state

    def step(i: int):
        j = i % k
        _, q, v = states[j]
        state.q = q
        state.qd = v
        robot.update_kinematics()
        x, xd, xdd = ee[j]
        position.target_world = x
        position.dtarget_world = xd
        position.ddtarget_world = xdd
        joints.set_joints(jx[j])
        joints.set_joints_velocities(jv[j])
        result = solver.solve(False)
        if not result.success:  # never timed silently: the run stops with this error
            raise RuntimeError(f"PlaCo's QP failed on state {j} of scene {scene['name']!r}")
        return result

    result = step(0)
    state.q = states[0][1]
    robot.update_kinematics()
    info = {
        "what": f"PlaCo DynamicsSolver step, base {base}",
        "detail": "robot.update_kinematics + task targets + DynamicsSolver.solve(False) "
        "(weighted QP on rigid-body dynamics)",
        # the hard task holds: |A qdd - b| of the end-effector position task at state 0
        "hard_task_residual": float(
            np.abs(np.asarray(position.A) @ np.asarray(result.qdd) - np.asarray(position.b)).max()
        ),
        "base": base,
        "nv": model.nv,
        "states": k,
        "first_solve_success": bool(result.success),
        "weights": {"ee_position": "hard", "ee_orientation": w_orientation, "joints": w_joints},
        "gains": gains,
    }
    probe = {
        "ee_position": np.asarray(robot.get_T_world_frame(frame))[:3, 3].tolist(),
        "mass_matrix": np.asarray(robot.mass_matrix()).tolist(),
        "tau_finite": bool(np.all(np.isfinite(result.tau))),
    }
    return step, info, probe


if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    raise SystemExit(serve({"placo": build_placo}, ("placo", "pin", "numpy")))
