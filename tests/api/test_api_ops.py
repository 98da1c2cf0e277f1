"""Operations: Prometheus /metrics, /live and /ready, and the optional X-API-Key."""

from __future__ import annotations

import contextlib

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect
from swarmtrack_shared.bus import wait_for
from swarmtrack_shared.testing import client_settings, local_router

from swarmtrack_api.app import create_app

KEY = "k3y-" + "x" * 28
pytestmark = pytest.mark.timeout(60)


def _metric(text: str, name: str, **labels: str) -> float:
    """The value of one sample in Prometheus text output (labels matched exactly)."""
    label_text = ",".join(f'{k}="{v}"' for k, v in labels.items())
    wanted = f"{name}{{{label_text}}}" if labels else name
    for line in text.splitlines():
        if line.startswith("#"):
            continue
        series, _, value = line.rpartition(" ")
        if series == wanted:
            return float(value)
    raise AssertionError(f"{wanted} not in metrics:\n{text}")


def test_metrics_expose_counters_gauges_and_http_timings(api_settings, publisher, make_track, make_tracks_msg):
    """/metrics reports received/malformed messages, stored rows, current tracks per class and
    status, and request timings labelled by route template."""
    with TestClient(create_app(api_settings())) as client:
        publisher.wait_matched("rig0")
        publisher.publish_raw("rig0", b"{}", b"{}")
        publisher.publish(make_tracks_msg("rig0", 1, 1.0, [make_track(1), make_track(2, object_class="bird"),
                                                          make_track(3, status="lost")]))
        assert wait_for(lambda: client.get("/health").json()["db_rows"] == 3, 15.0)
        client.get("/api/v1/tracks/2")
        client.get("/api/v1/tracks/77")
        response = client.get("/metrics")
    text = response.text
    assert response.headers["content-type"].startswith("text/plain")
    assert _metric(text, "swarmtrack_api_events_total", event="tracks.received") == 2
    assert _metric(text, "swarmtrack_api_events_total", event="tracks.malformed") == 1
    assert _metric(text, "swarmtrack_api_history_rows") == 3
    assert _metric(text, "swarmtrack_api_bus_connected") == 1
    # (the exposition writes labels in name order)
    assert _metric(text, "swarmtrack_api_current_tracks", **{"class": "drone"}, rig="rig0", status="confirmed") == 1
    assert _metric(text, "swarmtrack_api_current_tracks", **{"class": "bird"}, rig="rig0", status="confirmed") == 1
    assert _metric(text, "swarmtrack_api_current_tracks", **{"class": "drone"}, rig="rig0", status="lost") == 1
    for status in ("200", "404"):
        assert _metric(text, "swarmtrack_api_http_request_duration_seconds_count",
                       method="GET", route="/api/v1/tracks/{track_id}", status=status) == 1


def test_live_and_ready_follow_the_bus_and_writer(api_settings):
    """/ready is 200 with the router up and 503 (naming the failed check) once the router is gone;
    /live stays 200 while the writer runs."""
    with contextlib.ExitStack() as router:
        endpoint = router.enter_context(local_router())
        with TestClient(create_app(api_settings(bus=client_settings(endpoint)))) as client:
            ready = client.get("/ready")
            live = client.get("/live")
            router.close()  # the router process goes away under the running API
            assert wait_for(lambda: client.get("/ready").status_code == 503, 10.0)
            not_ready = client.get("/ready")
            still_live = client.get("/live")
            health = client.get("/health").json()
    assert ready.status_code == 200 and ready.json()["checks"] == {"bus": True, "writer": True}
    assert live.status_code == 200
    assert not_ready.json()["checks"] == {"bus": False, "writer": True}
    assert still_live.status_code == 200
    assert health["status"] == "degraded" and health["bus_connected"] is False


def test_api_key_guards_data_but_not_probes(api_settings):
    """With api_key set, data and metrics need the X-API-Key header; health/live/ready do not."""
    with TestClient(create_app(api_settings(api_key=KEY))) as client:
        guarded = ["/api/v1/tracks", "/api/v1/tracks/1", "/api/v1/history", "/api/v1/tracks/1/history",
                   "/api/v1/history/export", "/api/v1/analytics", "/metrics"]
        without = {path: client.get(path).status_code for path in guarded}
        wrong = {path: client.get(path, headers={"X-API-Key": KEY + "x"}).status_code for path in guarded}
        right = client.get("/api/v1/tracks", headers={"X-API-Key": KEY})
        probes = {path: client.get(path).status_code for path in ("/health", "/live", "/ready")}
        with client.websocket_connect("/api/v1/stream", headers={"X-API-Key": KEY}):
            assert wait_for(lambda: client.app.state.runtime.broadcast.clients == 1, 15.0)
        with pytest.raises(WebSocketDisconnect) as refused:
            with client.websocket_connect("/api/v1/stream") as ws:
                ws.receive_json()
    assert set(without.values()) == {401} and set(wrong.values()) == {401}
    assert right.status_code == 200
    assert probes == {"/health": 200, "/live": 200, "/ready": 200}
    assert refused.value.code == 1008


def test_no_key_needed_by_default(api_settings):
    """On loopback without api_key, data endpoints answer without a header."""
    with TestClient(create_app(api_settings())) as client:
        assert client.get("/api/v1/tracks").status_code == 200
        assert client.get("/metrics").status_code == 200
