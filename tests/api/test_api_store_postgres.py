"""The PostgreSQL history's own behaviour, on real servers the tests start (the behaviour both
backends share is in test_api_store.py): partitions and their counts, retention by dropping them,
migrations, replicas writing the same states, and a server that goes away and comes back."""

from __future__ import annotations

import json
import threading
from contextlib import closing

import psycopg
import pytest
from swarmtrack_shared.bus import Counters, wait_for
from swarmtrack_shared.testing_postgres import PostgresServer

from swarmtrack_api.settings import RetentionSettings, WriterSettings
from swarmtrack_api.store import HistoryQuery, HistoryWriter, rows_of
from swarmtrack_api.store_postgres import SCHEMA_VERSION, PostgresHistory, describe, page_sql


def _message(make_track, make_tracks_msg, seq: int, t: float, tracks: int = 2, rig: str = "rig0"):
    return make_tracks_msg(rig, seq, t, [make_track(i + 1, position=(float(seq), float(i), 1.0))
                                         for i in range(tracks)])


def _partitions(url: str) -> dict[str, int]:
    """Each partition of track_states and the rows it really holds (counted, not the kept count)."""
    with psycopg.connect(url) as conn:
        names = [name for (name,) in conn.execute(
            "SELECT c.relname FROM pg_inherits i JOIN pg_class c ON c.oid = i.inhrelid "
            "JOIN pg_class p ON p.oid = i.inhparent WHERE p.relname = 'track_states' ORDER BY 1")]
        return {name: conn.execute(f'SELECT count(*) FROM "{name}"').fetchone()[0] for name in names}


@pytest.fixture
def history(postgres_url):
    made = []

    def make(**kwargs) -> PostgresHistory:
        made.append(PostgresHistory(postgres_url, **kwargs))
        return made[-1]

    yield make
    for h in made:
        h.close()


def test_states_go_into_time_partitions_whose_counts_stay_exact(history, postgres_url, make_track,
                                                                 make_tracks_msg):
    """Rows land in the partition of their capture time (one per minute here), made on first use;
    count() reads the per-partition counts, which match the rows really stored through
    duplicates and deletes."""
    db = history(partition_s=60.0)
    with closing(db.open_writer()) as conn:
        for seq, t in enumerate((10.0, 70.0, 130.0, 131.0)):
            assert conn.insert(rows_of(_message(make_track, make_tracks_msg, seq, t))) == 2
        assert conn.insert(rows_of(_message(make_track, make_tracks_msg, 1, 70.0))) == 0  # a replayed frame
    assert _partitions(postgres_url) == {"track_states_p0": 2, "track_states_p1": 2, "track_states_p2": 4}
    assert db.count() == 8
    with closing(db.open_writer()) as conn:
        # newest 131: the cutoff 81 drops [0, 60) whole and deletes the state at 70 from [60, 120)
        assert conn.apply_retention(max_age_s=50.0, max_rows=None) == 4
    assert _partitions(postgres_url) == {"track_states_p1": 0, "track_states_p2": 4}
    assert db.count() == 4 == len(list(db.iter_rows(HistoryQuery())))


def test_a_time_window_reads_only_its_partitions(history, postgres_url, make_track, make_tracks_msg):
    """A window of capture time is planned over the partitions it overlaps only, whatever else it
    filters (how fast at 65 million rows: benchmarks/bench_history_postgres.py)."""
    db = history(partition_s=60.0)
    with closing(db.open_writer()) as conn:
        for seq in range(600):  # 10 partitions of 60 frames
            conn.insert(rows_of(_message(make_track, make_tracks_msg, seq, float(seq), tracks=5)))
    with psycopg.connect(postgres_url) as conn:
        conn.execute("ANALYZE track_states")
        for query, partitions in ((HistoryQuery(start=125.0, end=135.0), {"track_states_p2"}),
                                  (HistoryQuery(start=125.0, end=135.0, class_ids=(0,)), {"track_states_p2"}),
                                  (HistoryQuery(rig_id="rig0", track_id=3, start=100.0, end=170.0),
                                   {"track_states_p1", "track_states_p2"})):
            statement, params = page_sql(query, 1000)
            plan = json.dumps(conn.execute(b"EXPLAIN (FORMAT JSON) " + statement.as_bytes(conn), params).fetchone())
            assert {p for p in _partitions(postgres_url) if f'"{p}"' in plan} == partitions, plan


