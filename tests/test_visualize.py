"""Meshcat visualisation without a browser: the recorded scene, the replay's key-frame timing,
thrust arrows, paths, the offline HTML export, replay errors, live following. About 5 s.
(tests/test_visualize_browser.py renders the exported pages in Chromium.)"""

from __future__ import annotations

import base64
import functools
import json
import re
import zipfile

import numpy as np
import pinocchio as pin
import pytest
import umsgpack

from eelume.errors import ResultFileError, ShapeError, StateError
from eelume.model.vehicle import VehicleModel
from eelume.sim.result import SimulationResult
from eelume.sim.simulator import Simulator
from eelume.viz.viewer import (
    ARROW_SCALE,
    LiveView,
    RobotViewer,
    VisualizationError,
    playback_indices,
    replay,
)


@functools.lru_cache(maxsize=4)
def short_study_result(duration: float = 0.3, dt: float = 0.01) -> SimulationResult:
    """The paper's study (sliding law) for a fraction of a second at a coarse step."""
    from eelume.study.runner import run_law
    from eelume.study.scenario import load_scenario
    from eelume.study.setup import build_setup

    setup = build_setup(load_scenario().with_overrides(duration=duration, dt=dt))
    result, _ = run_law(setup, "sliding", progress=False)
    return result


@pytest.fixture(scope="module")
def model() -> VehicleModel:
    return VehicleModel.eelume()


def synthetic_result(model: VehicleModel, t: np.ndarray, seed: int = 0) -> SimulationResult:
    """A made-up result with time stamps ``t``: joints waving, thrusts ramping, logged x_d."""
    rng = np.random.default_rng(seed)
    n = len(t)
    q = np.tile(model.neutral(), (n, 1))
    q[:, 0] = 0.2 * t
    q[:, 7:] = 0.4 * np.sin(t[:, None] + rng.uniform(0, 3, 8))
    u = np.zeros((n, model.n_u))
    u[:, :7] = np.linspace(-60.0, 60.0, n)[:, None] * rng.uniform(0.2, 1.0, 7)
    return SimulationResult(
        t=t,
        q=q,
        v=np.zeros((n, model.nv)),
        tau_cmd=np.zeros((n, model.nv)),
        tau_applied=np.zeros((n, model.nv)),
        u_cmd=u,
        u=u,
        saturated=np.zeros((n, model.n_u), dtype=bool),
        diagnostics={"x_d_1": np.column_stack([3.5 + 0.1 * t, 0.0 * t, 0.0 * t])},
        metadata={
            "model": "eelume",
            "actuator_names": list(model.actuator_names),
            "tasks": ["ee_position", "ee_orientation", "joints"],
        },
    )


def recorded(viewer: RobotViewer, node: str) -> dict:
    """The last set_transform of ``node`` as the browser receives it (decoded msgpack)."""
    from meshcat.servers.tree import find_node

    path = [p for p in f"meshcat/{node}".split("/") if p]
    return umsgpack.unpackb(find_node(viewer.recorder.tree, path).transform)


def matrix(viewer: RobotViewer, node: str) -> np.ndarray:
    return np.array(recorded(viewer, node)["matrix"]).reshape(4, 4).T  # column-major


def track(anim, viewer: RobotViewer, node: str, prop: str):
    clip = anim.clips[viewer.vis[node].path]
    tr = clip.tracks[prop]
    return clip.fps, np.array(tr.frames), np.array(tr.values)


# ----------------------------------------------------------------------------- timing
def test_playback_indices():
    t = np.arange(0, 1.0001, 0.001)
    idx = playback_indices(t, 10.0)
    np.testing.assert_allclose(t[idx], np.arange(0, 1.0001, 0.1), atol=1e-12)
    assert list(playback_indices(t[:5], None)) == [0, 1, 2, 3, 4]
    coarse = np.array([0.0, 0.5, 2.0])  # coarser than the rate: every sample, once
    assert list(playback_indices(coarse, 30.0)) == [0, 1, 2]
    odd = np.array([0.0, 0.03, 0.05, 0.31])  # the last sample is always shown
    assert playback_indices(odd, 10.0)[-1] == 3
    with pytest.raises(VisualizationError):
        playback_indices(t, -1.0)


