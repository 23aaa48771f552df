"""``eelume paper``: the paper's study (Section VI) as a :class:`~eelume.study.study.Study`.

Every law of the scenario as written ("sampled", files ``LAW.npz``) and, if the scenario has a
``[continuous_study]`` (and is not itself continuous), every law in continuous time
(:mod:`eelume.study.continuous`, ``LAW-continuous.npz``); then ``metrics.json``, the figures
(fig2-fig4, :mod:`eelume.study.figures`) and ``report.md`` (:mod:`eelume.study.report`).
:func:`~eelume.study.study.run_study` runs it, by default in parallel processes; the run
directory is written as a whole (:class:`eelume.study.rundir.RunDirectory`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from eelume.errors import ScenarioError
from eelume.sim.result import RESULT_SUFFIX, SimulationResult
from eelume.study.continuous import continuous_scenario, law_rates, start_inertias
from eelume.study.metrics import law_metrics, sliding_mode_stiffness
from eelume.study.runner import run_law
from eelume.study.scenario import Scenario, load_scenario
from eelume.study.setup import StudySetup, build_setup
from eelume.study.study import Study, Variant, diverged_path, run_study, worker_count

__all__ = [
    "PaperStudy",
    "compute_metrics",
    "continuous_metrics",
    "diverged_path",
    "run_paper",
    "study_jobs",
    "worker_count",
]


def study_jobs(sc: Scenario, *, continuous_study: bool = True) -> list[Variant]:
    """The simulations of ``eelume paper`` for ``sc``: every law as written (group
    ``"sampled"``, files ``LAW.npz``, :data:`~eelume.sim.result.RESULT_SUFFIX`) and, if ``sc``
    has a ``[continuous_study]`` (and is not itself continuous), every law in continuous time
    (group ``"continuous"``, :mod:`eelume.study.continuous`, ``LAW-continuous.npz``)."""
    jobs = [Variant(law, sc, f"{law}{RESULT_SUFFIX}", "sampled") for law in sc.controller.laws]
    if continuous_study and sc.continuous_study is not None and not sc.simulation.continuous:
        setup = build_setup(sc)
        inertias = start_inertias(setup)
        for law in sc.controller.laws:
            rate = max(law_rates(setup, law, inertias))
            jobs.append(
                Variant(
                    law,
                    continuous_scenario(sc, rate),
                    f"{law}-continuous{RESULT_SUFFIX}",
                    "continuous",
                )
            )
    return jobs


class PaperStudy(Study):
    """The paper's study on a paper-format scenario (module doc); ``continuous_study``: also
    the scenario's ``[continuous_study]`` (results ``LAW-continuous.npz``, figures
    ``fig3-continuous`` and ``fig4-continuous``, ``metrics["continuous"]`` and its column in
    the report)."""

    kind = "paper"
    default_executor: ClassVar[str] = "processes"
    reduce_saved: ClassVar[bool] = True

    def __init__(self, scenario: Scenario, *, continuous_study: bool = True) -> None:
        super().__init__(scenario)
        self.continuous_study = continuous_study
        self._variants: list[Variant] | None = None

    @classmethod
    def load(cls, path: str | Path | None = None) -> PaperStudy:
        """The study of a paper-format scenario file (default: the paper's)."""
        return cls(load_scenario(path))

    def with_scenario(self, sc: Scenario) -> PaperStudy:
        """The same study on scenario ``sc``."""
        return PaperStudy(sc, continuous_study=self.continuous_study)

    def build_setup(self) -> StudySetup:
        """The scenario's :class:`~eelume.study.setup.StudySetup`."""
        return build_setup(self.scenario)

    def variants(self) -> list[Variant]:
        """One variant per entry of the study's list, saved as ``<variant>.npz``."""
        if self._variants is None:
            self._variants = study_jobs(self.scenario, continuous_study=self.continuous_study)
        return self._variants

    def inputs(self, backend: str) -> dict[str, Any]:
        """The manifest's inputs: the scenario, the laws, the time stepping, the backend."""
        return {
            **self.manifest_inputs(backend, laws=list(self.scenario.controller.laws)),
            "continuous_study": any(v.group == "continuous" for v in self.variants()),
        }

    def simulate(
        self, variant: Variant, backend: str, final_out: Path, **options: Any
    ) -> tuple[SimulationResult, float]:
        """Simulate one variant on ``backend`` (module doc)."""
        from eelume import progress as display

        with display.phase(f"{variant.file}: setting up {variant.name} ({variant.group})"):
            setup = self.setup if variant.sc is self.scenario else build_setup(variant.sc)
        return run_law(setup, variant.name, backend=backend, **options)

    def metrics(
        self, results: dict[str, SimulationResult], walls: dict[str, float], backend: str
    ) -> dict[str, Any]:
        """``metrics.json`` (module doc)."""
        sc, jobs = self.scenario, self.variants()
        sampled = [j for j in jobs if j.group == "sampled"]
        metrics = compute_metrics(
            sc,
            {j.name: results[j.file] for j in sampled},
            {j.name: walls[j.file] for j in sampled},
        )
        if any(j.group == "continuous" for j in jobs):
            metrics["continuous"] = continuous_metrics(sc, jobs, results, walls)
        return metrics

    def figures(
        self, results: dict[str, SimulationResult], metrics: dict[str, Any], out: Path
    ) -> list[Callable[[], Any]]:
        """The figure jobs (module doc)."""
        from eelume.study.figures import figure_jobs

        setup = self.setup
        n_thrusters = len(setup.plant.thruster_names)
        figures: list[Callable[[], Any]] = []
        for group, suffix in (("sampled", ""), ("continuous", "-continuous")):
            runs = {j.name: results[j.file] for j in self.variants() if j.group == group}
            if runs:
                figures += figure_jobs(
                    runs, self.scenario, setup.ee_position_ref, n_thrusters, out, suffix=suffix
                )
        return figures

    def report(self, metrics: dict[str, Any]) -> str:
        """``report.md`` from the metrics."""
        from eelume.study.report import render_report

        return render_report(metrics)


def compute_metrics(
    sc: Scenario, results: dict[str, SimulationResult], walls: dict[str, float]
) -> dict[str, Any]:
    """``metrics.json``: the issue's schema plus the transient, limits and numerics."""
    setup = build_setup(sc)
    n_t = len(setup.plant.thruster_names)
    # one evaluation: the NumPy model (building the compiled one would take seconds)
    B0 = setup.plant.replace(backend="numpy").actuator_matrix(setup.q0)
    return {
        "scenario": sc.name,
        "duration_s": sc.simulation.duration,
        "dt_s": sc.simulation.dt,
        "control": "evaluated at every RK4 stage (continuous)"
        if sc.simulation.continuous
        else f"sampled every {1e3 * sc.simulation.control_period:g} ms, zero-order hold",
        "motion_start_s": sc.simulation.motion_start,
        "implementation": _implementation(results),
        "saturation": sc.actuators.saturation,
        # the plant's actuator dynamics (None: ideal actuators, as in the paper; else
        # the values replacing the sidecar's), what the controller sees, the divergence bound
        "actuator_dynamics": sc.actuator_dynamics,
        "sensing": dataclasses.asdict(sc.sensing),
        "divergence_error_m": sc.simulation.divergence_error,
        "limits": {
            "thrust_N": sc.actuators.thrust_limit,
            "joint_torque_Nm": sc.actuators.joint_torque_limit,
        },
        "laws": {law: law_metrics(results[law], sc, n_t, walls[law]) for law in results},
        "numerics": {
            "sigma_min_B_base": float(np.linalg.svd(B0[:6, :n_t], compute_uv=False).min()),
            "sliding_mode_rate_per_s": sliding_mode_stiffness(setup),
        },
    }


def _implementation(results: dict[str, SimulationResult]) -> str:
    """The backends that produced ``results`` (controller, plant), e.g. "compiled"."""
    used = {
        (str(b.get("controller")), str(b.get("plant")))
        for b in (r.metadata.get("backend", {}) for r in results.values())
    }
    if len(used) == 1:
        controller, plant = used.pop()
        return controller if controller == plant else f"controller {controller}, plant {plant}"
    return "mixed: " + ", ".join(sorted(f"{c}/{p}" for c, p in used))


def continuous_metrics(
    sc: Scenario,
    jobs: list[Variant],
    results: dict[str, SimulationResult],
    walls: dict[str, float],
) -> dict[str, Any]:
    """``metrics.json``'s ``"continuous"`` block: the continuous-time study's per-law metrics
    (as the sampled study's ``"laws"``), each law's step, and the rates that chose it."""
    study = sc.continuous_study
    if study is None:
        raise ScenarioError(f"{sc.source}: the scenario has no [continuous_study] table")
    setup = build_setup(sc)
    inertias = start_inertias(setup)
    n_t = len(setup.plant.thruster_names)
    cont = {job.name: job for job in jobs if job.group == "continuous"}
    return {
        "control": "evaluated at every RK4 stage (continuous)",
        "implementation": _implementation({law: results[j.file] for law, j in cont.items()}),
        "dt_s": {law: j.sc.simulation.dt for law, j in cont.items()},
        "max_rate_dt": study.max_rate_dt,
        "log_period_s": study.log_period,
        "rates_per_s": {law: law_rates(setup, law, inertias) for law in cont},
        "laws": {
            law: law_metrics(results[j.file], j.sc, n_t, walls[j.file]) for law, j in cont.items()
        },
    }


def run_paper(
    sc: Scenario,
    out: Path,
    *,
    processes: int | None = None,
    progress: bool | None = None,
    backend: str = "compiled",
    meshcat: bool = False,
    continuous_study: bool = True,
) -> dict[str, Any]:
    """Run the paper study of ``sc`` (:class:`PaperStudy`) into ``out`` with
    :func:`~eelume.study.study.run_study` on worker processes; returns the metrics."""
    return run_study(
        PaperStudy(sc, continuous_study=continuous_study),
        out,
        processes=processes,
        progress=progress,
        backend=backend,
        meshcat=meshcat,
    )
