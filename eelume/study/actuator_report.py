r"""The actuator study ("Real actuators keep the hierarchy"): runs compared.

The study of the scenario files ``eelume/study/scenarios/paper_actuators*.toml`` (saturation
modes at the paper's limits, thruster lag, sensor noise and delay, the propeller map), each a
paper study with only its actuators or sensing changed. :class:`ActuatorStudy` is a
:class:`~eelume.study.study.Study` (kind ``"actuators"``): its study file
(``eelume/study/studies/actuators.toml``) labels the scenario files, and
:func:`~eelume.study.study.run_study` runs every (label, law) as one variant into one run
directory (``eelume run eelume/study/studies/actuators.toml --out docs/results/actuators``):
``<label>-<law>.npz`` per run (a run that lost its top task keeps its partial result there,
marked ``diverged``), ``metrics.json``, ``report.md`` and the figures.

Runs made before (run directories of ``eelume paper`` or single result files) are compared
with the same metrics, report and figures by::

    python -m eelume.study.actuator_report --run scale=RUNDIR --run clip=DIVERGED.npz ... \
        --out docs/results/actuators

``--run LABEL=PATH``: PATH is a run directory (its result files, ``.npz``, ``.zarr.zip`` or
converted ``.h5``) or one result file (e.g. the ``...-diverged.npz`` that ``eelume paper``
keeps of a law that lost its top task); several PATHs may share a LABEL. The output directory
is written through :class:`~eelume.study.rundir.RunDirectory` (never half-written or mixed
with an older report). The numbers are computed here from the logged time series (the true
state, the controller's diagnostics ``level_scale``, the actuator logs), not copied.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import re
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from eelume.errors import DivergenceError, ParameterError, ScenarioError
from eelume.sim.result import RESULT_SUFFIX, ZARR_SUFFIX, SimulationResult, result_suffix
from eelume.study.figures import LAW_LABELS, envelope, legend_beside, task_title
from eelume.study.kinds import check_kind
from eelume.study.rundir import RunDirectory
from eelume.study.scenario import Scenario, load_scenario
from eelume.study.setup import StudySetup, build_setup
from eelume.study.study import Study, Variant
from eelume.toml_reader import TomlReader

__all__ = [
    "ActuatorStudy",
    "collect",
    "errors_of",
    "figure_jobs",
    "law_metrics",
    "main",
    "metrics",
    "render",
    "write_report",
]

TASKS = ("ee_position", "ee_orientation", "joints")
EARLY = (0.2, 2.0)  # s: the initial transient's window of the comparison (after the first 0.2 s)
#: the result files of a run directory that :func:`collect` reads
READ_SUFFIXES = (RESULT_SUFFIX, ZARR_SUFFIX, ".h5")
AFTER = (10.0, 20.0)  # s: after the transient (motion_start_s), the part every run simulates


def collect(runs: Sequence[tuple[str, Path]]) -> dict[str, dict[str, SimulationResult]]:
    """{label: {law: result}} from ``(label, path)`` pairs (module doc)."""
    out: dict[str, dict[str, SimulationResult]] = {}
    for label, path in runs:
        files = (
            sorted(f for f in path.iterdir() if result_suffix(f) in READ_SUFFIXES)
            if path.is_dir()
            else [path]
        )
        if not files:
            raise ParameterError(
                f"--run {label}={path}: no result files ({', '.join(READ_SUFFIXES)}) there"
            )
        for f in files:
            result = SimulationResult.load(f)
            law = str(result.metadata.get("law", f.stem))
            if law in out.setdefault(label, {}):
                raise ParameterError(f"--run {label}: law {law!r} given twice ({f})")
            out[label][law] = result
    return out


def _window(t: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return (t >= lo - 1e-12) & (t <= hi + 1e-12)


def true_errors(result: SimulationResult, setup: StudySetup, t_max: float = AFTER[1]) -> dict:
    """||x~_i(t)|| of the paper's tasks [m, rad] from the TRUE logged state (not the
    controller's diagnostics, which with sensor noise and delay are what it saw), up to t_max,
    with the study's task stack, references and task errors."""
    n = int(np.searchsorted(result.t, t_max + 1e-9))
    stack, refs, order = setup.stack, setup.references, setup.scenario.tasks.order
    out = np.empty((n, len(order)))
    for k in range(n):
        state = stack.evaluate(result.q[k], result.v[k])
        x_d = [refs[name].evaluate(float(result.t[k])).x for name in order]
        out[k] = [np.linalg.norm(e) for e in stack.errors(state.x, x_d)]
    return {name: out[:, i] for i, name in enumerate(order)}


