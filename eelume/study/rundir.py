"""A run's output directory, written so that it is never half-written or mixed with an older run.

:class:`RunDirectory` (a context manager) is how every study writes ``out/``
(:func:`eelume.study.study.run_study`; ``eelume paper``, ``eelume run``):

1. **Checked first**, before anything is simulated: ``out`` must not be a file, and an existing
   ``out`` must be a run directory of this program (it has a ``manifest.json``) or empty; its
   parent must be writable (the staging directory is created there at once).
2. **Locked**: ``.<name>.lock`` beside ``out`` (:class:`DirectoryLock`: created exclusively,
   holding the pid) keeps a second run from writing into the same directory; a lock whose
   process is gone is taken over. An input file (a path among ``inputs``, e.g. the scenario)
   inside ``out`` is refused: the run replaces the whole directory.
3. **Staged**: every file of the run is written into ``.<name>.partial-<pid>/`` beside ``out``
   (:meth:`RunDirectory.path`).
4. **Committed last**: :meth:`RunDirectory.commit` writes ``manifest.json`` (inputs, versions,
   every file with its size and SHA-256, ``"complete": true``) into the staging directory, then
   swaps it in for ``out`` with renames (the old run is renamed aside first and removed after).
   Files of an older run that this run does not produce are therefore gone, never mixed in.

An interrupted run (Ctrl-C, a crash, SIGKILL) leaves ``out`` as the previous complete run; the
staging directory of an interrupted run is removed on exceptions, or, if the process was
killed, by the next run. :func:`verify` checks a directory against its manifest (readers such
as ``eelume replay`` warn on a directory that fails it).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import shutil
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

from eelume.errors import OutputError

__all__ = ["MANIFEST", "DirectoryLock", "RunDirectory", "kill_point", "verify"]

MANIFEST = "manifest.json"
#: Environment variable naming a point at which the process SIGKILLs itself (for the tests of
#: interrupted runs only): "results", "figures", "report" or "commit".
KILL_POINT_VARIABLE = "EELUME_TEST_KILL_AT"


def kill_point(name: str) -> None:
    """If ``$EELUME_TEST_KILL_AT`` names this point, kill this process at once (SIGKILL): how
    the tests interrupt a real run at a chosen moment of writing. A no-op otherwise."""
    if os.environ.get(KILL_POINT_VARIABLE) == name:
        import signal

        os.kill(os.getpid(), signal.SIGKILL)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _versions() -> dict[str, str]:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for dist in ("eelume-tpic", "pin", "casadi", "numpy"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def verify(directory: Path) -> list[str]:
    """Problems of ``directory`` as a complete run: missing or incomplete manifest, files
    missing, of another size or hash, or not listed. Empty if the run is complete."""
    manifest = directory / MANIFEST
    if not manifest.is_file():
        return [f"{directory}: no {MANIFEST} (not a complete run of eelume paper)"]
    try:
        data = json.loads(manifest.read_text())
        files = data["files"]
        complete = data["complete"] is True
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return [f"{manifest}: unreadable manifest ({exc})"]
    problems = [] if complete else [f"{manifest}: the run is not marked complete"]
    for name, entry in files.items():
        path = directory / name
        if not path.is_file():
            problems.append(f"{path}: listed in the manifest but missing")
        elif path.stat().st_size != entry.get("bytes") or _sha256(path) != entry.get("sha256"):
            problems.append(f"{path}: differs from the manifest (size or SHA-256)")
    listed = set(files) | {MANIFEST}
    for path in sorted(directory.iterdir()):
        if path.name not in listed:
            problems.append(f"{path}: not part of the run (not in the manifest)")
    return problems


def _inputs_inside(out: Path, inputs: Mapping[str, Any]) -> Path | None:
    """The first input file (a path among the values of ``inputs``) inside ``out``, or None."""
    if not out.is_dir():
        return None
    root = out.resolve()
    for value in inputs.values():
        if not isinstance(value, (str, Path)) or not str(value):
            continue
        path = Path(value)
        try:
            if path.is_file() and path.resolve().is_relative_to(root):
                return path
        except OSError:
            continue
    return None


class DirectoryLock:
    """``.<name>.lock`` beside ``directory``, created exclusively and holding the pid: while
    held, a second writer of the same directory is refused (OutputError naming the pid); a lock
    whose process is gone is taken over. A context manager; :class:`RunDirectory` and
    ``eelume sweep`` lock their output directory with it. ``option`` names the directory in
    the messages."""

    def __init__(self, directory: Path, option: str = "--out") -> None:
        self.directory = Path(directory).absolute()
        self.option = option
        self.path = self.directory.parent / f".{self.directory.name}.lock"
        self._locked = False

    def __enter__(self) -> DirectoryLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def acquire(self) -> None:
        """Take the lock, or raise OutputError naming the directory and its holder."""
        where = f"{self.option} {self.directory}"
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    pid = int(self.path.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and _pid_alive(pid) and pid != os.getpid():
                    raise OutputError(
                        f"{where}: another run (pid {pid}) is writing it (lock {self.path})"
                    ) from None
                with contextlib.suppress(FileNotFoundError):
                    self.path.unlink()  # stale: its process is gone
                continue
            except OSError as exc:
                raise OutputError(f"{where}: cannot lock ({exc})") from exc
            with os.fdopen(fd, "w") as f:
                f.write(f"{os.getpid()}\n")
            self._locked = True
            return
        raise OutputError(f"{where}: cannot take the lock {self.path}")

    def release(self) -> None:
        """Give the lock back (if this process holds it)."""
        if self._locked:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
            self._locked = False


class RunDirectory:
    """Write a run into ``out`` atomically (module docstring).

    Use as a context manager::

        with RunDirectory(out, inputs={...}) as run:
            result.save(run.path("impedance.npz"))
            ...
            run.commit()
    """

    def __init__(self, out: Path, *, inputs: Mapping[str, Any] | None = None) -> None:
        self.out = Path(out).absolute()
        self.inputs = dict(inputs or {})
        if self.out.exists() and not self.out.is_dir():
            raise OutputError(f"--out {self.out}: is a file, not a directory")
        if self.out.is_dir() and any(self.out.iterdir()) and not (self.out / MANIFEST).is_file():
            raise OutputError(
                f"--out {self.out}: the directory is not empty and is no run directory of "
                f"eelume paper (no {MANIFEST}); choose another directory or empty it"
            )
        inside = _inputs_inside(self.out, self.inputs)
        if inside:
            raise OutputError(
                f"--out {self.out}: holds the input {inside}; the run replaces the whole "
                "directory and would remove it: choose another --out or move the input"
            )
        self.parent = self.out.parent
        self._lock = DirectoryLock(self.out)
        self.lock = self._lock.path
        self.staging = self.parent / f".{self.out.name}.partial-{os.getpid()}"
        self.committed = False

    # ------------------------------------------------------------------ lock and staging
    def __enter__(self) -> RunDirectory:
        try:
            self.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"--out {self.out}: cannot create {self.parent}: {exc}") from exc
        self._acquire()
        try:
            self._recover()
            self.staging.mkdir()
            probe = self.staging / ".write-test"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as exc:
            self._release()
            raise OutputError(f"--out {self.out}: not writable ({exc})") from exc
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if not self.committed:
            shutil.rmtree(self.staging, ignore_errors=True)
        self._release()

    def _acquire(self) -> None:
        self._lock.acquire()

    def _release(self) -> None:
        self._lock.release()

    def _recover(self) -> None:
        """Clean up after killed runs into the same ``out`` (their pid is gone): remove their
        staging directories; if one was killed between the two renames of :meth:`commit`,
        put the previous run back."""
        for kind in ("partial", "previous"):
            for path in sorted(self.parent.glob(f".{self.out.name}.{kind}-*")):
                try:
                    pid = int(path.name.rsplit("-", 1)[1])
                except ValueError:
                    continue
                if _pid_alive(pid) and pid != os.getpid():
                    continue
                if kind == "previous" and not self.out.exists():
                    os.replace(path, self.out)
                else:
                    shutil.rmtree(path, ignore_errors=True)

    # ------------------------------------------------------------------ writing
    def path(self, name: str) -> Path:
        """Where to write the run's file ``name`` (inside the staging directory)."""
        if Path(name).name != name or name in ("", ".", "..", MANIFEST):
            raise OutputError(f"run file name {name!r} must be a plain file name")
        return self.staging / name

    def commit(self, extra: Mapping[str, Any] | None = None) -> Path:
        """Write the manifest (last), then swap the staging directory in for ``out``."""
        kill_point("commit")
        files = {
            p.name: {"bytes": p.stat().st_size, "sha256": _sha256(p)}
            for p in sorted(self.staging.iterdir())
            if p.is_file()
        }
        manifest = {
            "format": "eelume-run/1",
            "complete": True,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "command": [Path(sys.argv[0]).name, *sys.argv[1:]],
            "inputs": self.inputs,
            "versions": _versions(),
            "files": files,
            **dict(extra or {}),
        }
        tmp = self.staging / f".{MANIFEST}.tmp"
        tmp.write_text(json.dumps(manifest, indent=2, default=str) + "\n")
        os.replace(tmp, self.staging / MANIFEST)
        old = self.parent / f".{self.out.name}.previous-{os.getpid()}"
        if self.out.exists():
            os.replace(self.out, old)
        os.replace(self.staging, self.out)
        self.committed = True
        shutil.rmtree(old, ignore_errors=True)
        return self.out
