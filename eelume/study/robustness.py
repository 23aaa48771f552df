"""Robustness maps of a finished sweep: figures and ``report.md``.

From the results table (:func:`eelume.study.sweep.read_results`), per law:

* ``success.png`` -- the success rate (no failure or divergence, and the end-effector's largest
  error after the transient below the spec's ``tolerance_m``) against each swept parameter
  (grid parameters: per grid value; random ones: per quantile bin), one panel per parameter;
* ``metrics.png`` -- every sample's largest end-effector error after the transient (log scale,
  the tolerance dashed; a failed sample drawn as a cross at the top) and its saturated share
  against each parameter: every row is drawn, nothing is averaged away;
* ``map_<a>__<b>.png`` -- for each pair of parameters, one panel per law: every sample at
  (a, b), coloured by its end-effector error (log), a ring around the samples that fail;
* ``theorem3.png`` -- Theorem 3 per level (one column per task, in priority order): top,
  every sample's Assumption-5 ratio max_j L_i,j / K_S,i,j against the sample index (premise
  holds below 1; laws without K_S have none); bottom, where the premise holds, the largest
  ||s_i|| after the transient against the ultimate bound (inside: below the diagonal; a cross
  where some axis or row is outside);
* ``report.md`` -- the sweep's size and cost, the success rates, the interval of each
  parameter around its nominal value that each law tolerates (every sample inside it succeeds,
  whatever the other parameters), the ordering of the laws per sample, Theorem 3 (in how many
  samples the premise holds per law and level, and where it holds, in how many s_i stays
  within the bound: :data:`eelume.study.sweep.THEOREM3_METRICS`), and the failures with their
  messages.

All of it is written atomically (temporary file, then rename).
"""

from __future__ import annotations

import math
import os
import re
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LogNorm
from matplotlib.ticker import MaxNLocator

from eelume.study.figures import LAW_COLORS, LAW_LABELS
from eelume.study.scenario import TASKS
from eelume.study.sweep_spec import SweepSpec

__all__ = ["REPORT", "success_rates", "tolerated", "write_maps"]

REPORT = "report.md"
ERROR = "ee_position.max_after_transient"
_BINS = 6


def _columns(table: Any) -> dict[str, np.ndarray]:
    return {name: np.array(table.column(name).to_pylist()) for name in table.column_names}