@pytest.mark.parametrize("fps", [30.0, None])
def test_replay_key_frames_sit_at_the_result_time_stamps(model, fps):
    """Non-uniform, offset time stamps: every track's key times (frames / clip fps, as
    three.js's AnimationClip.parse reads them) are exactly t_k - t_0 of the samples shown, the
    clip lasts t_N - t_0, and the poses are those of the samples."""
    rng = np.random.default_rng(1)
    t = 5.0 + np.cumsum(rng.uniform(0.002, 0.03, 400))
    result = synthetic_result(model, t)
    viewer = RobotViewer(model)
    anim = viewer.play(result, fps=fps)
    idx = viewer.played_indices
    assert idx[0] == 0 and idx[-1] == len(t) - 1
    if fps is None:
        assert len(idx) == len(t)
    else:  # about fps samples per second of simulated time
        assert abs(len(idx) - (t[-1] - t[0]) * fps) <= 2
    assert len(anim.clips) >= len(viewer.visual_nodes) + len(viewer.arrow_nodes)
    for clip in anim.clips.values():
        for tr in clip.tracks.values():
            np.testing.assert_allclose(np.array(tr.frames) / clip.fps, t[idx] - t[0], atol=1e-9)
    # what the browser gets: one set_animation whose clips last t_N - t_0
    sent = viewer.recorder.animation
    assert sent["type"] == "set_animation" and sent["options"]["play"] is True
    for entry in sent["animations"]:
        clip = entry["clip"]
        last = max(key["time"] for tr in clip["tracks"] for key in tr["keys"])
        assert last / clip["fps"] == pytest.approx(t[-1] - t[0], abs=1e-9)
    # poses: the first link's visual and the end-effector triad follow pinocchio's FK
    data = model.model.createData()
    fid = model.model.getFrameId("end_effector")
    _, _, pos = track(anim, viewer, viewer.visual_nodes[0], "position")
    _, _, ee = track(anim, viewer, viewer.frame_nodes[0], "position")
    _, _, quat = track(anim, viewer, viewer.frame_nodes[0], "quaternion")
    for row, k in enumerate(idx[::25]):
        pin.framesForwardKinematics(model.model, data, result.q[k])
        np.testing.assert_allclose(ee[row * 25], data.oMf[fid].translation, atol=1e-12)
        R = pin.Quaternion(*np.roll(quat[row * 25], 1)).toRotationMatrix()  # (w, x, y, z)
        np.testing.assert_allclose(R, data.oMf[fid].rotation, atol=1e-9)
        gid = viewer.visual_model.geometryObjects[0].parentJoint
        np.testing.assert_allclose(
            pos[row * 25],
            (data.oMi[gid] * viewer.visual_model.geometryObjects[0].placement).translation,
            atol=1e-12,
        )


def test_replay_of_a_simulation_uses_its_time_stamps(tmp_path, model):
    """End to end: simulate, save, replay to HTML; the keys are the saved t (dt = 0.01 s
    resampled to 30 key frames per second) and the HTML carries that animation."""
    result = short_study_result()
    path = result.save(tmp_path / "run.npz")
    out = replay(path, html=tmp_path / "out" / "replay.html")
    assert out == tmp_path / "out" / "replay.html" and out.stat().st_size > 100_000
    commands = decoded_commands(out.read_text())
    (anim,) = [c for c in commands if c["type"] == "set_animation"]
    idx = playback_indices(result.t, 30.0)
    for entry in anim["animations"]:
        clip = entry["clip"]
        for tr in clip["tracks"]:
            times = np.array([key["time"] for key in tr["keys"]]) / clip["fps"]
            np.testing.assert_allclose(times, result.t[idx] - result.t[0], atol=1e-9)


# ----------------------------------------------------------------------------- arrows
def test_arrows_scale_with_thrust(model):
    """display(q, u): each arrow's x axis is arrow_scale * u_j times the thruster frame's x axis
    (the thrust direction, negative thrust backwards); doubling u doubles it."""
    viewer = RobotViewer(model)
    q = model.neutral()
    q[7:] = np.radians([20, -10, 30, 5, -25, 15, 10, -5])
    data = model.model.createData()
    pin.framesForwardKinematics(model.model, data, q)
    u = np.array([10.0, -20.0, 30.0, 40.0, -50.0, 60.0, 5.0])
    lengths = {}
    for factor in (1.0, 2.0, -1.0):
        viewer.display(q, factor * u)
        for j, (node, fid) in enumerate(zip(viewer.arrow_nodes, viewer.thruster_ids, strict=True)):
            T = matrix(viewer, node)
            M = data.oMf[fid]
            np.testing.assert_allclose(T[:3, 3], M.translation, atol=1e-12)
            np.testing.assert_allclose(
                T[:3, 0], ARROW_SCALE * factor * u[j] * M.rotation[:, 0], atol=1e-12
            )
            lengths[factor, j] = np.linalg.norm(T[:3, 0])
    for j in range(len(u)):
        assert lengths[2.0, j] == pytest.approx(2 * lengths[1.0, j])
        assert lengths[-1.0, j] == pytest.approx(lengths[1.0, j])
    # the full command vector (thrusts then joint torques) is accepted too
    viewer.display(q, np.concatenate([u, np.ones(8)]))
    with pytest.raises(ShapeError):
        viewer.display(q, u[:3])


