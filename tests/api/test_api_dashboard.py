"""The web dashboard as a person uses it: the real API under uvicorn on loopback, a moving swarm,
previews and service stats published over a real zenoh router, and the page in headless Chromium
(Debian's /usr/bin/chromium driven by Playwright). Also the page's serving rules, the WebSocket's
?key= and the redaction of keys from the server's log lines."""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect
from swarmtrack_shared import bus, keys, schemas
from swarmtrack_shared.bus import Counters, wait_for
from swarmtrack_shared.rig import StereoRig
from swarmtrack_shared.service import LatencyRecorder, PeriodicStats
from swarmtrack_shared.testing import client_session

from swarmtrack_api.app import RedactKeyInUrls, create_app

pytestmark = pytest.mark.timeout(120)
KEY = "dashboard-" + "k" * 24
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
CONFIRMED_RGB = (0x34, 0xD3, 0x99)  # STATUS_COLOURS.confirmed in dashboard.js
CLASS_RGB = {"bird": (0xB4, 0xA5, 0xF5), "airplane": (0x8C, 0xCB, 0xEC), "helicopter": (0xEB, 0xA6, 0xCD)}  # CLASS_STYLES
DRONE_SIZE_M = 0.3
# Other objects than drones (issue 27), beside the swarm: id -> (class, vote share)
OTHERS = {21: ("bird", 0.8), 22: ("airplane", 0.95), 23: ("helicopter", 0.7)}


