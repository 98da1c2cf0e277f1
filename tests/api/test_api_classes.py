"""Issue 27: tracks of four object classes (drone, bird, airplane, helicopter). Every track route
serves drones unless ``?class=`` asks for others, analytics and close-approach alerts count
drones unless asked or configured, and the document shows the parameter as it is checked. Over a
real router, real SQLite and the app's lifespan (TestClient) or uvicorn (event stream)."""

from __future__ import annotations

import csv
import io
import json
import re

import httpx
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect
from swarmtrack_shared.bus import wait_for
from swarmtrack_shared.settings import ConfigError, build_settings

from swarmtrack_api.app import create_app
from swarmtrack_api.classes import CLASS_VALUE_PATTERN
from swarmtrack_api.settings import ApiSettings
from history_backends import on_both_backends

pytestmark = pytest.mark.timeout(60)
KNOWN = "known are drone, bird, airplane, helicopter, or all"


@pytest.fixture
def mixed(make_track):
    """One frame's tracks: drones 1 and 4, bird 2 (vote share 0.8), airplane 3, helicopter 5."""
    return [make_track(1, position=(0.0, 0.0, 1.0)),
            make_track(2, position=(0.1, 0.0, 1.0), object_class="bird", class_score=0.8),
            make_track(3, status="tentative", position=(0.2, 0.0, 1.0), object_class="airplane"),
            make_track(4, status="lost", position=(0.3, 0.0, 1.0)),
            make_track(5, position=(0.4, 0.0, 1.0), object_class="helicopter", class_score=0.6)]


def _ids(body: dict) -> list[int]:
    return [t["id"] for t in body["data"]]


def test_current_tracks_are_drones_unless_asked(api_settings, publisher, make_tracks_msg, mixed):
    """?class= takes a name, a comma list, repeats (a union) or all; the default is drone; a track
    asked for by id comes whatever its class; an unknown or mis-cased class is a 422 naming the
    known ones. Each track carries its class name and vote share."""
    with TestClient(create_app(api_settings())) as client:
        publisher.wait_matched("rig0")
        publisher.publish(make_tracks_msg("rig0", 1, 1.0, mixed))
        assert wait_for(lambda: client.get("/api/v1/tracks", params={"class": "all"}).json()["count"] == 5, 15.0)
        default = client.get("/api/v1/tracks").json()
        asked = {query: _ids(client.get(f"/api/v1/tracks?{query}").json()) for query in (
            "class=drone", "class=bird", "class=bird,airplane", "class=bird&class=helicopter", "class=all",
            "class=drone,bird,airplane,helicopter", "class=bird&class=all", "class=airplane&status=tentative",
            "class=airplane&status=confirmed")}
        bird = client.get("/api/v1/tracks/2")
        refused = [client.get(f"/api/v1/tracks?{query}") for query in (
            "class=cat", "class=Bird", "class=", "class=drone,", "class=all,bird", "class=bird&class=cat")]
    assert _ids(default) == [1, 4] and {t["class"] for t in default["data"]} == {"drone"}
    assert default["data"][0]["class_score"] == 1.0
    assert asked == {"class=drone": [1, 4], "class=bird": [2], "class=bird,airplane": [2, 3],
                     "class=bird&class=helicopter": [2, 5], "class=all": [1, 2, 3, 4, 5],
                     "class=drone,bird,airplane,helicopter": [1, 2, 3, 4, 5], "class=bird&class=all": [1, 2, 3, 4, 5],
                     "class=airplane&status=tentative": [3], "class=airplane&status=confirmed": []}
    assert bird.status_code == 200 and (bird.json()["class"], bird.json()["class_score"]) == ("bird", 0.8)
    for response in refused:
        assert response.status_code == 422, response.url
        (issue,) = response.json()["detail"]
        assert issue["loc"][:2] == ["query", "class"] and KNOWN in issue["msg"], issue


