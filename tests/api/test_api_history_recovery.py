"""The API loses no history across its own outage (issue 13: recovery).

Guards: tracks published while no API runs, or while it restarts, reach the history from the
tracker's cache (zenoh AdvancedPublisher / AdvancedSubscriber); a message that comes twice adds
no rows ((rig, track, seq) is unique), and files of schema 1 (with duplicates) and 2 (before
classes) are migrated.
"""

from __future__ import annotations

import asyncio
import sqlite3
import time
from contextlib import closing

import pytest
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import declare_cached_publisher, wait_for
from swarmtrack_shared.settings import build_settings
from swarmtrack_shared.testing import client_session

from swarmtrack_api.runtime import ApiRuntime
from swarmtrack_api.settings import ApiSettings
from swarmtrack_api.store import COLUMNS, HistoryQuery, rows_of
from swarmtrack_api.store_sqlite import SqliteHistory
from history_backends import on_both_backends


def start_api(router_endpoint, history_fields) -> ApiRuntime:
    settings = build_settings(ApiSettings, {}, bus={"connect": [router_endpoint]}, **history_fields,
                              writer={"flush_interval_s": 0.05}, analytics={"interval_s": 0})
    runtime = ApiRuntime(settings)
    runtime.start(asyncio.new_event_loop())
    return runtime


@on_both_backends
def test_tracks_published_while_the_api_is_down_reach_its_history(router_endpoint, history_fields, make_history,
                                                                  make_track, make_tracks_msg):

    def publish(pub, seqs):
        for seq in seqs:
            payload, attachment = schemas.encode(make_tracks_msg("rig0", seq, 1000.0 + 0.04 * seq,
                                                                 [make_track(1), make_track(2)]))
            pub.put(payload, attachment=attachment)
            time.sleep(0.002)

    with client_session(router_endpoint) as session:
        pub = declare_cached_publisher(session, keys.tracks("rig0"), cache_samples=750)
        publish(pub, range(0, 50))  # before any API runs
        api = start_api(router_endpoint, history_fields)
        try:
            assert wait_for(lambda: api.writer.rows == 100, 10.0), api.writer.rows
            publish(pub, range(50, 80))  # live
            assert wait_for(lambda: api.writer.rows == 160, 10.0), api.writer.rows
        finally:
            api.close()
        publish(pub, range(80, 130))  # while the API restarts
        api = start_api(router_endpoint, history_fields)
        try:
            publish(pub, range(130, 140))
            assert wait_for(lambda: api.writer.rows == 280, 10.0), (api.writer.rows, api.counters.get("tracks.recovered"))
            time.sleep(0.3)
            assert api.counters.get("writer.duplicates") > 0  # the cache replayed what was stored: no new rows
        finally:
            api.close()
        pub.undeclare()
    seqs = [row["seq"] for row in make_history().iter_rows(HistoryQuery())]
    assert seqs == sorted(s for s in range(140) for _ in range(2))  # every seq, each track once


# The history file as builds before issue 27 wrote it (schema 2; schema 1 lacked the unique index).
SCHEMA_2 = """
CREATE TABLE track_states (
    row_id INTEGER PRIMARY KEY, rig_id TEXT NOT NULL, track_id INTEGER NOT NULL, seq INTEGER NOT NULL,
    t REAL NOT NULL, status TEXT NOT NULL, predicted INTEGER NOT NULL,
    x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL, vx REAL NOT NULL, vy REAL NOT NULL, vz REAL NOT NULL,
    cxx REAL NOT NULL, cxy REAL NOT NULL, cxz REAL NOT NULL, cyy REAL NOT NULL, cyz REAL NOT NULL, czz REAL NOT NULL,
    age INTEGER NOT NULL, hits INTEGER NOT NULL, last_seen_s REAL NOT NULL
);
CREATE INDEX track_states_rig_track_t ON track_states (rig_id, track_id, t);
CREATE UNIQUE INDEX track_states_key ON track_states (rig_id, track_id, seq);
CREATE INDEX track_states_t ON track_states (t);
CREATE TABLE rigs (rig_id TEXT PRIMARY KEY, newest_t REAL NOT NULL);
"""
OLD_COLUMNS = COLUMNS[:COLUMNS.index("class_id")]


