"""Fixtures of the API tests: settings on a real router, a real publisher, message builders."""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

import numpy as np
import pytest
import uvicorn
import zenoh
from swarmtrack_shared import bus, keys, schemas
from swarmtrack_shared.settings import build_settings
from swarmtrack_shared.testing import client_session, client_settings, free_port

from swarmtrack_api.app import create_app
from swarmtrack_api.settings import ApiSettings, WriterSettings
from swarmtrack_api.store import open_history


def pytest_configure(config):
    # starlette's TestClient asks for the httpx2 package; with the httpx installed it works unchanged.
    config.addinivalue_line("filterwarnings", "ignore:Using `httpx` with `starlette.testclient`")


def make_track(track_id: int, *, status: str = "confirmed", position=(0.0, 0.0, 1.0), velocity=(0.0, 0.0, 0.0),
               predicted: bool = False, t: float = 0.0, object_class: str = "drone",
               class_score: float = 1.0) -> schemas.Track:
    return schemas.Track(id=track_id, status=status, predicted=predicted, position=position, velocity=velocity,
                         covariance=((0.01, 0.001, 0.0), (0.001, 0.02, 0.002), (0.0, 0.002, 0.03)),
                         age=3, hits=2, last_seen_s=t, class_id=schemas.class_id_of(object_class),
                         class_score=class_score)


def make_tracks_msg(rig_id: str, seq: int, t: float, tracks: list[schemas.Track]) -> schemas.TracksMsg:
    return schemas.TracksMsg(rig_id=rig_id, seq=seq, capture_time_s=t, producer="test", tracks=tracks)


def make_image(width: int = 800, height: int = 800, seed: int = 0) -> np.ndarray:
    """A BGR test picture (H, W, 3) uint8: a gradient sky with a few dark blobs."""
    rng = np.random.default_rng(seed)
    rows = np.linspace(120, 220, height, dtype=np.float32)[:, None]                    # (H, 1)
    image = np.repeat(np.repeat(rows, width, axis=1)[:, :, None], 3, axis=2)           # (H, W, 3)
    image[..., 0] += 30  # bluish
    for x, y in rng.integers(60, min(width, height) - 60, size=(5, 2)):
        image[y - 12:y + 12, x - 20:x + 20] = 30
    return np.clip(image, 0, 255).astype(np.uint8)