class MovingSwarm:
    """Publishes, from a thread, what the pipeline would: tracks of ``drones`` drones flying
    Lissajous paths inside the 2 m cube at ``rate_hz`` (with ``others``, also a bird and a
    helicopter beside the cube and an airplane far out: ``OTHERS``), a preview of the left camera (drones drawn
    where the rig projects them, with their boxes as detections) every ``preview_every`` frames,
    and ServiceStats of a detector and a tracker through the services' own PeriodicStats."""

    def __init__(self, publisher, session, rig_id: str = "rig0", drones: int = 8, rate_hz: float = 20.0,
                 preview_every: int = 8, others: bool = False) -> None:
        self.publisher, self.rig_id, self.drones, self.others = publisher, rig_id, drones, others
        self.rate_hz, self.preview_every = rate_hz, preview_every
        self.rig = StereoRig.looking_at(3.0, elevation_deg=10.0)
        self.seq = 0
        self.preview_seqs: list[int] = []
        self.tracks_of: dict[int, schemas.TracksMsg] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="swarm", daemon=True)
        self.counters = {name: Counters() for name in ("detector", "tracker")}
        self.latency = {name: LatencyRecorder() for name in ("detector", "tracker")}
        self._stats = [
            PeriodicStats(logging.getLogger("test"), self.counters[name], interval_s=0, session=session,
                          rig_id=rig_id, service=name, instance=f"{name}-test", latency=self.latency[name],
                          publish_interval_s=0.5,
                          extra=(lambda: {"tracks.alive": self.drones, "tracks.confirmed": self.drones - 2})
                          if name == "tracker" else None)
            for name in ("detector", "tracker")]

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, 3) and velocities (N, 3) at time t."""
        phase = np.arange(self.drones)[:, None] * 2.0 * math.pi / self.drones       # (N, 1)
        w = np.array([0.9, 0.7, 1.1])                                              # rad/s per axis
        amplitude = np.array([0.75, 0.6, 0.55])
        angle = w * t + phase * np.array([1.0, 1.0, 2.0])                            # (N, 3)
        return amplitude * np.sin(angle), amplitude * w * np.cos(angle)

    def boxes(self, positions: np.ndarray) -> np.ndarray:
        """Left-image boxes (N, 4) of drones 30 cm across."""
        uv, _, depth = self.rig.project(positions)
        half = DRONE_SIZE_M * self.rig.fx / depth / 2.0                              # (N,)
        return np.stack([uv[:, 0] - half, uv[:, 1] - half * 0.45, uv[:, 0] + half, uv[:, 1] + half * 0.45], axis=1)

    def image(self, boxes: np.ndarray) -> np.ndarray:
        rows = np.linspace(0.0, 1.0, self.rig.height)[:, None, None]                 # (H, 1, 1)
        sky = (1 - rows) * np.array([235.0, 200.0, 150.0]) + rows * np.array([200.0, 185.0, 170.0])
        image = np.broadcast_to(sky, (self.rig.height, self.rig.width, 3)).astype(np.uint8).copy()
        for x1, y1, x2, y2 in boxes.astype(int):
            cx, cy, w = (x1 + x2) // 2, (y1 + y2) // 2, x2 - x1
            cv2.rectangle(image, (cx - w // 6, y1 + 2), (cx + w // 6, y2 - 2), (40, 40, 45), -1)
            for rx in (x1 + w // 8, x2 - w // 8):
                cv2.ellipse(image, (rx, cy - 1), (w // 7, max(2, w // 22)), 0, 0, 360, (60, 60, 60), -1)
        return image

    def frame(self, seq: int) -> schemas.TracksMsg:
        t = seq / self.rate_hz
        positions, velocities = self.state(t)
        boxes = self.boxes(positions)
        tracks = []
        for i in range(self.drones):
            status = "tentative" if i == self.drones - 2 else "lost" if i == self.drones - 1 else "confirmed"
            tracks.append(schemas.Track(
                id=i + 1, status=status, predicted=status == "lost", position=tuple(positions[i]),
                velocity=tuple(velocities[i]), covariance=((1e-4, 0, 0), (0, 1e-4, 0), (0, 0, 4e-4)),
                age=seq, hits=seq if status != "lost" else max(0, seq - 5), last_seen_s=t,
                box_left=None if status == "lost" else tuple(float(v) for v in boxes[i])))
        if self.others:
            tracks += self.other_tracks(seq, t)
        return schemas.TracksMsg(rig_id=self.rig_id, seq=seq, capture_time_s=t, producer="tracker-test", tracks=tracks)

    def other_tracks(self, seq: int, t: float) -> list[schemas.Track]:
        """A bird drifting behind the cube (y = 1.05), a helicopter before it (y = -1.05), both
        off the drones' paths, and an airplane 40 m out (off the views: drawn at their edge)."""
        positions = np.array([[-0.9 + 0.3 * math.sin(0.5 * t), 1.05, 0.3], [40.0 - 2.0 * t, 25.0, 8.0],
                              [0.9, -1.05, -0.3 + 0.2 * math.sin(t)]])                   # (3, 3)
        velocities = np.array([[0.15 * math.cos(0.5 * t), 0.0, 0.0], [-2.0, 0.0, 0.0], [0.0, 0.0, 0.2 * math.cos(t)]])
        boxes = self.boxes(positions)
        inside = (boxes[:, 0] > 0) & (boxes[:, 2] < self.rig.width) & (boxes[:, 1] > 0) & (boxes[:, 3] < self.rig.height)
        return [schemas.Track(
            id=track_id, status="confirmed", predicted=False, position=tuple(positions[i]), velocity=tuple(velocities[i]),
            covariance=((1e-4, 0, 0), (0, 1e-4, 0), (0, 0, 4e-4)), age=seq, hits=seq, last_seen_s=t,
            box_left=tuple(float(v) for v in boxes[i]) if inside[i] else None,
            class_id=schemas.class_id_of(name), class_score=share)
            for i, (track_id, (name, share)) in enumerate(OTHERS.items())]

    def _run(self) -> None:
        while not self._stop.is_set():
            started = time.perf_counter()
            message = self.frame(self.seq)
            self.tracks_of[self.seq] = message
            if self.seq % self.preview_every == 0:
                boxes = np.array([t.box_left for t in message.tracks if t.box_left is not None])
                detections = [schemas.Detection(box=tuple(float(v) for v in b), score=0.9) for b in boxes]
                self.publisher.publish_preview(self.rig_id, self.seq, message.capture_time_s, self.image(boxes),
                                               detections)
                self.preview_seqs.append(self.seq)
            self.publisher.publish(message)
            self.counters["detector"].inc("frames.detected")
            self.counters["tracker"].inc("tracks.published")
            self.latency["detector"].observe("detect", 0.012)
            self.latency["tracker"].observe("track", 0.0008)
            self.seq += 1
            self._stop.wait(max(0.0, 1.0 / self.rate_hz - (time.perf_counter() - started)))

    def __enter__(self) -> "MovingSwarm":
        self.publisher.wait_matched(self.rig_id)
        self.publisher.wait_matched_key(keys.preview(self.rig_id))
        for stats in self._stats:
            stats.start()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5.0)
        for stats in self._stats:
            stats.stop()