def law_metrics(result: SimulationResult, err: dict[str, np.ndarray]) -> dict[str, Any]:
    """The comparison numbers of one law's run (SI units: m, rad, N; fractions in [0, 1]),
    with its true task errors ``err`` (:func:`true_errors`, up to 20 s)."""
    n = next(iter(err.values())).size
    t = result.t[:n]
    early, after, first = _window(t, *EARLY), _window(t, *AFTER), _window(t, 0.0, AFTER[1])
    diverged = result.metadata.get("diverged")
    match = re.search(r"at t = ([0-9.]+) s", str(diverged)) if diverged else None
    sat = np.asarray(result.saturated[:n].any(axis=1), dtype=bool)
    dt = float(result.metadata.get("dt", 1e-3))

    def at(x: np.ndarray, when: float) -> float | None:
        k = round(when / dt)
        return float(x[k]) if k < x.size else None

    out: dict[str, Any] = {
        "simulated_s": float(result.t[-1]),
        "diverged": None if not diverged else str(diverged).split(" -- ")[0],
        "diverged_at_s": float(match.group(1)) if match else None,
        "tasks": {},
        "saturated_fraction": float(sat[first].mean()),
        "saturated_fraction_first_2s": float(sat[_window(t, 0.0, 2.0)].mean()),
    }
    for name, e in err.items():
        out["tasks"][name] = {
            "max_0.2_2s": float(e[early].max()) if early.any() else None,
            "at_1s": at(e, 1.0),
            "at_2s": at(e, 2.0),
            "max_after_transient": float(e[after].max()) if after.any() else None,
            "rms_after_transient": float(np.sqrt(np.mean(e[after] ** 2))) if after.any() else None,
        }
    speed = result.diagnostics.get("propeller_speed")
    if speed is not None:  # propeller map: thruster samples whose speed is in the dead-band
        band = result.metadata.get("actuator_dynamics", {}).get("dead_band_rps")
        n0 = np.asarray(band, dtype=float)[: speed.shape[1]] if band else np.zeros(speed.shape[1])
        out["dead_band_fraction"] = float(np.mean(np.abs(speed[:n][first]) < n0))
        out["max_propeller_speed_rps"] = float(np.abs(speed[:n][first]).max())
    cut = result.diagnostics.get("speed_limited")
    if cut is not None:  # joint speed limits: samples in which the torque-speed line cut a motor
        out["speed_limited_fraction"] = float(np.mean(cut[:n][first].any(axis=1)))
    # the study's Eelume is free-floating: v[6:] are its joint rates [rad/s]
    out["max_joint_speed_rad_s"] = float(np.abs(result.v[:n][first][:, 6:]).max())
    scales = result.diagnostics.get("level_scale")
    if scales is not None:  # "priority": how often each level was given up (in part)
        out["level_scaled_fraction"] = [
            float(np.mean(scales[:n][first, i] < 1.0)) for i in range(1, scales.shape[1])
        ]
    return out


Errors = dict[str, dict[str, dict[str, np.ndarray]]]  # label -> law -> task -> ||x~_i(t)||


def metrics(results: dict[str, dict[str, SimulationResult]], errors: Errors) -> dict[str, Any]:
    """The ``metrics.json`` of the comparison: per label and law, :func:`law_metrics`, and
    what each label's runs were (scenario, actuator dynamics, sensing)."""
    out: dict[str, Any] = {"window_s": list(EARLY), "after_s": list(AFTER), "runs": {}}
    for label, laws in results.items():
        meta = next(iter(laws.values())).metadata
        out["runs"][label] = {
            "scenario": meta.get("scenario"),
            "actuator_dynamics": meta.get("actuator_dynamics"),
            "sensing": meta.get("sensing"),
            "laws": {law: law_metrics(r, errors[label][law]) for law, r in laws.items()},
        }
    return out


