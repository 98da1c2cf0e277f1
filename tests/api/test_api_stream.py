"""WebSocket /api/v1/stream over the real bus, and the broadcast's bounded per-client queues."""

from __future__ import annotations

import asyncio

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
