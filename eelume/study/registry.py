"""The registry of study kinds: a study file names its ``kind``, and the kind names the study.

Every scenario and sweep file starts with::

    format = "eelume-scenario/1"    # or "eelume-sweep/1"
    kind = "paper"                  # one of KINDS

:func:`read_kind` reads the key (a :class:`~eelume.errors.StudyKindError` naming the file and
the known kinds when it is missing or unknown); :func:`load_study` builds the
:class:`~eelume.study.study.Study` of a scenario file from the loader registered for its kind;
:func:`eelume.study.study.run_study` runs it. Nothing is inferred from which tables a file holds.
A sweep (``kind = "sweep"``) is not a single study: ``eelume sweep`` runs it
(:mod:`eelume.study.sweep`), each sample a paper study.

A new kind is one call of :func:`register` (its description, the scenario formats it reads and
the loader that turns a file into a Study).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from eelume.errors import StudyKindError
from eelume.toml_reader import TomlReader

if TYPE_CHECKING:
    from eelume.study.study import Study

__all__ = ["KINDS", "StudyKind", "check_kind", "load_study", "read_kind", "register"]


@dataclass(frozen=True)
class StudyKind:
    """A registered kind: what it is, and the loader ``loader(path) -> Study`` (None: the kind
    is not a single study, e.g. a sweep)."""

    name: str
    description: str
    loader: Callable[[Path], Study] | None


KINDS: dict[str, StudyKind] = {}


def register(name: str, description: str, loader: Callable[[Path], Study] | None) -> None:
    """Register the study kind ``name`` (a file's ``kind = name`` then loads with ``loader``)."""
    KINDS[name] = StudyKind(name, description, loader)


def _known() -> str:
    return ", ".join(f"{k!r} ({v.description})" for k, v in KINDS.items())


def check_kind(r: TomlReader, accepted: Iterable[str], *, required: bool = False) -> str | None:
    """The ``kind`` of the document of ``r`` if it is one of ``accepted`` (the kinds a format
    reader serves); None if absent and not ``required``. StudyKindError naming the file and
    the known kinds otherwise."""
    accepted = tuple(accepted)
    where = r.label or str(r.path)
    if "kind" not in r.doc:
        if not required:
            return None
        raise StudyKindError(
            f"{where}: no key 'kind': a study file names its kind (first lines: format = ..., "
            f'kind = "paper"); the known kinds: {_known()}'
        )
    kind = r.doc["kind"]
    if not isinstance(kind, str) or kind not in KINDS:
        raise StudyKindError(f"{where}: key 'kind' = {kind!r} is no known kind; known: {_known()}")
    if kind not in accepted:
        raise StudyKindError(
            f"{where}: key 'kind' = {kind!r} is not read here (this reader takes "
            f"{', '.join(repr(k) for k in accepted)}); known kinds: {_known()}"
        )
    return kind


def read_kind(path: str | Path) -> str:
    """The ``kind`` of the study file ``path`` (StudyKindError if missing or unknown)."""
    r = TomlReader(Path(path), StudyKindError, "study file")
    kind = check_kind(r, KINDS, required=True)
    assert kind is not None
    return kind


def load_study(path: str | Path, **overrides: Any) -> Study:
    """The :class:`~eelume.study.study.Study` of the scenario file ``path``, by its kind;
    ``overrides``: command-line overrides of the scenario
    (:meth:`~eelume.study.scenario.Scenario.with_overrides`)."""
    path = Path(path)
    kind = KINDS[read_kind(path)]
    if kind.loader is None:
        raise StudyKindError(
            f"{path}: kind {kind.name!r} ({kind.description}) is not a single study: run it "
            f"with `eelume {kind.name} {path}`"
        )
    study = kind.loader(path)
    return study.with_overrides(**overrides) if overrides else study


def _paper(path: Path) -> Study:
    from eelume.study.paper import PaperStudy

    return PaperStudy.load(path)


def _stack(path: Path) -> Study:
    from eelume.study.general import StackStudy

    return StackStudy.load(path)


def _interaction(path: Path) -> Study:
    from eelume.study.interaction import InteractionStudy

    return InteractionStudy.load(path)


def _docking(path: Path) -> Study:
    from eelume.study.docking import DockingStudy

    return DockingStudy.load(path)


register("paper", "the paper's study of Section VI, paper format: eelume paper", _paper)
register("stack", "any robot and task stack ([stack]): eelume.study.general", _stack)
register("interaction", "a wall contact ([interaction]): eelume.study.interaction", _interaction)
register("docking", "a docked end-effector ([interaction.dock]): eelume.study.docking", _docking)
register("sweep", "a Monte-Carlo sweep spec: eelume sweep", None)
