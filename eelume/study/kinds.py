"""The kinds of study: a study file (scenario or sweep spec) names its ``kind``.

Every scenario and sweep file starts with::

    format = "eelume-scenario/1"    # or "eelume-sweep/1"
    kind = "paper"                  # one of KINDS

:data:`KINDS` holds the known kinds and what each is; :func:`read_kind` reads a file's kind and
:func:`check_kind` lets a format reader accept the kinds it serves (a
:class:`~eelume.errors.StudyKindError` naming the file and the known kinds otherwise). Which
study a kind builds is :mod:`eelume.study.registry`'s; nothing is inferred from which tables a
file holds.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from eelume.errors import StudyKindError
from eelume.toml_reader import TomlReader

__all__ = ["KINDS", "check_kind", "read_kind"]

#: kind -> what it is (eelume.study.registry.register adds a kind with its study)
KINDS: dict[str, str] = {
    "paper": "the paper's study of Section VI, paper format: eelume paper",
    "stack": "any robot and task stack ([stack]): eelume.study.general",
    "interaction": "a wall contact ([interaction]): eelume.study.interaction",
    "docking": "a docked end-effector ([interaction.dock]): eelume.study.docking",
    "actuators": "labelled actuator scenarios ([runs]): eelume.study.actuator_report",
    "sweep": "a Monte-Carlo sweep spec: eelume sweep",
}


def _known() -> str:
    return ", ".join(f"{k!r} ({v})" for k, v in KINDS.items())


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
