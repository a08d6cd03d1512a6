"""Looking at recordings on a machine without a display (issue 14, item 2;
issue 19, item 3): `wam view FILE.rrd` and `wam db replay ID` say there is no
display and serve Rerun's web viewer on 127.0.0.1, printing the URL; a real
headless Chromium opens it and shows the workcell in the 3-D view and the
plots. The screenshots are kept under out/ to look at."""

from __future__ import annotations

import io
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from PIL import Image

from wam_env.cli import main as run_wam
from wam_gad.pg_embedded import free_port

pytestmark = pytest.mark.processes
ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """`wam demo`'s database and .rrd."""
    tmp = tmp_path_factory.mktemp("demo")
    assert run_wam(["demo", "--db", str(tmp / "gad.sqlite"), "--out", str(tmp / "out")]) == 0
    return tmp / "gad.sqlite", tmp / "out" / "demo_grasp_box_seed0.rrd"


class _Served:
    """A `wam` viewer command run headless (no DISPLAY) until it prints its URL."""

    def __init__(self, *args: str):
        self.web, self.grpc = free_port(), free_port()
        env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
        self.proc = subprocess.Popen([sys.executable, "-m", "wam_env.cli", *args, "--web-port", str(self.web),
                                      "--grpc-port", str(self.grpc)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=env)
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=lambda: [self.lines.put(ln.rstrip("\n")) for ln in self.proc.stdout], daemon=True).start()
        self.out: list[str] = []
        deadline = time.monotonic() + 120
        while not any(ln.startswith("open http://") for ln in self.out):
            try:
                self.out.append(self.lines.get(timeout=max(0.0, deadline - time.monotonic())))
            except queue.Empty:
                self.proc.kill()
                raise AssertionError(f"no URL from {args}: {self.out}; stderr: {self.proc.stderr.read()[-2000:]}")
        self.url = next(ln for ln in self.out if ln.startswith("open ")).split()[1]

    def listeners(self) -> set[tuple[str, int]]:
        """Every listening socket of the command and its children (the viewer)."""
        root = psutil.Process(self.proc.pid)
        out = set()
        for p in (root, *root.children(recursive=True)):
            try:
                out |= {(c.laddr.ip, c.laddr.port) for c in p.net_connections("inet") if c.status == "LISTEN"}
            except psutil.NoSuchProcess:     # a short-lived helper process
                pass
        return out

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGINT)
        return self.proc.wait(timeout=60)


def _workcell_drawn(png: bytes) -> tuple[int, int, int]:
    """Pixels of the table (brown), the object (red) and plot lines
    (saturated colour in the right half) in a 1280x800 screenshot."""
    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    r, g, b = a[..., 0], a[..., 1], a[..., 2]
    brown = (r > 90) & (r - b > 45) & (g - b > 15) & (r - g > 15) & (r < 230)
    red = (r > 150) & (g < 90) & (b < 90)
    saturated = (a.max(axis=-1) - a.min(axis=-1)) > 80
    return int(brown[:, :640].sum()), int(red[:, :640].sum()), int(saturated[:, 640:].sum())


def _look(url: str, screenshot: str) -> tuple[int, int, int]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                    args=["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader"])
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(url, wait_until="domcontentloaded")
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
                seen = _workcell_drawn(png)
                if (seen[0] > 5000 and seen[1] > 100 and seen[2] > 2000) or time.monotonic() > deadline:
                    break
        finally:
            browser.close()
    (ROOT / "out").mkdir(exist_ok=True)
    (ROOT / "out" / screenshot).write_bytes(png)
    return seen


def _assert_workcell(seen: tuple[int, int, int], screenshot: str) -> None:
    brown, red, lines = seen
    assert brown > 5000, f"no table in the 3-D view ({brown} brown pixels; see out/{screenshot})"
    assert red > 100, f"no object in the 3-D view ({red} red pixels; see out/{screenshot})"
    assert lines > 2000, f"no plot lines ({lines} coloured pixels in the plots; see out/{screenshot})"


def test_wam_view_serves_the_demo_recording_on_loopback_and_the_page_shows_it(demo):
    _, rrd = demo
    served = _Served("view", str(rrd))
    try:
        assert served.out[0] == "no display here: serving the recording in Rerun's web viewer"
        assert served.url.startswith(f"http://127.0.0.1:{served.web}/?url=http%3A%2F%2F127.0.0.1%3A")
        listening = served.listeners()
        assert {ip for ip, _ in listening} == {"127.0.0.1"}                # nothing on the network
        assert {served.web, served.grpc} <= {port for _, port in listening}
        seen = _look(served.url, "rerun_web_demo.png")
    finally:
        rc = served.stop()
    _assert_workcell(seen, "rerun_web_demo.png")
    assert rc == 0


def test_wam_db_replay_without_a_display_serves_the_web_viewer(demo):
    db, _ = demo
    served = _Served("db", "--db", str(db), "replay", "1")
    try:
        assert served.out[0] == "no display here: serving the replay in Rerun's web viewer (or --save FILE.rrd)"
        assert served.url.startswith(f"http://127.0.0.1:{served.web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A"
                                     f"{served.grpc}%2Fproxy")
        listening = served.listeners()
        assert {ip for ip, _ in listening} == {"127.0.0.1"} and served.grpc in {port for _, port in listening}
        seen = _look(served.url, "rerun_web_replay.png")
    finally:
        rc = served.stop()
    _assert_workcell(seen, "rerun_web_replay.png")
    assert rc == 0


def test_a_window_is_refused_with_the_alternatives_where_there_is_no_display(demo, capsys, monkeypatch):
    db, _ = demo
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert run_wam(["db", "--db", str(db), "replay", "1", "--spawn"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no display" in err and "--serve" in err and "--save FILE.rrd" in err
