"""The numbers of ``metrics.json``: per-task error norms, transients, forces, chattering, and the
sliding-mode stiffness that explains the chattering of a sampled loop."""

from __future__ import annotations

import numpy as np

from eelume.sim.result import SimulationResult
from eelume.study.continuous import start_inertias
from eelume.study.scenario import Scenario
from eelume.study.setup import StudySetup

__all__ = ["chattering", "law_metrics", "local_maxima", "sliding_mode_stiffness", "task_errors"]


def task_errors(result: SimulationResult, task_order: tuple[str, ...]) -> dict[str, np.ndarray]:
    """||x~_i(t)|| per task [m or rad], from the controller's logged diagnostics."""
    return {
        name: np.linalg.norm(result.diagnostics[f"x_tilde_{i + 1}"], axis=1)
        for i, name in enumerate(task_order)
    }


#: A maximum of :func:`local_maxima` must rise and fall by this fraction of the signal's largest
#: magnitude: far above the float32 resolution of the stored diagnostics (6e-8), far below any
#: oscillation the report counts.
MAXIMA_TOLERANCE = 1e-6


def local_maxima(x: np.ndarray, floor: float, tolerance: float = MAXIMA_TOLERANCE) -> int:
    """Number of interior local maxima of x above ``floor`` (oscillations of an error norm).

    A maximum counts when the signal has risen to it and then falls from it by more than
    ``tolerance`` x max |x| (hysteresis): the wiggles of a norm of float32 diagnostics near a
    flat peak -- at 0.1 ms the components change by one float32 step every few samples -- are
    not oscillations, and the count does not grow with the sampling rate."""
    y = np.asarray(x, dtype=float)
    y = y[np.isfinite(y)]
    if y.size < 3:
        return 0
    tol = tolerance * float(np.abs(y).max())
    count, rising, ext = 0, None, float(y[0])
    for v in y.tolist():
        if rising is not False:  # rising, or not yet known
            if v > ext:
                if rising is None and v - float(y[0]) > tol:
                    rising = True
                ext = v
            elif ext - v > tol:
                if rising and ext > floor:
                    count += 1
                rising, ext = False, v
        elif v < ext:
            ext = v
        elif v - ext > tol:
            rising, ext = True, v
    return count


def sliding_mode_stiffness(setup: StudySetup) -> list[float]:
    """Per level, the fastest rate [1/s] of the smoothed sliding-mode term at the start:
    max_j K_S,ij / (eps lambda_min(Mbar_i)), the slope of K_S s/(|s| + eps) at s = 0 over
    the level's smallest task-space inertia. A sampled loop is stable only if rate * dt < 2."""
    sc = setup.scenario
    return [
        float(
            sc.gains[name].K_S.max() / (sc.controller.sign_epsilon * np.linalg.eigvalsh(Mbar).min())
        )
        for name, Mbar in zip(sc.tasks.order, start_inertias(setup), strict=True)
    ]


def law_metrics(
    result: SimulationResult, sc: Scenario, n_thrusters: int, wall_time: float
) -> dict[str, object]:
    """The per-law block of ``metrics.json`` (docs/study.md)."""
    after = result.t >= sc.simulation.motion_start - 1e-12
    reached = bool(after.any())
    if not reached:  # run shorter than the transient: the last sample (flagged, and reported)
        after[-1] = True
    errors = task_errors(result, sc.tasks.order)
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
            "local_maxima_transient": local_maxima(head, floor=1e-3),
        }
    # the commanded (allocated, before saturation) extremes: of every step, also between the
    # rows of a decimated log (its intervals' min / max)
    peak_cmd = np.maximum(np.abs(result.low("u_cmd")), np.abs(result.high("u_cmd")))
    thrusts = slice(0, n_thrusters)
    joints = slice(n_thrusters, None)
    return {
        "tasks": tasks,
        # False: the run ended before the motion started; "after the transient" = last sample
        "transient_over": reached,
        # commanded (allocated, before saturation): what the law asks of the actuators
        "max_thrust_N": float(peak_cmd[:, thrusts].max()),
        "max_joint_torque_Nm": float(peak_cmd[:, joints].max()),
        "max_thrust_after_transient_N": float(peak_cmd[after, thrusts].max()),
        # RMS over time of the Euclidean norm of the applied thrusts / joint torques
        "rms_thrust_after_transient_N": float(
            np.sqrt(np.mean(np.sum(result.u[after, thrusts] ** 2, axis=1)))
        ),
        "rms_joint_torque_after_transient_Nm": float(
            np.sqrt(np.mean(np.sum(result.u[after, joints] ** 2, axis=1)))
        ),
        "max_joint_torque_after_transient_Nm": float(peak_cmd[after, joints].max()),
        "saturated_fraction": result.saturated_fraction,
        "chattering_N_per_step": chattering(result, after, n_thrusters),
        "wall_time_s": wall_time,
    }


def chattering(result: SimulationResult, after: np.ndarray, n_thrusters: int) -> float:
    """Mean over the logged rows after the transient of the largest range [N] an applied
    thrust covers from one row to the next: max_j (max(hi_kj, u_k+1,j) - min(lo_kj, u_k+1,j)),
    hi / lo the row's interval extremes. With every step logged that is the largest change of
    a thrust from one step to the next, |u_k+1 - u_k|: ~0 for a smooth law, large when it
    chatters; for a decimated log the same over the logging period."""
    rows = np.flatnonzero(after)
    rows = rows[rows + 1 < len(result.t)]
    if len(rows) < 1:
        return 0.0
    t = slice(0, n_thrusters)
    nxt = result.u[rows + 1, t]
    hi = np.maximum(result.high("u")[rows, t], nxt)
    lo = np.minimum(result.low("u")[rows, t], nxt)
    return float((hi - lo).max(axis=1).mean())
