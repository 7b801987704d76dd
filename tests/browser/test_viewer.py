"""The web viewer in a real browser: ``astroclimb sim --cycles 1 --rerun web`` opened in headless Chromium.

Run it with ``python3 -m pytest -m browser -s`` (the default run deselects it: pyproject's addopts). It
needs the system's Chromium (Debian: ``apt-get install chromium``; another binary: ASTROCLIMB_CHROMIUM) and
Playwright (``pip install -e '.[browser]'``), which drives that Chromium: no ``playwright install``, no
browser download. WebGL is software (SwiftShader), so the viewer is slow here: every wait is a condition
polled with a deadline, and the deadlines are generous.

What it checks:
- the walk prints the viewer's link ("Open http://127.0.0.1:W/?url=...") on stderr;
- the page's viewer started (``window._handle``, the viewer's handle, which the page sets once started);
- the page has the recording: the recording the viewer holds (``_handle.save_recording()``, an RRD, read
  back with rerun's RrdReader) is astroclimb's, has the robot, the gait, the joints, and every row the walk
  says it logged (the summary's ``telemetry.rows_logged`` rows of ``/gait/phase``);
- the screenshot, once successive screenshots stop changing, differs from the page's first one (the viewer
  just started, still empty); it is saved to tests/browser/out/viewer.png for a person to look at, beside
  viewer-start.png (that first one) and page-recording.rrd (what the page held); out/ is git-ignored;
- while the process lingers after its walk (--rerun-linger), both ports accept connections, and SIGINT ends
  it with status 0 (the time it took is printed: the issue asks for 5 s, and a timing is not a test's to
  judge on a shared machine; the test waits 30 s before it calls the process hung).
"""

from __future__ import annotations

import base64
import io
import json
import os
import re
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from tests.net import free_port, listening

pytestmark = pytest.mark.browser