@pytest.fixture
def browser():
    if not Path(CHROMIUM).exists():
        message = f"{CHROMIUM} is missing: apt-get install -y chromium (make setup-dev does it as root)"
        # CI installs the browser, so there a missing one is a failure, never a silent skip.
        if os.environ.get("SWARMTRACK_REQUIRE_BROWSER") == "1":
            pytest.fail(message)
        pytest.skip(message)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        launched = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield launched
        finally:
            launched.close()


def _drawn(page, canvas: str, drawn: str = "positions") -> dict:
    """What the canvas reports it drew (its data-positions: track id -> pixel position; or
    data-cameras: rig id -> pixel position), with the colour of the pixel at each position read in
    the same task, so both come from one rendered frame."""
    return page.evaluate("""([selector, drawn]) => {
        const canvas = document.querySelector(selector);
        const positions = JSON.parse(canvas.dataset[drawn] || "{}");
        const dpr = canvas.width / canvas.clientWidth;
        const ctx = canvas.getContext("2d");
        const pixels = {};
        for (const [id, [x, y]] of Object.entries(positions)) {
            pixels[id] = Array.from(ctx.getImageData(Math.round(x * dpr), Math.round(y * dpr), 1, 1).data.slice(0, 3));
        }
        return {positions, pixels, trailPoints: Number(canvas.dataset.trailPoints), seq: Number(canvas.dataset.seq)};
    }""", [canvas, drawn])


def test_dashboard_shows_moving_tracks_preview_analytics_and_services(api_settings, publisher, router_endpoint,
                                                                       serve, browser, tmp_path):
    """Loaded in Chromium, the page lists the tracks, draws them where they are (the pixel at each
    reported position has the status colour) and moves them with growing trails in both views over
    the WebSocket; shows the preview image of a published frame with the boxes of that frame's
    tracks; the swarm figures; and the reporting services as up."""
    with serve(api_settings()) as base, client_session(router_endpoint) as session, \
            MovingSwarm(publisher, session) as swarm:
        page = browser.new_page(viewport={"width": 1480, "height": 1050})
        errors: list[str] = []
        page.on("pageerror", lambda error: errors.append(str(error)))
        page.goto(base + "/")
        page.wait_for_selector('#transport[data-state="live"]', timeout=15_000)
        page.wait_for_selector('#tracks-table tbody tr[data-track-id="8"]', timeout=15_000)
        first = _drawn(page, "#view-top")
        side_first = _drawn(page, "#view-side")
        page.wait_for_timeout(900)
        second = _drawn(page, "#view-top")
        side_second = _drawn(page, "#view-side")
        rows = page.eval_on_selector_all("#tracks-table tbody tr",
                                         "rows => rows.map(r => [Number(r.dataset.trackId), r.dataset.status])")
        # Predicates as functions, not bare expressions: Playwright re-evaluates a bare expression
        # with eval() inside the page, which the dashboard's CSP (script-src 'self') refuses
        # whenever the condition is not already true on the first try.
        page.wait_for_function("() => document.querySelector('#preview-overlay').dataset.trackIds", timeout=15_000)
        image = page.evaluate("""() => { const img = document.querySelector('#preview-img');
            return {width: img.naturalWidth, height: img.naturalHeight, seq: Number(img.dataset.seq),
                    overlay: document.querySelector('#preview-overlay').dataset.trackIds}; }""")
        page.wait_for_selector('#services-table tr[data-service="tracker"][data-up="true"]', timeout=15_000)
        page.wait_for_selector('#services-table tr[data-service="detector"][data-up="true"]', timeout=15_000)
        page.wait_for_function("() => document.querySelector('#swarm-figures dd')?.textContent === '6'", timeout=15_000)
        page.wait_for_timeout(1500)  # let the trails grow to a few seconds for the picture
        page.screenshot(path=str(tmp_path / "dashboard.png"), full_page=True)
        shutil.copyfile(tmp_path / "dashboard.png", "/tmp/dashboard.png")
        published = swarm.tracks_of[image["seq"]]
    assert errors == []
    assert [tuple(r) for r in rows] == [(i, "tentative" if i == 7 else "lost" if i == 8 else "confirmed") for i in range(1, 9)]
    assert set(first["positions"]) == {str(i) for i in range(1, 9)}
    assert second["seq"] > first["seq"] and second["trailPoints"] > first["trailPoints"]
    for drawn in (first, second):  # confirmed tracks are filled discs of the status colour at their position
        coloured = [np.abs(np.subtract(drawn["pixels"][str(i)], CONFIRMED_RGB)).max() <= 40 for i in range(1, 7)]
        assert sum(coloured) >= 5, drawn["pixels"]  # one may sit under another drone's disc or label
    moved = [math.dist(first["positions"][i], second["positions"][i]) for i in first["positions"]]
    assert min(moved) > 2.0  # every drone flies at > 0.1 m/s: several pixels in 0.9 s
    assert any(side_first["positions"][i] != side_second["positions"][i] for i in side_first["positions"])
    assert (image["width"], image["height"]) == (640, 640) and image["seq"] in swarm.preview_seqs
    assert image["overlay"] == ",".join(str(t.id) for t in published.tracks if t.box_left is not None)