@on_both_backends
def test_history_and_export_filter_by_class(api_settings, publisher, make_track, make_tracks_msg, mixed):
    """History pages and exports hold drones by default and the asked classes otherwise, each state
    with its class as it was then (a track whose vote turned from bird to drone is a bird in its
    first state); a track's own history comes whatever its class."""
    with TestClient(create_app(api_settings())) as client:
        publisher.wait_matched("rig0")
        publisher.publish(make_tracks_msg("rig0", 1, 1.0, mixed))
        publisher.publish(make_tracks_msg("rig0", 2, 1.04, [make_track(2, object_class="drone", class_score=0.55),
                                                           make_track(3, object_class="airplane")]))
        assert wait_for(lambda: client.get("/health").json()["db_rows"] == 7, 15.0)

        def states(path: str, **params) -> list[tuple[int, int, str]]:
            return [(r["seq"], r["track_id"], r["class"]) for r in client.get(path, params=params).json()["data"]]

        default = states("/api/v1/history")
        others = states("/api/v1/history", **{"class": "bird,airplane"})
        everything = client.get("/api/v1/history", params={"class": "all"}).json()
        paged = client.get("/api/v1/history", params={"class": "airplane", "limit": 1}).json()
        second_page = client.get("/api/v1/history", params={"class": "airplane", "cursor": paged["next"]}).json()
        track_2 = states("/api/v1/tracks/2/history")
        as_csv = list(csv.DictReader(io.StringIO(client.get("/api/v1/history/export").text)))
        as_jsonl = [json.loads(line) for line in client.get(
            "/api/v1/history/export", params={"format": "jsonl", "class": "helicopter"}).text.splitlines()]
        bad = client.get("/api/v1/history/export", params={"class": "kite"})
    assert default == [(1, 1, "drone"), (1, 4, "drone"), (2, 2, "drone")]
    assert others == [(1, 2, "bird"), (1, 3, "airplane"), (2, 3, "airplane")]
    assert everything["count"] == 7 and everything["data"][1]["class_score"] == 0.8
    assert [r["seq"] for r in paged["data"] + second_page["data"]] == [1, 2] and second_page["next"] is None
    assert track_2 == [(1, 2, "bird"), (2, 2, "drone")]
    assert [(r["seq"], r["track_id"], r["class"], r["class_score"]) for r in as_csv] == [
        ("1", "1", "drone", "1.0"), ("1", "4", "drone", "1.0"), ("2", "2", "drone", "0.55")]
    assert [(line["track_id"], line["class"], line["class_score"]) for line in as_jsonl] == [(5, "helicopter", 0.6)]
    assert bad.status_code == 422 and KNOWN in bad.json()["detail"][0]["msg"]


def test_websocket_stream_filters_by_class(api_settings, publisher, make_tracks_msg, mixed):
    """The WebSocket sends drones unless ?class= asks; an unknown class closes it with 1008 (the
    close reason names the known classes)."""
    with TestClient(create_app(api_settings())) as client:
        publisher.wait_matched("rig0")
        with client.websocket_connect("/api/v1/stream") as drones, \
                client.websocket_connect("/api/v1/stream?class=bird,helicopter") as others, \
                client.websocket_connect("/api/v1/stream?class=all&status=confirmed") as confirmed:
            assert wait_for(lambda: client.app.state.runtime.broadcast.clients == 3, 15.0)
            publisher.publish(make_tracks_msg("rig0", 1, 1.0, mixed))
            updates = [ws.receive_json() for ws in (drones, others, confirmed)]
        with pytest.raises(WebSocketDisconnect) as refused:
            with client.websocket_connect("/api/v1/stream?class=ufo") as ws:
                ws.receive_json()
    assert [(u["count"], _ids(u)) for u in updates] == [(2, [1, 4]), (2, [2, 5]), (3, [1, 2, 5])]
    assert [t["class"] for t in updates[1]["data"]] == ["bird", "helicopter"]
    assert refused.value.code == 1008 and KNOWN in str(refused.value.reason)


def _first_event(response: httpx.Response) -> dict:
    return next(json.loads(line.removeprefix("data:")) for line in response.iter_lines() if line.startswith("data:"))


def test_event_stream_filters_by_class(api_settings, serve, publisher, make_tracks_msg, mixed):
    """/stream/sse over real HTTP: drones by default, ?class=all every track, each with its class."""
    with serve(api_settings()) as base:
        publisher.wait_matched("rig0")
        url = f"{base}/api/v1/stream/sse"
        with httpx.stream("GET", url, timeout=20) as default, \
                httpx.stream("GET", url, params={"class": "all"}, timeout=20) as every:
            assert wait_for(lambda: re.search(r"^swarmtrack_api_stream_clients 2\.0$", httpx.get(f"{base}/metrics").text,
                                              re.MULTILINE), 15.0)
            publisher.publish(make_tracks_msg("rig0", 1, 1.0, mixed))
            events = {"default": _first_event(default), "all": _first_event(every)}
    assert _ids(events["default"]) == [1, 4]
    assert [(t["id"], t["class"]) for t in events["all"]["data"]] == [
        (1, "drone"), (2, "bird"), (3, "airplane"), (4, "drone"), (5, "helicopter")]