class TracksPublisher:
    """Publishes TracksMsg on keys.tracks(rig) (and previews, stats) from its own real zenoh session."""

    def __init__(self, session: zenoh.Session) -> None:
        self._session = session
        self._publishers: dict[str, zenoh.Publisher] = {}

    def _publisher_for(self, key: str) -> zenoh.Publisher:
        if key not in self._publishers:
            self._publishers[key] = bus.declare_publisher(self._session, key)
        return self._publishers[key]

    def _publisher(self, rig_id: str) -> zenoh.Publisher:
        return self._publisher_for(keys.tracks(rig_id))

    def wait_matched_key(self, key: str, timeout_s: float = 15.0) -> None:
        """Block until the API's subscriber is known to this publisher (else early puts are lost)."""
        publisher = self._publisher_for(key)
        assert bus.wait_for(lambda: publisher.matching_status.matching, timeout_s), f"API never subscribed to {key}"

    def wait_matched(self, rig_id: str, timeout_s: float = 15.0) -> None:
        self.wait_matched_key(keys.tracks(rig_id), timeout_s)

    def put(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        self._publisher_for(key).put(payload, attachment=attachment)

    def publish_preview(self, rig_id: str, seq: int, t: float, image: np.ndarray,
                        detections: list[schemas.Detection]) -> schemas.PreviewHeader:
        """The detector's preview of frame ``seq`` (downscaled JPEG + PreviewHeader)."""
        jpeg, attachment = schemas.encode_preview({"rig_id": rig_id, "seq": seq, "capture_time_s": t,
                                                   "producer": "test"}, image, detections)
        self.put(keys.preview(rig_id), jpeg, attachment)
        return schemas.PreviewHeader.model_validate_json(attachment)

    def publish_stats(self, stats: schemas.ServiceStats) -> None:
        self.put(keys.stats(stats.rig_id, stats.service, stats.producer), *schemas.encode(stats))

    def publish(self, message: schemas.TracksMsg) -> None:
        payload, attachment = schemas.encode(message)
        self._publisher(message.rig_id).put(payload, attachment=attachment)

    def publish_raw(self, rig_id: str, payload: bytes, attachment: bytes | None) -> None:
        self._publisher(rig_id).put(payload, attachment=attachment)

    def publish_frames(self, rig_id: str, frames: int, tracks_per_frame: int, t0: float = 100.0) -> None:
        """Frames seq 0.. at 25 Hz from ``t0``; track i+1 sits at z=i and moves 1 cm a frame in x."""
        for seq in range(frames):
            t = t0 + seq * 0.04
            self.publish(make_tracks_msg(rig_id, seq, t, [
                make_track(i + 1, position=(0.01 * seq, 0.0, float(i)), t=t) for i in range(tracks_per_frame)]))


@pytest.fixture(name="make_track", scope="session")
def _make_track():
    return make_track


@pytest.fixture(name="make_image", scope="session")
def _make_image():
    return make_image


@pytest.fixture(name="make_tracks_msg", scope="session")
def _make_tracks_msg():
    return make_tracks_msg


@pytest.fixture(name="tracks_publisher", scope="session")
def _tracks_publisher():
    """The TracksPublisher class, for fixtures wider than one test (they open their own session)."""
    return TracksPublisher


@pytest.fixture
def publisher(router_endpoint):
    with client_session(router_endpoint) as session:
        yield TracksPublisher(session)


@pytest.fixture
def history_backend(request):
    """The backend of this test's history: SQLite unless the test says ``@on_both_backends``
    (history_backends.py)."""
    return getattr(request, "param", "sqlite")


@pytest.fixture
def history_fields(history_backend, tmp_path, request):
    """The ApiSettings fields that put this test's history on its backend (a new database)."""
    if history_backend == "postgresql":
        return {"db_url": request.getfixturevalue("postgres_url"), "db_path": tmp_path / "unused.sqlite3"}
    return {"db_path": tmp_path / "history.sqlite3"}


@pytest.fixture
def make_history(history_fields):
    """Factory of the test's History (``open_history`` of its settings); each closed after the test."""
    made = []

    def make(**settings):
        history = open_history(build_settings(ApiSettings, environ={}, **history_fields, **settings))
        made.append(history)
        return history

    yield make
    for history in made:
        history.close()


@pytest.fixture
def api_settings(router_endpoint, history_fields):
    """Factory of ApiSettings on the test router and the test's history (a tmp SQLite file, or a
    new database on the test server), isolated from the env."""

    def make(**overrides) -> ApiSettings:
        fields = {"bus": client_settings(router_endpoint), **history_fields,
                  "writer": WriterSettings(flush_interval_s=0.05)}
        fields.update(overrides)
        return build_settings(ApiSettings, environ={}, **fields)

    return make


@contextlib.contextmanager
def serve(settings: ApiSettings) -> Iterator[str]:
    """The app under a real uvicorn server on a free loopback port, in a thread; yields its base URL."""
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, log_config=None,
                                           lifespan="on", timeout_graceful_shutdown=2))
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    try:
        assert bus.wait_for(lambda: server.started or not thread.is_alive(), 30.0), "uvicorn did not start"
        assert server.started, "uvicorn exited during start-up"
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(15.0)


@pytest.fixture(name="serve", scope="session")
def _serve():
    return serve


@contextlib.contextmanager
def feed_tracks(publisher: TracksPublisher, rig_id: str = "rig0", tracks: int = 3,
                period_s: float = 0.02) -> Iterator[None]:
    """Publishes a frame of ``tracks`` confirmed tracks of ``rig_id`` every ``period_s`` (seq 0..,
    capture time seq * period_s) from a thread while the block runs: live data for stream readers."""
    stop = threading.Event()

    def run() -> None:
        seq = 0
        while not stop.is_set():
            t = seq * period_s
            publisher.publish(make_tracks_msg(rig_id, seq, t, [
                make_track(i + 1, position=(0.01 * seq, 0.5 * i, 2.0), velocity=(0.25, 0.0, 0.0), t=t)
                for i in range(tracks)]))
            seq += 1
            stop.wait(period_s)

    publisher.wait_matched(rig_id)
    thread = threading.Thread(target=run, name=f"feed-{rig_id}", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(5.0)


@pytest.fixture(name="feed_tracks", scope="session")
def _feed_tracks():
    return feed_tracks