def test_replay_arrows_follow_the_applied_thrusts(model):
    t = np.linspace(0.0, 2.0, 201)
    result = synthetic_result(model, t, seed=3)
    viewer = RobotViewer(model, arrow_scale=0.02)
    anim = viewer.play(result)
    idx = viewer.played_indices
    data = model.model.createData()
    for j, (node, fid) in enumerate(zip(viewer.arrow_nodes, viewer.thruster_ids, strict=True)):
        _, _, scale = track(anim, viewer, node, "scale")
        expected = 0.02 * result.u[idx, j]
        big = np.abs(expected) > 1e-3
        np.testing.assert_allclose(scale[big, 0], expected[big], rtol=1e-12)
        assert np.all(np.sign(scale[:, 0]) == np.where(expected < 0, -1, 1))
        _, _, pos = track(anim, viewer, node, "position")
        k = idx[len(idx) // 2]
        pin.framesForwardKinematics(model.model, data, result.q[k])
        np.testing.assert_allclose(pos[len(idx) // 2], data.oMf[fid].translation, atol=1e-12)


def test_paths_and_desired_marker(model):
    t = np.linspace(0.0, 1.0, 101)
    result = synthetic_result(model, t)
    viewer = RobotViewer(model)
    anim = viewer.play(result, fps=20)
    idx = viewer.played_indices
    _, _, marker = track(anim, viewer, f"{viewer.name}/markers/desired", "position")
    np.testing.assert_allclose(marker, result.diagnostics["x_d_1"][idx])
    tree = viewer.recorder.tree["meshcat"][viewer.name]["paths"]
    assert tree["desired"].object is not None and tree["actual"].object is not None
    # explicit or no desired path
    plain = RobotViewer(model)
    plain.play(result, desired=None, actual_frame=None)
    assert "paths" not in plain.recorder.tree["meshcat"][plain.name]
    with pytest.raises(ShapeError):
        plain.play(result, desired=np.zeros((3, 3)))


# ----------------------------------------------------------------------------- export
def decoded_commands(page: str) -> list[dict]:
    (blobs,) = re.findall(r"var commands = (\[.*?\]);", page, flags=re.S)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in json.loads(blobs)]


def test_static_html_is_self_contained(model, tmp_path):
    viewer = RobotViewer(model)
    viewer.display(model.neutral())
    page = viewer.save_html(tmp_path / "scene.html").read_text()
    assert "MeshCat.Viewer" in page and page.count("<script") == 2
    # nothing is fetched: no src/href attributes, no URLs but XML namespaces in the viewer JS
    assert not re.search(r"""<(script|link|img)[^>]+(src|href)=""", page)
    urls = set(re.findall(r"https?://[\w./-]+", page))
    assert all(u.startswith("http://www.w3.org/") for u in urls), urls
    commands = decoded_commands(page)
    objects = [c["path"] for c in commands if c["type"] == "set_object"]
    assert sum("/visuals/" in p for p in objects) == 9  # the Eelume's nine cylinders
    assert sum("/thrusters/" in p for p in objects) == 2 * 7  # shaft and head per thruster


def test_skeleton_geometry_for_a_fixed_base_arm():
    import example_robot_data as erd

    from eelume.viz.viewer import skeleton_geometry

    panda = erd.load("panda").model
    geom = skeleton_geometry(panda)
    assert geom.ngeoms >= panda.njoints - 1
    viewer = RobotViewer(panda, "skeleton", frames=["panda_hand"])
    viewer.display(pin.neutral(panda))
    assert viewer.arrow_nodes == []
    pts = viewer.geometry_points()
    assert np.ptp(pts[:, 2]) > 0.5  # the arm stands up


def test_viewer_errors(model):
    viewer = RobotViewer(model)
    with pytest.raises(ShapeError):
        viewer.display(np.zeros(3))
    bad = model.neutral()
    bad[0] = np.nan
    with pytest.raises(StateError):
        viewer.display(bad)
    with pytest.raises(VisualizationError, match="no frame"):
        RobotViewer(model, frames=["nope"])
    with pytest.raises(VisualizationError, match="no visual geometry"):
        RobotViewer(pin.buildSampleModelManipulator())
    with pytest.raises(VisualizationError, match="not found"):
        RobotViewer(model, "/nonexistent/robot.urdf")


# ----------------------------------------------------------------------------- replay errors
def test_replay_missing_or_corrupt_file_is_a_clear_error(tmp_path, model):
    with pytest.raises(ResultFileError, match=r"not found: .*missing\.npz"):
        replay(tmp_path / "missing.npz", html=tmp_path / "x.html")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"this is not an npz file")
    with pytest.raises(ResultFileError, match="garbage.npz"):
        replay(garbage, html=tmp_path / "x.html")
    good = synthetic_result(model, np.linspace(0, 1, 11)).save(tmp_path / "good.npz")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ResultFileError, match="truncated.npz"):
        replay(truncated, html=tmp_path / "x.html")
    # a readable file lacking an array
    lacking = tmp_path / "lacking.npz"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(lacking, "w") as dst:
        for item in src.namelist():
            if item != "q.npy":
                dst.writestr(item, src.read(item))
    with pytest.raises(ResultFileError, match="lacks"):
        replay(lacking, html=tmp_path / "x.html")
    assert not (tmp_path / "x.html").exists()


