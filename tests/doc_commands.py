"""Every command the documentation shows, and how tests/test_docs.py checks it.

Three kinds of entry:

* :class:`Run`: the command itself or a short variant of it (a shorter duration, one law, a
  temporary output directory ``TMP``) is run and must exit as stated;
* :class:`Help`: a synopsis (placeholders in capitals, options in brackets) or a bare command
  name in prose: its ``--help`` must run and list every option the synopsis shows;
* :class:`Long`: too long for the test suite, with the reason and what covers it instead.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Run:
    """Run these command lines in order (``TMP``: the test's temporary directory)."""

    steps: tuple[str, ...]
    returncode: int = 0


@dataclass(frozen=True)
class Help:
    """Run this ``--help`` and find the synopsis's options in it."""

    help: str


@dataclass(frozen=True)
class Long:
    """Not run by the tests, for this reason."""

    reason: str


PAPER_SHORT = "eelume paper --duration 0.2 --out TMP/paper"
CI = "what CI runs on a fresh clone (.ci/run): a virtual environment, the install, the suite"

COMMANDS: dict[str, Run | Help | Long] = {
    # README's two set-up commands and the test and docs commands
    "python3 -m venv .venv && . .venv/bin/activate && pip install . && eelume paper": Long(
        "a fresh environment and the 60 s study; its parts run below (eelume paper, short) and "
        "in CI (the install)"
    ),
    "python3 -m venv .venv && . .venv/bin/activate && pip install '.[test]' && pytest -q": Long(CI),
    "bash .ci/run": Long(CI),
    "pytest -q": Long(CI),
    'pytest -m "not slow"': Long("the quick tier of this suite: a part of what CI runs"),
    'pytest -q -m "not slow"': Long("the quick tier of this suite: a part of what CI runs"),
    "pip install .": Long("an install; CI installs the project into a fresh environment"),
    "pip install '.[sweep]'": Long("an install; the test extra that CI installs contains it"),
    "pip install '.[zarr]'": Long("an install; the test extra that CI installs contains it"),
    "pip install -e '.[dev]'": Long("an editable install with JupyterLab, for development"),
    "pip install '.[docs]' && sphinx-build -W -b html -c docs . build/docs": Long(
        "the documentation build, its own step of .ci/run with warnings as errors"
    ),
    "sphinx-build -W -b html -c docs . build/docs": Long(
        "the documentation build, its own step of .ci/run with warnings as errors"
    ),
    # the eelume command
    "eelume": Help("eelume --help"),
    "eelume --version": Run(("eelume --version",)),
    "eelume info": Run(("eelume info",)),
    "eelume paper": Run((PAPER_SHORT,)),
    "eelume paper --sampled-only": Run(
        ("eelume paper --sampled-only --duration 0.1 --laws impedance --out TMP/paper",)
    ),
    "eelume paper --backend numpy": Run(
        (
            "eelume paper --backend numpy --sampled-only --duration 0.02 --laws sliding "
            "--out TMP/ref",
        )
    ),
    "eelume paper --meshcat": Run(
        ("eelume paper --meshcat --sampled-only --duration 0.2 --laws sliding --out TMP/mc",)
    ),
    "eelume paper --scenario FILE": Help("eelume paper --help"),
    "eelume run eelume/study/scenarios/wall_contact.toml --out docs/results/interaction/wall": Long(
        "four variants over the scenario's contact phases (15 s and more, checked by the "
        "scenario); tests/test_interaction_study.py runs the study through the same code"
    ),
    "eelume run eelume/study/scenarios/wall_contact_bias.toml --out "
    "docs/results/interaction/bias": Long(
        "four variants over the scenario's contact phases (15 s and more, checked by the "
        "scenario); tests/test_interaction_study.py runs the study through the same code"
    ),
    "eelume run eelume/study/scenarios/docking.toml --out docs/results/interaction/docking": Long(
        "four variants of 20 s whose phases (preload, move, push from 12 s) the scenario "
        "checks; tests/test_docking_study.py runs the study through the same code"
    ),
    "eelume run": Help("eelume run --help"),
    "eelume run SCENARIO": Help("eelume run --help"),
    "eelume run FILE": Help("eelume run --help"),
    "eelume run --processes N": Help("eelume run --help"),
    "eelume run SCENARIO [--out DIR] [--laws ...] [--duration S]": Help("eelume run --help"),
    "eelume run eelume/study/scenarios/bluevolta_intervention.toml --out results/bluevolta "
    "--duration 5": Run(
        (
            "eelume run eelume/study/scenarios/bluevolta_intervention.toml --out TMP/bluevolta "
            "--duration 0.2",
        )
    ),
    "eelume run eelume/study/scenarios/bluevolta_wall.toml --out "
    "docs/results/interaction/bluevolta": Long(
        "the contact phases of the scenario (10 s and more, checked by the scenario); "
        "tests/test_docking_study.py checks the BlueVolta wall scenario and its study code"
    ),
    "eelume sweep": Help("eelume sweep --help"),
    "eelume sweep SPEC": Help("eelume sweep --help"),
    "eelume sweep eelume/sweeps/robustness.toml": Long(
        "60 closed loops of 20 s on a Dask cluster; tests/test_sweep.py runs small sweeps "
        "through the same command"
    ),
    "eelume sweep eelume/sweeps/atlas.toml": Long(
        "3,000 closed loops of 60 s (about 1.5 h on two cores); tests/test_robustness.py checks "
        "the committed results belong to the spec, tests/test_sweep.py runs small sweeps"
    ),
    "eelume export": Help("eelume export --help"),
    "eelume export --verify": Help("eelume export --help"),
    "eelume export ... --verify": Long(
        "an export, its C build and its test program (minutes of compiling); tests/test_export.py "
        "exports, builds and runs it for the paper study's three laws and the BlueVolta"
    ),
    "eelume convert RESULT [OUT]": Help("eelume convert --help"),
    "eelume export SCENARIO --law LAW --out DIR": Help("eelume export --help"),
    "eelume -v": Help("eelume --help"),
    "eelume replay": Help("eelume replay --help"),
    "eelume replay RESULT": Help("eelume replay --help"),
    "eelume check": Help("eelume check --help"),
    "eelume check ROBOT": Help("eelume check --help"),
    "eelume check URDF_OR_NAME [SIDECAR] [--pose DEG,...]": Help("eelume check --help"),
    "eelume check bluevolta_bravo7_gripper": Run(("eelume check bluevolta_bravo7_gripper",)),
    "eelume import-uuv": Help("eelume import-uuv --help"),
    "eelume import-uuv FILE -o SIDECAR": Help("eelume import-uuv --help"),
    "eelume import-uuv FILE -o SIDECAR [--package-path DIR]": Help("eelume import-uuv --help"),
    "eelume bench": Long(
        "minutes of timing; tests/test_bench.py runs the harness's parts on small inputs"
    ),
    "eelume bench [--quick] --json benchmarks/runs/NAME.json": Help("eelume bench --help"),
    # generators of committed files: regenerated into TMP (tests/test_generators.py compares
    # the bytes with the committed files)
    "python -m eelume.model.snake": Run(("python -m eelume.model.snake TMP",)),
    "python -m eelume.model.bluevolta": Run(("python -m eelume.model.bluevolta TMP/bv.toml",)),
    # benchmarks
    "python benchmarks/performance_page.py": Run(
        ("python benchmarks/performance_page.py --check",)
    ),
    "python benchmarks/result_sizes.py --formats-of RUN": Help(
        "python benchmarks/result_sizes.py --help"
    ),
    "python benchmarks/result_sizes.py --run-dir results/paper": Run(
        (
            # any complete run directory: a short one of one law
            "eelume paper --backend numpy --sampled-only --duration 0.05 --laws impedance "
            "--out TMP/paper",
            "python benchmarks/result_sizes.py --run-dir TMP/paper",
        )
    ),
    "python benchmarks/long_snakes.py --json benchmarks/runs/NAME.json": Help(
        "python benchmarks/long_snakes.py --help"
    ),
    "python benchmarks/study_speed.py --json benchmarks/runs/NAME.json": Help(
        "python benchmarks/study_speed.py --help"
    ),
    "python benchmarks/study_speed.py --dt 1e-4 --json benchmarks/runs/NAME.json": Help(
        "python benchmarks/study_speed.py --help"
    ),
    "python benchmarks/priority_saturation.py --base BASE --json benchmarks/runs/NAME.json": Help(
        "python benchmarks/priority_saturation.py --help"
    ),
    "python benchmarks/cold_start.py": Help("python benchmarks/cold_start.py --help"),
    "python benchmarks/cold_start.py --base BASE --json benchmarks/runs/NAME.json": Help(
        "python benchmarks/cold_start.py --help"
    ),
    "python benchmarks/sweep_rate.py --json benchmarks/runs/NAME.json": Help(
        "python benchmarks/sweep_rate.py --help"
    ),
    "bash benchmarks/peers/setup_venvs.sh && python benchmarks/peers/coordinator.py --json "
    "benchmarks/runs/NAME.json": Long(
        "makes PlaCo's own virtual environment from the package index, then a timing run; "
        "tests/test_peers.py runs the coordinator's protocol on this project's worker"
    ),
}
