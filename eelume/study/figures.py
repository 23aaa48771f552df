"""The study's figures (paper Fig. 2-4) from saved simulation results, with matplotlib (Agg).

* fig2: desired task trajectories (end-effector displacement [m], orientation [rad], joints [deg]);
* fig3: absolute errors ||x~_i|| of the three tasks, one panel per task, laws overlaid, log scale;
* fig4: applied thruster forces [N] and joint torques [N m] per law, limits dashed.

Legends sit outside the panels (below them, or beside the figure), so they never hide a curve;
tick labels are thinned so that they never overlap (``tests/test_figure_layout.py`` checks
both with matplotlib's renderer extents on the figures of a short study). A task's panel is
titled by its kind (:func:`task_title`): "Position of frame grasping_point [m]", not its
identifier.

Each is written as PNG and SVG. Every time series is drawn through :func:`envelope`: a signal
longer than :data:`BINS` samples is drawn as the min and the max sample of each bin (in the order
they occur), so an oscillation faster than the drawn resolution shows as the band it covers
(a period-2 limit cycle +-A every sample is a solid band from -A to +A, not a constant); a
shorter signal is drawn sample by sample. The actuator signals of a decimated log (a row every
m steps) are drawn with the min and max of each row's interval (``result.low`` / ``high``), so
an oscillation between the logged rows shows too. fig4 draws each actuator as that band, light
(:func:`bands`), with the mean of each bin on top as a line: a chattering thruster (the sliding
mode law) is a light band around its readable mean instead of a solid block hiding the others.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from functools import partial
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from eelume.sim.result import SimulationResult
from eelume.study.metrics import task_errors
from eelume.study.scenario import Scenario

__all__ = [
    "BINS",
    "LAW_LABELS",
    "Band",
    "bands",
    "draw_fig2",
    "draw_fig3",
    "draw_fig4",
    "envelope",
    "figure_jobs",
    "legend_below",
    "legend_beside",
    "task_title",
]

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
#: Title and unit of a task by its kind (a stack scenario's ``type``, eelume.study.general).
KIND_TITLES = {
    "frame_position": ("Position of {frame}", "m"),
    "frame_orientation": ("Orientation of {frame}", "rad"),
    "joints": ("Joint angles", "rad"),
    "com": ("Centre of mass", "m"),
    "base_position": ("Vehicle position", "m"),
    "base_orientation": ("Vehicle attitude", "rad"),
}


def task_title(name: str, kind: str | None = None, frame: str | None = None) -> tuple[str, str]:
    """(title, unit) of the task ``name``: the paper study's tasks by name
    (:data:`TASK_TITLES`), a stack scenario's by its ``kind`` and ``frame``
    (:data:`KIND_TITLES`); otherwise the name in words, with the unit its words say (an
    orientation, attitude, angle, posture or joint task in rad, else m)."""
    if kind in KIND_TITLES:
        title, unit = KIND_TITLES[kind]
        words = name.replace("_", " ")
        where = f"frame {frame}" if frame else words
        text = title.format(frame=where)
        return (text if text.lower() == words.lower() else f"{text} ({words})"), unit
    if name in TASK_TITLES:
        return TASK_TITLES[name]
    words = name.replace("_", " ")
    angular = any(w in words for w in ("orientation", "attitude", "angle", "posture", "joint"))
    return words[:1].upper() + words[1:], "rad" if angular else "m"


def legend_beside(ax: Axes, fontsize: float = 7, **kw: Any) -> Any:
    """The legend of ``ax`` to the right of the panel, top-aligned: outside the data (the
    figure needs the constrained layout, which makes room for it)."""
    return ax.legend(
        loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=fontsize, frameon=False, **kw
    )


def legend_below(ax: Axes, ncol: int, fontsize: float = 7, **kw: Any) -> Any:
    """The legend of ``ax`` below the panel (its tick labels and x label), centred, in
    ``ncol`` columns: outside the data, so it hides nothing; the figure's constrained layout
    makes room for it."""
    return ax.legend(
        loc="upper center",
        bbox_to_anchor=(0.5, -0.22),
        ncol=ncol,
        fontsize=fontsize,
        frameon=False,
        **kw,
    )


BINS = 3000
"""Bins per drawn line (at most 2 * BINS vertices): a 60 s run at 1 ms has 60 001 samples,
20 per bin; a panel is about 700 pixels wide, so a bin is narrower than a pixel."""


#: (low, high) of a decimated log's samples: the smallest and the largest value over each
#: sample's interval of steps (:meth:`SimulationResult.low
#: <eelume.sim.result.SimulationResult.low>`, ``high``)
Band = tuple[np.ndarray, np.ndarray]


def _binned_samples(
    what: str, t: np.ndarray, y: np.ndarray, bins: int, band: Band | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """The checked samples of :func:`envelope` and :func:`bands` (``what``: which one, for
    the error messages): t, y, the lows and highs (``band``, else y) and the number of
    samples k = ceil(N / ``bins``) per bin."""
    t = np.asarray(t)
    y = np.asarray(y)
    if y.ndim != 1 or t.shape != y.shape:
        raise ValueError(f"{what} needs t and y of one shape (N,), got {t.shape}, {y.shape}")
    if bins < 1:
        raise ValueError(f"bins must be positive, got {bins}")
    lo, hi = (y, y) if band is None else (np.asarray(band[0]), np.asarray(band[1]))
    if lo.shape != y.shape or hi.shape != y.shape:
        raise ValueError(f"low and high must have the shape of y {y.shape}")
    return t, y, lo, hi, max(1, -(-len(y) // bins))


def envelope(
    t: np.ndarray, y: np.ndarray, bins: int = BINS, band: Band | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The vertices (t', y') of a line that covers every oscillation of the samples y(t).

    ``t`` (N,) [s], ``y`` (N,) in any unit. With N <= ``bins`` the samples themselves. Otherwise
    the samples are split into consecutive bins of k = ceil(N / bins) samples (the last one
    shorter) and each bin contributes two vertices: its smallest and its largest sample, in the
    order they occur, at their own time stamps. Every vertex is a sample; the line through
    them spans [min, max] of every bin (the classic min/max decimation), so nothing that varies
    faster than a bin is hidden. NaN samples stay NaN (a gap in the line).

    ``band`` (:data:`Band`, each (N,)): of a decimated log, the smallest and largest value over
    each sample's interval of steps. The bins then span the intervals' extremes -- each bin's
    smallest low and largest high, at the time stamps of their samples -- so what varied
    between the logged samples is drawn as well (with N <= ``bins``: bins of one sample, drawn
    as the vertical band [low, high] at its time)."""
    t, y, lo, hi, k = _binned_samples("envelope", t, y, bins, band)
    n = len(y)
    if n <= bins and band is None:
        return t, y
    n_bins = -(-n // k)

    def binned(x: np.ndarray) -> np.ndarray:
        return np.concatenate([x, np.repeat(x[-1:], n_bins * k - n)]).reshape(n_bins, k)

    i_min, i_max = binned(lo).argmin(axis=1), binned(hi).argmax(axis=1)
    start = np.arange(n_bins) * k
    first_min = i_min <= i_max  # vertices in time order (low first within one sample)
    j_min = np.minimum(start + i_min, n - 1)  # a padded position holds the last sample
    j_max = np.minimum(start + i_max, n - 1)
    idx = np.stack([np.where(first_min, j_min, j_max), np.where(first_min, j_max, j_min)], 1)
    vals = np.stack(
        [np.where(first_min, lo[j_min], hi[j_max]), np.where(first_min, hi[j_max], lo[j_min])], 1
    )
    return t[idx.ravel()], vals.ravel()


def bands(
    t: np.ndarray, y: np.ndarray, bins: int = BINS, band: Band | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per bin of :func:`envelope`'s binning (k = ceil(N / ``bins``) consecutive samples; one
    sample per bin when N <= ``bins``): its first time stamp, its smallest and largest value
    (of ``band``'s low / high when given, the interval extremes of a decimated log) and the
    mean of its samples y. Returns (t_b, lo, hi, mean), each (number of bins,)."""
    t, y, lo, hi, k = _binned_samples("bands", t, y, bins, band)
    n = len(y)
    starts = np.arange(0, n, k)
    counts = np.diff(np.append(starts, n))
    mean = np.add.reduceat(y.astype(float), starts) / counts
    return t[starts], np.minimum.reduceat(lo, starts), np.maximum.reduceat(hi, starts), mean


def _plot(ax: Axes, t: np.ndarray, y: np.ndarray, **kw: Any) -> None:
    """Draw y(t) through :func:`envelope` (``ax.plot`` keywords)."""
    ax.plot(*envelope(t, y), **kw)


def _band(r: SimulationResult, name: str, column: int) -> Band | None:
    """(low, high) of column ``column`` of array ``name`` over each row's interval for a
    decimated log, else None: the rows are every step."""
    if f"min/{name}" not in r.intervals:
        return None
    return r.low(name)[:, column], r.high(name)[:, column]


def _save(fig: Figure, out: Path, name: str) -> list[Path]:
    paths = []
    for ext in ("png", "svg"):
        path = out / f"{name}.{ext}"
        # the figures are laid out by their "constrained" layout engine: no second pass of
        # bbox_inches="tight" (it draws the whole figure once more per file)
        fig.savefig(path, dpi=130 if ext == "png" else None)
        paths.append(path)
        # the layout (in figure coordinates) of the first file holds for the second: the
        # engine would measure every text again for the SVG
        fig.set_layout_engine("none")
    plt.close(fig)
    return paths


def draw_fig2(result: SimulationResult, sc: Scenario, ee_position_ref: np.ndarray) -> Figure:
    """Desired trajectories, from the controller's logged x_d of every level: end-effector
    displacement from ``ee_position_ref`` (3,) [m], orientation [rad], joints [deg]."""
    t = result.t
    level = {name: i + 1 for i, name in enumerate(sc.tasks.order)}
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4), layout="constrained")
    disp = result.diagnostics[f"x_d_{level['ee_position']}"] - ee_position_ref
    for k, axis in enumerate("xyz"):
        _plot(axes[0], t, disp[:, k], label=f"${axis}_d - {axis}_{{ref}}$")
    axes[0].set(title="End-effector position", xlabel="t [s]", ylabel="m")
    ori = result.diagnostics[f"x_d_{level['ee_orientation']}"]
    for k, angle in enumerate(("roll", "pitch", "yaw")):
        _plot(axes[1], t, ori[:, k], label=angle)
    axes[1].set(
        title="End-effector orientation (RPY of $R_{ref}^T R$)", xlabel="t [s]", ylabel="rad"
    )
    joints = np.degrees(result.diagnostics[f"x_d_{level['joints']}"])
    for k in range(joints.shape[1]):
        _plot(axes[2], t, joints[:, k], label=f"joint {k + 1}")
    axes[2].set(title="Joint angles", xlabel="t [s]", ylabel="deg")
    for ax, ncol in zip(axes, (3, 3, 4), strict=True):
        ax.grid(alpha=0.3)
        legend_below(ax, ncol)
    fig.suptitle("Fig. 2: desired task trajectories")
    return fig


def fig2(
    result: SimulationResult, sc: Scenario, ee_position_ref: np.ndarray, out: Path
) -> list[Path]:
    """Write :func:`draw_fig2` as ``out``/fig2.png and .svg; returns the paths."""
    return _save(draw_fig2(result, sc, ee_position_ref), out, "fig2")


def draw_fig3(
    results: dict[str, SimulationResult],
    sc: Scenario,
    note: str = "",
    kinds: Mapping[str, tuple[str, str | None]] | None = None,
) -> Figure:
    """Absolute task errors, laws overlaid, log scale, one panel per task titled with its
    unit (:func:`task_title`; ``kinds``: task name -> (kind, frame) of a stack scenario); the
    motion start is marked; ``note`` is added to the title."""
    n_tasks = len(sc.tasks.order)
    fig, axes = plt.subplots(
        n_tasks,
        1,
        figsize=(9, 1.2 + 2.3 * n_tasks),
        sharex=True,
        squeeze=False,
        layout="constrained",
    )
    axes = axes[:, 0]
    for law, result in results.items():
        errors = task_errors(result, sc.tasks.order)
        for ax, name in zip(axes, sc.tasks.order, strict=True):
            _plot(
                ax,
                result.t,
                np.maximum(errors[name], 1e-12),
                color=LAW_COLORS.get(law),
                label=LAW_LABELS.get(law, law),
                lw=1,
            )
            ax.set_yscale("log")
    for level, (ax, name) in enumerate(zip(axes, sc.tasks.order, strict=True), start=1):
        title, unit = task_title(name, *(kinds or {}).get(name, (None, None)))
        ax.axvline(sc.simulation.motion_start, color="k", ls=":", lw=0.8)
        ax.set(title=f"Task {level}: {title}", ylabel=f"$\\|\\tilde x_{level}\\|$ [{unit}]")
        ax.grid(alpha=0.3, which="both")
    axes[-1].set_xlabel("t [s]  (dotted: start of the motion)")
    legend_below(axes[-1], len(results), fontsize=8)
    fig.suptitle(f"Fig. 3: absolute errors of the tasks{note}")
    return fig


def fig3(
    results: dict[str, SimulationResult],
    sc: Scenario,
    out: Path,
    suffix: str = "",
    note: str = "",
    kinds: Mapping[str, tuple[str, str | None]] | None = None,
) -> list[Path]:
    """Write :func:`draw_fig3` as ``out``/fig3``suffix``.png and .svg; returns the paths."""
    return _save(draw_fig3(results, sc, note, kinds), out, f"fig3{suffix}")


def draw_fig4(
    results: dict[str, SimulationResult], sc: Scenario, n_thrusters: int, note: str = ""
) -> Figure:
    """Applied thruster forces [N] (the first ``n_thrusters`` columns of u) and joint torques
    [N m] per law, with the actuator limits dashed; ``note`` is added to the title. Each
    actuator is its band of :func:`bands` (light) and its bin means (a line)."""
    laws = list(results)
    fig, axes = plt.subplots(
        len(laws),
        2,
        figsize=(12, 1.2 + 2.8 * len(laws)),
        sharex=True,
        squeeze=False,
        layout="constrained",
    )
    for row, law in enumerate(laws):
        r = results[law]
        ax_t, ax_j = axes[row]
        u = r.u
        for k in range(u.shape[1]):
            ax = ax_t if k < n_thrusters else ax_j
            label = f"T{k + 1}" if k < n_thrusters else f"joint {k - n_thrusters + 1}"
            color = f"C{k if k < n_thrusters else k - n_thrusters}"
            t_b, lo, hi, mean = bands(r.t, u[:, k], BINS, _band(r, "u", k))
            # rasterized: 3000 bins x 2 edges per actuator would make the SVG ~14 MB
            ax.fill_between(
                t_b, lo, hi, color=color, alpha=0.18, lw=0, step="post", rasterized=True
            )
            ax.plot(t_b, mean, color=color, lw=0.9, label=label)
        for ax, limit, unit in (
            (ax_t, sc.actuators.thrust_limit, "N"),
            (ax_j, sc.actuators.joint_torque_limit, "N m"),
        ):
            if limit is not None:  # a stack file's limits are the robot's: no line drawn
                ax.axhline(limit, color="k", ls="--", lw=0.8)
                ax.axhline(-limit, color="k", ls="--", lw=0.8)
            ax.set_ylabel(unit)
            ax.grid(alpha=0.3)
        ax_t.set_title(f"{LAW_LABELS.get(law, law)}: thruster forces")
        ax_j.set_title(f"{LAW_LABELS.get(law, law)}: joint torques")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
        legend_below(ax, 8 if ax is axes[-1, 1] else max(n_thrusters, 1))
    fig.suptitle(
        f"Fig. 4: applied thruster forces and joint torques ({_bin_text(results)}dashed: "
        f"limits){note}",
        fontsize=10,
    )
    return fig


def _bin_text(results: dict[str, SimulationResult]) -> str:
    """What fig4's lines and bands are when the longest run is binned, e.g. "lines: mean over
    21 ms; light bands: min to max; " (nothing when every sample is drawn)."""
    longest = max(results.values(), key=len)
    n = len(longest)
    k = max(1, -(-n // BINS))
    if k == 1 and not longest.intervals:
        return ""
    dt = float(np.median(np.diff(longest.t))) if n > 1 else 0.0
    return f"lines: mean over {1e3 * k * dt:.3g} ms; light bands: min to max; "


def fig4(
    results: dict[str, SimulationResult],
    sc: Scenario,
    n_thrusters: int,
    out: Path,
    suffix: str = "",
    note: str = "",
) -> list[Path]:
    """Write :func:`draw_fig4` as ``out``/fig4``suffix``.png and .svg; returns the paths."""
    return _save(draw_fig4(results, sc, n_thrusters, note), out, f"fig4{suffix}")


def figure_jobs(
    results: dict[str, SimulationResult],
    sc: Scenario,
    ee_position_ref: np.ndarray,
    n_thrusters: int,
    out: Path,
    suffix: str = "",
) -> list[Callable[[], list[Path]]]:
    """fig2, fig3 and fig4 as independent calls, each writing its PNG and SVG into ``out``
    (created here) and returning the paths, e.g. to draw them in parallel processes. With a
    ``suffix`` (the continuous-time study: ``"-continuous"``) fig3 and fig4 are written as
    fig3``suffix`` and fig4``suffix``, titled with it, and fig2 (the desired trajectories, the
    same in every study) is not written again."""
    out.mkdir(parents=True, exist_ok=True)
    if suffix:
        note = f" ({suffix.strip('-').replace('-', ' ')} time)"
        return [
            partial(fig3, results, sc, out, suffix, note),
            partial(fig4, results, sc, n_thrusters, out, suffix, note),
        ]
    first = next(iter(results.values()))
    return [
        partial(fig2, first, sc, ee_position_ref, out),
        partial(fig3, results, sc, out),
        partial(fig4, results, sc, n_thrusters, out),
    ]
