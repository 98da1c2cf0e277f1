"""The history and the writer thread, without the bus: every behaviour on both backends (a real
SQLite file in tmp_path, a real PostgreSQL database), SQLite's own file format and query plans here
too (the server's in test_api_store_postgres.py)."""

from __future__ import annotations

import sqlite3
import time
from contextlib import closing

import pytest
from swarmtrack_shared.bus import Counters, wait_for

from swarmtrack_api.settings import RetentionSettings, WriterSettings
from swarmtrack_api.store import Cursor, HistoryError, HistoryQuery, HistoryWriter, Region, rows_of
from swarmtrack_api.store_sqlite import SqliteHistory, page_sql
from history_backends import on_both_backends


def _fill(db, make_track, make_tracks_msg, rig: str, frames: int, per_frame: int,
          t0: float = 0.0) -> None:
    with closing(db.open_writer()) as conn:
        for seq in range(frames):
            msg = make_tracks_msg(rig, seq, t0 + seq, [make_track(i + 1, position=(float(seq), float(i), 0.0))
                                                       for i in range(per_frame)])
            conn.insert(rows_of(msg))


def _indexes(path) -> list[list[str]]:
    """The columns of each index of track_states, sorted."""
    with closing(sqlite3.connect(path)) as conn:
        return sorted([c[2] for c in conn.execute(f"PRAGMA index_info({name})")] for (name,) in conn.execute(
            "SELECT name FROM sqlite_master WHERE type='index' AND tbl_name='track_states' AND sql IS NOT NULL"))


def test_db_uses_wal_and_its_indexes(tmp_path):
    """The file is in WAL mode with the (class_id, t), (rig_id, track_id, t) and (t) indexes and
    the unique (rig_id, track_id, seq)."""
    db = SqliteHistory(tmp_path / "h.sqlite3")
    with closing(sqlite3.connect(db.path)) as conn:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert _indexes(db.path) == [["class_id", "t"], ["rig_id", "track_id", "seq"], ["rig_id", "track_id", "t"], ["t"]]


def test_newer_schema_is_refused(tmp_path):
    """A history file written by a later schema is not silently misread."""
    path = tmp_path / "h.sqlite3"
    SqliteHistory(path)
    with sqlite3.connect(path) as conn:
        conn.execute("PRAGMA user_version=7")
    with pytest.raises(RuntimeError, match="schema version 7"):
        SqliteHistory(path)


def test_cursor_round_trip_and_garbage():
    """A cursor survives encoding exactly; a token not made by the API is a ValueError."""
    cursor = Cursor(1712345678.123456789, 42)
    assert Cursor.decode(cursor.encode()) == cursor
    nan_cursor = Cursor(float("nan"), 1).encode()
    beyond_int64 = Cursor(1.0, 2**63).encode()  # SQLite could not even bind it
    for token in ("", "abc", "bm90LWEtY3Vyc29y", Cursor(1.0, 1).encode() + "!!", nan_cursor, beyond_int64):
        with pytest.raises(ValueError, match="cursor"):
            Cursor.decode(token)


@on_both_backends
def test_pages_cover_rows_once_in_time_order(make_history, make_track, make_tracks_msg):
    """Keyset pages over equal timestamps neither skip nor repeat a row."""
    db = make_history()
    _fill(db, make_track, make_tracks_msg, "rig0", frames=10, per_frame=7)  # 7 rows share each t
    seen, after = [], None
    while True:
        rows, after = db.page(HistoryQuery(), limit=4, after=after)
        seen.extend(rows)
        if after is None:
            break
    assert len(seen) == 70 and len({r["row_id"] for r in seen}) == 70
    assert [r["t"] for r in seen] == sorted(r["t"] for r in seen)
    assert list(db.iter_rows(HistoryQuery(), chunk_rows=3)) == seen
    assert len(list(db.iter_rows(HistoryQuery(), chunk_rows=3, limit=11))) == 11


