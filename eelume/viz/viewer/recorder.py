"""The offline meshcat window: a scene kept in memory and exported as one HTML page.

:class:`SceneRecorder` takes the commands meshcat sends to a window and stores them exactly like
meshcat's own server does, so :meth:`SceneRecorder.static_html` writes what a browser connected to
a server would show: ONE self-contained page (meshcat's viewer JavaScript embedded, the scene
decoded synchronously in the page), no server, no network.
"""

from __future__ import annotations

import base64
import html as html_lib
import json
from pathlib import Path
from typing import Any

import meshcat
import umsgpack
from meshcat.servers.tree import SceneTree, find_node, walk

from eelume.errors import VisualizationError

__all__ = ["VIEWER_JS", "SceneRecorder"]

#: meshcat's viewer JavaScript, embedded in every exported page.
VIEWER_JS = Path(meshcat.__file__).resolve().parent / "viewer" / "dist" / "main.min.js"


class SceneRecorder:
    """A meshcat "window" that keeps the scene tree in memory instead of talking to a server.

    It implements the ``send(command)`` interface of ``meshcat.visualizer.ViewerWindow`` and stores
    the commands exactly like meshcat's own server does (last object / transform / animation per
    node, properties in order), so :meth:`static_html` reproduces what a browser connected to a
    server would show. ``tee``: another window (a live server connection) to forward to.
    """

    def __init__(self, tee: Any = None) -> None:
        self.tree = SceneTree()
        self.animation: dict | None = None  # the last set_animation command, lowered
        self.tee = tee
        self.n_commands = 0

    # the attributes meshcat.Visualizer and pinocchio read from a window
    @property
    def web_url(self) -> str | None:
        """The web page of the mirrored meshcat server (None offline)."""
        return getattr(self.tee, "web_url", None)

    def send(self, command: Any) -> None:
        """Record a meshcat command (and forward it to a server, if connected)."""
        data = command.lower()
        kind = data["type"]
        packed = umsgpack.packb(data)
        path = [p for p in str(data.get("path", "")).split("/") if p]
        if kind == "set_animation":
            path = []
        node = find_node(self.tree, path)
        if kind == "set_object":
            node.object = packed
            node.properties = []
        elif kind == "set_transform":
            node.transform = packed
        elif kind == "set_property":
            node.properties.append(packed)
        elif kind == "set_animation":
            node.animation = packed
            self.animation = data
        elif kind == "delete":
            if path:
                find_node(self.tree, path[:-1]).pop(path[-1], None)
            else:
                self.tree = SceneTree()
        self.n_commands += 1
        if self.tee is not None:
            self.tee.send(command)

    def get_scene(self) -> str:  # meshcat.Visualizer.static_html() asks the window for this
        """The scene as one static HTML page."""
        return self.static_html()

    def get_image(self):  # pinocchio checks that the window can capture images
        """A screenshot from the connected server (an offline scene has none)."""
        if self.tee is None:
            raise VisualizationError("an offline scene cannot capture images; export HTML")
        return self.tee.get_image()

    def blobs(self) -> list[bytes]:
        """The scene as msgpack command blobs, in the order a server replays them."""
        out: list[bytes] = []
        for node in walk(self.tree):
            if node.object is not None:
                out.append(node.object)
            out.extend(node.properties)
            if node.transform is not None:
                out.append(node.transform)
            if node.animation is not None:
                out.append(node.animation)
        return out

    def static_html(self, title: str = "eelume", note: str | None = None) -> str:
        """One self-contained HTML page: meshcat's viewer JS and the scene, no network needed;
        ``note``: a line of text shown over the scene (bottom left)."""
        js = VIEWER_JS.read_text(encoding="utf-8")
        blobs = [base64.b64encode(b).decode("ascii") for b in self.blobs()]
        return _PAGE.format(
            title=html_lib.escape(title),
            note=f'<div id="eelume-note">{html_lib.escape(note)}</div>' if note else "",
            viewer_js=js.replace("</script", "<\\/script"),
            commands=json.dumps(blobs),
        )


_PAGE = """<!DOCTYPE html>
<html>
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>
body {{ margin: 0; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#eelume-note {{ position: absolute; left: 8px; bottom: 8px; max-width: 60vw; padding: 4px 8px;
  font: 13px sans-serif; background: rgba(255, 255, 255, 0.85); border-radius: 4px; }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
{note}
<script>
{viewer_js}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
(function () {{
  var commands = {commands};
  for (var k = 0; k < commands.length; k++) {{
    var raw = atob(commands[k]);
    var bytes = new Uint8Array(raw.length);
    for (var i = 0; i < raw.length; i++) bytes[i] = raw.charCodeAt(i);
    viewer.handle_command_bytearray(bytes);
  }}
}})();
</script>
</body>
</html>
"""
