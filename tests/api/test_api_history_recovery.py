"""The API loses no history across its own outage (issue 13: recovery).

Guards: tracks published while no API runs, or while it restarts, reach the history from the
tracker's cache (zenoh AdvancedPublisher / AdvancedSubscriber); a message that comes twice adds
no rows ((rig, track, seq) is unique), and a schema-1 file with duplicates is migrated.
"""

from __future__ import annotations

import asyncio
import sqlite3
import time
from contextlib import closing

from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import declare_cached_publisher, wait_for
from swarmtrack_shared.settings import build_settings
from swarmtrack_shared.testing import client_session

from swarmtrack_api.runtime import ApiRuntime
from swarmtrack_api.settings import ApiSettings
from swarmtrack_api.store import rows_of
from swarmtrack_api.store_sqlite import SqliteHistory


def seqs_in(db_path) -> list[int]:
    with closing(sqlite3.connect(db_path)) as conn:
        return [s for (s,) in conn.execute("SELECT seq FROM track_states ORDER BY seq")]


def start_api(router_endpoint, db_path) -> ApiRuntime:
    settings = build_settings(ApiSettings, {}, bus={"connect": [router_endpoint]}, db_path=str(db_path),
                              writer={"flush_interval_s": 0.05}, analytics={"interval_s": 0})
    runtime = ApiRuntime(settings)
    runtime.start(asyncio.new_event_loop())
    return runtime


def test_tracks_published_while_the_api_is_down_reach_its_history(router_endpoint, tmp_path, make_track,
                                                                  make_tracks_msg):
    db_path = tmp_path / "h.sqlite3"

    def publish(pub, seqs):
        for seq in seqs:
            payload, attachment = schemas.encode(make_tracks_msg("rig0", seq, 1000.0 + 0.04 * seq,
                                                                 [make_track(1), make_track(2)]))
            pub.put(payload, attachment=attachment)
            time.sleep(0.002)

    with client_session(router_endpoint) as session:
        pub = declare_cached_publisher(session, keys.tracks("rig0"), cache_samples=750)
        publish(pub, range(0, 50))  # before any API runs
        api = start_api(router_endpoint, db_path)
        try:
            assert wait_for(lambda: api.writer.rows == 100, 10.0), api.writer.rows
            publish(pub, range(50, 80))  # live
            assert wait_for(lambda: api.writer.rows == 160, 10.0), api.writer.rows
        finally:
            api.close()
        publish(pub, range(80, 130))  # while the API restarts
        api = start_api(router_endpoint, db_path)
        try:
            publish(pub, range(130, 140))
            assert wait_for(lambda: api.writer.rows == 280, 10.0), (api.writer.rows, api.counters.get("tracks.recovered"))
            time.sleep(0.3)
            assert api.counters.get("writer.duplicates") > 0  # the cache replayed what was stored: no new rows
        finally:
            api.close()
        pub.undeclare()
    seqs = seqs_in(db_path)
    assert seqs == sorted(s for s in range(140) for _ in range(2))  # every seq, each track once


def test_inserts_are_idempotent_and_schema_1_files_are_deduplicated(tmp_path, make_track, make_tracks_msg):
    db = SqliteHistory(tmp_path / "h.sqlite3")
    msg = make_tracks_msg("rig0", 7, 1.0, [make_track(1), make_track(2)])
    with closing(db.open_writer()) as conn:
        assert conn.insert(rows_of(msg)) == 2
        assert conn.insert(rows_of(msg)) == 0
    assert db.count() == 2
    # A version-1 file (no unique index) holding a duplicate.
    with closing(sqlite3.connect(db.path)) as conn:
        conn.execute("DROP INDEX track_states_key")
        conn.execute("INSERT INTO track_states SELECT NULL, rig_id, track_id, seq, t, status, predicted, x, y, z, "
                     "vx, vy, vz, cxx, cxy, cxz, cyy, cyz, czz, age, hits, last_seen_s FROM track_states")
        conn.execute("PRAGMA user_version=1")
        conn.commit()
    assert SqliteHistory(db.path).count() == 2
