"""Screenshots of exported meshcat pages in headless Chromium (WebGL through SwiftShader).

Used by the browser tests and handy for pictures in reports: ``screenshot(html, png)`` renders
a self-contained page written by :meth:`eelume.viz.viewer.RobotViewer.save_html` with the
network blocked (any host resolves to nothing), in a fresh profile, and returns the page's
console messages. Debian's ``chromium`` package (``.ci/browser.sh`` installs it) is looked up
as ``chromium``, ``chromium-browser`` or ``google-chrome`` unless ``$EELUME_CHROMIUM`` names the
binary.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import shutil
import signal
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eelume.errors import EelumeError

__all__ = [
    "CHROMIUM_FLAGS",
    "BrowserError",
    "Screenshot",
    "find_chromium",
    "foreground_mask",
    "screenshot",
]

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--host-resolver-rules=MAP * ~NOTFOUND",
    "--enable-logging=stderr",
    "--v=0",
)
"""Flags of every screenshot; the call adds ``--user-data-dir`` (a fresh temporary profile),
``--window-size``, ``--virtual-time-budget`` and ``--screenshot``, then the ``file://`` URL."""

_log = logging.getLogger(__name__)
_CONSOLE = re.compile(r"CONSOLE[^\]]*\]\s*(.*)$")


class BrowserError(EelumeError, RuntimeError):
    """Chromium is missing, failed, or wrote no screenshot."""


@dataclass(frozen=True)
class Screenshot:
    """A rendered page: ``pixels`` (H, W, 3) uint8 RGB, the console messages and the command."""

    path: Path
    pixels: np.ndarray
    console: tuple[str, ...]
    command: tuple[str, ...]

    @property
    def errors(self) -> list[str]:
        """Console messages reporting uncaught JavaScript errors or failed loads."""
        return [m for m in self.console if "Uncaught" in m or "net::ERR" in m]


def find_chromium() -> str | None:
    """Path of a Chromium binary, or None."""
    env = os.environ.get("EELUME_CHROMIUM")
    if env:
        return env if Path(env).is_file() else shutil.which(env)
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


def screenshot(
    html: str | Path,
    png: str | Path,
    *,
    size: tuple[int, int] = (800, 600),
    budget_ms: int = 10000,
    timeout: float = 60.0,
    attempts: int = 3,
    chromium: str | None = None,
) -> Screenshot:
    """Render ``html`` (a local file) and save a ``size`` = (width, height) PNG at ``png``.

    ``budget_ms``: virtual time the page gets before the picture is taken (the scene is built
    synchronously; animations advance in virtual time). Headless Chromium's virtual clock now and
    then never reaches its budget (the process idles forever); an attempt that has not finished
    within ``timeout`` seconds is killed with its whole process group and the page is rendered
    again in a fresh profile, ``attempts`` times in all, before :class:`BrowserError` is raised.
    """
    from PIL import Image

    if attempts < 1:
        raise BrowserError(f"attempts must be >= 1, got {attempts}")
    binary = chromium or find_chromium()
    if binary is None:
        raise BrowserError("no Chromium found (install Debian's chromium; see .ci/browser.sh)")
    html, png = Path(html).resolve(), Path(png).resolve()
    if not html.is_file():
        raise BrowserError(f"page to render not found: {html}")
    png.parent.mkdir(parents=True, exist_ok=True)
    finished: tuple[int, str] | None = None
    for attempt in range(1, attempts + 1):
        png.unlink(missing_ok=True)
        with tempfile.TemporaryDirectory(prefix="eelume-chromium-") as profile:
            command = (
                binary,
                *CHROMIUM_FLAGS,
                f"--user-data-dir={profile}",
                f"--window-size={size[0]},{size[1]}",
                f"--virtual-time-budget={int(budget_ms)}",
                f"--screenshot={png}",
                html.as_uri(),
            )
            finished = _run_process_group(command, timeout)
        if finished is not None:
            break
        _log.warning(
            "chromium did not finish within %s s (attempt %d of %d): %s",
            timeout,
            attempt,
            attempts,
            html,
        )
    if finished is None:
        raise BrowserError(
            f"chromium did not finish within {timeout} s in any of {attempts} attempts: {html}"
        )
    returncode, stderr = finished
    if not png.is_file():
        raise BrowserError(
            f"chromium wrote no screenshot (exit code {returncode}); stderr tail:\n"
            + "\n".join(stderr.splitlines()[-15:])
        )
    console = tuple(m.group(1) for line in stderr.splitlines() if (m := _CONSOLE.search(line)))
    with Image.open(png) as img:
        pixels = np.asarray(img.convert("RGB"))
    return Screenshot(png, pixels, console, command)


def _run_process_group(command: tuple[str, ...], timeout: float) -> tuple[int, str] | None:
    """Run ``command`` in a new session; (exit code, stderr), or None after killing the whole
    process group (Chromium's renderer and GPU children too) when ``timeout`` s have passed."""
    with subprocess.Popen(
        command,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    ) as proc:
        try:
            _, stderr = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            return None
    return proc.returncode, stderr


def foreground_mask(image: np.ndarray, background: np.ndarray, threshold: int = 40) -> np.ndarray:
    """Pixels (H, W) bool where ``image`` differs from the ``background`` picture of the same
    scene without the robot by more than ``threshold`` (0-255) in some colour channel."""
    a = np.asarray(image, dtype=np.int16)
    b = np.asarray(background, dtype=np.int16)
    if a.shape != b.shape:
        raise ValueError(f"images differ in shape: {a.shape} vs {b.shape}")
    return np.abs(a - b).max(axis=-1) > threshold