CHROMIUM = Path(os.environ.get("ASTROCLIMB_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader"]  # software WebGL
VIEWPORT = {"width": 1600, "height": 1000}
OUT_DIR = Path(__file__).parent / "out"
SCREENSHOT = OUT_DIR / "viewer.png"
FIRST_SCREENSHOT = OUT_DIR / "viewer-start.png"  # the viewer just started: what the result must differ from
LINGER_S = 120  # the server stays up this long after the walk's summary; the waits after it end before
URL_TIMEOUT_S = 120  # start-up (pybullet, numba) until the link is printed
SUMMARY_TIMEOUT_S = 180  # the walk (~15 s of sim time, faster than real time) until its summary
VIEWER_START_TIMEOUT_S = 120  # the page's wasm loaded and the viewer started
# after the summary, out of LINGER_S: the viewer ingests the whole recording (measured 20-60 s on 2
# busy cores with software GL) until RECORDING_END_S, successive screenshots stop changing until
# SETTLE_END_S (one screenshot takes 1-4 s); the rest is for the checks while lingering
RECORDING_END_S = 95
SETTLE_END_S = 110
POLL_S = 2.0
FULL_CHECK_S = 10.0  # read the page's whole recording at least this often while waiting for it
EXIT_TIMEOUT_S = 30.0  # SIGINT during the linger ends the process; past this it is hung (it takes ~0.3-2 s)

# one row of every logged row (rows_logged counts them); the others show the robot, its legs and its plots
ROW_ENTITY = "/gait/phase"
EXPECTED_ENTITIES = ("/world/hubrobo", "/gait/phase", "/gait/state", "/joints/lf_knee",
                     "/stability/gia_margin_m_s2", "/hold/limit_n", "/loop/timing_s")

# the recording the page's viewer holds, as base64 RRD; null before the viewer started
_SAVE_RECORDING_JS = """() => {
    const h = window._handle;
    if (!h) return null;
    let bytes;
    try { bytes = h.save_recording(); } catch (e) { return "error: " + e; }
    let s = "";
    for (let i = 0; i < bytes.length; i += 0x8000) s += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
    return btoa(s);
}"""

# the viewer's state (Viewer Control API, encoded; cheap): open recordings, their timelines' ranges, the
# layout; null if this viewer has no such call
_VIEWER_STATE_JS = """() => {
    const h = window._handle;
    if (!h || typeof h.viewer_state !== "function") return null;
    try { return btoa(String.fromCharCode.apply(null, h.viewer_state())); } catch (e) { return null; }
}"""


@pytest.fixture(scope="module")
def sync_playwright():
    """Playwright's sync API, or a skip saying what is missing (imported here, not at collection)."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright not installed: pip install -e '.[browser]' (it drives the system's Chromium; "
                    "no `playwright install` needed)")
    if not (CHROMIUM.is_file() and os.access(CHROMIUM, os.X_OK)):
        pytest.skip(f"chromium not found at {CHROMIUM}: apt-get install chromium "
                    "(or set ASTROCLIMB_CHROMIUM to a Chromium binary)")
    if shutil.which("astroclimb") is None:
        pytest.skip("the astroclimb command is not on PATH: pip install -e '.[test]'")
    try:
        from rerun.chunk import RrdReader  # noqa: F401  (reads back what the page holds; rerun-sdk 0.46 has it)
        from PIL import Image  # noqa: F401  (compares screenshots; Pillow comes with matplotlib, in test)
    except ImportError as exc:
        pytest.skip(f"the browser check needs {exc.name}: pip install -e '.[test]' (rerun-sdk with rerun.chunk)")
    return sync_playwright


class Walk:
    """``astroclimb sim --rerun web`` as a subprocess; its stderr and stdout read by threads."""

    def __init__(self, grpc_port: int, web_port: int) -> None:
        self.cmd = ["astroclimb", "sim", "--cycles", "1", "--json", "--rerun", "web",
                    "--rerun-linger", str(LINGER_S), "--rerun-port", str(grpc_port),
                    "--rerun-web-port", str(web_port)]
        self.stderr: list[str] = []
        self.url: str | None = None
        self.summary: dict | None = None
        self.url_seen = threading.Event()
        self.summary_seen = threading.Event()
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self._threads = [threading.Thread(target=self._read_stderr, daemon=True),
                         threading.Thread(target=self._read_stdout, daemon=True)]
        for t in self._threads:
            t.start()

    def _read_stderr(self) -> None:
        for line in self.proc.stderr:  # type: ignore[union-attr]
            self.stderr.append(line)
            m = re.search(r"Open (http://\S+)", line)
            if m and self.url is None:
                self.url = m.group(1)
                self.url_seen.set()
        self.url_seen.set()  # the process ended: stop waiting

    def _read_stdout(self) -> None:
        for line in self.proc.stdout:  # type: ignore[union-attr]
            if self.summary is None and line.lstrip().startswith("{"):
                self.summary = json.loads(line)
                self.summary_seen.set()
        self.summary_seen.set()

    def tail(self, n: int = 25) -> str:
        return "".join(self.stderr[-n:])

    def stop(self) -> None:
        """Kill the process if a failed test left it running (only this process)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        for t in self._threads:
            t.join(5)


def _page_recording(page) -> tuple[dict | None, str]:
    """(what the page's viewer holds, or None; why not): application id, entities, rows of ROW_ENTITY."""
    from rerun.chunk import RrdReader

    got = page.evaluate(_SAVE_RECORDING_JS)
    if got is None:
        return None, "the viewer has not started"
    if got.startswith("error:"):
        return None, f"the viewer has no recording yet ({got})"
    rrd = OUT_DIR / "page-recording.rrd"
    rrd.write_bytes(base64.b64decode(got))
    reader = RrdReader(rrd)
    stores = reader.recordings()
    if not stores:
        return None, "the viewer's RRD has no recording"
    entities: set[str] = set()
    rows = 0
    for chunk in reader.stream(store=stores[0]):
        entities.add(chunk.entity_path)
        if chunk.entity_path == ROW_ENTITY and not chunk.is_static:
            rows += chunk.num_rows
    return {"application_id": stores[0].application_id, "entities": entities, "rows": rows,
            "bytes": rrd.stat().st_size}, ""


def _screenshot(page) -> tuple[bytes, "object"]:
    import numpy as np
    from PIL import Image

    png = page.screenshot()
    return png, np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def _changed(a, b) -> float:
    """The fraction of pixels that differ between two screenshots."""
    return float((a != b).any(axis=-1).mean())


def test_web_viewer_gets_the_recording(sync_playwright, capsys):
    OUT_DIR.mkdir(exist_ok=True)
    SCREENSHOT.unlink(missing_ok=True)
    grpc_port, web_port = free_port(), free_port()
    t0 = time.monotonic()
    walk = Walk(grpc_port, web_port)
    try:
        assert walk.url_seen.wait(URL_TIMEOUT_S) and walk.url, \
            f"no viewer link ('Open http://...') on stderr within {URL_TIMEOUT_S} s; stderr:\n{walk.tail()}"
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            try:
                page = browser.new_page(viewport=VIEWPORT)
                console: list[str] = []
                page.on("console", lambda m: console.append(f"{m.type}: {m.text[:200]}")
                        if m.type in ("error", "warning") else None)
                page.goto(walk.url)
                # the viewer sets window._handle once its wasm loaded and it started
                page.wait_for_function("() => window._handle !== undefined", polling=500,
                                       timeout=VIEWER_START_TIMEOUT_S * 1000)
                png, first = _screenshot(page)  # the viewer just started, before (most of) the recording
                FIRST_SCREENSHOT.write_bytes(png)
                t_viewer = time.monotonic() - t0

                assert walk.summary_seen.wait(SUMMARY_TIMEOUT_S) and walk.summary, \
                    f"the walk printed no summary within {SUMMARY_TIMEOUT_S} s; stderr:\n{walk.tail()}"
                t_summary = time.monotonic()
                telemetry = walk.summary.get("telemetry") or {}
                rows_logged = telemetry.get("rows_logged")
                assert telemetry.get("sink_active") and rows_logged, f"no live telemetry: {telemetry}"
                # the done-when of --rerun-linger: the walk is over, and both ports still serve
                assert walk.proc.poll() is None, f"the process ended after its walk (no linger); " \
                                                 f"stderr:\n{walk.tail()}"
                assert listening(grpc_port), f"gRPC port {grpc_port} not listening while lingering"
                assert listening(web_port), f"web port {web_port} not listening while lingering"

                # the recording arrived: the page's viewer holds every row the walk logged
                # (encoding the recording holds up the page for up to seconds while it ingests, so it is
                # read when the viewer's state stopped changing, or every FULL_CHECK_S)
                deadline = t_summary + RECORDING_END_S
                held, why = _page_recording(page)
                state, checked = None, time.monotonic()
                while not (held and held["rows"] >= rows_logged) and time.monotonic() < deadline:
                    page.wait_for_timeout(POLL_S * 1000)  # the poll's interval; the viewer runs meanwhile
                    new_state = page.evaluate(_VIEWER_STATE_JS)
                    if (new_state is not None and new_state == state) or time.monotonic() - checked > FULL_CHECK_S:
                        held, why = _page_recording(page)
                        checked = time.monotonic()
                    state = new_state
                t_recording = time.monotonic() - t0
                assert held, f"the page got no recording {RECORDING_END_S} s after the summary: {why}; " \
                             f"console:\n" + "\n".join(console[-20:])
                assert held["application_id"] == "astroclimb"
                assert held["rows"] == rows_logged, \
                    f"the page holds {held['rows']} rows of {ROW_ENTITY}, the walk logged {rows_logged} " \
                    f"({RECORDING_END_S} s after the summary)"
                missing = [e for e in EXPECTED_ENTITIES if e not in held["entities"]]
                assert not missing, f"the page's recording lacks {missing}"

                # the picture: wait until successive screenshots stop changing, then keep the last
                deadline = t_summary + SETTLE_END_S
                png, prev = _screenshot(page)
                changed = 1.0
                while time.monotonic() < deadline:
                    page.wait_for_timeout(POLL_S * 1000)
                    png, shot = _screenshot(page)
                    changed, prev = _changed(prev, shot), shot
                    if changed < 0.001:
                        break
                SCREENSHOT.write_bytes(png)
                t_shot = time.monotonic() - t0
                from_first = _changed(first, prev)
                with capsys.disabled():
                    print(f"\nbrowser check: screenshot of the web viewer saved to {SCREENSHOT}\n"
                          f"  (the viewer just started: {FIRST_SCREENSHOT})\n"
                          f"  viewer started at {t_viewer:.0f} s, summary at {t_summary - t0:.0f} s, whole "
                          f"recording ({rows_logged} rows, {held['bytes'] / 1e6:.1f} MB RRD) at "
                          f"{t_recording:.0f} s, screenshot at {t_shot:.0f} s (last change "
                          f"{100 * changed:.2f} % of pixels, {100 * from_first:.0f} % from the start)")
                assert from_first > 0.05, \
                    f"the screenshot is the empty viewer's ({100 * from_first:.1f} % of pixels differ): {SCREENSHOT}"
            finally:
                browser.close()

        # still lingering after all this: both ports up, and Ctrl-C ends it cleanly and quickly
        assert walk.proc.poll() is None, \
            f"the process ended before SIGINT (linger {LINGER_S} s too short?); stderr:\n{walk.tail()}"
        assert listening(grpc_port) and listening(web_port), "a port stopped listening during the linger"
        t_int = time.monotonic()
        walk.proc.send_signal(signal.SIGINT)
        try:
            rc = walk.proc.wait(EXIT_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"SIGINT during the linger: still running after {EXIT_TIMEOUT_S} s; "
                        f"stderr:\n{walk.tail()}")
        assert rc == 0, f"SIGINT during the linger: exit status {rc}; stderr:\n{walk.tail()}"
        with capsys.disabled():
            print(f"  SIGINT: exit status 0 in {time.monotonic() - t_int:.1f} s; "
                  f"the test took {time.monotonic() - t0:.0f} s")
    finally:
        walk.stop()
