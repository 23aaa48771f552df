"""Play back a saved simulation result: ``eelume replay RESULT [--html OUT]``.

:func:`replay` loads a :class:`~eelume.sim.result.SimulationResult`, checks that its
configurations fit the model (shape, finite, unit-norm quaternions and (cos, sin) pairs to
:data:`REPLAY_NORM_TOLERANCE`), and plays it in a :class:`~eelume.viz.viewer.scene.RobotViewer`:
written as one offline HTML page, or sent to a meshcat server.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, TypedDict, overload

import numpy as np
import pinocchio as pin

from eelume.errors import ResultFileError, ShapeError, StateError
from eelume.model.vehicle import VehicleModel
from eelume.outputs import check_output
from eelume.sim.result import SimulationResult
from eelume.viz.meshcat_server import LOOPBACK
from eelume.viz.viewer.scene import ARROW_SCALE, DEFAULT_FPS, RobotViewer

if TYPE_CHECKING:
    from typing_extensions import Unpack

__all__ = ["REPLAY_NORM_TOLERANCE", "replay"]

#: Largest |norm - 1| of a quaternion (or (cos, sin) pair) in a replayed configuration.
REPLAY_NORM_TOLERANCE = 1e-3


def _unit_norm_columns(model: pin.Model) -> list[tuple[str, slice]]:
    """The configuration entries of ``model`` that have unit norm: the quaternions of
    free-flyer and spherical joints, the (cos, sin) of continuous joints."""
    out = []
    for j in range(1, model.njoints):
        kind, i = model.joints[j].shortname(), model.idx_qs[j]
        if kind == "JointModelFreeFlyer":
            out.append((model.names[j], slice(i + 3, i + 7)))
        elif kind == "JointModelSpherical":
            out.append((model.names[j], slice(i, i + 4)))
        elif kind.startswith("JointModelRUB"):
            out.append((model.names[j], slice(i, i + 2)))
    return out


def _model_for(result: SimulationResult, path: Path, model: Any) -> VehicleModel | pin.Model:
    if model is not None:
        return model
    name = result.metadata.get("model")
    if name != "eelume":
        raise ResultFileError(
            f"{path}: the result is of model {name!r}; replay knows the built-in 'eelume' only "
            "(pass model= and visual_model= from Python)"
        )
    return VehicleModel.eelume()


class _ReplayOptions(TypedDict, total=False):
    """The keyword options of :func:`replay` besides ``html`` (its overloads' types)."""

    zmq_url: str | None
    open: bool
    host: str
    fps: float | None
    model: VehicleModel | pin.Model | None
    visual_model: Any
    arrow_scale: float


@overload
def replay(
    result_path: str | Path, *, html: str | Path, **options: Unpack[_ReplayOptions]
) -> Path: ...


@overload
def replay(
    result_path: str | Path, *, html: None = ..., **options: Unpack[_ReplayOptions]
) -> RobotViewer: ...


def replay(
    result_path: str | Path,
    *,
    html: str | Path | None = None,
    zmq_url: str | None = None,
    open: bool = False,
    host: str = LOOPBACK,
    fps: float | None = DEFAULT_FPS,
    model: VehicleModel | pin.Model | None = None,
    visual_model: Any = None,
    arrow_scale: float = ARROW_SCALE,
) -> Path | RobotViewer:
    """Play back a saved simulation result (``eelume replay RESULT [--html OUT]``).

    ``html``: write a self-contained offline HTML file there and return its path (no server is
    started). Otherwise the replay goes to a meshcat server (``zmq_url``, or a local one that is
    started, its web page on ``host``: default 127.0.0.1, this machine only) and the live
    :class:`RobotViewer` is returned; call its ``serve_forever()`` to keep the server up
    (``open``: also open the page in the browser), or ``close()``.

    A missing or corrupt file, or a result that does not fit the model, raises
    :class:`~eelume.errors.ResultFileError` naming the file.
    """
    path = Path(result_path)
    if html is not None:  # never over the result itself, nor into a finished run directory
        check_output(html, inputs=[path], option="HTML output", create_parents=True)
    result = SimulationResult.load(path)  # ResultFileError: missing / unreadable / inconsistent
    robot = _model_for(result, path, model)
    nq = robot.nq
    q = np.asarray(result.q)
    if q.ndim != 2 or q.shape[1] != nq:
        raise ResultFileError(
            f"{path}: configurations q have shape {q.shape}, model "
            f"{result.metadata.get('model')!r} has nq = {nq}"
        )
    if not np.all(np.isfinite(q)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(q), axis=1))[0])
        raise ResultFileError(
            f"{path}: non-finite configuration at sample {bad} (t = {result.t[bad]})"
        )
    pm = robot.model if isinstance(robot, VehicleModel) else robot
    for joint, columns in _unit_norm_columns(pm):
        deviation = np.abs(np.linalg.norm(q[:, columns], axis=1) - 1.0)
        if not np.all(deviation <= REPLAY_NORM_TOLERANCE):
            bad = int(np.flatnonzero(~(deviation <= REPLAY_NORM_TOLERANCE))[0])
            raise ResultFileError(
                f"{path}: q[{columns.start}:{columns.stop}] of joint {joint!r} must have unit norm "
                f"(|norm - 1| <= {REPLAY_NORM_TOLERANCE:g}); at sample {bad} (t = "
                f"{result.t[bad]}) its norm is {np.linalg.norm(q[bad, columns]):.9g}"
            )
    kw = dict(visual_model=visual_model, arrow_scale=arrow_scale)
    if html is not None:
        viewer = RobotViewer(robot, **kw)
    else:
        viewer = RobotViewer.connect(robot, zmq_url=zmq_url, open=open, host=host, **kw)
    try:
        viewer.play(result, fps=fps)
    except (ShapeError, StateError) as exc:
        viewer.close()
        raise ResultFileError(f"{path}: {exc}") from exc
    if html is None:
        return viewer
    title = f"{path.name} ({result.metadata.get('law', result.metadata.get('model', ''))})"
    return viewer.save_html(html, title=title)
