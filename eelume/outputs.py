"""Where the commands write: every output path is checked before anything is written, and
written whole.

:func:`check_output` is the rule every writer of a single file applies first (``eelume
import-uuv -o``, ``eelume replay --html``, :meth:`~eelume.viz.viewer.RobotViewer.save_html`):

* the output is never one of the command's inputs -- compared as files (device and inode,
  :func:`os.path.samefile`), so a second path, a symbolic link or a hard link to an input is
  refused as well as the same path;
* the output is never inside a finished run directory (one with a ``manifest.json`` of
  ``eelume paper`` / ``eelume run`` or a ``sweep.json`` of ``eelume sweep``): its files are
  listed with their hashes, and a file written or replaced there would corrupt the run;
* the output is no directory, its parent is a directory (not a file) and, unless the writer
  creates it, exists.

Each refusal is an :class:`~eelume.errors.OutputError` naming the option, the path and the
reason, raised before any work is done. :func:`atomic_path` then writes the file under a
temporary name in its directory and renames it: no half-written file ever exists under the
final name, and a failed write leaves no temporary file behind.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterable, Iterator
from pathlib import Path

from eelume.errors import OutputError

__all__ = ["RUN_MARKERS", "atomic_path", "check_output", "same_file", "write_text_atomic"]

#: Files that mark a directory as a finished run of the toolkit (written last by their writer):
#: the manifest of :class:`eelume.study.rundir.RunDirectory` and the spec record of a sweep.
RUN_MARKERS = ("manifest.json", "sweep.json")


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether ``a`` and ``b`` are one file (same device and inode; False if either is
    missing)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _run_directory(directory: Path) -> Path | None:
    """The finished run directory that ``directory`` is, or None."""
    for marker in RUN_MARKERS:
        if (directory / marker).is_file():
            return directory / marker
    return None


def check_output(
    path: str | Path,
    *,
    inputs: Iterable[str | Path] = (),
    option: str = "output",
    create_parents: bool = False,
) -> Path:
    """Refuse to write ``path`` if it is (the same file as) one of ``inputs``, lies in a
    finished run directory, is a directory, or its parent is not a directory (missing, unless
    ``create_parents``); returns ``path``. ``option`` names it in the message (``--html``)."""
    path = Path(path)
    where = f"{option} {path}"
    for source in inputs:
        if path.exists() and same_file(path, source):
            raise OutputError(
                f"{where}: is the input {source} itself (the same file); writing it would "
                "destroy the input: choose another path"
            )
    if path.is_dir():
        raise OutputError(f"{where}: is a directory; give a file name")
    parent = path.absolute().parent
    marker = _run_directory(parent) if parent.is_dir() else None
    if marker is not None:
        raise OutputError(
            f"{where}: is inside the finished run directory {parent} ({marker.name} lists its "
            "files; a file written there would change the run): choose a path outside it"
        )
    ancestor = parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"{where}: {ancestor} is a file, not a directory")
    if ancestor != parent and not create_parents:
        raise OutputError(f"{where}: the directory {parent} does not exist; create it first")
    return path


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write; renamed to ``path`` when the block ends
    without an exception, removed in every case. ``OSError`` of the writing becomes an
    :class:`~eelume.errors.OutputError` naming ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        if isinstance(exc, OutputError):
            raise
        raise OutputError(f"{path}: cannot be written ({exc.strerror or exc})") from exc
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through :func:`atomic_path`; returns the path."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path
