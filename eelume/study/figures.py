"""The study's figures (paper Fig. 2-4) from saved simulation results, with matplotlib (Agg).

* fig2: desired task trajectories (end-effector displacement [m], orientation [rad], joints [deg]);
* fig3: absolute errors ||x~_i|| of the three tasks, one panel per task, laws overlaid, log scale;
* fig4: applied thruster forces [N] and joint torques [N m] per law, limits dashed.

Each is written as PNG and SVG.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from eelume.sim.result import SimulationResult
from eelume.study.metrics import task_errors
from eelume.study.scenario import Scenario

__all__ = ["LAW_LABELS", "write_figures"]

LAW_LABELS = {
    "impedance": "Alt. 1: impedance (26)",
    "sliding": "Alt. 2: sliding variable (28)",
    "sliding_mode": "Alt. 3: sliding mode (33)",
}
LAW_COLORS = {"impedance": "tab:blue", "sliding": "tab:orange", "sliding_mode": "tab:green"}
TASK_TITLES = {
    "ee_position": ("End-effector position", "m"),
    "ee_orientation": ("End-effector orientation", "rad"),
    "joints": ("Joint angles", "rad"),
}


MAX_POINTS = 6000
"""Samples drawn per line at most (every k-th sample): a 60 s run at 0.1 ms has 600 001."""


def _every(n: int) -> slice:
    return slice(None, None, max(1, n // MAX_POINTS))


def _save(fig: plt.Figure, out: Path, name: str) -> list[Path]:
    paths = []
    for ext in ("png", "svg"):
        path = out / f"{name}.{ext}"
        fig.savefig(path, dpi=130 if ext == "png" else None, bbox_inches="tight")
        paths.append(path)
    plt.close(fig)
    return paths


def fig2(result: SimulationResult, sc: Scenario, ee_position_ref: np.ndarray, out: Path):
    """Desired trajectories, from the controller's logged x_d of every level."""
    sl = _every(len(result.t))
    t = result.t[sl]
    level = {name: i + 1 for i, name in enumerate(sc.task_order)}
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4), constrained_layout=True)
    disp = result.diagnostics[f"x_d_{level['ee_position']}"][sl] - ee_position_ref
    for k, axis in enumerate("xyz"):
        axes[0].plot(t, disp[:, k], label=f"${axis}_d - {axis}_{{ref}}$")
    axes[0].set(title="End-effector position", xlabel="t [s]", ylabel="m")
    ori = result.diagnostics[f"x_d_{level['ee_orientation']}"][sl]
    for k, angle in enumerate(("roll", "pitch", "yaw")):
        axes[1].plot(t, ori[:, k], label=angle)
    axes[1].set(
        title="End-effector orientation (RPY of $R_{ref}^T R$)", xlabel="t [s]", ylabel="rad"
    )
    joints = np.degrees(result.diagnostics[f"x_d_{level['joints']}"][sl])
    for k in range(joints.shape[1]):
        axes[2].plot(t, joints[:, k], label=f"joint {k + 1}")
    axes[2].set(title="Joint angles", xlabel="t [s]", ylabel="deg")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2, loc="upper right")
    fig.suptitle("Fig. 2: desired task trajectories")
    return _save(fig, out, "fig2")


def fig3(results: dict[str, SimulationResult], sc: Scenario, out: Path):
    """Absolute task errors, laws overlaid, log scale; the motion start is marked."""
    fig, axes = plt.subplots(len(sc.task_order), 1, figsize=(9, 8), sharex=True)
    for law, result in results.items():
        errors = task_errors(result, sc.task_order)
        sl = _every(len(result.t))
        for ax, name in zip(axes, sc.task_order, strict=True):
            ax.semilogy(
                result.t[sl],
                np.maximum(errors[name][sl], 1e-12),
                color=LAW_COLORS[law],
                label=LAW_LABELS[law],
                lw=1,
            )
    for ax, name in zip(axes, sc.task_order, strict=True):
        title, unit = TASK_TITLES[name]
        ax.axvline(sc.motion_start, color="k", ls=":", lw=0.8)
        ax.set(title=title, ylabel=f"$\\|\\tilde x\\|$ [{unit}]")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t [s]  (dotted: start of the motion)")
    fig.suptitle("Fig. 3: absolute errors of the tasks")
    fig.tight_layout()
    return _save(fig, out, "fig3")


def fig4(results: dict[str, SimulationResult], sc: Scenario, n_thrusters: int, out: Path):
    """Applied thruster forces and joint torques per law, with the actuator limits."""
    laws = list(results)
    fig, axes = plt.subplots(
        len(laws), 2, figsize=(12, 2.8 * len(laws)), sharex=True, squeeze=False
    )
    for row, law in enumerate(laws):
        r = results[law]
        sl = _every(len(r.t))
        ax_t, ax_j = axes[row]
        for k in range(n_thrusters):
            ax_t.plot(r.t[sl], r.u[sl, k], lw=0.8, label=f"T{k + 1}")
        for k in range(r.u.shape[1] - n_thrusters):
            ax_j.plot(r.t[sl], r.u[sl, n_thrusters + k], lw=0.8, label=f"joint {k + 1}")
        for ax, limit, unit in ((ax_t, sc.thrust_limit, "N"), (ax_j, sc.joint_torque_limit, "N m")):
            ax.axhline(limit, color="k", ls="--", lw=0.8)
            ax.axhline(-limit, color="k", ls="--", lw=0.8)
            ax.set_ylabel(unit)
            ax.grid(alpha=0.3)
        ax_t.set_title(f"{LAW_LABELS[law]}: thruster forces")
        ax_j.set_title(f"{LAW_LABELS[law]}: joint torques")
    axes[0, 0].legend(fontsize=7, ncol=4, loc="upper right")
    axes[0, 1].legend(fontsize=7, ncol=4, loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle("Fig. 4: applied thruster forces and joint torques (dashed: limits)")
    fig.tight_layout()
    return _save(fig, out, "fig4")


def write_figures(
    results: dict[str, SimulationResult],
    sc: Scenario,
    ee_position_ref: np.ndarray,
    n_thrusters: int,
    out: Path,
) -> list[Path]:
    """Write fig2, fig3 and fig4 (PNG and SVG) into ``out``; returns the paths."""
    out.mkdir(parents=True, exist_ok=True)
    first = next(iter(results.values()))
    return [
        *fig2(first, sc, ee_position_ref, out),
        *fig3(results, sc, out),
        *fig4(results, sc, n_thrusters, out),
    ]
