"""Fixtures of the API tests: settings on a real router, a real publisher, message builders."""

from __future__ import annotations

import pytest
import zenoh
from swarmtrack_shared import bus, keys, schemas
from swarmtrack_shared.settings import build_settings
from swarmtrack_shared.testing import client_session, client_settings

from swarmtrack_api.settings import ApiSettings, WriterSettings


def pytest_configure(config):
    # starlette's TestClient asks for the httpx2 package; with the httpx installed it works unchanged.
    config.addinivalue_line("filterwarnings", "ignore:Using `httpx` with `starlette.testclient`")


def make_track(track_id: int, *, status: str = "confirmed", position=(0.0, 0.0, 1.0), velocity=(0.0, 0.0, 0.0),
               predicted: bool = False, t: float = 0.0) -> schemas.Track:
    return schemas.Track(id=track_id, status=status, predicted=predicted, position=position, velocity=velocity,
                         covariance=((0.01, 0.001, 0.0), (0.001, 0.02, 0.002), (0.0, 0.002, 0.03)),
                         age=3, hits=2, last_seen_s=t)


def make_tracks_msg(rig_id: str, seq: int, t: float, tracks: list[schemas.Track]) -> schemas.TracksMsg:
    return schemas.TracksMsg(rig_id=rig_id, seq=seq, capture_time_s=t, producer="test", tracks=tracks)


class TracksPublisher:
    """Publishes TracksMsg on keys.tracks(rig) from its own real zenoh session."""

    def __init__(self, session: zenoh.Session) -> None:
        self._session = session
        self._publishers: dict[str, zenoh.Publisher] = {}

    def _publisher(self, rig_id: str) -> zenoh.Publisher:
        if rig_id not in self._publishers:
            self._publishers[rig_id] = bus.declare_publisher(self._session, keys.tracks(rig_id))
        return self._publishers[rig_id]

    def wait_matched(self, rig_id: str, timeout_s: float = 15.0) -> None:
        """Block until the API's subscriber is known to this publisher (else early puts are lost)."""
        publisher = self._publisher(rig_id)
        assert bus.wait_for(lambda: publisher.matching_status.matching, timeout_s), "API never subscribed"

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


@pytest.fixture(name="make_track")
def _make_track():
    return make_track


@pytest.fixture(name="make_tracks_msg")
def _make_tracks_msg():
    return make_tracks_msg


@pytest.fixture
def publisher(router_endpoint):
    with client_session(router_endpoint) as session:
        yield TracksPublisher(session)


@pytest.fixture
def api_settings(router_endpoint, tmp_path):
    """Factory of ApiSettings on the test router and a tmp SQLite file, isolated from the env."""

    def make(**overrides) -> ApiSettings:
        fields = {"bus": client_settings(router_endpoint), "db_path": tmp_path / "history.sqlite3",
                  "writer": WriterSettings(flush_interval_s=0.05)}
        fields.update(overrides)
        return build_settings(ApiSettings, environ={}, **fields)

    return make
