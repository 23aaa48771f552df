"""A minimal progress bar for long simulations; silent when not on a terminal."""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["Progress"]


class Progress:
    """``Progress(total, label)``; call ``update(done)``; ``close()`` ends the line.

    ``enabled=None`` shows the bar only when ``stream`` is a terminal.
    """

    def __init__(
        self,
        total: float,
        label: str = "",
        *,
        enabled: bool | None = None,
        stream: TextIO | None = None,
        min_interval: float = 0.2,
    ) -> None:
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.total = float(total)
        self.label = label
        self.min_interval = min_interval
        self._start = time.perf_counter()
        self._last = -float("inf")

    def update(self, done: float) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < self.min_interval and done < self.total:
            return
        self._last = now
        frac = min(1.0, done / self.total) if self.total > 0 else 1.0
        bar = "#" * int(30 * frac)
        elapsed = now - self._start
        self.stream.write(
            f"\r{self.label} [{bar:<30}] {100 * frac:5.1f}%  {done:.2f}/{self.total:.2f} s "
            f"simulated, {elapsed:.1f} s wall"
        )
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.update(self.total)
            self.stream.write("\n")
            self.stream.flush()
