"""The meshcat server that ``eelume replay`` starts: meshcat's own ZMQ-to-WebSocket bridge, its
web page served on one address only.

meshcat's ``meshcat-server`` binds its ZMQ socket to 127.0.0.1 but serves the web page on every
interface. Here the web server listens on ``--host`` (default 127.0.0.1: this machine only;
``0.0.0.0`` opens it to the network) and the ZMQ socket always on 127.0.0.1. It prints the
same two lines as ``meshcat-server`` (``zmq_url=...``, ``web_url=...``) and runs until killed.

:func:`start` runs it as a child process and returns the process and the two URLs.
"""

from __future__ import annotations

import argparse
import atexit
import os
import re
import select
import subprocess
import sys
import time
from typing import Any

from eelume.extras import require_extra

__all__ = ["LOOPBACK", "start"]

LOOPBACK = "127.0.0.1"


def _bridge_class() -> Any:
    require_extra("viz", "a meshcat server", ("meshcat",))
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class Bridge(ZMQWebSocketBridge):
        """meshcat's bridge whose web server listens on ``web_host`` only."""

        def __init__(self, web_host: str, **kw: Any) -> None:
            self.web_host = web_host
            super().__init__(host=LOOPBACK, **kw)

        def make_app(self) -> Any:
            app = super().make_app()
            listen = app.listen

            def listen_on_host(port: int, **kw: Any) -> Any:
                return listen(port, address=self.web_host, **kw)

            app.listen = listen_on_host
            return app

    return Bridge


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default=LOOPBACK, help="address of the web server")
    args = parser.parse_args(argv)
    bridge = _bridge_class()(args.host)
    web_url = bridge.web_url
    if args.host not in ("", "0.0.0.0", "::"):
        web_url = web_url.replace(f"//{LOOPBACK}:", f"//{args.host}:", 1)
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={web_url}", flush=True)
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass


def start(host: str = LOOPBACK, timeout: float = 60.0) -> tuple[subprocess.Popen, str, str]:
    """Start the server (module doc) in a child process; returns (process, zmq_url, web_url).
    The child is killed at exit. RuntimeError if it does not print its URLs within
    ``timeout`` seconds or exits first (with its output)."""
    proc = subprocess.Popen(
        [sys.executable, "-u", "-m", "eelume.viz.meshcat_server", "--host", host],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=dict(os.environ),
        start_new_session=True,  # not killed by a Ctrl-C meant for a notebook cell
    )

    def cleanup() -> None:
        if proc.poll() is None:
            proc.kill()
            proc.wait()

    atexit.register(cleanup)
    urls: dict[str, str] = {}
    deadline = time.monotonic() + timeout
    assert proc.stdout is not None
    fd, buffer = proc.stdout.fileno(), b""
    while len(urls) < 2:
        line, newline, rest = buffer.partition(b"\n")
        if newline:
            buffer = rest
            match = re.match(r"^(zmq_url|web_url)=(.*)$", line.decode("utf-8", "replace").strip())
            if match:
                urls[match.group(1)] = match.group(2)
            continue
        ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
        chunk = os.read(fd, 4096) if ready else b""
        if not chunk:  # exited, or silent until the deadline
            cleanup()
            _, err = proc.communicate()
            raise RuntimeError(
                f"the meshcat server did not start (exit code {proc.returncode}): "
                f"{err.decode('utf-8', 'replace').strip()[-2000:]}"
            )
        buffer += chunk
    return proc, urls["zmq_url"], urls["web_url"]


if __name__ == "__main__":  # pragma: no cover
    main()
