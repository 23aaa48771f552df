"""The wrist sensor's cost in the closed loop: microseconds per sample of the real sensor
(the plant's acceleration under the held input + one RNEA pass with the distal links' loads,
:meth:`eelume.sim.force_sensor.ForceTorqueSensor.sample`) against its contact part alone
(:meth:`~eelume.sim.force_sensor.ForceTorqueSensor.contact_wrench`, what the sensor computed
before it measured the distal links), and against one closed-loop step of the interaction
study's ``impedance+feedback`` variant (eelume/study/scenarios/wall_contact.toml, compiled
controller and plant); interleaved, best of ``--repeats``, in CPU time of this process
(``time.process_time``: on a shared machine the wall time measures the other processes too).

    python benchmarks/sensor_cost.py [--scenario PATH] [--duration 0.5] [--repeats 3]
"""

from __future__ import annotations

import json
import time

import numpy as np
from interaction_scene import interaction_scene, scene_options

from eelume.sim.simulator import PlantState
from eelume.study.interaction import _parts


def main() -> None:
    parser = scene_options(__doc__, duration=0.5, repeats=3)
    parser.add_argument("--calls", type=int, default=2000)
    args = parser.parse_args()
    sc, spec, setup = interaction_scene(args.scenario)
    variant = next(v for v in spec.variants if v.endswith("+feedback"))
    sim, env, _ = _parts(setup, spec, variant, "compiled")
    (sensor,) = env.sensors
    q, v = setup.q0, setup.v0
    u = np.zeros(setup.plant.n_u)
    ext = env(0.0, q, v)
    state = PlantState(0.0, q, v, u=u)
    sim.run(q, v, 0.01, progress=False)  # warm: loads the compiled libraries
    best = {"sample_us": np.inf, "contact_only_us": np.inf, "step_us": np.inf}
    for _ in range(args.repeats):
        start = time.process_time()
        for _ in range(args.calls):
            sensor.sample(state, ext)
        best["sample_us"] = min(best["sample_us"], (time.process_time() - start) / args.calls)
        start = time.process_time()
        for _ in range(args.calls):
            sensor.contact_wrench(0.0, q, v)
        elapsed = (time.process_time() - start) / args.calls
        best["contact_only_us"] = min(best["contact_only_us"], elapsed)
        start = time.process_time()
        sim.run(q, v, args.duration, progress=False)
        steps = round(args.duration / sc.simulation.dt) + 1
        best["step_us"] = min(best["step_us"], (time.process_time() - start) / steps)
    out = {k: 1e6 * x for k, x in best.items()}
    out["sensor_share_of_step"] = out["sample_us"] / out["step_us"]
    out["extra_over_contact_only_us"] = out["sample_us"] - out["contact_only_us"]
    out["variant"], out["dt_s"] = variant, sc.simulation.dt
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
