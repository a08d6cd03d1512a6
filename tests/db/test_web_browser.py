"""The grasp database website in a real headless Chromium (issue 16): `wam db
serve` on the demo's database, then as a person would: open the list, filter
it, open the experiment, see its plots drawn and Rerun's viewer replaying it,
download its LeRobot export, post a note without and with the token.
Screenshots of each page are kept under out/ (web_*.png) to look at."""

from __future__ import annotations

import io
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import psutil
import pytest

from wam_env.cli import main as run_wam

pytestmark = pytest.mark.processes
ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "out"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
TOKEN = "browser-test-token"


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """`wam demo`'s database behind `wam db serve --port 0`, until the module ends."""
    tmp = tmp_path_factory.mktemp("web")
    db = tmp / "gad.sqlite"
    assert run_wam(["demo", "--db", str(db), "--out", str(tmp / "out")]) == 0
    # the server's log goes to a file: an unread pipe would block a chatty server once full
    log = tmp / "serve.log"
    proc = subprocess.Popen([sys.executable, "-m", "wam_env.cli", "db", "--db", str(db), "serve", "--port", "0",
                             "--token", TOKEN], stdout=subprocess.PIPE, stderr=log.open("w"), text=True)
    proc.log = log
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(ln.rstrip("\n")) for ln in proc.stdout], daemon=True).start()
    try:
        first = lines.get(timeout=120)
    except queue.Empty:
        proc.kill()
        raise AssertionError(f"no URL from wam db serve: {log.read_text()[-2000:]}")
    assert first.startswith("open http://127.0.0.1:") and first.endswith("Ctrl-C to stop"), first
    url = first.split()[1].rstrip("/")
    yield proc, url
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 0, log.read_text()[-2000:]


@pytest.fixture(scope="module")
def page(served):
    from playwright.sync_api import sync_playwright

    OUT.mkdir(exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                    args=["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader"])
        try:
            ctx = browser.new_context(viewport={"width": 1280, "height": 900}, accept_downloads=True)
            # Rerun's viewer logs its shader compiler's debug lines to the console (about 12 000 in
            # its first 20 s); each one crosses to the Playwright driver and to this process, and
            # on a loaded machine that backlog stalled every call, the suite's timeout thread too
            # (starved of the interpreter). Dropped in every frame before any script runs.
            ctx.add_init_script("console.debug = () => {};")
            yield ctx.new_page()
        finally:
            browser.close()


def _keep(target, name: str, **options) -> None:
    """A screenshot of the page (or of one element) under out/, for a person to
    look at. Headless Chromium's compositor now and then refuses a capture under
    load (CDP's "Unable to capture screenshot", puppeteer#5341): it is tried
    again after the next two animation frames, three times in all."""
    from playwright.sync_api import Error

    page = getattr(target, "page", target)
    for attempt in range(3):
        try:
            target.screenshot(path=str(OUT / name), **options)
            return
        except Error as e:
            if "Unable to capture screenshot" not in str(e) or attempt == 2:
                raise
            page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")


def test_the_site_listens_on_loopback_only(served):
    proc, url = served
    port = int(url.rsplit(":", 1)[1])
    procs = [psutil.Process(proc.pid), *psutil.Process(proc.pid).children(recursive=True)]
    listening = {(c.laddr.ip, c.laddr.port) for p in procs for c in p.net_connections("inet") if c.status == "LISTEN"}
    assert (("127.0.0.1", port)) in listening and {ip for ip, _ in listening} == {"127.0.0.1"}


def test_list_filter_and_open_an_experiment_with_its_plots(served, page):
    _, url = served
    page.goto(f"{url}/experiments")
    assert page.locator("#rows tr").count() == 1
    _keep(page, "web_experiments.png", full_page=True)
    outcome = page.locator("#rows td.outcome").first.inner_text()
    page.select_option("select[name=outcome]", outcome)
    page.click("#filters button[type=submit]")
    page.wait_for_url(f"**outcome={outcome}**")
    assert page.locator("#rows tr").count() == 1                      # the filter is in the URL, shareable
    page.select_option("select[name=outcome]", next(o for o in ("success", "failure") if o != outcome))
    with page.expect_navigation():                                    # a form's answer: wait for the new page
        page.click("#filters button[type=submit]")
    assert page.locator("#rows td.empty").count() == 1
    page.goto(f"{url}/experiments")
    page.click("#rows a >> nth=0")
    page.wait_for_url("**/experiments/1")
    assert page.locator("img.plot").count() >= 5                       # joints, velocity, torque, tool, object, ...
    _plots_loaded(page)
    _keep(page, "web_experiment.png", full_page=True)
    svg = page.request.get(f"{url}/experiments/1/plots/joints.svg").text()
    assert svg.count('class="series"') >= 8                            # q and qdes of the four joints


