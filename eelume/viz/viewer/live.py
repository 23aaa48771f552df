"""The live side of the viewer: a meshcat server's window, and a running simulation followed.

* :func:`open_window`: the ``meshcat.visualizer.ViewerWindow`` of a server, started here (its
  web page on 127.0.0.1 by default, :mod:`eelume.viz.meshcat_server`) or given by its ZMQ
  address and checked to answer within :data:`ZMQ_TIMEOUT` seconds; :func:`close_window`
  closes it and stops the server it started;
* :class:`LiveView`: wraps a controller so that the simulation it runs in is drawn every
  ``period`` seconds of simulated time, optionally at a multiple of wall-clock speed.
"""

from __future__ import annotations

import math
import re
import time
from typing import TYPE_CHECKING, Any

import meshcat
import numpy as np

from eelume.errors import ServerError, VisualizationError
from eelume.extras import require_extra

if TYPE_CHECKING:
    from eelume.viz.viewer.scene import RobotViewer

__all__ = ["ZMQ_TIMEOUT", "LiveView", "close_window", "open_window"]

#: Seconds to wait for a meshcat server given by ``zmq_url`` to answer.
ZMQ_TIMEOUT = 5.0
_ZMQ_URL = re.compile(r"tcp://(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):\d{1,5}")


def open_window(zmq_url: str | None, host: str) -> Any:
    """A meshcat ViewerWindow: of the server at ``zmq_url`` (checked to answer), or of a
    server started here with its web page on ``host``."""
    require_extra("viz", "a live meshcat window", ("zmq",))
    import zmq

    from eelume.viz import meshcat_server

    window = meshcat.visualizer.ViewerWindow.__new__(meshcat.visualizer.ViewerWindow)
    if zmq_url is None:
        try:
            window.server_proc, window.zmq_url, window.web_url = meshcat_server.start(host)
        except RuntimeError as exc:
            raise ServerError(f"--host {host}: {exc}") from exc
    else:
        if not _ZMQ_URL.fullmatch(zmq_url):
            raise ServerError(
                f"--zmq-url must be the ZMQ address of a meshcat server, tcp://HOST:PORT (e.g. "
                f"tcp://127.0.0.1:6000), got {zmq_url!r}"
            )
        probe = window.context.socket(zmq.REQ)
        probe.setsockopt(zmq.LINGER, 0)
        try:
            probe.connect(zmq_url)
            probe.send(b"url")
            if not probe.poll(int(ZMQ_TIMEOUT * 1000)):
                raise ServerError(
                    f"--zmq-url {zmq_url}: no meshcat server answers there within "
                    f"{ZMQ_TIMEOUT:g} s (start one with meshcat-server, or omit --zmq-url)"
                )
            window.web_url = probe.recv().decode("utf-8", "replace")
        except zmq.ZMQError as exc:
            raise ServerError(f"--zmq-url {zmq_url}: {exc}") from exc
        finally:
            probe.close(linger=0)
        window.server_proc, window.zmq_url = None, zmq_url
    window.connect_zmq()
    return window


def close_window(window: Any) -> None:
    """Close a meshcat ViewerWindow's socket and kill the server it started (if any)."""
    socket = getattr(window, "zmq_socket", None)
    if socket is not None:
        socket.close(linger=0)
    proc = getattr(window, "server_proc", None)
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.wait()


class LiveView:
    """Follow a running simulation in a (live) viewer: wrap its controller.

    ``sim = Simulator(plant, LiveView(viewer).wrap(controller), ...)``: every ``period`` seconds
    of simulated time the wrapper shows the state the controller is called with. ``allocator``
    (e.g. ``sim.allocator``) also draws the thrusts it allocates for the controller's tau;
    ``realtime``: slow the simulation down to ``realtime`` x wall-clock speed (None: as fast as
    it runs).
    """

    def __init__(
        self,
        viewer: RobotViewer,
        *,
        period: float = 0.04,
        realtime: float | None = None,
        allocator: Any = None,
    ) -> None:
        if not (math.isfinite(period) and period > 0):
            raise VisualizationError(f"period must be a positive number of seconds, got {period}")
        self.viewer = viewer
        self.period = float(period)
        self.realtime = realtime
        self.allocator = allocator
        self.frames = 0
        self._next = -math.inf
        self._wall0: float | None = None
        self._t0 = 0.0

    def update(self, t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray | None = None) -> bool:
        """Show (q, thrusts of tau) if ``period`` has elapsed since the last frame; returns
        whether it drew."""
        if t + 1e-9 < self._next:
            return False
        self._next = t + self.period
        u = None
        vehicle = self.viewer.vehicle
        if self.allocator is not None and tau is not None and vehicle is not None:
            u = self.allocator.allocate(vehicle.terms(q, v).B, np.asarray(tau)).u_sat
        self.viewer.display(q, u, fit=self.frames == 0)
        self.frames += 1
        if self.realtime:
            now = time.perf_counter()
            if self._wall0 is None:
                self._wall0, self._t0 = now, t
            ahead = (t - self._t0) / self.realtime - (now - self._wall0)
            if ahead > 0:
                time.sleep(ahead)
        return True

    def wrap(self, controller: Any) -> _LiveController:
        """The controller, drawing the states it is evaluated at (diagnostics passed through)."""
        return _LiveController(controller, self)


class _LiveController:
    def __init__(self, controller: Any, live: LiveView) -> None:
        self.controller = controller
        self.live = live

    def command(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        tau = self.controller.command(t, q, v)
        self.live.update(t, q, v, tau)
        return tau

    def diagnostics(self) -> dict[str, np.ndarray]:
        get = getattr(self.controller, "diagnostics", None)
        return dict(get()) if callable(get) else {}

    def __getattr__(self, name: str) -> Any:
        return getattr(self.controller, name)
