"""History by rig and world box, CSV / JSON Lines export, and retention in the running app."""

from __future__ import annotations

import csv
import io
import json

from fastapi.testclient import TestClient
from swarmtrack_shared.bus import wait_for

from swarmtrack_api.app import create_app
from swarmtrack_api.store import COLUMNS
from history_backends import on_both_backends


def _wait_rows(client: TestClient, rows: int) -> None:
    assert wait_for(lambda: client.get("/health").json()["db_rows"] == rows, 20.0), client.get("/health").json()


@on_both_backends
def test_history_by_rig_and_region(api_settings, publisher):
    """?rig= and the min_/max_ bounds select the states inside that rig's world box."""
    with TestClient(create_app(api_settings())) as client:
        publisher.wait_matched("rig0")
        publisher.wait_matched("rig1")
        publisher.publish_frames("rig0", frames=10, tracks_per_frame=3)  # x = 0.01 * seq, z = track index
        publisher.publish_frames("rig1", frames=10, tracks_per_frame=3)
        _wait_rows(client, 60)
        box = client.get("/api/v1/history", params={"rig": "rig1", "min_x": 0.025, "max_x": 0.055,
                                                    "min_z": 1.0}).json()
        open_box = client.get("/api/v1/history", params={"max_z": 0.5, "limit": 100}).json()
        inverted = client.get("/api/v1/history", params={"min_y": 1.0, "max_y": 0.0})
    assert {r["rig_id"] for r in box["data"]} == {"rig1"}
    assert sorted((r["seq"], r["track_id"]) for r in box["data"]) == [(s, i) for s in (3, 4, 5) for i in (2, 3)]
    assert open_box["count"] == 20 and {r["track_id"] for r in open_box["data"]} == {1}
    # min above max holds nothing: an empty answer, not a 422 the schema could not announce
    assert inverted.status_code == 200 and inverted.json()["count"] == 0


@on_both_backends
def test_export_csv_and_jsonl(api_settings, publisher):
    """Exports stream every matching state in time order, in CSV and in JSON Lines."""
    with TestClient(create_app(api_settings())) as client:
        publisher.wait_matched("rig0")
        publisher.publish_frames("rig0", frames=400, tracks_per_frame=3)  # 1200 rows: over one CSV chunk
        _wait_rows(client, 1200)
        as_csv = client.get("/api/v1/history/export", params={"format": "csv"})
        as_jsonl = client.get("/api/v1/history/export", params={"format": "jsonl", "track_id": 2, "start": 100.2})
        limited = client.get("/api/v1/history/export", params={"format": "jsonl", "limit": 5})
        page = client.get("/api/v1/history", params={"limit": 10_000}).json()
    assert as_csv.headers["content-type"].startswith("text/csv")
    table = list(csv.DictReader(io.StringIO(as_csv.text)))
    # the stored columns, the class by name
    assert list(table[0]) == [c if c != "class_id" else "class" for c in COLUMNS] and len(table) == 1200
    assert {(r["class"], r["class_score"]) for r in table} == {("drone", "1.0")}
    assert [(float(r["t"]), int(r["track_id"])) for r in table] == [(r["t"], r["track_id"]) for r in page["data"]]
    lines = [json.loads(line) for line in as_jsonl.text.splitlines()]
    assert as_jsonl.headers["content-type"].startswith("application/x-ndjson")
    assert [line["seq"] for line in lines] == list(range(5, 400)) and {line["track_id"] for line in lines} == {2}
    assert lines[0]["covariance"] == [[0.01, 0.001, 0.0], [0.001, 0.02, 0.002], [0.0, 0.002, 0.03]]
    assert len(limited.text.splitlines()) == 5


@on_both_backends
def test_retention_trims_history_while_running(api_settings, publisher):
    """With retention.max_age_s, states older than that (capture time) are deleted by the writer."""
    settings = api_settings(retention={"max_age_s": 0.1, "interval_s": 0.1})
    with TestClient(create_app(settings)) as client:
        publisher.wait_matched("rig0")
        publisher.publish_frames("rig0", frames=10, tracks_per_frame=2)  # t = 100.00 .. 100.36
        assert wait_for(lambda: {r["seq"] for r in client.get("/api/v1/history").json()["data"]} == {7, 8, 9}, 15.0)
        kept = client.get("/api/v1/history").json()
        health = client.get("/health").json()
    assert kept["count"] == 6  # seq 7..9 lie within 0.1 s of the newest capture time 100.36
    assert health["db_rows"] == 6 and health["counters"]["writer.retention_deleted"] == 14