@on_both_backends
def test_filters_by_rig_status_and_region(make_history, make_track, make_tracks_msg):
    """Rig, status and world-box filters each keep exactly the rows that satisfy them."""
    db = make_history()
    _fill(db, make_track, make_tracks_msg, "rig0", frames=5, per_frame=3)
    _fill(db, make_track, make_tracks_msg, "rig1", frames=2, per_frame=1)
    with closing(db.open_writer()) as conn:
        conn.insert(rows_of(make_tracks_msg("rig1", 9, 9.0, [make_track(3, status="lost")])))
    rig1, _ = db.page(HistoryQuery(rig_id="rig1"), limit=100)
    lost, _ = db.page(HistoryQuery(statuses=("lost",)), limit=100)
    box, _ = db.page(HistoryQuery(region=Region((1.0, 1.0, -1.0), (3.0, 2.0, 1.0))), limit=100)
    assert len(rig1) == 3 and {r["rig_id"] for r in rig1} == {"rig1"}
    assert [(r["rig_id"], r["track_id"]) for r in lost] == [("rig1", 3)]
    # x is the frame number (1..3) and y the track index (1..2), on rig0 only (rig1 has y=0 or x>3)
    assert sorted((r["x"], r["y"]) for r in box) == [(x, y) for x in (1.0, 2.0, 3.0) for y in (1.0, 2.0)]
    empty, _ = db.page(HistoryQuery(region=Region((0.0, 2.0, -1.0), (5.0, 1.0, 1.0))), limit=100)
    assert empty == []  # min above max on an axis: a box that holds nothing


@on_both_backends
def test_filters_by_class(make_history, make_track, make_tracks_msg):
    """class_ids keep the states of those classes, each state by its own class; None keeps all."""
    db = make_history()
    with closing(db.open_writer()) as conn:
        conn.insert(rows_of(make_tracks_msg("rig0", 1, 1.0, [make_track(1), make_track(2, object_class="bird")])))
        conn.insert(rows_of(make_tracks_msg("rig0", 2, 2.0, [make_track(1), make_track(2, object_class="drone"),
                                                            make_track(3, object_class="helicopter")])))

    def states(**query) -> list[tuple[int, int]]:
        return [(r["seq"], r["track_id"]) for r in db.iter_rows(HistoryQuery(**query), chunk_rows=1)]

    assert states(class_ids=(0,)) == [(1, 1), (2, 1), (2, 2)]
    assert states(class_ids=(1,)) == [(1, 2)]
    assert states(class_ids=(1, 3)) == [(1, 2), (2, 3)]
    assert states(class_ids=(0,), track_id=2, rig_id="rig0") == [(2, 2)]
    assert states(class_ids=(2,)) == [] and len(states()) == 5


@pytest.mark.parametrize(("query", "index"), [
    (HistoryQuery(class_ids=(0,)), "track_states_class_t"),
    (HistoryQuery(class_ids=(1,), rig_id="rig0", start=1.0), "track_states_class_t"),
    (HistoryQuery(class_ids=(0, 1)), "track_states_t"),
    (HistoryQuery(), "track_states_t"),
    (HistoryQuery(class_ids=(0,), rig_id="rig0", track_id=3), "track_states_rig_track_t"),
    (HistoryQuery(class_ids=(0,), track_id=3), "track_states_t"),
])
def test_pages_walk_an_index_in_order(tmp_path, query, index):
    """Each page of a class-filtered read walks an index in (t, row_id) order and never sorts its
    matches (a temporary B-tree would sort every matching row of the history per page): one class
    by (class_id, t), several classes or none by (t), a track by its rig's track index."""
    db = SqliteHistory(tmp_path / "h.sqlite3")
    sql, params = page_sql(query, 10, Cursor(1.0, 5))
    with closing(sqlite3.connect(db.path)) as conn:
        plan = [row[3] for row in conn.execute("EXPLAIN QUERY PLAN " + sql, params)]
    assert len(plan) == 1 and f"USING INDEX {index} " in plan[0] and "TEMP B-TREE" not in str(plan), plan


@on_both_backends
def test_rigs_with_track(make_history, make_track, make_tracks_msg):
    """A track id is found on each rig that stored it, and on no other."""
    db = make_history()
    _fill(db, make_track, make_tracks_msg, "rig0", frames=1, per_frame=2)
    _fill(db, make_track, make_tracks_msg, "rig1", frames=1, per_frame=1)
    assert db.rigs_with_track(1) == ["rig0", "rig1"]
    assert db.rigs_with_track(2) == ["rig0"]
    assert db.rigs_with_track(3) == []


@on_both_backends
def test_retention_by_age_is_per_rig(make_history, make_track, make_tracks_msg):
    """Age is measured against each rig's newest capture time, so rigs on different clocks keep
    their own recent rows."""
    db = make_history()
    _fill(db, make_track, make_tracks_msg, "sim", frames=10, per_frame=1, t0=0.0)          # t 0..9
    _fill(db, make_track, make_tracks_msg, "epoch", frames=10, per_frame=1, t0=1.7e9)      # t 1.7e9..+9
    with closing(db.open_writer()) as conn:
        deleted = conn.apply_retention(max_age_s=3.0, max_rows=None)
    kept = {(r["rig_id"], r["seq"]) for r in db.iter_rows(HistoryQuery())}
    assert deleted == 12
    assert kept == {(rig, seq) for rig in ("sim", "epoch") for seq in (6, 7, 8, 9)}