def old_history(path, version: int, rows: list[tuple]) -> None:
    """A history file of schema ``version`` (1 or 2) holding ``rows`` (the old columns)."""
    schema = SCHEMA_2 if version == 2 else SCHEMA_2.replace("CREATE UNIQUE INDEX track_states_key", "CREATE INDEX "
                                                            "track_states_key")
    with closing(sqlite3.connect(path)) as conn:
        conn.executescript(schema)
        conn.executemany(f"INSERT INTO track_states ({','.join(OLD_COLUMNS)}) VALUES "
                         f"({','.join('?' * len(OLD_COLUMNS))})", rows)
        conn.execute(f"PRAGMA user_version={version}")
        conn.commit()


def test_inserts_are_idempotent_and_schema_1_files_are_deduplicated(tmp_path, make_track, make_tracks_msg):
    db = SqliteHistory(tmp_path / "h.sqlite3")
    msg = make_tracks_msg("rig0", 7, 1.0, [make_track(1), make_track(2)])
    with closing(db.open_writer()) as conn:
        assert conn.insert(rows_of(msg)) == 2
        assert conn.insert(rows_of(msg)) == 0
    assert db.count() == 2
    # A version-1 file (no unique index) holding a duplicate.
    old_rows = [row[:len(OLD_COLUMNS)] for row in rows_of(msg)]
    old_history(tmp_path / "v1.sqlite3", 1, old_rows + old_rows[:1])
    migrated = SqliteHistory(tmp_path / "v1.sqlite3")
    assert migrated.count() == 2 and user_version(migrated.path) == 3


def test_schema_2_files_read_as_drones_and_take_classes(tmp_path, make_track, make_tracks_msg):
    """Guards issue 27's migration: a history written before classes opens (schema 2 -> 3) with
    every state a drone of vote share 1, answers the default (drone) read and the class index's
    queries, and stores the classes of new states."""
    path = tmp_path / "v2.sqlite3"
    old = make_tracks_msg("rig0", 1, 1.0, [make_track(1), make_track(2)])
    old_history(path, 2, [row[:len(OLD_COLUMNS)] for row in rows_of(old)])
    db = SqliteHistory(path)
    with closing(db.open_writer()) as conn:
        conn.insert(rows_of(make_tracks_msg("rig0", 2, 1.04, [make_track(1), make_track(3, object_class="bird",
                                                                                          class_score=0.75)])))
    drones, _ = db.page(HistoryQuery(class_ids=(0,)), limit=10)
    birds, _ = db.page(HistoryQuery(class_ids=(1,)), limit=10)
    assert user_version(path) == 3
    assert [(r["seq"], r["track_id"], r["class_id"], r["class_score"]) for r in drones] == [
        (1, 1, 0, 1.0), (1, 2, 0, 1.0), (2, 1, 0, 1.0)]
    assert [(r["seq"], r["track_id"], r["class_id"], r["class_score"]) for r in birds] == [(2, 3, 1, 0.75)]
    with closing(sqlite3.connect(path)) as conn:
        assert ("track_states_class_t",) in conn.execute("SELECT name FROM sqlite_master WHERE type='index'")


def test_a_failed_migration_leaves_the_file_as_it_was(tmp_path, make_track, make_tracks_msg):
    """The migration is one transaction: a step that fails (here: a column of that name is there
    already) leaves the old file at its old version, not half-migrated."""
    path = tmp_path / "v2.sqlite3"
    old_history(path, 2, [row[:len(OLD_COLUMNS)] for row in rows_of(make_tracks_msg("rig0", 1, 1.0, [make_track(1)]))])
    with closing(sqlite3.connect(path)) as conn:
        conn.execute("ALTER TABLE track_states ADD COLUMN class_score REAL")
        conn.commit()
    with pytest.raises(sqlite3.OperationalError, match="class_score"):
        SqliteHistory(path)
    with closing(sqlite3.connect(path)) as conn:
        columns = [c[1] for c in conn.execute("PRAGMA table_info(track_states)")]
    assert user_version(path) == 2 and "class_id" not in columns


def user_version(path) -> int:
    with closing(sqlite3.connect(path)) as conn:
        return conn.execute("PRAGMA user_version").fetchone()[0]