def test_analytics_count_drones_unless_asked_or_configured(api_settings, publisher, make_track, make_tracks_msg):
    """A bird flying at a drone is no close approach by default (analytics_classes: drone), nor
    is it counted; ?class= or the setting bring it in, and the answer names the classes counted."""
    tracks = [make_track(10, position=(0.0, 0.0, 1.0), velocity=(1.0, 0.0, 0.0)),
              make_track(20, position=(3.0, 0.0, 1.0)),
              make_track(30, position=(1.0, 0.0, 1.0), velocity=(-1.0, 0.0, 0.0), object_class="bird")]
    answers = {}
    for name, settings in (("default", {}), ("configured", {"analytics_classes": ["drone", "bird"]})):
        with TestClient(create_app(api_settings(**settings))) as client:
            publisher.wait_matched("rig0")
            publisher.publish(make_tracks_msg("rig0", 1, 1.0, tracks))
            assert wait_for(lambda: client.get("/api/v1/analytics").json()["count"] == 1, 15.0)
            answers[name] = client.get("/api/v1/analytics").json()["data"][0]
            answers[f"{name}, ?class=all"] = client.get("/api/v1/analytics", params={"class": "all"}).json()["data"][0]
            answers[f"{name}, ?class=bird"] = client.get("/api/v1/analytics", params={"class": "bird"}).json()["data"][0]
            refused = client.get("/api/v1/analytics", params={"class": "birds"})

    def pairs(swarm: dict) -> list[tuple[int, int]]:
        return [(a["track_a"], a["track_b"]) for a in swarm["close_approaches"]]

    assert (answers["default"]["count"], answers["default"]["classes"], pairs(answers["default"])) == (2, ["drone"], [])
    for name in ("default, ?class=all", "configured", "configured, ?class=all"):
        assert answers[name]["count"] == 3 and pairs(answers[name]) == [(10, 30)], name
    assert answers["default, ?class=all"]["classes"] == ["drone", "bird", "airplane", "helicopter"]
    assert answers["configured"]["classes"] == ["drone", "bird"]
    assert answers["configured, ?class=bird"]["count"] == 1 and answers["default, ?class=bird"]["classes"] == ["bird"]
    assert refused.status_code == 422 and KNOWN in refused.json()["detail"][0]["msg"]


def test_analytics_classes_setting():
    """SWARMTRACK_API_ANALYTICS_CLASSES is a JSON list of class names (drone by default); another
    name is refused naming the variable and the known classes."""
    assert build_settings(ApiSettings, environ={}).analytics_classes == ["drone"]
    read = build_settings(ApiSettings, environ={"SWARMTRACK_API_ANALYTICS_CLASSES": '["drone", "helicopter"]'})
    assert read.analytics_classes == ["drone", "helicopter"]
    for value in ('["drone", "kite"]', "[]"):
        with pytest.raises(ConfigError, match="SWARMTRACK_API_ANALYTICS_CLASSES") as refused:
            build_settings(ApiSettings, environ={"SWARMTRACK_API_ANALYTICS_CLASSES": value})
        if "kite" in value:
            assert "'drone', 'bird', 'airplane' or 'helicopter'" in str(refused.value)


def test_the_document_shows_the_class_parameter_as_it_is_checked(api_settings):
    """Each class-filtered route documents ``class`` as a repeatable string of one pattern, drone by
    default (analytics: by the setting); the pattern accepts exactly the values the service does."""
    app = create_app(api_settings())
    document = app.openapi()
    routes = ("/api/v1/tracks", "/api/v1/history", "/api/v1/history/export", "/api/v1/stream/sse", "/api/v1/analytics")
    params = {path: next(p for p in document["paths"][path]["get"]["parameters"] if p["name"] == "class")
              for path in routes}
    for path, param in params.items():
        assert param["schema"]["items"]["pattern"] == CLASS_VALUE_PATTERN, path
        assert "drone, bird, airplane, helicopter" in param["description"] and "all" in param["description"]
        assert param["schema"].get("default") == ([] if path.endswith("analytics") else ["drone"]), path
    by_id = [p["name"] for p in document["paths"]["/api/v1/tracks/{track_id}"]["get"]["parameters"]]
    assert "class" not in by_id  # the id chooses the track, whatever its class
    assert document["components"]["schemas"]["TrackPublic"]["properties"]["class"]["enum"] == [
        "drone", "bird", "airplane", "helicopter"]
    values = ["drone", "all", "bird,airplane", "helicopter,drone,bird", "", "all,drone", "Drone", "drone,,bird",
              "bird ", "drones", "airplane,"]
    with TestClient(app) as client:
        accepted = {v: client.get("/api/v1/tracks", params={"class": v}).status_code == 200 for v in values}
    assert accepted == {v: re.fullmatch(CLASS_VALUE_PATTERN, v) is not None for v in values}
    assert sum(accepted.values()) == 4