def _plots_loaded(page) -> None:
    """Every plot on the page drawn (each scrolled into view: they load lazily)."""
    plots = page.locator("img.plot")
    for k in range(plots.count()):
        plots.nth(k).scroll_into_view_if_needed(timeout=30_000)
        page.wait_for_function("(img) => img.complete && img.naturalWidth > 0", arg=plots.nth(k).element_handle(),
                               timeout=60_000)


def test_the_rerun_viewer_replays_the_experiment_in_the_page(served, page):
    """Chromium pauses the animation frames of an iframe out of view, and the
    viewer opens its recording in one: the plots above the frame are loaded
    first (they move it as they load), then the frame, opened on request, is
    kept in view until the viewer's own state names the recording. Every wait
    is bounded."""
    _, url = served
    page.goto(f"{url}/experiments/1")
    _plots_loaded(page)
    assert page.locator("#rerun").count() == 0          # not before it is asked for
    page.click("#rerun-open")
    viewer = page.locator("#rerun")
    viewer.scroll_into_view_if_needed(timeout=30_000)
    deadline = time.monotonic() + 240
    frame = None
    while frame is None and time.monotonic() < deadline:
        frame = next((f for f in page.frames if "url=" in f.url and "episode.rrd" in f.url), None)
        page.wait_for_timeout(250)
    assert frame is not None, f"the viewer's frame never opened: {[f.url for f in page.frames]}"
    opened = frame.wait_for_function(
        "() => { const h = window._handle; if (!h) return false; if (h.has_panicked()) return 'panicked: ' + "
        "h.panic_message(); const s = new TextDecoder().decode(h.viewer_state()); "
        "return s.includes('about:recording') || s.includes('panicked') ? s : false; }",
        timeout=max(1.0, deadline - time.monotonic()) * 1000, polling=500).json_value()
    assert "about:recording" in opened, f"the viewer did not open the recording: {opened[:300]!r}"
    _keep(viewer, "web_rerun.png", timeout=60_000)


def test_download_the_lerobot_export(served, page):
    _, url = served
    page.goto(f"{url}/experiments/1")
    with page.expect_download(timeout=300_000) as dl:
        page.click("#download-lerobot")
    data = Path(dl.value.path()).read_bytes()
    names = zipfile.ZipFile(io.BytesIO(data)).namelist()
    assert "experiment-1/meta/info.json" in names and any(n.endswith(".parquet") for n in names), names[:20]


def _where(page, proc) -> str:
    """Which page the browser is on, its error if it shows one, and the server's last log lines."""
    err = page.locator("#error-message")
    shown = err.inner_text(timeout=5_000) if err.count() else "(no error shown)"
    return f"at {page.url}: {shown}\nserver log:\n{proc.log.read_text()[-1500:]}"


def test_post_a_note_without_and_with_the_token(served, page):
    proc, url = served
    page.goto(f"{url}/experiments/1")
    page.fill("#note-form textarea[name=text]", "no token here")
    with page.expect_navigation():
        page.click("#note-form button[type=submit]")
    assert "token" in page.locator("#error-message").inner_text()
    _keep(page, "web_refused.png")
    page.goto(f"{url}/experiments/1")
    assert "no token here" not in page.locator("#notes").inner_text()
    page.fill("#note-form textarea[name=text]", "the box slipped at the lift")
    page.fill("#note-form input[name=token]", TOKEN)
    assert page.input_value("#note-form input[name=token]") == TOKEN
    with page.expect_navigation():                                     # the POST, then its redirect back
        page.click("#note-form button[type=submit]")
    page.wait_for_load_state()
    assert page.url.rstrip("/").endswith("/experiments/1"), _where(page, proc)
    assert "the box slipped at the lift" in page.locator("#notes").inner_text()
    page.goto(f"{url}/experiments?q=slipped")
    assert page.locator("#rows tr a").count() == 1


def test_statistics_page(served, page):
    _, url = served
    page.goto(f"{url}/stats")
    assert page.locator("svg rect.bar").count() >= 3
    _keep(page, "web_stats.png", full_page=True)
