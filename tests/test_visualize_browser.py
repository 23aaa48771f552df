"""The exported HTML in a real browser: headless Chromium, WebGL through SwiftShader, network
blocked. Screenshots of the straight and the C-shaped Eelume, of the same camera without the
robot (the background), of the straight Eelume with its thrusters firing, and of a replay.

Needs Debian's ``chromium`` (.ci/browser.sh installs it); skipped without it unless
EELUME_REQUIRE_BROWSER=1, which turns the skip into a failure (set it in CI). About 10 s.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from test_visualize import short_study_result

from eelume.model.vehicle import VehicleModel
from eelume.viz.browser import find_chromium, foreground_mask, screenshot
from eelume.viz.viewer import RobotViewer, replay

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)

if find_chromium() is None:
    if os.environ.get("EELUME_REQUIRE_BROWSER") == "1":
        pytest.fail("EELUME_REQUIRE_BROWSER=1 but no chromium found", pytrace=False)
    pytest.skip("no chromium (install it with .ci/browser.sh)", allow_module_level=True)

SIZE = (800, 600)
ROBOT_MIN_FRACTION = 0.01  # share of the picture the robot covers (observed 1.6 % to 3.3 %)
DIFFER_MIN_FRACTION = 0.01  # straight vs C-shape: covered by one robot, not the other (obs. 3.4 %)
C_SHAPE_DEG = [30.0, 0.0, 30.0, 0.0, 30.0, 0.0, 30.0, 0.0]  # the study's z-joints at 30 deg


def _thrust_pixels(pixels: np.ndarray) -> np.ndarray:
    """The arrows' orange-red (0xE8400C shaded): red high, green and blue low."""
    p = pixels.astype(np.int16)
    return (p[..., 0] > 150) & (p[..., 1] < 110) & (p[..., 2] < 90)


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    out = tmp_path_factory.mktemp("browser")
    model = VehicleModel.eelume()
    straight = model.neutral()
    c_shape = straight.copy()
    c_shape[7:] = np.radians(C_SHAPE_DEG)
    thrust = np.full(len(model.thruster_names), 60.0)

    def page(name, q, u=None, robot=True):
        viewer = RobotViewer(model)
        points = []
        for config in (straight, c_shape):  # one camera framing both shapes
            viewer.display(config, fit=False)
            points.append(viewer.geometry_points())
        viewer.display(q, u, fit=False)
        viewer.fit_camera(np.concatenate(points))
        if not robot:
            viewer.vis[viewer.name].delete()
        return viewer.save_html(out / f"{name}.html")

    pages = {
        "background": page("background", straight, robot=False),
        "straight": page("straight", straight),
        "c_shape": page("c_shape", c_shape),
        "thrust": page("thrust", straight, thrust),
    }
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = {
            name: pool.submit(screenshot, html, out / f"{name}.png", size=SIZE)
            for name, html in pages.items()
        }
        return {name: f.result() for name, f in futures.items()}


def test_screenshots_show_a_rendered_robot_without_errors(shots):
    for name, shot in shots.items():
        assert shot.pixels.shape == (SIZE[1], SIZE[0], 3), name
        assert not shot.errors, (name, shot.errors)
    background = shots["background"].pixels
    assert background.std() > 5, "the background is not even the meshcat gradient"
    for name in ("straight", "c_shape", "thrust"):
        fraction = foreground_mask(shots[name].pixels, background).mean()
        assert fraction > ROBOT_MIN_FRACTION, (name, fraction)


def test_straight_and_c_shape_differ(shots):
    background = shots["background"].pixels
    straight = foreground_mask(shots["straight"].pixels, background)
    c_shape = foreground_mask(shots["c_shape"].pixels, background)
    assert (straight ^ c_shape).mean() > DIFFER_MIN_FRACTION

    # the C-shape curls up: its silhouette is less elongated than the straight robot's
    def extent(mask):
        rows, cols = np.nonzero(mask)
        return np.ptp(cols) + np.ptp(rows)

    assert extent(c_shape) < extent(straight)


def test_thrust_arrows_are_drawn(shots):
    """Zero thrust draws no arrow; 60 N on every thruster draws seven orange arrows (observed:
    34 orange-ish pixels without thrust, from the world axes' red line; 2557 with)."""
    assert _thrust_pixels(shots["straight"].pixels).sum() < 200
    assert _thrust_pixels(shots["thrust"].pixels).sum() > 1500


def test_replay_page_renders(tmp_path):
    """The exported replay of a simulation (its animation playing in virtual time) shows the
    yellow robot and raises no JavaScript error."""
    result = short_study_result(duration=0.5)
    page = replay(result.save(tmp_path / "run.npz"), html=tmp_path / "replay.html")
    shot = screenshot(page, tmp_path / "replay.png", size=SIZE, budget_ms=3000)
    assert not shot.errors, shot.errors
    p = shot.pixels.astype(np.int16)
    yellow = (p[..., 0] > 150) & (p[..., 1] > 120) & (p[..., 2] < 90)
    assert yellow.mean() > ROBOT_MIN_FRACTION / 2
