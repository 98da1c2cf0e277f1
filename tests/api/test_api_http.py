"""The API end to end: a real router, a real publisher, real SQLite, HTTP through TestClient
(which runs the app's lifespan, so the zenoh session and the writer thread are the real ones)."""

from __future__ import annotations

from fastapi.testclient import TestClient
from swarmtrack_shared import schemas
from swarmtrack_shared.bus import wait_for

from swarmtrack_api.app import create_app
from history_backends import on_both_backends



def wait_rows(client: TestClient, rows: int, timeout_s: float = 15.0) -> None:
    assert wait_for(lambda: client.get("/health").json()["db_rows"] >= rows, timeout_s), \
        f"history never reached {rows} rows: {client.get('/health').json()}"


def wait_count(client: TestClient, count: int, timeout_s: float = 15.0, **params) -> dict:
    assert wait_for(lambda: client.get("/api/v1/tracks", params=params).json()["count"] == count, timeout_s)
    return client.get("/api/v1/tracks", params=params).json()


def test_tracks_appear_with_every_field(api_settings, publisher, make_track, make_tracks_msg):
    """A published TracksMsg becomes the current tracks, each with its state and capture time."""
    with TestClient(create_app(api_settings())) as client:
        publisher.wait_matched("rig0")
        publisher.publish(make_tracks_msg("rig0", 1, 10.0, [
            make_track(2, position=(0.1, 0.2, 0.3), velocity=(1.0, 0.0, -1.0), t=10.0),
            make_track(1, status="tentative", predicted=True, t=9.96),
        ]))
        body = wait_count(client, 2)
    assert [tr["id"] for tr in body["data"]] == [1, 2]  # ordered by id within a rig
    first, second = body["data"]
    assert first["status"] == "tentative" and first["predicted"] is True and first["last_seen_s"] == 9.96
    assert second["position"] == [0.1, 0.2, 0.3] and second["velocity"] == [1.0, 0.0, -1.0]
    assert second["covariance"][1] == [0.001, 0.02, 0.002]
    assert (second["rig_id"], second["updated_at"], second["seq"]) == ("rig0", 10.0, 1)
    assert (second["age"], second["hits"], second["last_seen_s"]) == (3, 2, 10.0)


def test_latest_message_replaces_the_rigs_tracks(api_settings, publisher, make_track, make_tracks_msg):
    """Current tracks are the latest message of the rig: a track the tracker dropped disappears."""
    with TestClient(create_app(api_settings())) as client:
        publisher.wait_matched("rig0")
        publisher.publish(make_tracks_msg("rig0", 1, 1.0, [make_track(1), make_track(2)]))
        wait_count(client, 2)
        publisher.publish(make_tracks_msg("rig0", 2, 1.04, [make_track(2)]))
        body = wait_count(client, 1)
    assert body["data"][0]["id"] == 2 and body["data"][0]["seq"] == 2


def test_filters_by_status_and_rig(api_settings, publisher, make_track, make_tracks_msg):
    """?status= and ?rig= narrow the current tracks; repeated values are a union."""
    with TestClient(create_app(api_settings())) as client:
        publisher.wait_matched("rig0")
        publisher.wait_matched("rig1")
        publisher.publish(make_tracks_msg("rig0", 1, 1.0, [make_track(1), make_track(2, status="lost")]))
        publisher.publish(make_tracks_msg("rig1", 1, 1.0, [make_track(1, status="tentative")]))
        wait_count(client, 3)
        lost = client.get("/api/v1/tracks", params={"status": "lost"}).json()
        rig1 = client.get("/api/v1/tracks", params={"rig": "rig1"}).json()
        both = client.get("/api/v1/tracks", params=[("status", "lost"), ("status", "tentative")]).json()
        bad = client.get("/api/v1/tracks", params={"status": "gone"})
    assert [(t["rig_id"], t["id"]) for t in lost["data"]] == [("rig0", 2)]
    assert [(t["rig_id"], t["id"]) for t in rig1["data"]] == [("rig1", 1)]
    assert both["count"] == 2
    assert bad.status_code == 422


def test_one_track_404_and_409(api_settings, publisher, make_track, make_tracks_msg):
    """A track by id: 404 names the id; an id on two rigs is 409 unless ?rig= picks one."""
    with TestClient(create_app(api_settings())) as client:
        publisher.wait_matched("rig0")
        publisher.wait_matched("rig1")
        publisher.publish(make_tracks_msg("rig0", 1, 1.0, [make_track(1), make_track(5)]))
        publisher.publish(make_tracks_msg("rig1", 1, 1.0, [make_track(1, position=(1.0, 1.0, 1.0))]))
        wait_count(client, 3)
        unique = client.get("/api/v1/tracks/5")
        missing = client.get("/api/v1/tracks/99")
        ambiguous = client.get("/api/v1/tracks/1")
        chosen = client.get("/api/v1/tracks/1", params={"rig": "rig1"})
        wrong_rig = client.get("/api/v1/tracks/5", params={"rig": "rig1"})
    assert unique.status_code == 200 and unique.json()["rig_id"] == "rig0"
    assert missing.status_code == 404 and "track 99" in missing.json()["detail"]
    assert ambiguous.status_code == 409 and "rig0, rig1" in ambiguous.json()["detail"]
    assert chosen.status_code == 200 and chosen.json()["position"] == [1.0, 1.0, 1.0]
    assert wrong_rig.status_code == 404 and "rig1" in wrong_rig.json()["detail"]


