"""The demo's recording in Rerun's web viewer, rendered by a real headless
Chromium (issue 14, item 2): the page shows the workcell in the 3-D view and
the plots; the screenshot is kept at out/rerun_web_demo.png to look at."""

from __future__ import annotations

import functools
import http.server
import io
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path
from urllib.parse import quote

import numpy as np
import pytest
import rerun_cli
from PIL import Image

from wam_env.cli import main as run_wam

pytestmark = pytest.mark.processes
ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_port(port: int, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the Rerun viewer exited ({proc.returncode}): {proc.stderr.read()[-2000:]}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"the Rerun web viewer did not listen on {port} within {timeout:g} s")


class _CORSHandler(http.server.SimpleHTTPRequestHandler):
    def end_headers(self):
        self.send_header("Access-Control-Allow-Origin", "*")   # the viewer's page fetches the .rrd from here
        super().end_headers()

    def log_message(self, *args):
        pass


@pytest.fixture(scope="module")
def served_demo(tmp_path_factory):
    """`wam demo`'s .rrd behind a loopback HTTP server, and Rerun's web viewer (the binary rerun-sdk ships)."""
    tmp = tmp_path_factory.mktemp("demo")
    assert run_wam(["demo", "--db", str(tmp / "gad.sqlite"), "--out", str(tmp / "out")]) == 0
    files = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_CORSHandler, directory=tmp / "out"))
    threading.Thread(target=files.serve_forever, daemon=True).start()
    web, grpc = _free_port(), _free_port()
    exe = Path(rerun_cli.__file__).parent / "rerun"
    viewer = subprocess.Popen([str(exe), "--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port", str(web),
                               "--port", str(grpc)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_port(web, viewer)
        rrd = f"http://127.0.0.1:{files.server_address[1]}/demo_grasp_box_seed0.rrd"
        yield f"http://127.0.0.1:{web}/?url={quote(rrd, safe='')}"
    finally:
        viewer.terminate()
        viewer.wait(timeout=30)
        files.shutdown()


def _workcell_drawn(png: bytes) -> tuple[int, int, int]:
    """Pixels of the table (brown), of the object (red) and of plot lines
    (saturated colour in the right half) in a 1280x800 screenshot."""
    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    r, g, b = a[..., 0], a[..., 1], a[..., 2]
    brown = (r > 90) & (r - b > 45) & (g - b > 15) & (r - g > 15) & (r < 230)
    red = (r > 150) & (g < 90) & (b < 90)
    saturated = (a.max(axis=-1) - a.min(axis=-1)) > 80
    return int(brown[:, :640].sum()), int(red[:, :640].sum()), int(saturated[:, 640:].sum())


def test_the_web_viewer_shows_the_workcell_and_the_plots(served_demo):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                    args=["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader"])
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(served_demo, wait_until="domcontentloaded")
            # the viewer's wasm app started, then it opened the recording (its own state names it)
            page.wait_for_function("() => window._handle && document.getElementById('the_canvas_id')"
                                   ".classList.contains('visible')", timeout=120_000, polling=250)
            page.wait_for_function("() => { if (window._handle.has_panicked()) throw new Error("
                                   "window._handle.panic_message()); return new TextDecoder().decode("
                                   "window._handle.viewer_state()).includes('about:recording'); }",
                                   timeout=120_000, polling=500)
            # then until the table, the object and the plot lines are drawn
            deadline = time.monotonic() + 120
            while True:
                png = page.screenshot()
                brown, red, lines = _workcell_drawn(png)
                if (brown > 5000 and red > 100 and lines > 2000) or time.monotonic() > deadline:
                    break
        finally:
            browser.close()
    (ROOT / "out").mkdir(exist_ok=True)
    (ROOT / "out" / "rerun_web_demo.png").write_bytes(png)
    assert brown > 5000, f"no table in the 3-D view ({brown} brown pixels; see out/rerun_web_demo.png)"
    assert red > 100, f"no object in the 3-D view ({red} red pixels)"
    assert lines > 2000, f"no plot lines ({lines} coloured pixels in the plots)"
