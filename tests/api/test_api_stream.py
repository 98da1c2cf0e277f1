"""WebSocket /api/v1/stream and server-sent events /api/v1/stream/sse over the real bus, and the
broadcast's bounded per-client queues."""

from __future__ import annotations

import asyncio
import json
import re
from collections.abc import Iterator

import httpx
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect
from swarmtrack_shared.bus import Counters, wait_for

from swarmtrack_api.app import create_app
from swarmtrack_api.broadcast import TracksBroadcast
from swarmtrack_api.settings import StreamSettings

pytestmark = pytest.mark.timeout(60)  # a missing update must fail the test, not hang it


def _wait_clients(client: TestClient, n: int) -> None:
    assert wait_for(lambda: client.app.state.runtime.broadcast.clients == n, 15.0)


def test_stream_pushes_filtered_updates(api_settings, publisher, make_track, make_tracks_msg):
    """Updates of the chosen rig arrive in order, holding only tracks of the chosen statuses."""
    with TestClient(create_app(api_settings())) as client:
        publisher.wait_matched("rig0")
        publisher.wait_matched("rig1")
        with client.websocket_connect("/api/v1/stream?rig=rig0&status=confirmed&status=tentative") as ws:
            _wait_clients(client, 1)
            publisher.publish(make_tracks_msg("rig1", 1, 1.0, [make_track(1)]))
            publisher.publish(make_tracks_msg("rig0", 1, 1.0, [make_track(3), make_track(2, status="lost"),
                                                              make_track(1, status="tentative")]))
            first = ws.receive_json()
            publisher.publish(make_tracks_msg("rig0", 2, 1.04, [make_track(3, position=(1.0, 2.0, 3.0))]))
            second = ws.receive_json()
        _wait_clients(client, 0)  # a closed socket leaves the broadcast
    assert (first["rig_id"], first["seq"], first["count"]) == ("rig0", 1, 2)
    assert [(t["id"], t["status"]) for t in first["data"]] == [(1, "tentative"), (3, "confirmed")]
    assert first["updated_at"] == 1.0 and first["data"][1]["rig_id"] == "rig0"
    assert (second["rig_id"], second["seq"]) == ("rig0", 2) and second["data"][0]["position"] == [1.0, 2.0, 3.0]


def test_stream_refuses_clients_beyond_max(api_settings):
    """The client over max_clients is closed with 1013 (try again later)."""
    with TestClient(create_app(api_settings(stream={"max_clients": 1}))) as client:
        with client.websocket_connect("/api/v1/stream"):
            _wait_clients(client, 1)
            with client.websocket_connect("/api/v1/stream") as refused:
                with pytest.raises(WebSocketDisconnect) as closed:
                    refused.receive_json()
        counters = client.app.state.runtime.counters
    assert closed.value.code == 1013 and counters.get("stream.refused") == 1


def test_slow_client_loses_oldest_updates(make_track, make_tracks_msg):
    """A full client queue drops its oldest update (counted) and keeps the newest; other rigs
    never enter a rig-filtered queue."""
    counters = Counters()
    broadcast = TracksBroadcast(StreamSettings(client_queue=2), counters)

    async def run() -> list[int]:
        broadcast.bind(asyncio.get_running_loop())
        client = broadcast.subscribe(frozenset({"rig0"}))
        for seq in range(5):
            broadcast.publish_threadsafe(make_tracks_msg("rig0", seq, float(seq), [make_track(1)]))
            broadcast.publish_threadsafe(make_tracks_msg("rig1", seq, float(seq), [make_track(1)]))
        await asyncio.sleep(0.05)  # let the scheduled deliveries run
        return [client.queue.get_nowait().seq for _ in range(client.queue.qsize())]

    assert asyncio.run(run()) == [3, 4]
    assert counters.get("stream.dropped") == 3


def _clients(base: str, key: str | None = None) -> float:
    """The stream-clients gauge of /metrics."""
    text = httpx.get(f"{base}/metrics", headers={"X-API-Key": key} if key else {}, timeout=5).text
    return float(re.search(r"^swarmtrack_api_stream_clients (\S+)$", text, re.MULTILINE).group(1))


def _sse_data(lines: Iterator[str]) -> Iterator[dict]:
    """The JSON of each ``data:`` line of an event stream (comments and blank lines skipped)."""
    for line in lines:
        if line.startswith("data:"):
            yield json.loads(line.removeprefix("data:"))


def test_sse_pushes_filtered_updates(api_settings, serve, publisher, make_track, make_tracks_msg):
    """Over real HTTP (uvicorn, httpx), /stream/sse sends one ``data:`` event per TracksMsg of the
    chosen rig, holding the WebSocket's JSON with only tracks of the chosen statuses; closing the
    connection leaves the broadcast."""
    with serve(api_settings()) as base:
        publisher.wait_matched("rig0")
        publisher.wait_matched("rig1")
        params = {"rig": "rig0", "status": ["confirmed", "tentative"]}
        with httpx.stream("GET", f"{base}/api/v1/stream/sse", params=params, timeout=20) as response:
            assert wait_for(lambda: _clients(base) == 1, 15.0)
            publisher.publish(make_tracks_msg("rig1", 1, 1.0, [make_track(1)]))
            publisher.publish(make_tracks_msg("rig0", 1, 1.0, [make_track(3), make_track(2, status="lost"),
                                                              make_track(1, status="tentative")]))
            publisher.publish(make_tracks_msg("rig0", 2, 1.04, [make_track(3, position=(1.0, 2.0, 3.0))]))
            events = _sse_data(response.iter_lines())
            first, second = next(events), next(events)
            content_type = response.headers["content-type"]
        assert wait_for(lambda: _clients(base) == 0, 15.0)  # a closed connection leaves the broadcast
    assert response.status_code == 200 and content_type.startswith("text/event-stream")
    assert set(first) == {"rig_id", "seq", "updated_at", "data", "count"}
    assert (first["rig_id"], first["seq"], first["count"]) == ("rig0", 1, 2)
    assert [(t["id"], t["status"]) for t in first["data"]] == [(1, "tentative"), (3, "confirmed")]
    assert (second["rig_id"], second["seq"]) == ("rig0", 2) and second["data"][0]["position"] == [1.0, 2.0, 3.0]


def test_sse_key_refusals_and_client_limit(api_settings, serve):
    """With an api_key the stream needs it (header or ?key=, else 401 JSON); the client over
    max_clients gets 503 before any event; filters are checked like any query (422)."""
    key = "sse-" + "k" * 20
    with serve(api_settings(api_key=key, stream={"max_clients": 1})) as base:
        url = f"{base}/api/v1/stream/sse"
        without_key = httpx.get(url, timeout=5)
        typo = httpx.get(url, params={"key": key, "stauts": "lost"}, timeout=5)
        with httpx.stream("GET", url, params={"key": key}, timeout=20) as first:
            assert wait_for(lambda: _clients(base, key) == 1, 15.0)
            refused = httpx.get(url, headers={"X-API-Key": key}, timeout=5)
    assert without_key.status_code == 401 and without_key.headers["content-type"] == "application/json"
    assert typo.status_code == 422 and first.status_code == 200
    assert refused.status_code == 503 and refused.json() == {"detail": "too many stream clients"}