def test_replay_result_that_does_not_fit_the_model(tmp_path, model):
    result = synthetic_result(model, np.linspace(0, 1, 11))
    wrong = SimulationResult(**{**result.__dict__, "q": result.q[:, :10]})
    with pytest.raises(ResultFileError, match=r"nq = 15"):
        replay(wrong.save(tmp_path / "wrong.npz"), html=tmp_path / "x.html")
    nan = SimulationResult(**{**result.__dict__, "q": result.q.copy()})
    nan.q[4, 2] = np.nan
    with pytest.raises(ResultFileError, match="non-finite configuration at sample 4"):
        replay(nan.save(tmp_path / "nan.npz"), html=tmp_path / "x.html")
    other = SimulationResult(**{**result.__dict__, "metadata": {"model": "bluerov"}})
    with pytest.raises(ResultFileError, match="bluerov"):
        replay(other.save(tmp_path / "other.npz"), html=tmp_path / "x.html")


# ----------------------------------------------------------------------------- live
class _Hold:
    """A stand-in controller: constant joint torques, one diagnostic."""

    def __init__(self, nv):
        self.tau = np.zeros(nv)
        self.tau[6:] = 2.0
        self.calls = 0

    def command(self, t, q, v):
        self.calls += 1
        return self.tau

    def diagnostics(self):
        return {"calls": np.array(self.calls)}


def test_live_view_follows_a_simulation_without_changing_it(model):
    plain = Simulator(model, _Hold(model.nv), dt=0.01).run(model.neutral(), np.zeros(14), 0.3)
    viewer = RobotViewer(model)
    sim = Simulator(model, None, dt=0.01)
    live = LiveView(viewer, period=0.05, allocator=sim.allocator)
    sim.controller = live.wrap(_Hold(model.nv))
    followed = sim.run(model.neutral(), np.zeros(14), 0.3)
    np.testing.assert_array_equal(followed.q, plain.q)
    np.testing.assert_array_equal(followed.diagnostics["calls"], plain.diagnostics["calls"])
    assert live.frames == 7  # t = 0, 0.05, ..., 0.3
    np.testing.assert_allclose(viewer.q, followed.q[-1])
    np.testing.assert_allclose(viewer.u, followed.u[-1, :7], atol=1e-9)


def test_live_replay_starts_and_stops_a_local_server(model, tmp_path):
    """replay() without html: a local meshcat server (127.0.0.1) gets the scene and the
    animation; close() stops it."""
    path = synthetic_result(model, np.linspace(0.0, 1.0, 31)).save(tmp_path / "run.npz")
    viewer = replay(path)
    try:
        assert isinstance(viewer, RobotViewer)
        assert viewer.url().startswith("http://127.0.0.1:")
        assert RobotViewer(model).url() is None
        page = viewer.window.get_scene()  # the server's own export: the scene went there
        assert page.count("handle_command_bytearray") >= 9 + 2 * 7 + 1
        assert viewer.vis.static_html() == viewer.html()  # the offline copy
        proc = viewer.window.server_proc
    finally:
        viewer.close()
    assert proc.poll() is not None
    viewer.close()  # idempotent
