"""The meshcat scene of one robot: :class:`RobotViewer` (configurations, replays, thrust and
contact arrows, paths, task frames) and the helpers it draws with.

Every scene is recorded offline (:class:`~eelume.viz.viewer.recorder.SceneRecorder`) and may be
mirrored to a live meshcat server (:meth:`RobotViewer.connect`,
:mod:`eelume.viz.viewer.live`). A replay (:meth:`RobotViewer.play`) is a meshcat animation
whose key frames sit at the result's own time stamps, about ``fps`` per second; a decimated
replay's page says what the key frames hide (:func:`decimation_note`).
"""

from __future__ import annotations

import functools
import html as html_lib
import logging
import math
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import meshcat
import meshcat.geometry as mg
import numpy as np
import pinocchio as pin
from meshcat.animation import Animation, AnimationClip, AnimationTrack
from pinocchio.visualize import MeshcatVisualizer

from eelume.errors import OutputError, ShapeError, StateError, VisualizationError
from eelume.extras import require_extra
from eelume.model.robot import EELUME_URDF
from eelume.model.vehicle import VehicleModel
from eelume.outputs import check_output, write_text_atomic
from eelume.sim.result import SimulationResult
from eelume.viz.meshcat_server import LOOPBACK
from eelume.viz.viewer.live import close_window, open_window
from eelume.viz.viewer.recorder import SceneRecorder

__all__ = [
    "ACTUAL_COLOR",
    "ARROW_SCALE",
    "CONTACT_ARROW_SCALE",
    "CONTACT_COLOR",
    "DEFAULT_FPS",
    "DESIRED_COLOR",
    "THRUST_COLOR",
    "RobotViewer",
    "contact_forces",
    "decimation_note",
    "open_viewer",
    "playback_indices",
    "skeleton_geometry",
    "task_frames",
]

ARROW_SCALE = 0.01
"""Default thrust-arrow length per newton [m/N]: the Eelume's 60 N limit draws a 0.6 m arrow."""

DEFAULT_FPS = 30.0
"""Default key-frame rate of a replay [1/s] (the result is sampled at about this rate; every key
frame keeps the exact time stamp of the sample it shows)."""

CONTACT_ARROW_SCALE = 0.05
"""Contact-force arrow length per newton [m/N] (a 10 N push draws a 0.5 m arrow)."""

THRUST_COLOR = 0xE8400C
CONTACT_COLOR = 0xC010C0
DESIRED_COLOR = 0x18B040
ACTUAL_COLOR = 0x1060E0
MIN_ARROW = 1e-6  # |length| of a zero-thrust arrow [m]: keeps the transform invertible
ARROW_FULL_WIDTH = 0.15  # arrows shorter than this [m] are drawn thinner

_log = logging.getLogger(__name__)


def skeleton_geometry(model: pin.Model, radius: float = 0.03) -> pin.GeometryModel:
    """A light stick figure of any model: a cylinder from every joint to its parent joint, a
    sphere on every joint, and a stick from every leaf joint to the farthest frame it carries
    (e.g. a hand). No mesh files: for robots whose meshes are too heavy to embed."""
    import coal

    geom = pin.GeometryModel()

    def stick(name: str, joint: int, offset: np.ndarray) -> None:
        length = float(np.linalg.norm(offset))
        if length < 1e-6:
            return
        z_to = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), offset / length)
        obj = pin.GeometryObject(
            name,
            joint,
            pin.SE3(z_to.toRotationMatrix(), 0.5 * offset),
            coal.Cylinder(radius, length),
        )
        obj.meshColor = np.array([0.95, 0.75, 0.1, 1.0])
        geom.addGeometryObject(obj)

    has_child = {model.parents[j] for j in range(1, model.njoints)}
    for j in range(1, model.njoints):
        sphere = pin.GeometryObject(
            f"joint_{model.names[j]}", j, pin.SE3.Identity(), coal.Sphere(1.2 * radius)
        )
        sphere.meshColor = np.array([0.25, 0.25, 0.3, 1.0])
        geom.addGeometryObject(sphere)
        stick(
            f"link_{model.names[j]}",
            model.parents[j],
            np.asarray(model.jointPlacements[j].translation),
        )
        if j not in has_child:
            carried = [
                np.asarray(f.placement.translation) for f in model.frames if f.parentJoint == j
            ]
            if carried:
                tip = max(carried, key=lambda p: float(np.linalg.norm(p)))
                stick(f"tip_{model.names[j]}", j, tip)
    return geom