def _near(rgb, wanted, tolerance: int = 40) -> bool:
    return np.abs(np.subtract(rgb, wanted)).max() <= tolerance


def test_dashboard_shows_other_objects_muted_and_drones_first(api_settings, publisher, router_endpoint, serve,
                                                              browser, tmp_path):
    """Issue 27: beside the drones, a bird, an airplane and a helicopter are drawn in their class's
    colour and shape (the airplane, 40 m out, at the view's edge), listed after the drones with
    their class and vote share (also the views' tooltip), counted apart from the drones, left out
    of the swarm figures, and labelled by class on the camera preview. The class picker hides a
    class, and the address keeps it hidden when the page is opened again."""
    with serve(api_settings()) as base, client_session(router_endpoint) as session, \
            MovingSwarm(publisher, session, drones=4, others=True):
        page = browser.new_page(viewport={"width": 1480, "height": 1050})
        errors: list[str] = []
        page.on("pageerror", lambda error: errors.append(str(error)))
        page.goto(base + "/")
        page.wait_for_selector('#tracks-table tbody tr[data-track-id="23"]', timeout=15_000)
        page.wait_for_function("() => document.querySelector('#swarm-figures dd')?.textContent === '2'",
                               timeout=15_000)
        page.wait_for_function("() => (document.querySelector('#preview-overlay').dataset.trackIds || '')"
                               ".includes('21')", timeout=15_000)
        page.wait_for_timeout(1500)  # trails for the picture
        top, side = _drawn(page, "#view-top"), _drawn(page, "#view-side")
        classes = json.loads(page.get_attribute("#view-top", "data-classes"))
        rows = page.eval_on_selector_all("#tracks-table tbody tr", """rows => rows.map(r => [Number(r.dataset.trackId),
            r.dataset.class, r.classList.contains('other'), r.cells[1].textContent])""")
        badges = (page.text_content("#track-count"), page.text_content("#other-count"),
                  page.is_visible("#other-badge"), page.text_content("#swarm-caption"))
        canvas_width = page.evaluate("() => document.querySelector('#view-top').clientWidth")
        page.screenshot(path=str(tmp_path / "dashboard-classes.png"), full_page=True)
        shutil.copyfile(tmp_path / "dashboard-classes.png", "/tmp/dashboard-classes.png")
        bird_at = _drawn(page, "#view-top")["positions"]["21"]  # it drifts slowly: a pixel or two a frame
        page.hover("#view-top", position={"x": bird_at[0], "y": bird_at[1]})
        tooltip = page.get_attribute("#view-top", "title")

        page.click("#class-picker input[value=bird]")
        page.wait_for_function("() => !document.querySelector('#tracks-table tbody tr[data-track-id=\"21\"]')",
                               timeout=5_000)
        page.wait_for_function("() => !('21' in JSON.parse(document.querySelector('#view-top').dataset.classes))",
                               timeout=5_000)
        address = page.url
        drone_box_disabled = page.is_disabled("#class-picker input[value=drone]")
        again = browser.new_page(viewport={"width": 1480, "height": 1050})
        again.goto(address)
        again.wait_for_selector('#tracks-table tbody tr[data-track-id="23"]', timeout=15_000)
        bird_shown_again = again.is_checked("#class-picker input[value=bird]")
        rows_again = again.eval_on_selector_all("#tracks-table tbody tr", "rows => rows.map(r => Number(r.dataset.trackId))")
    assert errors == []
    assert classes == {**{str(i): "drone" for i in range(1, 5)}, "21": "bird", "22": "airplane", "23": "helicopter"}
    # drones first, then the others, muted, each with its class and (below 1) its vote share
    assert [tuple(r[:3]) for r in rows] == [(1, "drone", False), (2, "drone", False), (3, "drone", False),
                                            (4, "drone", False), (21, "bird", True), (22, "airplane", True),
                                            (23, "helicopter", True)]
    assert [r[3] for r in rows[3:]] == ["drone", "bird80%", "airplane95%", "helicopter70%"]
    assert badges == ("4 (2 confirmed)", "3", True, "confirmed drones")
    assert tooltip.startswith("21 · bird (80 % of its vote) · confirmed · "), tooltip
    for drawn in (top, side):  # each other object has its class's colour where it is drawn
        for track_id, (name, _) in OTHERS.items():
            assert _near(drawn["pixels"][str(track_id)], CLASS_RGB[name]), (track_id, drawn["pixels"])
        assert sum(_near(drawn["pixels"][str(i)], CONFIRMED_RGB) for i in (1, 2)) >= 1  # drones on top
    assert top["positions"]["22"][0] >= canvas_width - 8.5  # the airplane far out: at the right edge
    assert "hide=bird" in address and drone_box_disabled
    assert not bird_shown_again and 21 not in rows_again and 22 in rows_again


