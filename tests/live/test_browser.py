"""The live web view in a real headless browser: Debian's chromium driven by Playwright (no browser download:
the executable is given). The page loads, the picture updates, the plot receives values, the buttons work."""

from __future__ import annotations

import os
import shutil
import threading
from dataclasses import replace

import pytest

from jointvision.app import inputs as inputs_app
from jointvision.app import live as live_app
from jointvision.app import track as track_app
from jointvision.io.frame import Frame
from jointvision.io.sinks import read_angles_csv
from jointvision.live.web import LiveView

from .live_frames import Cycling, sim_track

sync_api = pytest.importorskip("playwright.sync_api")
CHROMIUM = os.environ.get("JOINTVISION_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)")
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync"]


@pytest.fixture
def live(tmp_path):
    frames, _, _, camera, model = sim_track()
    src = Cycling(frames, fps=15.0, limit=3000)
    inp = inputs_app.Input(src, camera, kind="sim")
    opts = live_app.LiveOptions(serve=True, port=0, record_dir=tmp_path / "rec")
    state = {}
    t = threading.Thread(target=lambda: state.setdefault("rows", track_app.track_file(
        inp, model, None, live=opts, on_live=lambda s: state.setdefault("view", s[-1]))), daemon=True)
    t.start()
    for _ in range(500):
        if "view" in state:
            break
        t.join(0.02)
    state["view"].source = src
    yield state["view"]
    src.stop.set()
    t.join(30)
    assert not t.is_alive()


def test_page_in_chromium(live, tmp_path):
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(live.url)
            # the plot receives values
            page.wait_for_function("() => window.jv && window.jv.events >= 10", timeout=30_000)
            assert page.evaluate("() => window.jv.samples.length") >= 1
            page.wait_for_function("() => document.getElementById('angle').textContent.endsWith('deg')")
            page.wait_for_function("() => window.jv.plotted >= 3", timeout=30_000)
            painted = page.evaluate("""() => {
                const c = document.getElementById('plot'), d = c.getContext('2d').getImageData(0, 0, c.width,
                c.height).data; let n = 0;
                for (let i = 0; i < d.length; i += 4) if (d[i + 1] - d[i] >= 8 && d[i + 2] - d[i] >= 8) n++;
                return n; }""")
            assert painted >= 10  # the per-frame angles' dots (#9aa) are on the canvas
            # the picture, the number and the plot's last point are of one frame
            page.wait_for_function("() => window.jv.pictures >= 5", timeout=30_000)
            same = page.evaluate("""() => { draw();  // the plot as it is drawn for the frame shown
                return [window.jv.pictureFrame, window.jv.shown.frame, window.jv.plottedUpTo,
                        document.getElementById('angle').textContent, window.jv.shown.angle_deg]; }""")
            assert same[0] == same[1] == same[2] and same[3] == f"{same[4]:.2f} deg", same
            assert page.evaluate("() => window.jv.axes") == {"y": "angle (deg)", "x": "t (s)"}
            # the picture updates: the image has a size, and changes (the sweep moves the joint)
            page.wait_for_function("() => document.getElementById('view').naturalWidth > 0", timeout=30_000)
            img = page.locator("#view")
            first = img.screenshot()
            shots = [first]
            for _ in range(40):
                page.wait_for_timeout(150)
                shots.append(img.screenshot())
                if shots[-1] != first:
                    break
            assert shots[-1] != first
            page.screenshot(path=str(tmp_path / "live.png"))
            # the record button starts and stops a recording
            page.click("#record")
            page.wait_for_function("() => window.jv.state.recording", timeout=10_000)
            assert page.text_content("#record") == "Stop recording"
            page.wait_for_function("() => window.jv.state.rows_recorded >= 3", timeout=30_000)
            page.click("#record")
            page.wait_for_function("() => window.jv.state.recording === null", timeout=10_000)
            # the click's own answer ('recording stops') can reach the page after the state that says how many
            # rows were recorded: the message settles on the latter
            page.wait_for_function("() => document.getElementById('message').textContent.includes('recorded')",
                                   timeout=10_000)
            (path,) = live.actions.recordings
            assert len(read_angles_csv(path)) >= 3
            # the zero button: the joint sweeps, so the zero is refused and said so (the limit is on the button)
            assert "spread over 1 deg RMS" in page.get_attribute("#zero", "title")
            page.click("#zero")
            page.wait_for_function("() => document.getElementById('message').textContent.includes('zero')")
            page.wait_for_function("() => window.jv.state.message.startsWith('zero not recorded: the joint moved')",
                                   timeout=60_000)
            assert live.actions.zero_files == []
            # the tracker stops: the page says its values are stale
            assert not page.evaluate("() => window.jv.stale")
            live.source.stop.set()
            page.wait_for_function("() => window.jv.stale && !document.getElementById('stale').hidden",
                                   timeout=10_000)
            assert page.text_content("#stale").startswith("stale: nothing new for")
            assert errors == []
        finally:
            browser.close()


def feeding(view, first_frame: int, stop: threading.Event) -> threading.Thread:
    """Frames of the sweep handed to ``view`` at 15 fps, numbered from ``first_frame``, until ``stop``."""
    frames, ests, rows, _, _ = sim_track()

    def feed() -> None:
        i = 0
        while not stop.is_set():
            k = i % len(rows)
            n = first_frame + i
            view.put(Frame(frames[k].image, n / 15, n), ests[k], replace(rows[k], frame=n, t_s=n / 15))
            i += 1
            stop.wait(1 / 15)

    t = threading.Thread(target=feed, daemon=True)
    t.start()
    return t


def test_page_follows_a_restarted_tracker():
    """The tracker stops and another starts on the same port: the page marks the old values stale, then shows
    the new run's frames, picture included (it stayed frozen on the old run's last picture)."""
    _, _, _, camera, model = sim_track()
    first = LiveView(camera, lambda: model, port=0)
    port = first.port
    stop = threading.Event()
    feeder = feeding(first, 0, stop)
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            page = browser.new_page()
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(first.url)
            page.wait_for_function("() => window.jv.pictures >= 3", timeout=20_000)
            old_run = page.evaluate("() => window.jv.run")
            stop.set()
            feeder.join()
            first.close()
            page.wait_for_function("() => window.jv.stale", timeout=10_000)
            again = LiveView(camera, lambda: model, port=port)
            stop = threading.Event()
            feeder = feeding(again, 1000, stop)
            try:
                page.wait_for_function("""(old) => window.jv.run !== old && window.jv.pictureFrame >= 1000
                                          && window.jv.shown && window.jv.shown.frame >= 1000 && !window.jv.stale""",
                                       arg=old_run, timeout=20_000)
            finally:
                stop.set()
                feeder.join()
                again.close()
            assert errors == []
        finally:
            browser.close()