def _visual_model(model: pin.Model, visual: Any) -> pin.GeometryModel:
    if isinstance(visual, pin.GeometryModel):
        return visual
    if isinstance(visual, str) and visual == "skeleton":
        return skeleton_geometry(model)
    if visual is None:
        if model.name != "eelume":
            raise VisualizationError(
                f"no visual geometry for model {model.name!r}: pass visual_model= (a "
                "pinocchio.GeometryModel, a URDF path, or 'skeleton')"
            )
        visual = EELUME_URDF
    urdf = Path(visual)
    if not urdf.is_file():
        raise VisualizationError(f"visual_model: URDF file not found: {urdf}")
    try:
        return pin.buildGeomFromUrdf(
            model, str(urdf), pin.GeometryType.VISUAL, package_dirs=[str(urdf.parent)]
        )
    except (RuntimeError, ValueError) as exc:
        raise VisualizationError(f"visual_model: cannot build geometry from {urdf}: {exc}") from exc


def task_frames(stack: Any) -> list[str]:
    """Names of the frames a task stack refers to (frame position / orientation tasks)."""
    names: list[str] = []
    for task in getattr(stack, "tasks", ()):
        frame = getattr(task, "frame", None)
        if isinstance(frame, str) and frame not in names:
            names.append(frame)
    return names


def playback_indices(t: np.ndarray, fps: float | None) -> np.ndarray:
    """Indices of the samples a replay at ``fps`` key frames per second shows: the sample nearest
    to every multiple of 1/fps after t[0], the first and the last; all samples when
    ``fps`` is None or the result is coarser than that."""
    t = np.asarray(t, dtype=float)
    n = len(t)
    if n == 0:
        raise VisualizationError("the result has no samples")
    if fps is None or n == 1:
        return np.arange(n)
    if not (math.isfinite(fps) and fps > 0):
        raise VisualizationError(f"fps must be a positive number, got {fps}")
    span = t[-1] - t[0]
    grid = t[0] + np.arange(math.floor(span * fps + 1e-9) + 1) / fps
    right = np.clip(np.searchsorted(t, grid), 1, n - 1)
    left = right - 1
    nearest = np.where(np.abs(t[left] - grid) <= np.abs(t[right] - grid), left, right)
    return np.unique(np.concatenate([[0], nearest, [n - 1]]))


def decimation_note(
    t: np.ndarray,
    idx: np.ndarray,
    thrust: np.ndarray | None = None,
    band: tuple[np.ndarray, np.ndarray] | None = None,
    log_every: int = 1,
) -> str | None:
    """What a replay showing only the samples ``idx`` of time stamps ``t`` [s] leaves out, in one
    sentence for its page, or None if every simulated step is shown. ``thrust`` (N, n) [N]: the
    arrows' thrusts; the sentence gives the largest range (max - min) of one thruster over the
    samples from one key frame to the next, which the arrows (the thrust of the key frame's
    sample) do not show: a thrust chattering faster than the key frames is not seen in the
    arrows. A decimated log (``log_every`` = m > 1 steps per logged sample) is said so too, and
    ``band`` = (low, high) (N, n), the thrusts' extremes over each sample's interval of steps
    (``SimulationResult.low`` / ``high``), counts in the range."""
    n = len(t)
    every_step = log_every <= 1
    if len(idx) >= n and every_step:
        return None
    span = float(t[-1] - t[0])
    rate = (len(idx) - 1) / span if span > 0 else float("nan")
    parts = []
    if len(idx) < n:
        parts.append(
            f"Decimated replay: {len(idx)} key frames of {n} samples (about {rate:.3g} per "
            f"second, 1 in {n / len(idx):.0f} samples shown)."
        )
    if not every_step:
        parts.append(
            f"The result logged one sample every {log_every} simulated steps (its log period)."
        )
    if thrust is not None and thrust.size and (len(idx) > 1 or not every_step):
        lo_rows, hi_rows = band if band is not None else (thrust, thrust)
        starts = idx[:-1] if len(idx) > 1 else idx
        hi = np.maximum.reduceat(hi_rows, starts, axis=0)
        lo = np.minimum.reduceat(lo_rows, starts, axis=0)
        worst = float(np.max(hi - lo))
        parts.append(
            "The thrust arrows show the thrust of each key frame's sample; between two key "
            f"frames a thrust varied by up to {worst:.3g} N, which the arrows do not show."
        )
    return " ".join(parts)


