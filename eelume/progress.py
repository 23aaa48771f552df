"""What the program is doing: phases (building, compiling, saving, drawing) and simulated-time
bars, shown live with `rich <https://rich.readthedocs.io>`_ on a terminal and as plain lines
with elapsed times otherwise (CI logs, ``nohup``, a redirected stderr).

The display :func:`mode` is one of

* ``"rich"``  -- one live block on stderr: a spinner and the elapsed time per phase (with an
  estimate where one is known, e.g. a compile), a bar with percentage and ETA per simulation;
* ``"plain"`` -- a line when a phase starts and one when it ends, with its elapsed time, and,
  during a simulation, a line at most every :data:`PLAIN_INTERVAL` seconds with the simulated
  time, percentage and ETA; written through the logger ``eelume.progress`` at level INFO, so
  what a program's logging configuration does with INFO is what happens to them (the
  ``eelume`` command prints them on stderr unless ``-q``);
* ``"off"``   -- nothing;
* ``"auto"``  (the default) -- ``"rich"`` if stderr is a terminal, else ``"plain"``.

:func:`set_mode` chooses it (the ``eelume`` command's ``-q`` sets ``"off"``). In a worker
process whose parent shows the display (``eelume paper``'s runs), :func:`set_reporter` routes
every phase event to a function instead (the parent shows it on the run's line).
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TextIO

__all__ = [
    "MODES",
    "PLAIN_INTERVAL",
    "QUIET_PHASE",
    "Progress",
    "ProgressTask",
    "duration_text",
    "mode",
    "note",
    "phase",
    "set_mode",
    "set_reporter",
]

log = logging.getLogger("eelume.progress")

MODES: tuple[str, ...] = ("auto", "rich", "plain", "off")
#: Seconds between two plain progress lines of one simulation (a phase's start and end lines
#: are always written).
PLAIN_INTERVAL = 30.0
#: A phase is announced (plain start line, rich line kept) once it lasts this long [s].
QUIET_PHASE = 2.0

_state: dict[str, Any] = {"mode": "auto", "reporter": None}
_lock = threading.RLock()
_live: dict[str, Any] = {"progress": None, "tasks": 0}


def set_mode(value: str) -> None:
    """Choose the display (module doc): ``"auto"``, ``"rich"``, ``"plain"`` or ``"off"``."""
    if value not in MODES:
        from eelume.errors import ParameterError

        raise ParameterError(f"progress mode must be one of {', '.join(MODES)}, got {value!r}")
    _state["mode"] = value


def mode() -> str:
    """The display in effect: ``"rich"``, ``"plain"`` or ``"off"`` (``"auto"`` resolved)."""
    chosen = str(_state["mode"])
    if chosen == "auto":
        return "rich" if _isatty(sys.stderr) else "plain"
    return chosen


def set_reporter(reporter: Callable[[str, str], None] | None) -> None:
    """Route every phase event to ``reporter(kind, text)`` (kind ``"start"``, ``"end"`` or
    ``"note"``) instead of showing it; None restores the display."""
    _state["reporter"] = reporter


def _isatty(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # a closed or replaced stream
        return False


def duration_text(seconds: float) -> str:
    """``12.3 s``, ``4 min 05 s``, ``1 h 02 min``."""
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, sec = divmod(round(seconds), 60)
    if minutes < 60:
        return f"{minutes} min {sec:02d} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min"


# ----------------------------------------------------------------------------- rich display
def _rich_progress() -> Any:
    """The one live rich display (started on first use, stopped when its last task ends)."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        SpinnerColumn,
        TaskProgressColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    from rich.progress import Progress as RichProgress

    with _lock:
        if _live["progress"] is None:
            bar = RichProgress(
                SpinnerColumn(),
                TextColumn("{task.description}"),
                BarColumn(bar_width=24),
                TaskProgressColumn(),
                TextColumn("elapsed"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=Console(file=sys.stderr),
                transient=False,
                refresh_per_second=4,
            )
            bar.start()
            _live["progress"] = bar
        _live["tasks"] += 1
        return _live["progress"]


def _release(bar: Any) -> None:
    with _lock:
        _live["tasks"] -= 1
        if _live["tasks"] <= 0 and _live["progress"] is bar:
            bar.stop()
            _live["progress"], _live["tasks"] = None, 0


class ProgressTask:
    """One line of the display: a phase (``total=None``) or a bar over ``total`` units. The
    parent of ``eelume paper``'s workers keeps one per run and updates its text and progress."""

    def __init__(self, label: str, total: float | None = None, *, shown: str | None = None):
        self.label, self.total = label, total
        self.mode = shown or mode()
        self.start = time.perf_counter()
        self._last_line = self.start
        self._first: tuple[float, float] | None = None
        self.stage = ""  # what the line shows now (its owner's business, e.g. "simulating")
        self._bar: Any = None
        self._id: Any = None
        if self.mode == "rich":
            self._bar = _rich_progress()
            self._id = self._bar.add_task(label, total=total)

    def describe(self, text: str) -> None:
        """Replace the line's text (rich) or write it as a line (plain)."""
        if self.mode == "rich":
            self._bar.update(self._id, description=text)
        elif self.mode == "plain":
            log.info("%s", text)

    def update(self, done: float, unit: str = "") -> None:
        """``done`` of ``total`` units; plain lines at most every :data:`PLAIN_INTERVAL` s."""
        if self.mode == "rich":
            self._bar.update(self._id, completed=done)
            return
        now = time.perf_counter()
        if self._first is None:  # the rate (so the ETA) and the lines count from here
            self._first = (now, done)
            self._last_line = now
        if self.mode != "plain" or now - self._last_line < PLAIN_INTERVAL or not self.total:
            return
        self._last_line = now
        frac = min(1.0, done / self.total)
        elapsed = now - self.start
        t0, done0 = self._first
        rate = (done - done0) / (now - t0) if now > t0 and done > done0 else 0.0
        left = duration_text((self.total - done) / rate) if rate > 0 else "unknown"
        log.info(
            "%s: %.4g/%.4g%s (%.0f %%), elapsed %s, ETA %s",
            self.label,
            done,
            self.total,
            unit,
            100 * frac,
            duration_text(elapsed),
            left,
        )

    def close(self, text: str | None = None, *, keep: bool = True) -> float:
        """End the line (``text``: its final words, plain: logged; ``keep=False``: rich
        removes the line); returns the elapsed [s]."""
        elapsed = time.perf_counter() - self.start
        if self.mode == "rich":
            if self.total is not None:
                self._bar.update(self._id, completed=self.total)
            if text:
                self._bar.update(self._id, description=text)
            self._bar.stop_task(self._id)
            if not keep:
                self._bar.remove_task(self._id)
            _release(self._bar)
            self.mode = "off"
        elif self.mode == "plain":
            log.info("%s", text or f"{self.label}: done in {duration_text(elapsed)}")
            self.mode = "off"
        return elapsed


_threads = threading.local()


def _open_phases() -> list[Callable[[], None]]:
    """The announcers of this thread's running phases, outermost first."""
    if not hasattr(_threads, "phases"):
        _threads.phases = []
    return _threads.phases


@contextmanager
def phase(label: str, *, estimate: float | None = None, done: str | None = None) -> Iterator[None]:
    """Show ``label`` (e.g. "compiling the closed loop") while the block runs, with its elapsed
    time and, if given, the ``estimate`` [s] of its duration; at the end ``done`` (default
    ``label``) with the elapsed time.

    Plain: a start line (at once when there is an estimate, else once the phase has lasted
    :data:`QUIET_PHASE` seconds) and an end line; a phase shorter than that, never announced,
    logs its end at DEBUG only (``eelume -v``). Rich: a live line, removed if it was that short.
    In a worker (:func:`set_reporter`) the same events go to the reporter: ``"start"``,
    ``"end"``, or ``"quick"`` for the end of a short phase."""
    guess = f" (estimate {duration_text(estimate)})" if estimate is not None else ""
    reporter = _state["reporter"]
    shown = "report" if reporter is not None else mode()
    start = time.perf_counter()
    task = ProgressTask(f"{label}{guess}", shown="rich") if shown == "rich" else None
    announced = threading.Event()
    outer = list(_open_phases())  # the enclosing phases of this thread, outermost first

    def announce() -> None:
        with _lock:
            if announced.is_set():
                return
            for enclosing in outer:  # an inner phase's line never comes before its parent's
                enclosing()
            announced.set()
            if shown == "report":
                reporter("start", f"{label}{guess}")
            elif shown == "plain":
                log.info("%s%s ...", label, guess)

    timer = None
    if estimate is not None:
        announce()
    elif shown in ("report", "plain"):
        timer = threading.Timer(QUIET_PHASE, announce)
        timer.daemon = True
        timer.start()
    _open_phases().append(announce)
    try:
        yield
    finally:
        _open_phases().remove(announce)
        if timer is not None:
            timer.cancel()
        elapsed = time.perf_counter() - start
        long = announced.is_set() or elapsed >= QUIET_PHASE
        end = f"{done or label}: done in {duration_text(elapsed)}"
        if task is not None:
            task.close(end, keep=long)
        elif shown == "report":
            reporter("end" if long else "quick", end)
        elif shown == "plain":
            log.log(logging.INFO if long else logging.DEBUG, "%s", end)


def note(text: str) -> None:
    """A one-line event (e.g. "library cached"): a plain line, or the reporter's ``"note"``;
    on the rich display a line above the live block."""
    reporter = _state["reporter"]
    if reporter is not None:
        reporter("note", text)
        return
    shown = mode()
    if shown == "plain":
        log.info("%s", text)
    elif shown == "rich":
        with _lock:
            bar = _live["progress"]
        if bar is not None:
            bar.console.print(text, highlight=False)
        else:
            from rich.console import Console

            Console(file=sys.stderr).print(text, highlight=False)


class Progress:
    """The progress of a simulation over ``total`` simulated seconds: ``Progress(total,
    label)``, then ``update(done)`` with the simulated time reached, ``close()`` at the end.

    ``enabled``: None follows :func:`mode`; False shows nothing; True shows it even when the
    mode is ``"off"`` (as ``"rich"`` on a terminal ``stream``, else as plain lines). ``stream``:
    only decides, with ``enabled=True``, whether it is a terminal (default stderr)."""

    def __init__(
        self,
        total: float,
        label: str = "",
        *,
        enabled: bool | None = None,
        stream: TextIO | None = None,
        min_interval: float = 0.2,
    ) -> None:
        self.total = float(total)
        self.label = label.strip() or "simulating"
        self.min_interval = min_interval
        if enabled is None:
            shown = mode()
        elif enabled:
            shown = "rich" if _isatty(stream or sys.stderr) else "plain"
        else:
            shown = "off"
        if _state["reporter"] is not None and enabled is None:
            shown = "off"  # a worker: the parent shows the run's progress (its callback)
        self.enabled = shown != "off"
        self._last = -float("inf")
        self._task = ProgressTask(self.label, self.total, shown=shown)
        if shown == "plain":
            log.info("%s: %g s to simulate ...", self.label, self.total)

    def update(self, done: float) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < self.min_interval and done < self.total:
            return
        self._last = now
        self._task.update(done, " s simulated")

    def close(self) -> None:
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self._task.start
        self._task.close(
            f"{self.label}: {self.total:g} s simulated in {duration_text(elapsed)} "
            f"({self.total / elapsed:.3g}x real time)"
            if elapsed > 0
            else None
        )
        self.enabled = False
