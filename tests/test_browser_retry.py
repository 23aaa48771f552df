"""`eelume.viz.browser.screenshot` when Chromium hangs: an attempt past its timeout is killed with
its whole process group and the page is rendered again; after the last attempt a BrowserError
names the page and the number of attempts. A stand-in Chromium (a Python script) hangs on chosen
calls, leaving a grandchild process behind it as Chromium's renderers do."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest

from eelume.viz.browser import BrowserError, screenshot

FAKE = """#!{python}
import os, subprocess, sys, time
from pathlib import Path
from PIL import Image
state = Path({state!r})
calls = int(state.read_text()) + 1 if state.exists() else 1
state.write_text(str(calls))
if calls <= {hang_calls}:
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    Path({children!r}).open("a").write(f"{{child.pid}}\\n")
    time.sleep(600)
png = next(a.split("=", 1)[1] for a in sys.argv if a.startswith("--screenshot="))
Image.new("RGB", (8, 6), (200, 180, 40)).save(png)
print("[1:1:CONSOLE(1)] page loaded", file=sys.stderr)
"""


def _fake_chromium(tmp_path: Path, hang_calls: int) -> tuple[Path, Path, Path]:
    state, children = tmp_path / "calls", tmp_path / "children"
    binary = tmp_path / "chromium"
    binary.write_text(
        FAKE.format(
            python=sys.executable, state=str(state), children=str(children), hang_calls=hang_calls
        )
    )
    binary.chmod(0o755)
    return binary, state, children


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a killed child of a killed parent is reaped by init; until then it may be a zombie
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _wait_dead(pid: int) -> bool:
    for _ in range(100):
        if not _alive(pid):
            return True
        time.sleep(0.05)
    return False


@pytest.fixture
def page(tmp_path: Path) -> Path:
    html = tmp_path / "page.html"
    html.write_text("<html><body>scene</body></html>")
    return html


def test_a_hung_attempt_is_killed_and_the_page_rendered_again(tmp_path, page, caplog):
    binary, state, children = _fake_chromium(tmp_path, hang_calls=1)
    shot = screenshot(page, tmp_path / "p.png", timeout=2.0, attempts=2, chromium=str(binary))
    assert state.read_text() == "2"
    assert shot.pixels.shape == (6, 8, 3) and tuple(shot.pixels[0, 0]) == (200, 180, 40)
    assert shot.console == ("page loaded",)
    assert "attempt 1 of 2" in caplog.text
    (pid,) = map(int, children.read_text().split())
    assert _wait_dead(pid), "the hung attempt's grandchild outlived it"


def test_every_attempt_hung_raises_naming_page_and_attempts(tmp_path, page):
    binary, state, children = _fake_chromium(tmp_path, hang_calls=99)
    with pytest.raises(BrowserError, match=r"within 1.0 s in any of 2 attempts: .*page\.html"):
        screenshot(page, tmp_path / "p.png", timeout=1.0, attempts=2, chromium=str(binary))
    assert state.read_text() == "2"
    assert all(_wait_dead(int(pid)) for pid in children.read_text().split())
    assert not (tmp_path / "p.png").exists()


def test_attempts_must_be_positive(tmp_path, page):
    with pytest.raises(BrowserError, match="attempts must be >= 1, got 0"):
        screenshot(page, tmp_path / "p.png", attempts=0, chromium="chromium")