CAMERA_RGB = (0x5B, 0x8F, 0xC7)  # dashboard.js CAMERA_COLOUR


def _cameras(page, canvas: str) -> dict:
    """The cameras a view drew: rig id -> its pixel position ("at") and the colour there ("rgb")."""
    drawn = _drawn(page, canvas, "cameras")
    return {rig: {"at": at, "rgb": drawn["pixels"][rig]} for rig, at in drawn["positions"].items()}


def test_dashboard_draws_each_cameras_pose_and_view(api_settings, publisher, router_endpoint, serve, browser, tmp_path):
    """Issue 29: the fused world view shows every rig's camera where its camera says it stands
    (asked on the bus, keys.rig) with its view frustum; a rig's own view shows its camera only."""
    front = StereoRig.looking_at(3.0, elevation_deg=10.0, rig_id="rig0")  # on -Y, looking along +Y
    side = StereoRig.looking_at(3.0, 90.0, 10.0, rig_id="rig1")  # on +X, looking along -X
    with serve(api_settings(rig_poses_interval_s=0.5)) as base, client_session(router_endpoint) as session, \
            MovingSwarm(publisher, session, rig_id="world", drones=4):
        served = [bus.declare_rig_queryable(session, rig) for rig in (front, side)]
        try:
            page = browser.new_page(viewport={"width": 1480, "height": 1050})
            errors: list[str] = []
            page.on("pageerror", lambda error: errors.append(str(error)))
            page.goto(base + "/#rig=world")
            page.wait_for_function("() => Object.keys(JSON.parse(document.querySelector('#view-top').dataset.cameras"
                                   " || '{}')).length === 2", timeout=15_000)
            page.wait_for_selector('#tracks-table tbody tr[data-track-id="4"]', timeout=15_000)
            page.wait_for_timeout(500)
            top, elevation = _cameras(page, "#view-top"), _cameras(page, "#view-side")
            drones = _drawn(page, "#view-top")["positions"]
            page.screenshot(path=str(tmp_path / "dashboard-rigs.png"), full_page=True)
            shutil.copyfile(tmp_path / "dashboard-rigs.png", "/tmp/dashboard-rigs.png")
            one = browser.new_page(viewport={"width": 1480, "height": 1050})
            one.goto(base + "/#rig=rig1")
            one.wait_for_function("() => Object.keys(JSON.parse(document.querySelector('#view-top').dataset.cameras"
                                  " || '{}')).length > 0", timeout=15_000)
            only = _cameras(one, "#view-top")
        finally:
            for queryable in served:
                queryable.undeclare()
    assert errors == []
    assert set(top) == set(elevation) == {"rig0", "rig1"} and set(only) == {"rig1"}
    for drawn in (top, elevation, only):
        for camera in drawn.values():
            assert _near(camera["rgb"], CAMERA_RGB), drawn
    xs, ys = zip(*drones.values())
    assert len(drones) == 4
    # Top view (x right, y up): rig0 on -Y below the swarm, near its x; rig1 on +X right of it, near its y.
    (x0, y0), (x1, y1) = top["rig0"]["at"], top["rig1"]["at"]
    assert y0 > max(ys) + 50 and min(xs) - 60 < x0 < max(xs) + 60
    assert x1 > max(xs) + 50 and min(ys) - 60 < y1 < max(ys) + 60
    # Side view (x right, z up): rig1 on +X, right of rig0.
    assert elevation["rig1"]["at"][0] > elevation["rig0"]["at"][0] + 100