def test_stale_rig_leaves_current_tracks(api_settings, publisher, make_track, make_tracks_msg):
    """A rig silent for longer than stale_after_s is not reported as current (its history stays)."""
    with TestClient(create_app(api_settings(stale_after_s=0.3))) as client:
        publisher.wait_matched("rig0")
        publisher.publish(make_tracks_msg("rig0", 1, 1.0, [make_track(1)]))
        wait_count(client, 1)
        wait_count(client, 0, timeout_s=3.0)
        health = client.get("/health").json()
        history = client.get("/api/v1/history").json()
    assert health["rigs"][0]["stale"] is True
    assert history["count"] == 1


@on_both_backends
def test_history_time_range_and_cursor_pagination(api_settings, publisher):
    """History is in time order; start/end bound it; following 'next' visits every row once."""
    with TestClient(create_app(api_settings())) as client:
        publisher.wait_matched("rig0")
        publisher.publish_frames("rig0", frames=20, tracks_per_frame=3)
        wait_rows(client, 60)
        everything = client.get("/api/v1/history", params={"limit": 10_000}).json()
        in_range = client.get("/api/v1/history", params={"start": 100.19, "end": 100.41, "limit": 1000}).json()
        pages, cursor = [], None
        while True:
            params = {"limit": 7, "start": 100.0} | ({"cursor": cursor} if cursor else {})
            page = client.get("/api/v1/history", params=params).json()
            pages.append(page)
            cursor = page["next"]
            if cursor is None:
                break
        over_cap = client.get("/api/v1/history", params={"limit": 10_001})
        reversed_range = client.get("/api/v1/history", params={"start": 5, "end": 1})
        malformed_cursor = client.get("/api/v1/history", params={"cursor": "not a cursor!"})
        unknown_cursor = client.get("/api/v1/history", params={"cursor": "not-a-cursor"})
    times = [row["t"] for row in everything["data"]]
    assert everything["count"] == 60 and everything["next"] is None and times == sorted(times)
    assert [r["seq"] for r in in_range["data"]] == [seq for seq in range(5, 11) for _ in range(3)]
    paged = [(r["t"], r["track_id"]) for p in pages for r in p["data"]]
    assert paged == [(r["t"], r["track_id"]) for r in everything["data"]]
    assert [p["count"] for p in pages] == [7] * 8 + [4]
    assert over_cap.status_code == 422
    # start after end is an empty range, not an error (no schema can relate two parameters)
    assert reversed_range.status_code == 200 and reversed_range.json()["count"] == 0
    # Off the documented pattern: 422; of its form but no page's token: 404 (as the schema says).
    assert malformed_cursor.status_code == 422 and unknown_cursor.status_code == 404


@on_both_backends
def test_track_history_by_id_and_rig(api_settings, publisher):
    """/tracks/{id}/history returns that track's states only; unknown ids 404, shared ids 409."""
    with TestClient(create_app(api_settings())) as client:
        publisher.wait_matched("rig0")
        publisher.wait_matched("rig1")
        publisher.publish_frames("rig0", frames=5, tracks_per_frame=2)
        publisher.publish_frames("rig1", frames=3, tracks_per_frame=1)
        wait_rows(client, 13)
        only_rig0 = client.get("/api/v1/tracks/2/history").json()
        shared = client.get("/api/v1/tracks/1/history")
        rig1 = client.get("/api/v1/tracks/1/history", params={"rig": "rig1"}).json()
        missing = client.get("/api/v1/tracks/42/history")
        window = client.get("/api/v1/tracks/2/history", params={"start": 100.05, "limit": 2}).json()
    assert only_rig0["count"] == 5 and {r["track_id"] for r in only_rig0["data"]} == {2}
    assert [r["seq"] for r in only_rig0["data"]] == [0, 1, 2, 3, 4]
    assert only_rig0["data"][0]["covariance"][0] == [0.01, 0.001, 0.0]  # rebuilt from the upper triangle
    assert only_rig0["data"][0]["covariance"][2] == [0.0, 0.002, 0.03]
    assert shared.status_code == 409
    assert rig1["count"] == 3 and {r["rig_id"] for r in rig1["data"]} == {"rig1"}
    assert missing.status_code == 404 and "42" in missing.json()["detail"]
    assert [r["seq"] for r in window["data"]] == [2, 3] and window["next"] is not None


