"""The scene of the interaction benchmarks (interaction_backends.py, sensor_cost.py): an
interaction scenario (default eelume/study/scenarios/wall_contact.toml), its ``[interaction]``
table and its study setup, and the command-line options that choose them."""

from __future__ import annotations

import argparse

from eelume.study.interaction import InteractionSpec, load_interaction
from eelume.study.scenario import DEFAULT_SCENARIO, Scenario, load_scenario
from eelume.study.setup import StudySetup, build_setup

WALL_CONTACT = DEFAULT_SCENARIO.parent / "wall_contact.toml"


def scene_options(doc: str, *, duration: float, repeats: int) -> argparse.ArgumentParser:
    """A parser described by the first line of ``doc`` with ``--scenario`` (default
    :data:`WALL_CONTACT`), ``--duration`` [s] and ``--repeats``, of the given defaults."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--scenario", default=str(WALL_CONTACT))
    parser.add_argument("--duration", type=float, default=duration)
    parser.add_argument("--repeats", type=int, default=repeats)
    return parser


def interaction_scene(path: str) -> tuple[Scenario, InteractionSpec, StudySetup]:
    """The scenario at ``path``, its ``[interaction]`` table and its setup; SystemExit if it
    has no ``[interaction]`` table."""
    sc = load_scenario(path)
    spec = load_interaction(path)
    if spec is None:
        raise SystemExit(f"{path} has no [interaction] table")
    return sc, spec, build_setup(sc)
