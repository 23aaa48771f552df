"""Meshcat browser visualisation on Pinocchio's ``MeshcatVisualizer`` and the URDF's own geometry.

What it shows (the Eelume's URDF has cylinders only: no mesh files, no network):

* a configuration q (:meth:`RobotViewer.display`);
* a saved :class:`~eelume.sim.result.SimulationResult` played back as a meshcat animation whose key
  frames sit at the result's own time stamps (scrubbable with the viewer's "Animations" controls,
  :meth:`RobotViewer.play`);
* each thruster's force as an arrow along the thruster frame's x axis (the thrust direction),
  of length ``arrow_scale * u_j`` metres (signed: a negative thrust points backwards);
* each contact force a result logged (``contact_<name>`` and ``contact_<name>_point``, from
  :class:`eelume.sim.contact.Interaction`) as an arrow at its point of application, along the
  force on the robot, ``CONTACT_ARROW_SCALE`` metres per newton (:func:`contact_forces`);
* the end-effector's desired path (the ``x_d`` the controller logged for the position level) and
  actual path, a marker on the desired point, and axis triads on the task frames;
* a replay is decimated to about ``fps`` key frames per second; its page then says so, and by
  how much the thrusts varied between key frames, which the arrows (the thrust of the sample
  shown) cannot show (:func:`decimation_note`);
* optionally a running simulation, live (:class:`LiveView`).

Offline first: a :class:`RobotViewer` records every meshcat command in memory
(:class:`SceneRecorder`), so a scene or a replay is exported as ONE self-contained HTML file
(meshcat's viewer JavaScript embedded, the scene decoded synchronously in the page) without any
server (:meth:`RobotViewer.save_html`). :meth:`RobotViewer.connect` additionally mirrors the scene
to a meshcat server (a local one it starts, or ``zmq_url``) for a live browser tab.

:func:`replay` is what ``eelume replay RESULT [--html OUT]`` runs.

The package holds one concept per module: the offline window (:mod:`.recorder`), the scene of
one robot (:mod:`.scene`), the live server window and the live view (:mod:`.live`), and the
replay of a saved result (:mod:`.replay`). It needs the ``viz`` extra; importing it without
meshcat raises :class:`~eelume.errors.MissingExtraError` naming that extra.
"""

from eelume.errors import VisualizationError
from eelume.extras import require_extra

require_extra("viz", "the meshcat viewer (eelume.viz.viewer)", ("meshcat", "umsgpack"))

from eelume.viz.viewer.live import ZMQ_TIMEOUT, LiveView  # noqa: E402
from eelume.viz.viewer.recorder import SceneRecorder  # noqa: E402
from eelume.viz.viewer.replay import REPLAY_NORM_TOLERANCE, replay  # noqa: E402
from eelume.viz.viewer.scene import (  # noqa: E402
    ARROW_SCALE,
    CONTACT_ARROW_SCALE,
    DEFAULT_FPS,
    RobotViewer,
    contact_forces,
    decimation_note,
    open_viewer,
    playback_indices,
    skeleton_geometry,
    task_frames,
)

__all__ = [
    "ARROW_SCALE",
    "CONTACT_ARROW_SCALE",
    "DEFAULT_FPS",
    "REPLAY_NORM_TOLERANCE",
    "ZMQ_TIMEOUT",
    "LiveView",
    "RobotViewer",
    "SceneRecorder",
    "VisualizationError",
    "contact_forces",
    "decimation_note",
    "open_viewer",
    "playback_indices",
    "replay",
    "skeleton_geometry",
    "task_frames",
]
