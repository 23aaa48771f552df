"""The continuous-time study: the paper's analysis is in continuous time, its simulation study
(Section VI) is run here twice -- sampled (the scenario as written: the controller every 1 ms,
zero-order hold, as on a vehicle) and in continuous time (the controller evaluated at every
stage of the RK4 scheme, so the closed loop is the ODE of the analysis, integrated to RK4's
accuracy).

In continuous time the step must follow the fastest rate of the closed loop, not the control
period. Per law and level i, at the start state (eqs. (26), (28), (33) with (16)):

* the damping rate of the level's error dynamics, Mbar_i x~ddot + (h_i + D_i) x~dot + K_i x~ = 0
  (26), or Mbar_i s_dot + (h_i + D_i) s + K_i x~ = 0 (28): at most lambda_max(Mbar_i^-1 D_i);
* for the sliding-mode law (33) also the slope of the smoothed sign term K_S,i s/(|s| + eps)
  at s = 0 over the level's inertia: max K_S,i / (eps lambda_min(Mbar_i)) -- 1.1e4 1/s for the
  orientation level of the paper's study.

The law's rate r is the largest over its levels, and its step the largest dt / n (n = 1, 2, ...;
dt of ``[continuous_study]``) with r dt / n <= ``max_rate_dt`` (RK4 is stable on the negative
real axis up to r dt = 2.785). Every law is logged at ``log_period`` with the per-interval
min/max of the actuator signals (:mod:`eelume.sim.logs`), so the two studies share one time
axis and a law with a fine step still has compact files.
"""

from __future__ import annotations

import math

import numpy as np

from eelume.errors import ScenarioError
from eelume.study.scenario import Scenario
from eelume.study.setup import StudySetup

__all__ = ["continuous_scenario", "law_rates", "start_inertias"]


def start_inertias(setup: StudySetup) -> list[np.ndarray]:
    """Mbar_i (16) of every level at the start state, from the readable controller's chain."""
    controller = setup.controller("sliding_mode", backend="numpy")  # its chain is read
    controller.command(0.0, setup.q0, setup.v0)
    chain = controller.chain
    if chain is None:  # the numpy backend keeps the chain of every step
        raise RuntimeError("the numpy controller kept no projector chain")
    return [np.asarray(M) for M in chain.Mbar_blocks]


def law_rates(setup: StudySetup, law: str, inertias: list[np.ndarray] | None = None) -> list[float]:
    """Per level, the fastest rate [1/s] of ``law``'s closed loop at the start (module doc)."""
    sc = setup.scenario
    rates = []
    for name, Mbar in zip(sc.tasks.order, inertias or start_inertias(setup), strict=True):
        g = sc.gains[name]
        L_inv = np.linalg.inv(np.linalg.cholesky(Mbar))
        damping = float(np.linalg.eigvalsh(L_inv @ np.diag(g.D) @ L_inv.T).max())
        rate = damping
        if law == "sliding_mode":
            rate += float(
                g.K_S.max() / (sc.controller.sign_epsilon * np.linalg.eigvalsh(Mbar).min())
            )
        rates.append(rate)
    return rates


def continuous_scenario(sc: Scenario, rate: float) -> Scenario:
    """``sc`` in continuous time for a law whose fastest rate is ``rate`` [1/s] (module doc):
    the controller at every RK4 stage, the step dt / n of ``sc.continuous_study``, logged at
    its ``log_period``."""
    study = sc.continuous_study
    if study is None:
        raise ScenarioError(f"{sc.source}: the scenario has no [continuous_study] table")
    n = max(1, math.ceil(rate * study.dt / study.max_rate_dt - 1e-12))
    dt = study.dt / n
    every = round(study.log_period / dt)
    if abs(every * dt - study.log_period) > 1e-9 * study.log_period:
        raise ScenarioError(
            f"{sc.source}: continuous_study.log_period_s = {study.log_period} s is not a "
            f"multiple of the step {dt:g} s chosen for the rate {rate:.0f} 1/s "
            f"(dt_s / {n}); choose a log period that is a multiple of dt_s / n for every law"
        )
    return sc.replace(
        simulation={
            "dt": dt,
            "control_period": dt,
            "continuous": True,
            "log_period": study.log_period,
        }
    ).with_overrides()
