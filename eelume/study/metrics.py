"""The numbers of ``metrics.json``: per-task error norms, transients, forces, chattering, and the
sliding-mode stiffness that explains the chattering of a sampled loop."""

from __future__ import annotations

import numpy as np

from eelume.sim.result import SimulationResult
from eelume.study.scenario import Scenario
from eelume.study.setup import StudySetup

__all__ = ["law_metrics", "sliding_mode_stiffness", "task_errors"]


def task_errors(result: SimulationResult, task_order: tuple[str, ...]) -> dict[str, np.ndarray]:
    """||x~_i(t)|| per task [m or rad], from the controller's logged diagnostics."""
    return {
        name: np.linalg.norm(result.diagnostics[f"x_tilde_{i + 1}"], axis=1)
        for i, name in enumerate(task_order)
    }


def _local_maxima(x: np.ndarray, floor: float) -> int:
    """Number of interior local maxima of x above ``floor`` (oscillations of an error norm)."""
    if x.size < 3:
        return 0
    peaks = (x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:]) & (x[1:-1] > floor)
    return int(peaks.sum())


def sliding_mode_stiffness(setup: StudySetup) -> list[float]:
    """Per level, the fastest rate [1/s] of the smoothed sliding-mode term at the start:
    max_j K_S,ij / (eps lambda_min(Mbar_i)), the slope of K_S s/(|s| + eps) at s = 0 over
    the level's smallest task-space inertia. A sampled loop is stable only if rate * dt < 2."""
    sc = setup.scenario
    controller = setup.controller("sliding_mode", backend="numpy")  # its chain is read
    controller.command(0.0, setup.q0, setup.v0)
    chain = controller.chain
    if chain is None:  # the numpy backend keeps the chain of every step
        raise RuntimeError("the numpy controller kept no projector chain")
    rates = []
    for name, Mbar in zip(sc.task_order, chain.Mbar_blocks, strict=True):
        lam_min = float(np.linalg.eigvalsh(Mbar).min())
        rates.append(float(sc.gains[name].K_S.max() / (sc.sign_epsilon * lam_min)))
    return rates


def law_metrics(
    result: SimulationResult, sc: Scenario, n_thrusters: int, wall_time: float
) -> dict[str, object]:
    """The per-law block of ``metrics.json`` (see issue 5 / README)."""
    after = result.t >= sc.motion_start - 1e-12
    reached = bool(after.any())
    if not reached:  # run shorter than the transient: the last sample (flagged, and reported)
        after[-1] = True
    errors = task_errors(result, sc.task_order)
    tasks = {}
    for name, err in errors.items():
        tail = err[after]
        head = err[~after] if (~after).any() else err[:1]
        tasks[name] = {
            "rms_after_transient": float(np.sqrt(np.mean(tail**2))),
            "max_after_transient": float(tail.max()),
            "final": float(err[-1]),
            # beyond the schema: the transient itself
            "max_transient": float(head.max()),
            "at_motion_start": float(err[np.argmax(after)]),
            "local_maxima_transient": _local_maxima(head, floor=1e-3),
        }
    return {
        "tasks": tasks,
        # False: the run ended before the motion started; "after the transient" = last sample
        "transient_over": reached,
        # commanded (allocated, before saturation): what the law asks of the actuators
        "max_thrust_N": float(np.abs(result.u_cmd[:, :n_thrusters]).max()),
        "max_joint_torque_Nm": float(np.abs(result.u_cmd[:, n_thrusters:]).max()),
        "max_thrust_after_transient_N": float(np.abs(result.u_cmd[after, :n_thrusters]).max()),
        # RMS over time of the Euclidean norm of the applied thrusts / joint torques
        "rms_thrust_after_transient_N": float(
            np.sqrt(np.mean(np.sum(result.u[after, :n_thrusters] ** 2, axis=1)))
        ),
        "rms_joint_torque_after_transient_Nm": float(
            np.sqrt(np.mean(np.sum(result.u[after, n_thrusters:] ** 2, axis=1)))
        ),
        "max_joint_torque_after_transient_Nm": float(
            np.abs(result.u_cmd[after, n_thrusters:]).max()
        ),
        "saturated_fraction": result.saturated_fraction,
        # mean over the samples after the transient of the largest change of an applied
        # thrust from one sample to the next [N]: ~0 for a smooth law, large when it chatters
        "chattering_N_per_step": float(
            np.abs(np.diff(result.u[after, :n_thrusters], axis=0)).max(axis=1).mean()
        )
        if after.sum() > 1
        else 0.0,
        "wall_time_s": wall_time,
    }
