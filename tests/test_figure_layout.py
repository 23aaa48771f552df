"""Figures a reader can read: every figure the studies write is checked, as it is saved, with
matplotlib's renderer extents -- no two tick labels overlap, every legend lies inside the
figure and outside every panel (so it covers no data) -- and the sampled sliding-mode thrusts
are drawn as light bands with a mean line per thruster; task panels have human titles."""

from __future__ import annotations

from itertools import combinations
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.transforms import Bbox

from eelume.study import figures

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

ROOT = Path(__file__).resolve().parents[1]


def _area(a: Bbox, b: Bbox) -> float:
    """Area [px^2] of the intersection of two display boxes (0 if disjoint)."""
    w = min(a.x1, b.x1) - max(a.x0, b.x0)
    h = min(a.y1, b.y1) - max(a.y0, b.y0)
    return max(w, 0.0) * max(h, 0.0)


def layout_problems(fig: Figure, legends: bool = True) -> list[str]:
    """What makes ``fig`` hard to read: overlapping tick labels (of one axis or of different
    panels) and, with ``legends``, a legend outside the figure or overlapping a panel."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    problems = []
    labels = []
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        for which, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            low, high = sorted(axis.get_view_interval())
            for tick in axis.get_major_ticks():  # the drawn ones: inside the view
                if not low <= tick.get_loc() <= high:
                    continue
                for text in (tick.label1, tick.label2):
                    if text.get_visible() and text.get_text().strip():
                        box = text.get_window_extent(renderer)
                        name = f"{ax.get_title() or 'panel'} {which} {text.get_text()!r}"
                        labels.append((name, box))
    for (name_a, a), (name_b, b) in combinations(labels, 2):
        if _area(a, b) > 1.0:
            problems.append(f"tick labels overlap: {name_a} and {name_b}")
    boxes = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    boxes += list(fig.legends)
    figure_box = fig.bbox
    for legend in boxes if legends else []:
        box = legend.get_window_extent(renderer)
        if (
            box.x0 < figure_box.x0 - 1
            or box.y0 < figure_box.y0 - 1
            or box.x1 > figure_box.x1 + 1
            or box.y1 > figure_box.y1 + 1
        ):
            problems.append(f"legend {box} outside the figure {figure_box}")
        for ax in fig.axes:
            if _area(box, ax.get_window_extent(renderer)) > 1.0:
                problems.append(f"legend covers the panel {ax.get_title()!r}")
    return problems


def _check_saved(monkeypatch, legends: bool):
    """Check every figure saved while the test runs; yields the names seen."""
    seen: list[str] = []
    problems: list[str] = []
    real = Figure.savefig

    def savefig(self, fname, *args, **kwargs):
        name = Path(str(fname)).name
        if name.endswith(".png") or kwargs.get("format") == "png":
            seen.append(name)
            problems.extend(f"{name}: {p}" for p in layout_problems(self, legends))
        return real(self, fname, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", savefig)
    yield seen
    assert problems == [], "\n".join(problems)


@pytest.fixture
def checked(monkeypatch):
    """Every figure saved while the test runs is checked first (ticks and legends)."""
    yield from _check_saved(monkeypatch, legends=True)


@pytest.fixture
def ticks_checked(monkeypatch):
    """The tick labels of every figure saved (the sweep report's legends are not this
    layout's)."""
    yield from _check_saved(monkeypatch, legends=False)


def test_the_paper_study_figures_are_readable(checked, tmp_path) -> None:
    """A short paper study writes fig2-4: each passes. The compiled backend, whose sampled
    closed loops of the three laws are those of tests/test_study.py's medium run (the same
    structures: nothing compiled for this test alone), simulates the 0.3 s a tenth as fast as
    the NumPy one, to the same results."""
    from eelume.study.paper import run_paper
    from eelume.study.scenario import load_scenario

    sc = load_scenario().with_overrides(duration=0.3)
    run_paper(sc, tmp_path / "paper", processes=1, continuous_study=False)
    assert sorted(checked) == ["fig2.png", "fig3.png", "fig4.png"]


def test_the_sweep_metrics_figure_ticks_never_run_together(ticks_checked, tmp_path) -> None:
    """The committed robustness sweep's table, whole and as a small sweep of 3 samples."""
    pq = pytest.importorskip("pyarrow.parquet")
    from eelume.study.robustness import _columns, _metrics_figure
    from eelume.study.sweep_spec import load_sweep_spec

    spec = load_sweep_spec(ROOT / "eelume" / "sweeps" / "robustness.toml")
    table = pq.read_table(ROOT / "docs" / "results" / "robustness" / "results.parquet")
    cols = _columns(table)
    _metrics_figure(spec, cols, tmp_path / "metrics.png")
    small = {k: v[np.asarray(cols["sample"]) < 3] for k, v in cols.items()}
    _metrics_figure(spec, small, tmp_path / "small.png")
    seen = ticks_checked
    assert len(seen) == 2 and "metrics" in seen[0] and "small" in seen[1]


def test_the_interaction_figures_are_readable(checked, tmp_path) -> None:
    """The lower-task figure of the interaction and docking studies: human titles, units."""
    from test_result import made_up

    from eelume.study.interaction import lower_task_figure

    results = {}
    for k, variant in enumerate(("impedance", "impedance+feedback", "sliding")):
        r = made_up(n=400, seed=k)
        for i in (2, 3, 4):
            r.diagnostics[f"x_tilde_{i}"] = np.abs(r.diagnostics["x_tilde_1"]) * 10.0**-i
        results[variant] = r
    tasks = ("ee_position", "ee_orientation", "vehicle_attitude", "arm_posture")
    assert lower_task_figure(results, tasks, tmp_path) == ["lower_tasks.png", "lower_tasks.svg"]
    assert checked == ["lower_tasks.png"]


def test_task_titles_are_words_with_units() -> None:
    assert figures.task_title("ee_position") == ("End-effector position", "m")
    assert figures.task_title("ee_orientation", "frame_orientation", "grasping_poing") == (
        "Orientation of frame grasping_poing (ee orientation)",
        "rad",
    )
    assert figures.task_title("vehicle_attitude", "base_orientation") == ("Vehicle attitude", "rad")
    assert figures.task_title("arm_posture", "joints") == ("Joint angles (arm posture)", "rad")
    assert figures.task_title("arm_posture") == ("Arm posture", "rad")
    assert figures.task_title("grasp_point") == ("Grasp point", "m")


def test_fig4_draws_each_thruster_as_a_band_and_its_mean() -> None:
    """A thruster chattering +-40 N every sample around a slow mean: a light band from -40 to
    +40 and, on top, the bin means (the slow signal), one colour per thruster."""
    from test_result import made_up

    from eelume.study.scenario import load_scenario

    n = 12000  # bins of 4 samples: the +-40 alternation averages out in each
    r = made_up(n=n, seed=8)
    t = r.t
    slow = 5.0 * np.sin(t)
    alt = np.where(np.arange(n) % 2 == 0, 40.0, -40.0)
    r.u = np.zeros((n, 15))
    r.u[:, 0] = slow + alt
    r.u[:, 1] = -slow
    fig = figures.draw_fig4({"sliding_mode": r}, load_scenario(), 7)
    ax = fig.axes[0]
    band = ax.collections[0].get_paths()[0].vertices
    assert band[:, 1].max() == pytest.approx((slow + 40).max(), abs=0.1)
    assert band[:, 1].min() == pytest.approx((slow - 40).min(), abs=0.1)
    mean = ax.get_lines()[0]
    k = -(-n // figures.BINS)
    assert np.abs(mean.get_ydata() - 5.0 * np.sin(mean.get_xdata())).max() < 5.0 * k * 1e-3
    assert ax.get_lines()[0].get_color() != ax.get_lines()[1].get_color()
    assert layout_problems(fig) == []


def test_bands_cover_every_sample_and_average_them() -> None:
    rng = np.random.default_rng(9)
    y = rng.normal(size=1001)
    t = np.arange(1001) * 1e-3
    t_b, lo, hi, mean = figures.bands(t, y, bins=100)
    k = 11
    assert len(t_b) == -(-1001 // k)
    for b in range(len(t_b)):
        chunk = y[b * k : (b + 1) * k]
        assert lo[b] == chunk.min() and hi[b] == chunk.max()
        assert mean[b] == pytest.approx(chunk.mean(), rel=1e-12)
    assert np.array_equal(t_b, t[::k])
    same = figures.bands(t[:50], y[:50], bins=100)
    assert np.array_equal(same[1], y[:50]) and np.array_equal(same[3], y[:50])