@on_both_backends
def test_history_survives_restart(api_settings, publisher):
    """Rows written by one app are served by a new app on the same SQLite file."""
    settings = api_settings()
    with TestClient(create_app(settings)) as client:
        publisher.wait_matched("rig0")
        publisher.publish_frames("rig0", frames=4, tracks_per_frame=2)
        assert wait_for(lambda: client.get("/health").json()["messages_received"] == 4, 15.0)
    # The first app is shut down: its lifespan exit flushed the writer and closed the session.
    with TestClient(create_app(settings)) as client:
        health = client.get("/health").json()
        history = client.get("/api/v1/tracks/1/history").json()
        current = client.get("/api/v1/tracks").json()
    assert health["db_rows"] == 8
    assert [r["seq"] for r in history["data"]] == [0, 1, 2, 3]
    assert current["count"] == 0  # current state is live data, not restored from history


def test_shutdown_flushes_pending_rows(api_settings, publisher):
    """Rows still waiting for a flush when the app stops are written, not lost."""
    settings = api_settings(writer={"flush_interval_s": 30.0, "flush_rows": 1_000_000})
    with TestClient(create_app(settings)) as client:
        publisher.wait_matched("rig0")
        publisher.publish_frames("rig0", frames=3, tracks_per_frame=2)
        assert wait_for(lambda: client.get("/health").json()["messages_received"] == 3, 15.0)
        assert client.get("/health").json()["db_rows"] == 0  # nothing flushed yet
    with TestClient(create_app(settings)) as client:
        assert client.get("/health").json()["db_rows"] == 6


def test_malformed_messages_are_counted_and_service_goes_on(api_settings, publisher, make_track, make_tracks_msg):
    """Garbage, wrong types and schema violations are counted as malformed; good ones still land."""
    good = make_tracks_msg("rig0", 1, 1.0, [make_track(1)])
    payload, attachment = schemas.encode(good)
    with TestClient(create_app(api_settings())) as client:
        publisher.wait_matched("rig0")
        publisher.publish_raw("rig0", b"not json", attachment)
        publisher.publish_raw("rig0", payload, None)
        publisher.publish_raw("rig0", payload.replace(b'"confirmed"', b'"exploded"'), attachment)
        publisher.publish_raw("rig0", payload, attachment.replace(b'"tracks"', b'"points"'))
        publisher.publish(good)
        wait_count(client, 1)
        health = client.get("/health").json()
    assert health["messages_received"] == 5 and health["messages_malformed"] == 4
    assert health["status"] == "ok" and health["bus_connected"] is True


def test_rigs_setting_limits_subscription(api_settings, publisher, make_track, make_tracks_msg):
    """With rigs=["rig1"], tracks of other rigs are neither current nor stored."""
    with TestClient(create_app(api_settings(rigs=["rig1"]))) as client:
        publisher.wait_matched("rig1")
        publisher.publish(make_tracks_msg("rig0", 1, 1.0, [make_track(1)]))
        publisher.publish(make_tracks_msg("rig1", 1, 1.0, [make_track(7)]))
        body = wait_count(client, 1)
        wait_rows(client, 1)
        health = client.get("/health").json()
    assert body["data"][0]["rig_id"] == "rig1" and health["messages_received"] == 1


def test_openapi_documents_resources(api_settings):
    """/docs is served and the schema names the response model of each resource."""
    with TestClient(create_app(api_settings())) as client:
        docs = client.get("/docs")
        schema = client.get("/openapi.json").json()
    assert docs.status_code == 200
    ok = {path: schema["paths"][path]["get"]["responses"]["200"]["content"]["application/json"]["schema"]["$ref"]
          for path in ("/api/v1/tracks", "/api/v1/tracks/{track_id}", "/api/v1/history", "/health")}
    assert ok == {"/api/v1/tracks": "#/components/schemas/TracksPublic",
                  "/api/v1/tracks/{track_id}": "#/components/schemas/TrackPublic",
                  "/api/v1/history": "#/components/schemas/HistoryPage",
                  "/health": "#/components/schemas/HealthPublic"}


def test_unknown_query_parameters_and_huge_ids_are_refused(api_settings):
    """A parameter the route does not declare (a typo) is a 422 naming it, not silently ignored;
    ids beyond SQLite's 64-bit integers are a 422, not a server error."""
    with TestClient(create_app(api_settings())) as client:
        typo = client.get("/api/v1/tracks", params={"stauts": "lost"})
        on_health = client.get("/health", params={"verbose": "1"})
        known = client.get("/api/v1/tracks", params={"status": "lost"})
        huge = [client.get(path).status_code for path in (f"/api/v1/tracks/{2**63}", f"/api/v1/tracks/{2**63}/history")]
        huge_export = client.get("/api/v1/history/export", params={"track_id": 2**70})
    assert typo.status_code == 422 and typo.json()["detail"][0]["loc"] == ["query", "stauts"]
    assert on_health.status_code == 422 and known.status_code == 200
    assert huge == [422, 422] and huge_export.status_code == 422