@on_both_backends
def test_retention_by_rows_keeps_the_newest(make_history, make_track, make_tracks_msg):
    """max_rows deletes the oldest-inserted rows first."""
    db = make_history()
    _fill(db, make_track, make_tracks_msg, "rig0", frames=10, per_frame=2)
    with closing(db.open_writer()) as conn:
        assert conn.apply_retention(max_age_s=None, max_rows=5) == 15
        assert conn.apply_retention(max_age_s=None, max_rows=5) == 0
    assert [(r["seq"], r["track_id"]) for r in db.iter_rows(HistoryQuery())] == [(7, 2), (8, 1), (8, 2), (9, 1), (9, 2)]


@on_both_backends
def test_writer_batches_and_drains_on_stop(make_history, make_track, make_tracks_msg):
    """Rows are committed once flush_rows is reached; stop() writes what is still pending."""
    db = make_history()
    counters = Counters()
    writer = HistoryWriter(db, WriterSettings(flush_interval_s=60.0, flush_rows=10), RetentionSettings(), counters)
    writer.start()
    for seq in range(4):  # 4 x 3 rows: one batch of 12 rows as soon as 10 are pending
        writer.submit(make_tracks_msg("rig0", seq, float(seq), [make_track(i + 1) for i in range(3)]))
    assert wait_for(lambda: db.count() == 12, 15.0)
    writer.submit(make_tracks_msg("rig0", 4, 4.0, [make_track(1)]))
    time.sleep(0.2)
    assert db.count() == 12  # below flush_rows and the interval is a minute away
    writer.stop()
    assert db.count() == 13 and writer.rows == 13 and counters.get("writer.rows") == 13
    assert not writer.alive


@on_both_backends
def test_writer_flushes_on_interval_and_applies_retention(make_history, make_track, make_tracks_msg):
    """A lone message is committed after flush_interval_s; retention runs in the writer thread."""
    db = make_history()
    counters = Counters()
    writer = HistoryWriter(db, WriterSettings(flush_interval_s=0.05, flush_rows=1000),
                           RetentionSettings(max_rows=3, interval_s=0.1), counters)
    writer.start()
    try:
        for seq in range(5):
            writer.submit(make_tracks_msg("rig0", seq, float(seq), [make_track(1)]))
        assert wait_for(lambda: counters.get("writer.rows") == 5, 15.0)
        assert wait_for(lambda: db.count() == 3, 15.0)
        assert wait_for(lambda: writer.rows == 3, 15.0) and counters.get("writer.retention_deleted") == 2
    finally:
        writer.stop()


def test_a_failed_write_is_counted_and_the_writer_goes_on(tmp_path, make_track, make_tracks_msg):
    """A batch SQLite refuses comes out of the write connection as HistoryError, rolled back whole;
    the writer counts its rows as failed and still stores the batches after it."""
    db = SqliteHistory(tmp_path / "h.sqlite3")
    with sqlite3.connect(db.path) as conn:  # stands in for a full disk: refuses rows of one rig
        conn.execute("CREATE TRIGGER refuse BEFORE INSERT ON track_states WHEN NEW.rig_id = 'bad' "
                     "BEGIN SELECT RAISE(ABORT, 'refused'); END")
    with closing(db.open_writer()) as conn, pytest.raises(HistoryError, match="refused"):
        conn.insert(rows_of(make_tracks_msg("ok", 1, 1.0, [make_track(1)]))
                    + rows_of(make_tracks_msg("bad", 1, 1.0, [make_track(1)])))
    assert db.count() == 0 and db.rigs_with_track(1) == []  # nothing of the batch stayed
    counters = Counters()
    writer = HistoryWriter(db, WriterSettings(flush_interval_s=60.0, flush_rows=2), RetentionSettings(), counters)
    writer.start()
    try:
        writer.submit(make_tracks_msg("bad", 1, 1.0, [make_track(1), make_track(2)]))
        assert wait_for(lambda: counters.get("writer.failed_rows") == 2, 15.0)
        writer.submit(make_tracks_msg("ok", 2, 2.0, [make_track(1), make_track(2)]))
        assert wait_for(lambda: db.count() == 2, 15.0)
        assert writer.alive and writer.rows == 2
    finally:
        writer.stop()