def test_schema_is_versioned_and_replicas_migrate_it_once(history, postgres_url):
    """Replicas opening a new history together create it once; a newer schema is refused; the
    partition width is the one the history was made with."""
    errors = []

    def open_one() -> None:
        try:
            history(partition_s=60.0)
        except Exception as exc:  # noqa: BLE001  (reported below)
            errors.append(exc)

    threads = [threading.Thread(target=open_one) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(30)
    assert errors == []
    with psycopg.connect(postgres_url) as conn:
        assert conn.execute("SELECT array_agg(version) FROM swarmtrack_schema").fetchone()[0] == [SCHEMA_VERSION]
    assert history(partition_s=120.0).partition_s == 60.0
    with psycopg.connect(postgres_url) as conn:
        conn.execute("INSERT INTO swarmtrack_schema VALUES (%s)", (SCHEMA_VERSION + 1,))
    with pytest.raises(RuntimeError, match=f"schema version {SCHEMA_VERSION + 1}"):
        history()


def test_replicas_writing_the_same_states_store_each_once(history, make_track, make_tracks_msg):
    """Two writers (two API replicas) insert the same frames at once: each state is stored once,
    neither fails (inserts in key order wait for each other instead of deadlocking)."""
    db = history(partition_s=60.0)
    messages = [_message(make_track, make_tracks_msg, seq, seq * 0.04, tracks=30) for seq in range(200)]
    added, errors = [], []

    def replica(order) -> None:
        with closing(db.open_writer()) as conn:
            try:
                for start in range(0, len(order), 10):  # batches of 10 frames, as a writer flushes
                    added.append(conn.insert([row for msg in order[start:start + 10] for row in rows_of(msg)]))
            except Exception as exc:  # noqa: BLE001  (reported below)
                errors.append(exc)

    threads = [threading.Thread(target=replica, args=(messages,)), threading.Thread(target=replica, args=(messages[::-1],))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(60)
    assert errors == []
    assert sum(added) == db.count() == 200 * 30
    rows = list(db.iter_rows(HistoryQuery(), chunk_rows=1000))
    assert len({(r["rig_id"], r["track_id"], r["seq"]) for r in rows}) == len(rows) == 6000


def test_the_writer_keeps_states_while_the_server_is_down_and_stores_them_after(make_track, make_tracks_msg):
    """The server stops mid-run: the writer keeps what arrives (counted as its backlog), retries,
    and once the server is back the history holds every state, none twice and none lost; reads
    fail meanwhile as HistoryError (the API's 503)."""
    with PostgresServer() as server:
        db = PostgresHistory(server.create_database("outage"), partition_s=60.0, connect_timeout_s=1.0)
        counters = Counters()
        writer = HistoryWriter(db, WriterSettings(flush_interval_s=0.05, retry_max_s=0.3), RetentionSettings(),
                               counters).start()
        try:
            for seq in range(20):
                writer.submit(_message(make_track, make_tracks_msg, seq, seq * 0.04))
            assert wait_for(lambda: writer.rows == 40, 15.0)
            server.stop()
            for seq in range(20, 70):
                writer.submit(_message(make_track, make_tracks_msg, seq, seq * 0.04))
            assert wait_for(lambda: counters.get("writer.retries") >= 2 and writer.backlog == 100, 15.0)
            assert not db.answers()
            server.start()
            assert wait_for(lambda: writer.rows == 140, 30.0), (writer.rows, counters.snapshot())
            assert writer.backlog == 0 and db.answers()
        finally:
            writer.stop()
            db.close()
        assert db_rows(db) == sorted((seq, track) for seq in range(70) for track in (1, 2))
        assert counters.get("writer.failed_rows") == 0 and counters.get("writer.overflow_rows") == 0


def test_a_full_backlog_drops_the_oldest_and_counts_them(make_track, make_tracks_msg):
    """While the server is down the writer keeps at most max_backlog_rows; the oldest beyond go,
    counted as writer.overflow_rows (never silently), and the newest are stored once it is back."""
    with PostgresServer() as server:
        db = PostgresHistory(server.create_database("overflow"), partition_s=60.0, connect_timeout_s=1.0)
        counters = Counters()
        writer = HistoryWriter(db, WriterSettings(flush_interval_s=0.05, retry_max_s=0.3, max_backlog_rows=10),
                               RetentionSettings(), counters).start()
        try:
            server.stop()
            for seq in range(15):  # 30 rows against room for 10
                writer.submit(_message(make_track, make_tracks_msg, seq, seq * 0.04))
            assert wait_for(lambda: counters.get("writer.overflow_rows") == 20 and writer.backlog == 10, 15.0)
            server.start()
            assert wait_for(lambda: writer.rows == 10, 30.0)
        finally:
            writer.stop()
            db.close()
        assert db_rows(db) == [(seq, track) for seq in range(10, 15) for track in (1, 2)]


def db_rows(db: PostgresHistory) -> list[tuple[int, int]]:
    """(seq, track) of every stored state, read again on a fresh connection."""
    with psycopg.connect(db.url) as conn:
        return [tuple(r) for r in conn.execute("SELECT seq, track_id FROM track_states ORDER BY seq, track_id")]


def test_logs_never_show_the_password():
    assert describe("postgresql://swarm:s3cret@db.example:5433/history") == "postgresql://swarm@db.example:5433/history"
    assert "s3cret" not in describe("postgresql://swarm:s3cret@/history?host=/run/pg")


def test_a_history_opened_while_its_server_is_down_is_made_when_it_answers(make_track, make_tracks_msg):
    """An API replica may start before its database (a cluster coming up): opening the history
    does not fail, reads fail as HistoryError and the writer keeps its rows; once the server
    answers, the schema is made and every kept state stored."""
    with PostgresServer() as server:
        url = server.create_database("late")
        server.stop()
        db = PostgresHistory(url, partition_s=60.0, connect_timeout_s=1.0)
        counters = Counters()
        writer = HistoryWriter(db, WriterSettings(flush_interval_s=0.05, retry_max_s=0.3), RetentionSettings(),
                               counters).start()
        try:
            assert not db.answers()
            for seq in range(10):
                writer.submit(_message(make_track, make_tracks_msg, seq, seq * 0.04))
            assert wait_for(lambda: writer.backlog == 20 and counters.get("writer.retries") >= 1, 15.0)
            server.start()
            assert wait_for(lambda: writer.rows == 20, 30.0), counters.snapshot()
            assert db.answers() and db.count() == 20
        finally:
            writer.stop()
            db.close()
        assert db_rows(db) == [(seq, track) for seq in range(10) for track in (1, 2)]