def _write(path: Path, writer: Callable[[Path], None]) -> Path:
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{uuid.uuid4().hex[:8]}{path.suffix}")
    try:
        writer(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _groups(values: np.ndarray, grid: bool) -> list[tuple[float, np.ndarray]]:
    """(representative value, mask) per grid value, or per quantile bin of random values."""
    if grid:
        return [(float(v), values == v) for v in np.unique(values)]
    edges = np.unique(np.quantile(values, np.linspace(0, 1, _BINS + 1)))
    out = []
    for k in range(len(edges) - 1):
        last = k == len(edges) - 2
        mask = (values >= edges[k]) & (
            (values <= edges[k + 1]) if last else (values < edges[k + 1])
        )
        if mask.any():
            out.append((float(np.median(values[mask])), mask))
    return out


def success_rates(
    cols: dict[str, np.ndarray], law: str, parameter: str, grid: bool
) -> list[tuple[float, float, int]]:
    """(parameter value, success rate, samples) of ``law`` per grid value / quantile bin."""
    mine = cols["law"] == law
    groups = _groups(cols[parameter][mine], grid)
    ok = cols["success"][mine]
    return [(v, float(ok[m].mean()), int(m.sum())) for v, m in groups]


def tolerated(
    cols: dict[str, np.ndarray],
    law: str,
    parameter: str,
    nominal: float,
    where: np.ndarray | None = None,
) -> tuple[float, float]:
    """The interval [lo, hi] around ``nominal`` of the values of ``parameter`` within which every
    sample of ``law`` (among the rows ``where``, default all) succeeds: the nearest failing
    values bound it; nan: none around the nominal succeeds."""
    mine = cols["law"] == law
    if where is not None:
        mine = mine & where
    x, ok = cols[parameter][mine], cols["success"][mine]
    good = x[ok]
    if not good.size:
        return math.nan, math.nan
    bad = x[~ok]
    below, above = bad[bad <= nominal], bad[bad >= nominal]
    lo_bound = below.max() if below.size else -math.inf
    hi_bound = above.min() if above.size else math.inf
    inside = good[(good > lo_bound) & (good < hi_bound)]
    if not inside.size:
        return math.nan, math.nan
    return float(inside.min()), float(inside.max())


def _label(path: str) -> str:
    return path.split(".", 1)[1] if "." in path else path


def _slug(path: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", path).strip("_")


def _success_figure(spec: SweepSpec, cols: dict[str, np.ndarray], path: Path) -> None:
    params = spec.parameters
    fig, axes = plt.subplots(1, len(params), figsize=(4.2 * len(params), 3.4), squeeze=False)
    for ax, p in zip(axes[0], params, strict=True):
        for law in spec.laws:
            rows = success_rates(cols, law, p.path, p.grid is not None)
            ax.plot(
                [r[0] for r in rows],
                [r[1] for r in rows],
                "o-",
                color=LAW_COLORS[law],
                label=LAW_LABELS[law],
            )
        ax.set_xlabel(_label(p.path))
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(f"success rate (|x~1| < {1e3 * spec.tolerance:g} mm)")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"sweep {spec.name!r}: success rate per parameter value", fontsize=10)
    fig.tight_layout()
    _write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def _metrics_figure(spec: SweepSpec, cols: dict[str, np.ndarray], path: Path) -> None:
    params = spec.parameters
    fig, axes = plt.subplots(2, len(params), figsize=(4.2 * len(params), 6.0), squeeze=False)
    err = cols[ERROR]
    finite = err[np.isfinite(err)]
    top = 10 * max(float(finite.max()) if finite.size else 1.0, spec.tolerance)
    offsets = {law: (k - (len(spec.laws) - 1) / 2) for k, law in enumerate(spec.laws)}
    for j, p in enumerate(params):
        x_all = cols[p.path]
        span = float(np.ptp(x_all)) or 1.0
        for law in spec.laws:
            m = cols["law"] == law
            x = x_all[m] + 0.012 * span * offsets[law]  # laws side by side at a grid value
            e = err[m]
            bad = ~np.isfinite(e)
            c = LAW_COLORS[law]
            axes[0][j].scatter(x[~bad], e[~bad], s=14, color=c, label=LAW_LABELS[law])
            axes[0][j].scatter(x[bad], np.full(bad.sum(), top), marker="x", color=c)
            sat = cols["saturated_fraction"][m]
            axes[1][j].scatter(x[~bad], 100 * sat[~bad], s=14, color=c)
        axes[0][j].axhline(spec.tolerance, color="k", ls="--", lw=0.8)
        axes[0][j].set_yscale("log")
        axes[1][j].set_xlabel(_label(p.path))
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
            # a few values, slanted: the tick labels of a small sweep never run together
            ax.xaxis.set_major_locator(MaxNLocator(nbins=4))
            ax.tick_params(axis="x", labelrotation=30)
    axes[0][0].set_ylabel("max |x~1| after transient [m]\n(x: failed / diverged)")
    axes[1][0].set_ylabel("saturated samples [%]")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"sweep {spec.name!r}: every sample", fontsize=10)
    fig.tight_layout()
    _write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def _pair_figure(spec: SweepSpec, cols: dict[str, np.ndarray], a: str, b: str, path: Path) -> None:
    laws = spec.laws
    fig, axes = plt.subplots(
        1, len(laws), figsize=(4.0 * len(laws) + 1.2, 3.8), squeeze=False, layout="constrained"
    )
    err = cols[ERROR]
    finite = err[np.isfinite(err)]
    lo = max(float(finite.min()) if finite.size else 1e-4, 1e-6)
    hi = max(float(finite.max()) if finite.size else 1.0, lo * 10)
    norm = LogNorm(vmin=lo, vmax=hi)
    sc = None
    for ax, law in zip(axes[0], laws, strict=True):
        m = cols["law"] == law
        e = err[m]
        ok = cols["success"][m]
        shown = np.where(np.isfinite(e), e, hi)
        sc = ax.scatter(
            cols[a][m], cols[b][m], c=shown, norm=norm, cmap="viridis", s=90, marker="s"
        )
        ax.scatter(
            cols[a][m][~ok],
            cols[b][m][~ok],
            s=170,
            facecolors="none",
            edgecolors="red",
            linewidths=1.2,
        )
        ax.set_title(LAW_LABELS[law], fontsize=9)
        ax.set_xlabel(_label(a))
    axes[0][0].set_ylabel(_label(b))
    if sc is not None:
        fig.colorbar(sc, ax=list(axes[0]), label="max |x~1| after transient [m]")
    fig.suptitle(f"red ring: fails (|x~1| >= {1e3 * spec.tolerance:g} mm or diverged)", fontsize=9)
    _write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def _theorem3_levels(spec: SweepSpec, cols: dict[str, np.ndarray]) -> list[str]:
    """The tasks of the sweep's rows in priority order (of the base scenario) whose Theorem 3
    columns the table has; [] for a table written before they existed."""
    order = spec.base_doc.get("tasks", {}).get("order", list(TASKS))
    return [task for task in order if f"{task}.theorem3_premise" in cols]


