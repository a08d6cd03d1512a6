"""Looking at recordings on any machine (issue 19, item 3): Rerun's native
viewer where there is a display; where there is none, its web viewer,
served on loopback, and the URL to open in a browser.

The web viewer is the ``rerun`` binary that rerun-sdk ships, started
without a file (given one, it keeps a core busy as long as it runs): an
``.rrd`` is handed to the page over HTTP from :class:`FileServer`, a live
recording streams into the viewer's gRPC server. Both bind 127.0.0.1 unless
told otherwise.
"""

from __future__ import annotations

import functools
import http.server
import os
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path
from urllib.parse import quote

from .errors import ViewerError

LOOPBACK = "127.0.0.1"
WEB_PORT, GRPC_PORT = 9090, 9876          # Rerun's own defaults: the web viewer's page, its gRPC server
NO_DISPLAY = "this machine has no display (neither DISPLAY nor WAYLAND_DISPLAY is set)"


def has_display() -> bool:
    """Whether a native window can open (X11 or Wayland)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def rerun_executable() -> Path:
    """The viewer binary itself (not the ``rerun`` Python wrapper, whose
    child would outlive it)."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).parent / "rerun"
    if not exe.is_file():
        raise ViewerError(f"no Rerun viewer binary at {exe} (reinstall rerun-sdk)")
    return exe


def _host(bind: str) -> str:
    return LOOPBACK if bind in ("0.0.0.0", "::", "") else bind


def _wait_for_port(host: str, port: int, proc: subprocess.Popen, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while True:
        if proc.poll() is not None:
            err = proc.stderr.read() if proc.stderr else ""
            raise ViewerError(f"the Rerun viewer exited ({proc.returncode}) before listening on {host}:{port}: "
                              f"{err.strip().splitlines()[-1] if err.strip() else 'no message'}")
        with socket.socket() as s:
            if s.connect_ex((host, port)) == 0:
                return
        if time.monotonic() > deadline:
            raise ViewerError(f"the Rerun viewer did not listen on {host}:{port} within {timeout:g} s")
        time.sleep(0.05)


class WebViewer:
    """Rerun's web viewer on ``bind``: the page on ``web_port``, recordings
    into ``grpc_port``. A context manager; :meth:`url` is what to open."""

    def __init__(self, *, bind: str = LOOPBACK, web_port: int = WEB_PORT, grpc_port: int = GRPC_PORT):
        self.bind, self.web_port, self.grpc_port = bind, int(web_port), int(grpc_port)
        self.proc: subprocess.Popen | None = None

    def start(self, timeout: float = 60.0) -> WebViewer:
        for port in (self.web_port, self.grpc_port):
            with socket.socket() as s:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                try:
                    s.bind((self.bind, port))
                except OSError as e:
                    raise ViewerError(f"port {port} on {self.bind} is taken ({e.strerror}); choose another with "
                                      "--web-port / --grpc-port") from None
        self.proc = subprocess.Popen([str(rerun_executable()), "--web-viewer", "--bind", self.bind,
                                      "--web-viewer-port", str(self.web_port), "--port", str(self.grpc_port)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                     env={**os.environ, "RERUN_ANALYTICS": "0"})
        try:
            _wait_for_port(_host(self.bind), self.web_port, self.proc, timeout)
            _wait_for_port(_host(self.bind), self.grpc_port, self.proc, timeout)
        except BaseException:
            self.close()
            raise
        return self

    @property
    def grpc_url(self) -> str:
        """Where a recording streams to (``RecordingStream.connect_grpc``)."""
        return f"rerun+http://{_host(self.bind)}:{self.grpc_port}/proxy"

    def url(self, source: str | None = None) -> str:
        """The page to open: showing ``source`` (an ``.rrd``'s URL), or what
        streams into the gRPC server."""
        return f"http://{_host(self.bind)}:{self.web_port}/?url={quote(source or self.grpc_url, safe='')}"

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None

    def __enter__(self) -> WebViewer:
        return self.start() if self.proc is None else self

    def __exit__(self, *exc) -> None:
        self.close()


class _CORSHandler(http.server.SimpleHTTPRequestHandler):
    def end_headers(self) -> None:
        self.send_header("Access-Control-Allow-Origin", "*")    # the viewer's page fetches the file
        super().end_headers()

    def log_message(self, *args) -> None:
        pass


class FileServer:
    """Serves one directory over HTTP on ``bind`` (an ephemeral port), for the web viewer's page."""

    def __init__(self, directory: str | os.PathLike, *, bind: str = LOOPBACK, port: int = 0):
        self.directory = Path(directory).resolve()
        self.server = http.server.ThreadingHTTPServer((bind, port), functools.partial(
            _CORSHandler, directory=str(self.directory)))
        self.bind = bind
        threading.Thread(target=self.server.serve_forever, name="rrd-http", daemon=True).start()

    def url_for(self, path: str | os.PathLike) -> str:
        rel = Path(path).resolve().relative_to(self.directory)
        return f"http://{_host(self.bind)}:{self.server.server_address[1]}/{quote(str(rel))}"

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def wait_for_interrupt() -> None:
    """Block until Ctrl-C or SIGTERM."""
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        while not done.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
