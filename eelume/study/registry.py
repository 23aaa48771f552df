"""The registry of studies: the :class:`~eelume.study.study.Study` each kind of scenario file
builds (the kinds and how a file names one: :mod:`eelume.study.kinds`).

:func:`load_study` reads a scenario file's ``kind`` and builds its study with the loader
registered for it; :func:`eelume.study.study.run_study` runs it. The ``actuators`` kind is a
study file that labels paper-format scenarios
(:class:`~eelume.study.actuator_report.ActuatorStudy`). A sweep (``kind = "sweep"``) is not a
single study: ``eelume sweep`` runs it (:mod:`eelume.study.sweep`), each sample a paper study,
on the same executor layer (:func:`eelume.study.study.execute`). A new kind is one call of
:func:`register`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from eelume.errors import StudyKindError
from eelume.study.actuator_report import ActuatorStudy
from eelume.study.docking import DockingStudy
from eelume.study.general import StackStudy
from eelume.study.interaction import InteractionStudy
from eelume.study.kinds import KINDS, read_kind
from eelume.study.paper import PaperStudy
from eelume.study.study import Study

__all__ = ["LOADERS", "load_study", "read_kind", "register"]

#: kind -> the loader ``loader(path) -> Study`` of its files
LOADERS: dict[str, Callable[[Path], Study]] = {
    "paper": PaperStudy.load,
    "stack": StackStudy.load,
    "interaction": InteractionStudy.load,
    "docking": DockingStudy.load,
    "actuators": ActuatorStudy.load,
}


def register(name: str, description: str, loader: Callable[[Path], Study]) -> None:
    """Register the study kind ``name``: a file's ``kind = name`` then loads with ``loader``
    (``description``: what the kind is, for the messages)."""
    KINDS[name] = description
    LOADERS[name] = loader


def load_study(path: str | Path, **overrides: Any) -> Study:
    """The :class:`~eelume.study.study.Study` of the scenario file ``path``, by its kind;
    ``overrides``: command-line overrides of the scenario
    (:meth:`~eelume.study.scenario.Scenario.with_overrides`)."""
    path = Path(path)
    kind = read_kind(path)
    loader = LOADERS.get(kind)
    if loader is None:
        raise StudyKindError(
            f"{path}: kind {kind!r} ({KINDS[kind]}) is not a single study: run it with "
            f"`eelume {kind} {path}`"
        )
    study = loader(path)
    return study.with_overrides(**overrides) if overrides else study