def _theorem3_figure(
    spec: SweepSpec, cols: dict[str, np.ndarray], levels: list[str], path: Path
) -> None:
    fig, axes = plt.subplots(2, len(levels), figsize=(4.2 * len(levels), 6.4), squeeze=False)
    for j, task in enumerate(levels):
        top, bottom = axes[0][j], axes[1][j]
        ratio = cols[f"{task}.theorem3_ratio"]
        bound, observed = cols[f"{task}.theorem3_bound"], cols[f"{task}.theorem3_observed"]
        premise, within = cols[f"{task}.theorem3_premise"], cols[f"{task}.theorem3_within"]
        for law in spec.laws:
            m = (cols["law"] == law) & np.isfinite(ratio)
            if m.any():
                top.scatter(
                    cols["sample"][m], ratio[m], s=14, color=LAW_COLORS[law], label=LAW_LABELS[law]
                )
            h = (cols["law"] == law) & premise
            for inside, marker in ((True, "o"), (False, "x")):
                k = h & (within == inside)
                if k.any():
                    bottom.scatter(
                        bound[k], observed[k], s=18, marker=marker, color=LAW_COLORS[law]
                    )
        top.axhline(1.0, color="k", ls="--", lw=0.8)
        top.set_title(f"level {j + 1}: {task}", fontsize=9)
        top.set_xlabel("sample")
        finite = np.concatenate([bound[premise], observed[premise]])
        finite = finite[np.isfinite(finite) & (finite > 0)]
        if finite.size:
            lo, hi = float(finite.min()) / 2, float(finite.max()) * 2
            bottom.plot([lo, hi], [lo, hi], "k--", lw=0.8)
            bottom.set_xscale("log")
            bottom.set_yscale("log")
        else:
            bottom.text(0.5, 0.5, "premise holds nowhere", ha="center", transform=bottom.transAxes)
        bottom.set_xlabel("ultimate bound on ||s_i|| [m/s, rad/s]")
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("Assumption 5: max_j L_i,j / K_S,i,j\n(premise holds below 1)")
    axes[1][0].set_ylabel("max ||s_i|| after the transient\n(o inside the bound, x outside)")
    if any(np.isfinite(cols[f"{t}.theorem3_ratio"]).any() for t in levels):
        axes[0][0].legend(fontsize=7)
    fig.suptitle(f"sweep {spec.name!r}: Theorem 3 on every sample", fontsize=10)
    fig.tight_layout()
    _write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def _theorem3_section(spec: SweepSpec, cols: dict[str, np.ndarray], levels: list[str]) -> list[str]:
    """The report's Theorem 3 section (module doc)."""
    lines = ["", "## Theorem 3: Assumption 5 and the bound on s_i", ""]
    if not levels:
        return [*lines, "Not in this table (written before the Theorem 3 columns existed)."]
    lines.append(
        "Per level, the lumped disturbance f_i of (46a), estimated at every logged row after the "
        "transient from the plant's true acceleration, the controller's model and its command "
        '(docs/control.md, "Theorem 3 checked on a run"): L = max_t |f_i,j| against the '
        "sliding-mode gain K_S,i,j (premise: K_S > L on every axis); where it holds, every "
        "logged s_i after the transient against the ultimate bound of V_i (41) with the "
        "smoothed sign, in norm and per axis ('within'), and against the time-resolved bound "
        "that decays from V_i at the end of the transient ('envelope': stricter at the start of "
        "the window). L_plant: the same without the actuation shortfall (saturation): model "
        "error and current only. Laws without K_S (impedance, sliding) fall outside the "
        "theorem: their premise fails wherever f_i is not zero."
    )
    lines += [
        "",
        "| law | level | premise holds | where it holds: within | envelope | median L [N, N m] "
        "| median L_plant [N, N m] | median margin [N, N m] | median max abs(s_i) / bound |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    ran = cols["status"] == "ok"
    for law in spec.laws:
        mine = (cols["law"] == law) & ran
        for j, task in enumerate(levels):
            premise = cols[f"{task}.theorem3_premise"] & mine
            within = cols[f"{task}.theorem3_within"] & premise
            envelope = cols[f"{task}.theorem3_within_envelope"] & premise
            L = cols[f"{task}.theorem3_L"][mine]
            Lp = cols[f"{task}.theorem3_L_plant"][mine]
            margin = cols[f"{task}.theorem3_margin"][mine]
            share = (
                cols[f"{task}.theorem3_observed"][premise] / cols[f"{task}.theorem3_bound"][premise]
            )
            med = [float(np.median(x)) if x.size else math.nan for x in (L, Lp, margin, share)]
            lines.append(
                f"| {law} | {j + 1} {task} | {int(premise.sum())} of {int(mine.sum())} | "
                f"{int(within.sum())} of {int(premise.sum())} | "
                f"{int(envelope.sum())} of {int(premise.sum())} | "
                + " | ".join(_fmt(x) for x in med)
                + " |"
            )
    every_p = np.logical_and.reduce([cols[f"{t}.theorem3_premise"] for t in levels]) & ran
    every_w = np.logical_and.reduce([cols[f"{t}.theorem3_within"] for t in levels]) & every_p
    every_e = every_p & np.logical_and.reduce(
        [cols[f"{t}.theorem3_within_envelope"] for t in levels]
    )
    per_law = ", ".join(
        f"{law}: {int((every_p & (cols['law'] == law)).sum())}" for law in spec.laws
    )
    cost = float(np.median(cols["theorem3_wall_time_s"][ran])) if ran.any() else math.nan
    lines += [
        "",
        f"The premise holds on every level in {int(every_p.sum())} of {int(ran.sum())} runs "
        f"({per_law}); where it holds, s stays within the bound on every level in "
        f"{int(every_w.sum())} of {int(every_p.sum())} (within the time-resolved bound in "
        f"{int(every_e.sum())}). Estimating f_i took {_fmt(cost)} s median per run (included "
        "in the wall times above).",
    ]
    return lines


def _nominal(spec: SweepSpec, path: str) -> float:
    """The parameter's value in the spec's base scenario (plus [set]), for :func:`tolerated`."""
    defaults = {
        "plant.current_speed_m_s": 0.0,
        "plant.drag_scale": 1.0,
        "model_errors.rigid_body_inertia_scale": 1.0,
        "model_errors.added_mass_scale": 1.0,
        "model_errors.linear_damping_scale": 1.0,
        "disturbance.scale": 0.0,
    }
    if path in defaults:
        return defaults[path]
    tbl: Any = spec.base_doc
    key = path.split("[")[0]
    for part in key.split("."):
        tbl = tbl.get(part) if isinstance(tbl, dict) else None
    if isinstance(tbl, list):
        index = path[path.index("[") + 1 : -1] if "[" in path else "0"
        tbl = tbl[0 if index == ":" else int(index)]
    return float(tbl) if isinstance(tbl, (int, float)) else math.nan


def _fmt(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:.4g}"


def _report(spec: SweepSpec, cols: dict[str, np.ndarray], figures: list[str]) -> str:
    """``report.md`` of the sweep (module doc), section by section."""
    lines = [
        *_summary_section(spec, cols),
        *_success_section(spec, cols),
        *_tolerance_section(spec, cols),
        *_ordering_section(spec, cols),
        *_worst_cases_section(spec, cols),
        *_theorem3_section(spec, cols, _theorem3_levels(spec, cols)),
        *_cost_section(spec, cols),
        *_failures_section(cols),
        *["", "## Figures", ""],
        *[f"![{f}]({f})" for f in figures],
        "",
    ]
    return "\n".join(lines)


def _summary_section(spec: SweepSpec, cols: dict[str, np.ndarray]) -> list[str]:
    """The title, the sweep's size and cost, its success criterion and what it sweeps."""
    wall, simulated = cols["wall_time_s"], cols["simulated_s"]
    swept = "; ".join(
        f"`{p.path}` "
        + (
            f"grid {list(p.grid)}"
            if p.grid is not None
            else f"{p.distribution}{tuple(p.arguments)}"
        )
        for p in spec.parameters
    )
    fixed = (
        f"; fixed: {', '.join(f'`{k}` = {v}' for k, v in spec.fixed.items())}" if spec.fixed else ""
    )
    return [
        f"# Robustness sweep `{spec.name}`",
        "",
        f"Spec `{Path(spec.source).name}` (hash `{spec.hash[:12]}`), base scenario "
        f"`{spec.scenario_path.name}`; {spec.samples} samples x {len(spec.laws)} laws = "
        f"{len(cols['law'])} closed-loop runs, {float(np.nanmax(simulated)):g} s simulated each; "
        f"{float(wall.sum()) / 60:.1f} worker-minutes in all ({float(np.median(wall)):.1f} s "
        "median per run, compile and model build included). Success: no failure or divergence "
        f"and the largest end-effector error after the transient below {1e3 * spec.tolerance:g} "
        "mm.",
        "",
        "Swept: " + swept + fixed,
    ]


def _success_section(spec: SweepSpec, cols: dict[str, np.ndarray]) -> list[str]:
    """Per law: its successes, its failed runs, its median error and saturated share."""
    lines = [
        "",
        "## Success rate",
        "",
        "| law | success | failed / diverged | median max abs(x~1) [mm] | median saturated [%] |",
        "|---|---|---|---|---|",
    ]
    for law in spec.laws:
        m = cols["law"] == law
        e, sat = cols[ERROR][m], cols["saturated_fraction"][m]
        ran = np.isfinite(e)
        med_e = 1e3 * float(np.median(e[ran])) if ran.any() else math.nan
        med_sat = round(100 * float(np.median(sat[ran])), 1) if ran.any() else math.nan
        lines.append(
            f"| {law} | {int(cols['success'][m].sum())} / {int(m.sum())} | "
            f"{int((cols['status'][m] != 'ok').sum())} | {_fmt(med_e)} | {_fmt(med_sat)} |"
        )
    return lines


def _tolerance_section(spec: SweepSpec, cols: dict[str, np.ndarray]) -> list[str]:
    """The interval of each parameter every law tolerates (:func:`tolerated`), then each law's
    success rate against each parameter (:func:`success_rates`)."""
    laws, params = spec.laws, spec.parameters
    lines = [
        "",
        "## What each law tolerates",
        "",
        "The interval of each parameter around its nominal value within which every sample of "
        "the law succeeds, the other grid parameters at their nominal values (where their grid "
        "holds it; else over all their values); '-' where none does.",
        "",
        "| parameter (nominal) | " + " | ".join(laws) + " |",
        "|---|" + "---|" * len(laws),
    ]
    nominals = {p.path: _nominal(spec, p.path) for p in params}
    for p in params:
        nominal = nominals[p.path]
        where = np.ones(len(cols["law"]), dtype=bool)
        for other in params:
            if other is not p and other.grid is not None and nominals[other.path] in other.grid:
                where &= cols[other.path] == nominals[other.path]
        cells = []
        for law in laws:
            lo, hi = tolerated(cols, law, p.path, nominal, where)
            cells.append(f"[{_fmt(lo)}, {_fmt(hi)}]" if math.isfinite(lo) else "-")
        lines.append(f"| `{p.path}` ({_fmt(nominal)}) | " + " | ".join(cells) + " |")
    for p in params:
        lines += ["", f"Success rate against `{p.path}`:", ""]
        rates = {law: success_rates(cols, law, p.path, p.grid is not None) for law in laws}
        lines.append("| value | " + " | ".join(laws) + " |")
        lines.append("|---|" + "---|" * len(laws))
        for k, (v, _, count) in enumerate(rates[laws[0]]):
            lines.append(
                f"| {v:.4g} | "
                + " | ".join(f"{rates[law][k][1]:.0%} of {count}" for law in laws)
                + " |"
            )
    return lines


def _ordering_section(spec: SweepSpec, cols: dict[str, np.ndarray]) -> list[str]:
    """How often each ordering of the laws by their end-effector error occurs, how often every
    law succeeds, and which law has the smallest error how often."""
    laws = spec.laws
    lines = ["", "## Ordering of the laws", ""]
    if len(laws) == 1:
        return [*lines, "One law only."]
    best = {law: 0 for law in laws}
    rankings: dict[tuple[str, ...], int] = {}
    samples = np.unique(cols["sample"])
    for i in samples:
        m = cols["sample"] == i
        e = {law: float(cols[ERROR][m & (cols["law"] == law)][0]) for law in laws}
        order = tuple(sorted(laws, key=lambda law: e[law] if math.isfinite(e[law]) else math.inf))
        rankings[order] = rankings.get(order, 0) + 1
        best[order[0]] += 1
    lines.append(
        "Ranked by the largest end-effector error after the transient (smallest first), per sample:"
    )
    lines += ["", "| ordering | samples |", "|---|---|"]
    for order, count in sorted(rankings.items(), key=lambda kv: -kv[1]):
        lines.append(f"| {' < '.join(order)} | {count} of {len(samples)} |")
    every = sum(bool(cols["success"][(cols["sample"] == i)].all()) for i in samples)
    return [
        *lines,
        "",
        f"Every law succeeds in {every} of {len(samples)} samples (the paper's claim 1: all "
        "three track the end-effector position to millimetres after the transient). The law "
        "with the smallest error: "
        + ", ".join(f"{law} in {best[law]}" for law in laws)
        + f" of {len(samples)} samples.",
    ]


def _worst_cases_section(spec: SweepSpec, cols: dict[str, np.ndarray]) -> list[str]:
    """The five largest end-effector errors of each law (a failed run first), with the
    sample's parameters."""
    params = spec.parameters
    lines = [
        "",
        "## Worst cases",
        "",
        "The largest end-effector errors after the transient per law (a failed run first), with "
        f"the sample's parameters; `eelume.study.sweep.run_sample(spec, sample, law)` reproduces "
        f"one (the draws are numpy.random.default_rng([{spec.seed}, sample])).",
        "",
        "| law | sample | max abs(x~1) [mm] | "
        + " | ".join(f"`{_label(p.path)}`" for p in params)
        + " |",
        "|---|---|---|" + "---|" * len(params),
    ]
    for law in spec.laws:
        idx = np.flatnonzero(cols["law"] == law)
        err = np.where(np.isfinite(cols[ERROR][idx]), cols[ERROR][idx], np.inf)
        for k in idx[np.argsort(-err, kind="stable")][:5]:
            e = float(cols[ERROR][k])
            lines.append(
                f"| {law} | {int(cols['sample'][k])} | "
                + (_fmt(1e3 * e) if math.isfinite(e) else str(cols["status"][k]))
                + " | "
                + " | ".join(f"{float(cols[p.path][k]):.4g}" for p in params)
                + " |"
            )
    return lines


def _cost_section(spec: SweepSpec, cols: dict[str, np.ndarray]) -> list[str]:
    """The median wall time per run, and what 10^5 samples would take on 100 cores."""
    per_run = float(np.median(cols["wall_time_s"]))
    n_laws = len(spec.laws)
    return [
        "",
        "## Cost",
        "",
        f"Median wall time per run {per_run:.2f} s (one worker process, everything included: "
        f"build or reuse of the compiled code, simulation, metrics, row). At that rate 10^5 "
        f"samples x {n_laws} laws on a 100-core Dask cluster (one single-threaded worker per "
        f"core) take about {1e5 * n_laws * per_run / 100 / 3600:.1f} h.",
    ]


def _failures_section(cols: dict[str, np.ndarray]) -> list[str]:
    """The first 20 runs that did not finish, with their messages."""
    failures = [k for k in range(len(cols["law"])) if cols["status"][k] != "ok"]
    lines = ["", "## Failures", ""]
    if not failures:
        lines.append("None: every run finished.")
    for k in failures[:20]:
        lines.append(
            f"- sample {cols['sample'][k]} {cols['law'][k]} ({cols['status'][k]}): "
            f"{str(cols['error'][k])[:300]}"
        )
    if len(failures) > 20:
        lines.append(f"- ... and {len(failures) - 20} more (column `error` of the table)")
    return lines


def write_maps(spec: SweepSpec, out: str | Path) -> list[Path]:
    """The figures and ``report.md`` of the finished sweep in ``out`` (module doc)."""
    from eelume.study.sweep import read_results

    out = Path(out)
    cols = _columns(read_results(out))
    written = []
    if spec.parameters:
        _success_figure(spec, cols, out / "success.png")
        written.append(out / "success.png")
        _metrics_figure(spec, cols, out / "metrics.png")
        written.append(out / "metrics.png")
        paths = [p.path for p in spec.parameters]
        for i, a in enumerate(paths):
            for b in paths[i + 1 :]:
                target = out / f"map_{_slug(_label(a))}__{_slug(_label(b))}.png"
                _pair_figure(spec, cols, a, b, target)
                written.append(target)
    levels = _theorem3_levels(spec, cols)
    if levels:
        _theorem3_figure(spec, cols, levels, out / "theorem3.png")
        written.append(out / "theorem3.png")
    text = _report(spec, cols, [p.name for p in written])

    def report(tmp: Path) -> None:
        tmp.write_text(text, encoding="utf-8")

    written.append(_write(out / REPORT, report))
    return written