def _mm(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{1e3 * x:.1f}"


def _row(label: str, law: str, m: dict[str, Any]) -> str:
    t = m["tasks"]
    status = (
        f"**lost at {m['diverged_at_s']:.1f} s**"
        if m["diverged"]
        else f"kept ({m['simulated_s']:.0f} s run)"
    )
    scaled = m.get("level_scaled_fraction")
    levels = " / ".join(f"{100 * x:.1f}" for x in scaled) if scaled else "–"
    return (
        f"| {label} | {LAW_LABELS.get(law, law)} | {_mm(t['ee_position']['max_0.2_2s'])} | "
        f"{_mm(t['ee_position']['at_2s'])} | {_mm(t['ee_orientation']['max_0.2_2s'])} | "
        f"{_mm(t['joints']['max_0.2_2s'])} | {_mm(t['ee_position']['max_after_transient'])} | "
        f"{_mm(t['ee_orientation']['rms_after_transient'])} | "
        f"{_mm(t['joints']['rms_after_transient'])} | "
        f"{100 * m['saturated_fraction_first_2s']:.0f} / {100 * m['saturated_fraction']:.0f} | "
        f"{levels} | {status} |"
    )


HEADER = (
    "| run | law | max x~1, 0.2-2 s [mm] | x~1 at 2 s [mm] | max x~2, 0.2-2 s [mrad] | "
    "max x~3, 0.2-2 s [mrad] | max x~1, 10-20 s [mm] | RMS x~2, 10-20 s [mrad] | "
    "RMS x~3, 10-20 s [mrad] | saturated, 0-2 s / 0-20 s [%] | levels 1/2/3 scaled, 0-20 s [%] | "
    "top task |\n" + "|---" * 12 + "|"
)


def render(m: dict[str, Any], notes: str = "") -> str:
    """``report.md``: the table of every run and law, then ``notes`` (the discussion)."""
    rows = [
        _row(label, law, lm) for label, run in m["runs"].items() for law, lm in run["laws"].items()
    ]
    return (
        "# Real actuators keep the hierarchy: saturation, thruster lag, sensing\n\n"
        "Generated by `python -m eelume.study.actuator_report` from the runs listed in "
        "`metrics.json`; errors are the norms ||x~_i|| of the paper's three tasks (1: "
        'end-effector position, 2: orientation, 3: joint angles). "10-20 s": the first 10 s of '
        "the motion, which every run simulates (unless it lost the top task before); "
        '"levels scaled": share of samples in which priority saturation gave up part of a '
        'level; "top task": lost when ||x~1|| exceeded the scenarios\' divergence_error_m '
        "(0.75 m), the run then stops with a DivergenceError.\n\n"
        + HEADER
        + "\n"
        + "\n".join(rows)
        + "\n\n"
        + notes
    )


FIGURES = (
    # (file stem, the runs overlaid, task (1-based), drawn up to t [s])
    ("saturation_task1", ("clip", "scale", "priority"), 1, 3.0),
    ("saturation_task3", ("clip", "scale", "priority"), 3, 3.0),
    ("lag_task1", ("priority", "lag 0.1 s", "lag 0.3 s"), 1, 6.0),
    ("sensing_task1", ("priority", "noise + delay 1", "noise + delay 2"), 1, 6.0),
    ("propeller_task1", ("priority", "lag 0.1 s", "propeller"), 1, 6.0),
    ("propeller_task3", ("priority", "lag 0.1 s", "propeller"), 3, 6.0),
)


def errors_of(
    results: dict[str, dict[str, SimulationResult]], setup: StudySetup | None = None
) -> Errors:
    """The true task errors (:func:`true_errors`) of every run, with the tasks and references
    of ``setup`` (default: the paper's study, whose tasks and references every actuator
    scenario keeps; tested)."""
    setup = setup if setup is not None else build_setup(load_scenario())
    return {
        label: {law: true_errors(r, setup) for law, r in laws.items()}
        for label, laws in results.items()
    }


def figure_jobs(
    results: dict[str, dict[str, SimulationResult]], errors: Errors, out: Path
) -> list[Callable[[], None]]:
    """The figure jobs of :data:`FIGURES` whose runs are present (at least two of them),
    each drawing ``<stem>.png`` and ``<stem>.svg`` into ``out``."""
    jobs: list[Callable[[], None]] = []
    for stem, labels, task, t_max in FIGURES:
        present = [x for x in labels if x in results]
        if len(present) >= 2:
            jobs.append(
                functools.partial(_figure, results, errors, out, stem, present, task, t_max)
            )
    return jobs


def _figure(
    results: dict[str, dict[str, SimulationResult]],
    errors: Errors,
    out: Path,
    stem: str,
    present: list[str],
    task: int,
    t_max: float,
) -> None:
    """One figure of :data:`FIGURES`: ||x~_task|| of the runs ``present``, one panel per law,
    min/max envelopes (:func:`~eelume.study.figures.envelope`) up to ``t_max`` [s]."""
    import matplotlib.pyplot as plt

    laws = [
        law
        for law in ("impedance", "sliding", "sliding_mode")
        if any(law in results[x] for x in present)
    ]
    size = (4.2 * len(laws) + 1.5, 3.4)
    fig, axes = plt.subplots(1, len(laws), figsize=size, sharey=True, layout="constrained")
    axes = np.atleast_1d(axes)
    for ax, law in zip(axes, laws, strict=True):
        for label in present:
            r = results[label].get(law)
            if r is None:
                continue
            e = errors[label][law][TASKS[task - 1]]
            keep = r.t[: e.size] <= t_max + 1e-12
            t, y = envelope(r.t[: e.size][keep], e[keep])
            ax.plot(t, y, lw=1.0, label=label)
        ax.set_title(LAW_LABELS.get(law, law))
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    title, unit = task_title(TASKS[task - 1])
    axes[0].set_ylabel(f"$\\|\\tilde x_{task}\\|$ [{unit}]")
    fig.suptitle(f"Task {task}: {title} error", fontsize=10)
    legend_beside(axes[-1], fontsize=8)
    for ext in ("png", "svg"):
        fig.savefig(out / f"{stem}.{ext}", dpi=110)
    plt.close(fig)


def write_report(
    results: dict[str, dict[str, SimulationResult]], out: Path, notes: str = ""
) -> dict[str, Any]:
    """Write metrics.json, report.md and the figures of runs made before into ``out``
    (atomically; the same metrics, figures and report as :class:`ActuatorStudy`)."""
    errors = errors_of(results)
    m = metrics(results, errors)
    with RunDirectory(out, inputs={"runs": sorted(results)}) as run:
        for job in figure_jobs(results, errors, run.staging):
            job()
        run.path("metrics.json").write_text(json.dumps(m, indent=1) + "\n")
        run.path("report.md").write_text(render(m, notes))
        run.commit()
    return m


def _slug(label: str) -> str:
    """A label as part of a file name ("lag 0.1 s" -> "lag_0.1_s")."""
    return re.sub(r"[^A-Za-z0-9.+]+", "_", label).strip("_")


class ActuatorStudy(Study):
    """The actuator study (module doc): ``scenarios`` {label: scenario} (each a paper-format
    scenario, its laws as written); ``base``: the scenario whose tasks and references the
    true errors use (the paper's); ``notes``: markdown appended to ``report.md``. Every run
    is one :class:`~eelume.study.study.Variant` of group ``label``; one that loses its top task
    (a DivergenceError) is a result too, its partial log marked ``diverged``."""

    kind = "actuators"
    default_executor: ClassVar[str] = "processes"
    #: the reduction reads the saved files (their stored precision), whatever the executor
    reduce_saved: ClassVar[bool] = True

    def __init__(
        self, scenarios: dict[str, Scenario], base: Scenario | None = None, notes: str = ""
    ) -> None:
        super().__init__(base if base is not None else load_scenario())
        if not scenarios:
            raise ScenarioError("the actuator study needs at least one labelled scenario")
        self.scenarios = dict(scenarios)
        self.notes = notes
        self.source = ""
        self._errors: Errors | None = None

    @classmethod
    def load(cls, path: str | Path) -> ActuatorStudy:
        """The study of an ``actuators`` study file: ``[runs]`` label = scenario file (relative
        to the study file), optional ``notes`` (a markdown file appended to the report)."""
        r = TomlReader(Path(path), ScenarioError, "study file")
        check_kind(r, ("actuators",), required=True)
        r.no_unknown(r.doc, {"format", "kind", "name", "description", "runs", "notes"}, "top level")
        if r.doc.get("format") != "eelume-study/1":
            raise r.fail(f"key 'format' must be 'eelume-study/1', got {r.doc.get('format')!r}")
        runs = r.table(r.doc, "runs")
        if not runs:
            raise r.fail("table [runs] is empty: name at least one label = scenario file")
        scenarios = {
            label: load_scenario(r.file_path(runs, label, f"runs.{label}")) for label in runs
        }
        notes = r.file_path(r.doc, "notes", "notes").read_text() if "notes" in r.doc else ""
        study = cls(scenarios, notes=notes)
        study.source = str(path)
        return study

    def with_scenario(self, sc: Scenario) -> ActuatorStudy:
        """The same study with base scenario ``sc`` (the labelled scenarios unchanged)."""
        out = ActuatorStudy(self.scenarios, sc, self.notes)
        out.source = self.source
        return out

    def with_overrides(self, **overrides: Any) -> ActuatorStudy:
        """Command-line overrides (duration, dt, laws, ...) applied to every scenario."""
        out = ActuatorStudy(
            {k: sc.with_overrides(**overrides) for k, sc in self.scenarios.items()},
            self.scenario.with_overrides(**overrides),
            self.notes,
        )
        out.source = self.source
        return out

    def build_setup(self) -> StudySetup:
        """The base scenario's setup (the tasks and references of the true errors)."""
        return build_setup(self.scenario)

    def variants(self) -> list[Variant]:
        """Every law of every labelled scenario, ``<label>-<law>.npz``."""
        return [
            Variant(law, sc, f"{_slug(label)}-{law}{RESULT_SUFFIX}", label)
            for label, sc in self.scenarios.items()
            for law in sc.controller.laws
        ]

    def inputs(self, backend: str) -> dict[str, Any]:
        """The manifest's inputs: the study file, each label's scenario file, the backend."""
        return {
            "study": self.source,
            "kind": self.kind,
            "runs": {label: str(sc.source) for label, sc in self.scenarios.items()},
            "variants": [v.file.removesuffix(RESULT_SUFFIX) for v in self.variants()],
            "backend": backend,
        }

    def simulate(
        self, variant: Variant, backend: str, final_out: Path, **options: Any
    ) -> tuple[SimulationResult, float]:
        """One run; a run that lost its top task returns its partial result, its metadata's
        ``diverged`` the error (as ``eelume paper`` keeps it beside its run directory)."""
        from eelume.study.runner import run_law

        start = time.perf_counter()
        try:
            return run_law(build_setup(variant.sc), variant.name, backend=backend, **options)
        except DivergenceError as exc:
            partial = exc.result
            if not isinstance(partial, SimulationResult) or not len(partial):
                raise
            partial.metadata.update({"law": variant.name, "diverged": str(exc)})
            return partial, time.perf_counter() - start

    def _grouped(
        self, results: dict[str, SimulationResult]
    ) -> dict[str, dict[str, SimulationResult]]:
        out: dict[str, dict[str, SimulationResult]] = {}
        for v in self.variants():
            out.setdefault(v.group, {})[v.name] = results[v.file]
        return out

    def metrics(
        self, results: dict[str, SimulationResult], walls: dict[str, float], backend: str
    ) -> dict[str, Any]:
        """``metrics.json``: :func:`metrics` of the runs by label and law."""
        grouped = self._grouped(results)
        self._errors = errors_of(grouped, self.setup)
        return metrics(grouped, self._errors)

    def figures(
        self, results: dict[str, SimulationResult], metrics: dict[str, Any], out: Path
    ) -> list[Callable[[], Any]]:
        """:data:`FIGURES` (:func:`figure_jobs`) of the runs present."""
        grouped = self._grouped(results)
        errors = self._errors if self._errors is not None else errors_of(grouped, self.setup)
        return list(figure_jobs(grouped, errors, out))

    def report(self, metrics: dict[str, Any]) -> str:
        """``report.md``: :func:`render` with the study's notes."""
        return render(metrics, self.notes)

    def replays(self) -> list[str]:
        """Every run's result file."""
        return [v.file for v in self.variants()]


def main(argv: list[str] | None = None) -> int:
    """The command line of the module docstring; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", action="append", required=True, help="LABEL=PATH (repeatable)")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--notes", type=Path, help="markdown appended to report.md")
    args = parser.parse_args(argv)
    runs = []
    for item in args.run:
        label, sep, path = item.partition("=")
        if not sep or not label or not path:
            raise ParameterError(f"--run must be LABEL=PATH, got {item!r}")
        runs.append((label, Path(path)))
    notes = args.notes.read_text() if args.notes else ""
    m = write_report(collect(runs), args.out, notes)
    print(f"wrote {args.out}/metrics.json, report.md, figures ({len(m['runs'])} runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
