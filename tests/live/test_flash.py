"""The flashing page of 'jointvision latency': its server (the schedule, the page's reports turned into the host's
monotonic clock, requests refused) and the page itself in a real headless browser."""

from __future__ import annotations

import http.client
import json
import os
import shutil
import time

import pytest

from jointvision.errors import ConfigError
from jointvision.live.flash import FlashPage

CHROMIUM = os.environ.get("JOINTVISION_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = ["--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking"]


@pytest.fixture
def page():
    p = FlashPage([0.3, 0.6, 0.9], port=0, lead_s=0.2)
    yield p
    p.close()


def _request(page, method, path, body=None, headers=None):
    conn = http.client.HTTPConnection("127.0.0.1", page.port, timeout=5)
    data = None if body is None else json.dumps(body).encode()
    conn.request(method, path, body=data, headers=headers or {})
    r = conn.getresponse()
    return r.status, r.read()


class TestFlashPage:
    def test_schedule_and_reports_on_the_monotonic_clock(self, page):
        status, body = _request(page, "GET", "/schedule")
        assert status == 200 and json.loads(body) == {"offsets_s": [0.3, 0.6, 0.9], "lead_s": 0.2}
        now_epoch_ms = time.time() * 1e3
        mono = time.monotonic()
        assert _request(page, "POST", "/start", {"t_ms": now_epoch_ms})[0] == 200
        assert page.started.is_set() and abs(page.start_s - mono) < 0.01
        assert _request(page, "POST", "/flip", {"i": 0, "bright": True, "t_ms": now_epoch_ms + 500})[0] == 200
        assert _request(page, "POST", "/done", {})[0] == 200
        assert page.done.is_set()
        (flip,) = page.flips
        assert flip.bright and abs(flip.t_s - (mono + 0.5)) < 0.01

    def test_bad_requests_are_refused(self, page):
        assert _request(page, "GET", "/schedule", headers={"Host": "evil.example:80"})[0] == 403
        assert _request(page, "POST", "/flip", {"i": 0, "bright": True, "t_ms": "x"})[0] == 400
        assert _request(page, "POST", "/nope", {})[0] == 400
        assert _request(page, "GET", "/nope")[0] == 404
        status, _ = _request(page, "POST", "/flip", {"pad": "x" * 2000})
        assert status == 413
        assert page.flips == []

    def test_an_empty_host_is_refused_and_the_network_warned_of(self):
        with pytest.raises(ConfigError, match="--host"):
            FlashPage([1.0], host="", port=0)
        wide = FlashPage([1.0], host="0.0.0.0", port=0)
        try:
            assert wide.warning.startswith("warning: --host 0.0.0.0: the flashing page is open to the network")
            assert f"127.0.0.1:{wide.port}" in wide.warning
        finally:
            wide.close()

    def test_port_in_use_is_one_line(self, page):
        with pytest.raises(ConfigError, match="cannot listen on 127.0.0.1"):
            FlashPage([1.0], port=page.port)


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)")
def test_page_flashes_in_chromium_at_the_scheduled_times(page):
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            tab = browser.new_page(viewport={"width": 640, "height": 480})
            errors: list[str] = []
            tab.on("pageerror", lambda e: errors.append(str(e)))
            tab.goto(page.url)
            tab.click("#start")
            assert page.done.wait(10), "the page did not finish"
            assert errors == []
            colour = tab.evaluate("() => getComputedStyle(document.getElementById('screen')).backgroundColor")
            assert colour == "rgb(0, 0, 0)"
        finally:
            browser.close()
    flips = page.flips
    assert [f.bright for f in flips] == [True, False, True]
    # each reported within a few of the browser's frames of its scheduled time after the start
    for f, offset in zip(flips, page.offsets_s, strict=True):
        assert 0.0 <= f.t_s - (page.start_s + page.lead_s + offset) < 0.1


class _FilmingCapture:
    """A VideoCapture stand-in filming the page: a frame every ``period`` s (real time), bright when the page had
    reported a bright flip ``latency_s`` before it (the report comes when the browser presented the change)."""

    def __init__(self, pages: list, latency_s: float, period: float = 0.01) -> None:
        self.pages, self.latency_s, self.period = pages, latency_s, period
        self.next = time.monotonic()

    def isOpened(self) -> bool:  # noqa: N802
        return True

    def set(self, *_a) -> bool:
        return True

    def get(self, *_a) -> float:
        return 0.0

    def read(self):
        import numpy as np

        self.next += self.period
        time.sleep(max(0.0, self.next - time.monotonic()))
        shown = [f for f in (self.pages[0].flips if self.pages else []) if f.t_s < time.monotonic() - self.latency_s]
        level = 200 if shown and shown[-1].bright else 20
        return True, np.full((24, 32, 3), level, np.uint8)

    def release(self) -> None:
        pass


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)")
def test_latency_of_a_camera_filming_the_page_in_chromium(tmp_path, monkeypatch):
    import threading

    from jointvision.app import latency as latency_app

    pages: list = []
    real = latency_app.FlashPage

    def keep(*a, **k):
        pages.append(real(*a, **k))
        return pages[-1]

    monkeypatch.setattr(latency_app, "FlashPage", keep)
    said: list[str] = []
    result: dict = {}
    settings = latency_app.LatencySettings(flashes=12, min_interval_s=0.25, max_interval_s=0.35)
    worker = threading.Thread(target=lambda: result.setdefault("run", latency_app.measure(
        "0", tmp_path / "latency.toml", settings, port=0, say=said.append, wait_s=30,
        capture_factory=lambda _i: _FilmingCapture(pages, 0.1))), daemon=True)
    worker.start()
    for _ in range(200):
        if pages:
            break
        time.sleep(0.02)
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            tab = browser.new_page(viewport={"width": 640, "height": 480})
            tab.goto(pages[0].url)
            tab.click("#start")
            worker.join(30)
        finally:
            browser.close()
    assert not worker.is_alive()
    run = result["run"]
    assert pages[0].url in said[0]
    assert run.source == "camera 0" and run.truth_s is None and run.result.flashes == 12
    # the stand-in films with a 100 ms delay after the page's reports, frames 10 ms apart without exposure (a
    # flip's crossing off by up to 5 ms, 1 ms over the 12 flips) and the threads' timing: measured within 5 ms
    assert abs(run.camera_latency_s - 0.1) < 0.005
    assert (tmp_path / "latency.csv").exists()