def test_dashboard_with_an_api_key(api_settings, publisher, router_endpoint, serve, browser):
    """With api_key set, the page asks for the key when it has none and works once it is typed in
    (WebSocket with ?key=); opened as /?key=... it drops the key from the address bar and, with
    ?transport=poll, polls /api/v1/tracks with X-API-Key; the preview image loads too."""
    with serve(api_settings(api_key=KEY)) as base, client_session(router_endpoint) as session, \
            MovingSwarm(publisher, session, drones=4):
        asked = browser.new_page()
        asked.goto(base + "/")
        asked.wait_for_selector("#key-form:not([hidden])", timeout=15_000)
        assert asked.eval_on_selector_all("#tracks-table tbody tr", "rows => rows.length") == 0
        asked.fill("#key-input", KEY)
        asked.click("#key-form button")
        asked.wait_for_selector('#transport[data-state="live"]', timeout=20_000)
        asked.wait_for_selector('#tracks-table tbody tr[data-track-id="4"]', timeout=15_000)

        polling = browser.new_page()
        polling.goto(base + f"/dashboard?key={KEY}&transport=poll")
        polling.wait_for_selector('#tracks-table tbody tr[data-track-id="4"]', timeout=15_000)
        polling.wait_for_function("() => document.querySelector('#preview-img').naturalWidth > 0", timeout=15_000)
        transport = polling.get_attribute("#transport", "data-state")
        address = polling.url
        key_form_hidden = polling.eval_on_selector("#key-form", "form => form.hidden")
    assert transport == "polling" and KEY not in address and "transport=poll" in address and key_form_hidden


def test_page_and_assets_need_no_key_but_data_does(api_settings):
    """/ and /dashboard serve the page with a strict CSP and its assets without a key; /docs still
    works; the page's data endpoints stay behind the key; the page is not in the OpenAPI schema."""
    with TestClient(create_app(api_settings(api_key=KEY))) as client:
        pages = [client.get(path) for path in ("/", "/dashboard")]
        script = client.get("/static/dashboard.js")
        style = client.get("/static/dashboard.css")
        docs = client.get("/docs")
        guarded = [client.get(path).status_code for path in
                   ("/api/v1/rigs", "/api/v1/rigs/rig0/preview", "/api/v1/rigs/rig0/preview.jpg", "/api/v1/services")]
        paths = client.get("/openapi.json").json()["paths"]
    for page in pages:
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        assert "default-src 'self'" in page.headers["content-security-policy"]
        assert 'src="static/dashboard.js"' in page.text and "http" not in page.text.split("<body>")[1]
    assert script.status_code == 200 and "javascript" in script.headers["content-type"]
    assert style.status_code == 200 and docs.status_code == 200
    assert guarded == [401, 401, 401, 401]
    assert "/" not in paths and "/dashboard" not in paths and "/api/v1/rigs/{rig}/preview" in paths


def test_stream_takes_the_key_as_a_query_parameter(api_settings):
    """Browsers cannot set WebSocket headers: ?key= opens the stream; a wrong one is refused (1008)."""
    with TestClient(create_app(api_settings(api_key=KEY))) as client:
        with client.websocket_connect(f"/api/v1/stream?key={KEY}"):
            assert wait_for(lambda: client.app.state.runtime.broadcast.clients == 1, 15.0)
        with pytest.raises(WebSocketDisconnect) as refused:
            with client.websocket_connect(f"/api/v1/stream?key={KEY}x") as ws:
                ws.receive_json()
    assert refused.value.code == 1008


def test_keys_in_urls_are_redacted_from_server_logs():
    """uvicorn's request lines keep their format but lose the key value; other queries stay."""
    record = logging.LogRecord("uvicorn.error", logging.INFO, __file__, 1, '%s - "WebSocket %s" [accepted]',
                               ("127.0.0.1:5000", f"/api/v1/stream?rig=rig0&key={KEY}&status=lost"), None)
    assert RedactKeyInUrls().filter(record)
    assert record.getMessage() == '127.0.0.1:5000 - "WebSocket /api/v1/stream?rig=rig0&key=***&status=lost" [accepted]'
    access = logging.LogRecord("uvicorn.access", logging.INFO, __file__, 1, '%s - "%s %s HTTP/%s" %d',
                               ("127.0.0.1:5000", "GET", f"/?key={KEY}", "1.1", 200), None)
    RedactKeyInUrls().filter(access)
    assert access.args[2] == "/?key=***" and KEY not in json.dumps(access.args)
