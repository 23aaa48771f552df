"""Worker of the peer benchmark in THIS project's environment (protocol: protocol.py).

Subject kinds:

* ``tpic``: this project's controller step as ``eelume bench`` times it
  (benchmarks/harness.py ``_controller_scene``): ``controller.command(t, q, v)`` followed by
  the allocation of tau to the thrusters and joint motors (B(q) of the plant precomputed per
  state, as the simulator passes it). Options: ``law`` (impedance | sliding | sliding_mode),
  ``backend`` (compiled | numpy), ``whole_step`` (compiled backend; the snakes use False as
  ``eelume bench`` does), ``allocate`` (default true; false times ``command`` alone),
  ``fused`` (default false; true, with ``allocate`` on the compiled backend, times the ONE
  compiled call of :class:`controllers.actuation.Actuation`, -O2 as ``eelume bench``).
  Scene ``eelume``: the paper study (scenario file); scene ``snake``: ``snake_setup(n)``.
* ``floor``: the Pinocchio floor on the same URDF (rigid body, no hydrodynamics): ``crba`` +
  ``computeCoriolisMatrix`` + ``computeJointJacobiansTimeVariation`` (which computes the joint
  Jacobians data.J and their time variation data.dJ in one pass) + the end-effector frame's
  ``getFrameJacobian`` and ``getFrameJacobianTimeVariation`` (LOCAL_WORLD_ALIGNED).

Run by the coordinator (coordinator.py) as ``python worker_project.py``; not for direct use.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(1, str(Path(__file__).resolve().parent.parent))  # benchmarks/: the harness

from protocol import serve, state_arrays


def _ee_position(model, q) -> list[float]:
    import pinocchio as pin

    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[model.getFrameId("end_effector")].translation.tolist()


def _timed_step(ctrl, allocator, states: list, Bs: list, *, fused: bool, allocate: bool):
    """The timed call on state i (cycling over ``states`` (t, q, v) and their B(q) ``Bs``):
    the fused controller + allocation (one compiled call, -O2 flags), the controller's command
    then the allocation, or the command only."""
    k = len(states)
    if fused:
        from controllers.actuation import FAST_FLAGS, Actuation

        act = Actuation(ctrl, allocator, optimisation=FAST_FLAGS)

        def step(i: int):
            t, q, v = states[i % k]
            return act.command(t, q, v, Bs[i % k])

    elif allocate:

        def step(i: int):
            t, q, v = states[i % k]
            return allocator.allocate(Bs[i % k], ctrl.command(t, q, v))

    else:

        def step(i: int):
            t, q, v = states[i % k]
            return ctrl.command(t, q, v)

    return step


def build_tpic(scene: dict, options: dict):
    import numpy as np

    from eelume.model.actuators import Allocator

    law = options.get("law", "sliding_mode" if scene["name"] == "eelume" else "sliding")
    backend = options.get("backend", "compiled")
    allocate = bool(options.get("allocate", True))
    fused = bool(options.get("fused", False))
    if fused and not (allocate and backend == "compiled"):
        raise ValueError("option fused = true needs allocate = true and backend = 'compiled'")
    if scene["name"] == "eelume":
        from eelume.study.scenario import load_scenario
        from eelume.study.setup import build_setup

        sc = load_scenario()
        setup = build_setup(sc)
        plant = setup.plant
        ctrl = setup.controller(law, backend="numpy")
        saturation = sc.actuators.saturation
        extra = {}
    elif scene["name"] == "snake":
        from harness import snake_setup

        plant, ctrl, _ = snake_setup(int(scene["n_joints"]), Path(scene["directory"]))
        if law != ctrl.law_name:
            ctrl = ctrl.replace(law=law)
        saturation = None
        extra = {"whole_step": bool(options.get("whole_step", False))}
    else:
        raise ValueError(f"scene {scene['name']!r}: expected 'eelume' or 'snake'")
    if backend == "compiled":
        if "whole_step" in options:
            extra["whole_step"] = bool(options["whole_step"])
        ctrl = ctrl.replace(backend="compiled", **extra)
    elif backend != "numpy":
        raise ValueError(f"option backend = {backend!r}: expected 'compiled' or 'numpy'")
    kwargs = {} if saturation is None else {"saturation": saturation}
    allocator = Allocator(
        plant.actuator_limits, names=plant.actuator_names, backend=backend, **kwargs
    )
    m = plant.model
    states = [(t, np.array(q), np.array(v)) for t, q, v in state_arrays(scene, m.nq, m.nv)]
    Bs = [plant.terms(q, v).B for _, q, v in states]
    k = len(states)

    step = _timed_step(ctrl, allocator, states, Bs, fused=fused, allocate=allocate)
    tau0 = np.asarray(ctrl.command(*states[0]))
    info = {
        "what": f"this project, {law}, {backend}"
        + (
            ", command + allocation fused (one compiled call)"
            if fused
            else ", command + allocation"
            if allocate
            else ", command only"
        ),
        "law": law,
        "backend": backend,
        "nv": m.nv,
        "states": k,
        **extra,
    }
    probe = {
        "ee_position": _ee_position(m, states[0][1]),
        "tau_finite": bool(np.all(np.isfinite(tau0))),
    }
    return step, info, probe


def build_floor(scene: dict, options: dict):
    import numpy as np
    import pinocchio as pin

    from eelume.model.robot import load_urdf_model

    model = load_urdf_model(scene["urdf"], floating=True)
    data = model.createData()
    fid = model.getFrameId(options.get("frame", "end_effector"))
    states = [(t, np.array(q), np.array(v)) for t, q, v in state_arrays(scene, model.nq, model.nv)]
    k = len(states)
    lwa = pin.LOCAL_WORLD_ALIGNED

    def step(i: int):
        _, q, v = states[i % k]
        pin.crba(model, data, q)
        pin.computeCoriolisMatrix(model, data, q, v)
        pin.computeJointJacobiansTimeVariation(model, data, q, v)
        J = pin.getFrameJacobian(model, data, fid, lwa)
        dJ = pin.getFrameJacobianTimeVariation(model, data, fid, lwa)
        return J, dJ

    q0 = states[0][1]
    M = pin.crba(model, model.createData(), q0)
    M = np.triu(M) + np.triu(M, 1).T
    info = {
        "what": "Pinocchio floor: M, C, J, Jdot",
        "detail": "crba + computeCoriolisMatrix + computeJointJacobiansTimeVariation + "
        "getFrameJacobian + getFrameJacobianTimeVariation (LOCAL_WORLD_ALIGNED)",
        "nv": model.nv,
        "states": k,
    }
    probe = {"ee_position": _ee_position(model, q0), "mass_matrix": M.tolist()}
    return step, info, probe


if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    raise SystemExit(
        serve({"tpic": build_tpic, "floor": build_floor}, ("eelume-tpic", "pin", "casadi", "numpy"))
    )