def _quat(R: np.ndarray) -> list[float]:
    """three.js quaternion [x, y, z, w] of a rotation matrix."""
    return [float(c) for c in pin.Quaternion(np.asarray(R)).coeffs()]


def _x_to(direction: np.ndarray) -> np.ndarray:
    """A rotation whose x axis is ``direction`` (any unit 3-vector; identity for a zero one)."""
    n = float(np.linalg.norm(direction))
    if not n > 0:
        return np.eye(3)
    x = np.asarray(direction, dtype=float) / n
    helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(helper, x)
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


def contact_forces(result: SimulationResult) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The contact forces a result logged (:class:`eelume.sim.contact.Interaction`): name ->
    (forces (N, 3) [N, world], points of application (N, 3) [m, world])."""
    out = {}
    for key, value in result.diagnostics.items():
        point = f"{key}_point"
        if key.startswith("contact_") and point in result.diagnostics:
            W, P = np.asarray(value, dtype=float), np.asarray(result.diagnostics[point], float)
            if W.ndim == 2 and W.shape[1] == 6 and P.shape == (len(W), 3):
                out[key.removeprefix("contact_")] = (W[:, :3], P)
    return out


#: Animation tracks being built: node -> property -> (JS type, one value per key frame).
Tracks = dict[str, dict[str, tuple[str, list]]]


def _append_key(tracks: Tracks, node: str, prop: str, jstype: str, value: list[float]) -> None:
    """Append one key frame's ``value`` of ``node``'s ``prop`` to ``tracks``."""
    tracks.setdefault(node, {}).setdefault(prop, (jstype, []))[1].append(value)


def _arrow_scale(u: float, scale: float) -> list[float]:
    """Scale [x, y, z] of a unit arrow for thrust u: x the signed length ``scale * u`` [m];
    arrows shorter than ARROW_FULL_WIDTH get proportionally thinner (a zero thrust vanishes)."""
    length = scale * float(u)
    if abs(length) < MIN_ARROW:
        length = MIN_ARROW if length >= 0 else -MIN_ARROW
    width = min(1.0, abs(length) / ARROW_FULL_WIDTH)
    return [length, width, width]


class RobotViewer:
    """A meshcat scene of one robot with thrust arrows, paths and task frames.

    Parameters
    ----------
    model:
        a :class:`~eelume.model.VehicleModel` (its thrusters get arrows) or a ``pinocchio.Model``.
    visual_model:
        ``pinocchio.GeometryModel``, a URDF path, or ``"skeleton"`` (:func:`skeleton_geometry`);
        default: the Eelume URDF for the model named ``eelume``.
    frames:
        frames to draw axis triads on: names, or a task stack (:func:`task_frames`); default the
        ``end_effector`` frame if the model has one.
    arrow_scale:
        thrust-arrow length per newton [m/N].
    window:
        a meshcat window to mirror the scene to (see :meth:`connect`); None: offline only.
    frame_size:
        length of the task frames' axes [m].
    view_direction:
        from where the automatic camera looks at the robot (world vector, z up).
    """

    def __init__(
        self,
        model: VehicleModel | pin.Model,
        visual_model: Any = None,
        *,
        frames: Iterable[str] | Any = None,
        arrow_scale: float = ARROW_SCALE,
        name: str | None = None,
        window: Any = None,
        frame_size: float = 0.25,
        view_direction: Sequence[float] = (0.35, -0.75, 0.9),
    ) -> None:
        if isinstance(model, VehicleModel):
            self.vehicle: VehicleModel | None = model
            pmodel = model.model
        elif isinstance(model, pin.Model):
            self.vehicle = None
            pmodel = model
        else:
            raise VisualizationError(
                f"RobotViewer: model must be a VehicleModel or pinocchio.Model, got "
                f"{type(model).__name__}"
            )
        if not (math.isfinite(arrow_scale) and arrow_scale > 0):
            raise VisualizationError(f"arrow_scale must be a positive number, got {arrow_scale}")
        self.model = pmodel
        self.data = pmodel.createData()
        self.visual_model = _visual_model(pmodel, visual_model)
        self.visual_data = self.visual_model.createData()
        self.arrow_scale = float(arrow_scale)
        self.view_direction = tuple(float(c) for c in view_direction)
        self.name = name or pmodel.name or "robot"
        self.recorder = SceneRecorder(tee=window)
        self.window = window
        self.vis = meshcat.Visualizer(window=self.recorder)
        self.viz = MeshcatVisualizer(
            pmodel, None, self.visual_model, data=self.data, visual_data=self.visual_data
        )
        self.viz.initViewer(viewer=self.vis)
        self.viz.loadViewerModel(rootNodeName=self.name)
        self.visual_nodes = [
            self.viz.getViewerNodeName(g, pin.GeometryType.VISUAL)
            for g in self.visual_model.geometryObjects
        ]

        if self.vehicle is not None:
            self.thruster_names = tuple(self.vehicle.thruster_names)
            self.thruster_ids = list(self.vehicle.thruster_frame_ids)
        else:
            self.thruster_names, self.thruster_ids = (), []
        self.arrow_nodes = [f"{self.name}/thrusters/{n}" for n in self.thruster_names]
        for node in self.arrow_nodes:
            self._make_arrow(node)

        if frames is None:
            frames = ["end_effector"] if pmodel.existFrame("end_effector") else []
        elif isinstance(frames, str):
            frames = [frames]
        elif hasattr(frames, "tasks"):
            frames = task_frames(frames)
        self.frame_names = list(frames)
        for f in self.frame_names:
            if not pmodel.existFrame(f):
                raise VisualizationError(f"frames: {f!r} is no frame of model {pmodel.name!r}")
        self.frame_ids = [pmodel.getFrameId(f) for f in self.frame_names]
        # not under NAME/frames: pinocchio hides that group
        self.frame_nodes = [f"{self.name}/task_frames/{f}" for f in self.frame_names]
        for node in self.frame_nodes:
            self.vis[node].set_object(mg.triad(frame_size))
        self.q: np.ndarray | None = None
        self.u: np.ndarray | None = None
        self.animation: Animation | None = None
        self.replay_note: str | None = None  # set by play(): what a decimated replay hides

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def connect(
        cls,
        model: VehicleModel | pin.Model,
        *,
        zmq_url: str | None = None,
        open: bool = False,
        host: str = LOOPBACK,
        **kw,
    ) -> RobotViewer:
        """A viewer mirrored to a meshcat server for a live browser tab: ``zmq_url`` of a running
        ``meshcat-server`` (ServerError if it is no ``tcp://HOST:PORT`` or no server answers
        within :data:`~eelume.viz.viewer.live.ZMQ_TIMEOUT`), or None to start a local one
        (:mod:`eelume.viz.meshcat_server`: its web page on ``host``, default 127.0.0.1, this
        machine only; killed by :meth:`close` or at exit). ``open``: open the page in the
        default browser. The scene stays exportable."""
        window = open_window(zmq_url, host)
        try:
            viewer = cls(model, window=window, **kw)
        except BaseException:
            close_window(window)
            raise
        if open:
            window.open()
        return viewer

    def url(self) -> str | None:
        """The web URL of the live server (None for an offline viewer), as meshcat's
        ``Visualizer.url()``."""
        return getattr(self.window, "web_url", None)

    def close(self) -> None:
        """Disconnect from the server and stop it if this viewer started it."""
        window, self.window, self.recorder.tee = self.window, None, None
        if window is not None:
            close_window(window)

    def __enter__(self) -> RobotViewer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def serve_forever(self, poll: float = 0.5) -> None:
        """Keep a live viewer's server up until Ctrl-C (for command-line use), then close."""
        if self.window is None:
            raise VisualizationError("serve_forever: this viewer is offline (use connect())")
        print(f"meshcat viewer at {self.url()} (Ctrl-C to quit)", flush=True)
        try:
            while True:
                time.sleep(poll)
        except KeyboardInterrupt:
            pass
        finally:
            self.close()

    # ------------------------------------------------------------------ scene objects
    def _make_arrow(self, node: str, color: int = THRUST_COLOR) -> None:
        """A unit arrow along +x of its node (shaft 0.75, head 0.25); the node's x scale is
        the signed arrow length."""
        material = mg.MeshPhongMaterial(color=color)
        to_x = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # three's y -> x
        for part, geometry, centre in (
            ("shaft", mg.Cylinder(0.75, radius=0.018), 0.375),
            ("head", mg.Cylinder(0.25, radiusTop=0.0, radiusBottom=0.045), 0.875),
        ):
            T = np.eye(4)
            T[:3, :3] = to_x
            T[0, 3] = centre
            self.vis[f"{node}/{part}"].set_object(geometry, material)
            self.vis[f"{node}/{part}"].set_transform(T)

    def add_path(self, name: str, points: np.ndarray, color: int = ACTUAL_COLOR) -> None:
        """A polyline through ``points`` (N, 3) [m, world], shown as ``paths/name``."""
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
            raise ShapeError(f"add_path {name!r}: points must be (N >= 2, 3), got {pts.shape}")
        self.vis[f"{self.name}/paths/{name}"].set_object(
            mg.Line(
                mg.PointsGeometry(pts.T.astype(np.float32)),
                mg.LineBasicMaterial(color=color, linewidth=2),
            )
        )

    def add_marker(self, name: str, position: np.ndarray, color: int = DESIRED_COLOR) -> str:
        """A small sphere at ``position`` [m]; returns its node (animated by :meth:`play`)."""
        node = f"{self.name}/markers/{name}"
        self.vis[node].set_object(mg.Sphere(0.045), mg.MeshPhongMaterial(color=color))
        T = np.eye(4)
        T[:3, 3] = np.asarray(position, dtype=float)
        self.vis[node].set_transform(T)
        return node

    def set_camera(self, target: Sequence[float], eye: Sequence[float]) -> None:
        """Look at ``target`` from ``eye`` (world coordinates, z up) [m].

        meshcat 0.3's orbit camera always looks at the origin of the three.js scene, so the
        scene content (``/meshcat``, the grid and the world axes, alike) is shifted by -target;
        the picture is that of a camera aimed at ``target``."""
        target_w = np.asarray(target, dtype=float)
        offset = np.asarray(eye, dtype=float) - target_w
        T = np.eye(4)
        T[:3, 3] = -target_w
        for node in ("/meshcat", "/Grid", "/Axes"):
            self.vis[node].set_transform(T)
        # the camera lives in meshcat's y-up "rotated" frame: (x, z, -y)
        self.vis["/Cameras/default/rotated/<object>"].set_property(
            "position", [float(offset[0]), float(offset[2]), float(-offset[1])]
        )

    def fit_camera(self, points: np.ndarray, direction: Sequence[float] | None = None) -> None:
        """Frame the points (N, 3) [m]: look at their bounding-box centre from ``direction``
        (default: the viewer's ``view_direction``)."""
        if direction is None:
            direction = self.view_direction
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre = 0.5 * (lo + hi)
        radius = max(0.5 * float(np.linalg.norm(hi - lo)), 0.3)
        d = np.asarray(direction, dtype=float)
        d = d / np.linalg.norm(d)
        # meshcat's camera: 75 deg vertical field of view; a little margin
        self.set_camera(centre, centre + d * radius / math.sin(math.radians(37.5)) * 1.05)

    # ------------------------------------------------------------------ kinematics
    def _check_q(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.model.nq,):
            raise ShapeError(f"q must have shape ({self.model.nq},), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise StateError("q has non-finite entries")
        return q

    def _check_u(self, u: np.ndarray | None) -> np.ndarray | None:
        if u is None:
            return None
        u = np.asarray(u, dtype=float).ravel()
        n = len(self.thruster_names)
        if self.vehicle is not None and u.size == self.vehicle.n_u:
            u = u[:n]
        if u.shape != (n,):
            raise ShapeError(
                f"thrusts must have {n} entries (one per thruster {list(self.thruster_names)}) "
                f"or {getattr(self.vehicle, 'n_u', n)} (all actuators), got {u.size}"
            )
        return u

    def _kinematics(self, q: np.ndarray) -> None:
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        pin.updateGeometryPlacements(self.model, self.data, self.visual_model, self.visual_data)

    def geometry_points(self) -> np.ndarray:
        """World positions of the visual geometries and tracked frames at the last kinematics,
        with the cylinder ends (for camera fitting)."""
        pts = []
        for g, M in zip(self.visual_model.geometryObjects, self.visual_data.oMg, strict=True):
            geom = g.geometry
            half = getattr(geom, "halfLength", 0.0)
            pts.append(M.translation)
            if half:
                pts.append(M.translation + half * M.rotation[:, 2])
                pts.append(M.translation - half * M.rotation[:, 2])
        pts.extend(self.data.oMf[f].translation for f in self.frame_ids)
        return np.array(pts)

    def arrow_lengths(self, u: np.ndarray) -> np.ndarray:
        """Signed arrow lengths [m] of thrusts ``u`` [N]: ``arrow_scale * u``."""
        return self.arrow_scale * np.asarray(u, dtype=float)

    # ------------------------------------------------------------------ display
    def display(self, q: np.ndarray, u: np.ndarray | None = None, *, fit: bool = True) -> None:
        """Show configuration q; ``u`` thrusts [N] (or all actuator commands) draw the arrows;
        ``fit`` points the camera at the robot."""
        q = self._check_q(q)
        u = self._check_u(u)
        self._kinematics(q)
        self.viz.display(q)
        for node, f in zip(self.frame_nodes, self.frame_ids, strict=True):
            self.vis[node].set_transform(self.data.oMf[f].homogeneous)
        thrust = np.zeros(len(self.thruster_ids)) if u is None else u
        for node, f, value in zip(self.arrow_nodes, self.thruster_ids, thrust, strict=True):
            T = self.data.oMf[f].homogeneous.copy()
            T[:3, :3] = T[:3, :3] * np.array(_arrow_scale(value, self.arrow_scale))
            self.vis[node].set_transform(T)
        self.q, self.u = q, u
        if fit:
            self.fit_camera(self.geometry_points())

    # ------------------------------------------------------------------ replay
    def play(
        self,
        result: SimulationResult,
        *,
        fps: float | None = DEFAULT_FPS,
        desired: np.ndarray | str | None = "auto",
        actual_frame: str | None = "auto",
        autoplay: bool = True,
        repetitions: int = 1,
    ) -> Animation:
        """Load ``result`` as a meshcat animation (scrubbable; key frames at the result's own
        time stamps t_k - t_0, sampled at about ``fps``; None: every sample).

        ``desired``: (N, 3) desired end-effector positions, ``"auto"`` (the ``x_d`` logged for the
        level whose task name contains "position", if 3-D) or None. ``actual_frame``: the frame
        whose path is drawn (``"auto"``: ``end_effector`` if present). Thrust arrows follow
        the applied commands ``result.u``. Returns the meshcat Animation (also ``.animation``).
        """
        t, q_all = self._checked_motion(result)
        idx = playback_indices(t, fps)
        rate = float(fps) if fps is not None else _median_rate(t)
        keys = [float(k) for k in (t[idx] - t[0]) * rate]
        thrust = self._result_thrusts(result)
        desired = self._desired_path(result, desired)
        frame = self._actual_frame(actual_frame)
        tracks, actual, points = self._key_frames(q_all, idx, thrust, contact_forces(result), frame)
        anim = Animation(default_framerate=rate)

        key = functools.partial(_append_key, tracks)

        if desired is not None:
            node = self.add_marker("desired", desired[idx[0]])
            for k in idx:
                key(node, "position", "vector3", [float(x) for x in desired[k]])
            self.add_path("desired", desired[idx], DESIRED_COLOR)
        if frame is not None and len(actual) > 1:
            self.add_path("actual", np.array(actual), ACTUAL_COLOR)
        for node, props in tracks.items():
            clip = AnimationClip(fps=rate)
            for prop, (jstype, values) in props.items():
                clip.tracks[prop] = AnimationTrack(prop, jstype, list(keys), values)
            anim.clips[self.vis[node].path] = clip

        self.display(q_all[idx[0]], None if thrust is None else thrust[idx[0]], fit=False)
        self.fit_camera(np.concatenate(points))
        self.vis.set_animation(anim, play=autoplay, repetitions=repetitions)
        self.animation = anim
        self.played_indices = idx
        band = None
        if thrust is not None and "min/u" in result.intervals:  # a decimated log
            cols = self._thrust_columns(result)
            band = (result.low("u")[:, cols], result.high("u")[:, cols])
        log_every = int(result.metadata.get("log_every", 1))
        self.replay_note = decimation_note(t, idx, thrust, band, log_every)
        if self.replay_note:
            _log.info("%s", self.replay_note)
        return anim

    def _checked_motion(self, result: SimulationResult) -> tuple[np.ndarray, np.ndarray]:
        """(t (N,), q (N, nq)) of ``result``: ShapeError for sizes that do not fit the model,
        StateError for non-finite values."""
        q_all = np.asarray(result.q, dtype=float)
        t = np.asarray(result.t, dtype=float)
        if q_all.ndim != 2 or q_all.shape[1] != self.model.nq:
            raise ShapeError(
                f"result q has shape {q_all.shape}, model {self.model.name!r} needs (N, "
                f"{self.model.nq})"
            )
        if len(t) != len(q_all):
            raise ShapeError(f"result has {len(t)} time stamps and {len(q_all)} configurations")
        if not np.all(np.isfinite(q_all)) or not np.all(np.isfinite(t)):
            raise StateError("result has non-finite time stamps or configurations")
        return t, q_all

    def _key_frames(
        self,
        q_all: np.ndarray,
        idx: np.ndarray,
        thrust: np.ndarray | None,
        contacts: dict[str, tuple[np.ndarray, np.ndarray]],
        frame: int | None,
    ) -> tuple[Tracks, list[np.ndarray], list[np.ndarray]]:
        """The animation tracks of the samples ``idx`` (node -> property -> (JS type, values)):
        the visuals, the task frames, the thrust arrows (``thrust``: (N, n_thrusters), N) and
        the contact arrows (created here; ``contacts``: :func:`contact_forces`); with the world
        positions of ``frame`` (the actual path) and the geometry points of every key frame."""
        contact_nodes = {}
        for name in contacts:
            node = contact_nodes[name] = f"{self.name}/contacts/{name}"
            self._make_arrow(node, CONTACT_COLOR)
        tracks: dict[str, dict[str, tuple[str, list]]] = {}

        key = functools.partial(_append_key, tracks)

        actual, points = [], []
        for k in idx:
            self._kinematics(q_all[k])
            for node, M in zip(self.visual_nodes, self.visual_data.oMg, strict=True):
                key(node, "position", "vector3", [float(x) for x in M.translation])
                key(node, "quaternion", "quaternion", _quat(M.rotation))
            for node, f in zip(self.frame_nodes, self.frame_ids, strict=True):
                M = self.data.oMf[f]
                key(node, "position", "vector3", [float(x) for x in M.translation])
                key(node, "quaternion", "quaternion", _quat(M.rotation))
            for j, (node, f) in enumerate(zip(self.arrow_nodes, self.thruster_ids, strict=True)):
                M = self.data.oMf[f]
                value = 0.0 if thrust is None else thrust[k, j]
                key(node, "position", "vector3", [float(x) for x in M.translation])
                key(node, "quaternion", "quaternion", _quat(M.rotation))
                key(node, "scale", "vector3", _arrow_scale(value, self.arrow_scale))
            for name, (F, P) in contacts.items():  # the force on the robot, at its point
                node = contact_nodes[name]
                key(node, "position", "vector3", [float(x) for x in P[k]])
                key(node, "quaternion", "quaternion", _quat(_x_to(F[k])))
                magnitude = float(np.linalg.norm(F[k]))
                key(node, "scale", "vector3", _arrow_scale(magnitude, CONTACT_ARROW_SCALE))
            if frame is not None:
                actual.append(self.data.oMf[frame].translation.copy())
            points.append(self.geometry_points())
        return tracks, actual, points

    def _result_thrusts(self, result: SimulationResult) -> np.ndarray | None:
        cols = self._thrust_columns(result)
        return None if cols is None else np.asarray(result.u, dtype=float)[:, cols]

    def _thrust_columns(self, result: SimulationResult) -> list[int] | None:
        """The columns of ``result.u`` holding this viewer's thrusters (None: none logged)."""
        if not self.thruster_names:
            return None
        u = np.asarray(result.u, dtype=float)
        names = list(result.metadata.get("actuator_names") or [])
        if names:
            missing = [n for n in self.thruster_names if n not in names]
            if missing:
                return None  # "direct" actuation: no thrust commands were logged
            cols = [names.index(n) for n in self.thruster_names]
        elif self.vehicle is not None and u.ndim == 2 and u.shape[1] == self.vehicle.n_u:
            cols = list(range(len(self.thruster_names)))
        else:
            return None
        if u.ndim != 2 or u.shape[0] != len(result.t) or u.shape[1] <= max(cols):
            raise ShapeError(f"result u has shape {u.shape}; cannot read thrust columns {cols}")
        return cols

    def _desired_path(self, result: SimulationResult, desired: Any) -> np.ndarray | None:
        if desired is None:
            return None
        if isinstance(desired, str):
            if desired != "auto":
                raise VisualizationError(f"desired must be 'auto', None or (N, 3), got {desired!r}")
            names = list(result.metadata.get("tasks") or [])
            for i, name in enumerate(names):
                x_d = result.diagnostics.get(f"x_d_{i + 1}")
                if "position" in str(name) and x_d is not None and np.ndim(x_d) == 2:
                    if x_d.shape == (len(result.t), 3):
                        return np.asarray(x_d, dtype=float)
            return None
        arr = np.asarray(desired, dtype=float)
        if arr.shape != (len(result.t), 3):
            raise ShapeError(f"desired path must be ({len(result.t)}, 3), got {arr.shape}")
        return arr

    def _actual_frame(self, frame: str | None) -> int | None:
        if frame is None:
            return None
        if frame == "auto":
            return (
                self.model.getFrameId("end_effector")
                if self.model.existFrame("end_effector")
                else None
            )
        if not self.model.existFrame(frame):
            raise VisualizationError(f"actual_frame {frame!r} is no frame of {self.model.name!r}")
        return self.model.getFrameId(frame)

    # ------------------------------------------------------------------ export
    def html(self, title: str | None = None) -> str:
        """The current scene (and animation) as one self-contained HTML page; a decimated
        replay's page says so (:func:`decimation_note`)."""
        return self.recorder.static_html(title or self.name, note=self.replay_note)

    def save_html(self, path: str | Path, title: str | None = None) -> Path:
        """Write :meth:`html` to ``path`` (parents created; written whole, a temporary file
        renamed); returns the path. OutputError for a path that
        :func:`eelume.outputs.check_output` refuses (a directory, a file of a finished run)."""
        path = check_output(path, option="HTML output", create_parents=True)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"HTML output {path}: cannot create {path.parent}: {exc}") from exc
        return write_text_atomic(path, self.html(title))

    def show(self, height: int = 420):
        """Inline display in Jupyter: the static page in an iframe (works without a server)."""
        require_extra("viz", "RobotViewer.show (inline display in Jupyter)", ("IPython",))
        from IPython.display import HTML

        doc = html_lib.escape(self.html(), quote=True)
        return HTML(
            f'<div style="height: {int(height)}px; width: 100%; resize: vertical; '
            f'overflow: hidden"><iframe srcdoc="{doc}" style="width: 100%; height: 100%; '
            'border: none"></iframe></div>'
        )


def _median_rate(t: np.ndarray) -> float:
    if len(t) < 2:
        return DEFAULT_FPS
    return float(1.0 / np.median(np.diff(t)))


def open_viewer(
    model: VehicleModel | pin.Model | None = None,
    *,
    zmq_url: str | None = None,
    open: bool = False,
    **kw,
) -> RobotViewer:
    """A live viewer of ``model`` (default: the Eelume) on a meshcat server; see
    :meth:`RobotViewer.connect`."""
    return RobotViewer.connect(
        model if model is not None else VehicleModel.eelume(), zmq_url=zmq_url, open=open, **kw
    )
