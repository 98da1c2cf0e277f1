"""Where tracks live inside the API: the current state in memory and the history in SQLite.

Threads: zenoh delivers ``TracksMsg`` on its own thread. ``CurrentTracks.update`` takes a lock
and swaps one reference, so that thread is never held up; ``HistoryWriter.submit`` hands the
message to a bounded ``Inbox`` read by one writer thread, which owns the only writing SQLite
connection and commits one transaction per flush. HTTP handlers read with connections of their
own (WAL mode lets readers run beside the writer).
"""

from __future__ import annotations

import base64
import binascii
import logging
import math
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import closing, contextmanager
from dataclasses import dataclass
from pathlib import Path

from swarmtrack_shared.bus import Counters, Inbox
from swarmtrack_shared.schemas import Track, TracksMsg

from .settings import RetentionSettings, WriterSettings

log = logging.getLogger("swarmtrack.api.store")

# ---- current state ---------------------------------------------------------------------------


@dataclass(frozen=True)
class RigSnapshot:
    """The latest TracksMsg of one rig and when it arrived (monotonic receive clock)."""

    message: TracksMsg
    received_monotonic: float


_REPLAY_WINDOW_S = 2.0  # an older message within this of the newest is a replay, not a restarted clock


class CurrentTracks:
    """Latest TracksMsg per rig. The newest arrival wins (zenoh delivers a publisher in order)."""

    def __init__(self, stale_after_s: float | None, clock: Callable[[], float] = time.monotonic) -> None:
        self._stale_after_s = stale_after_s
        self._clock = clock
        self._lock = threading.Lock()
        self._by_rig: dict[str, RigSnapshot] = {}

    def update(self, message: TracksMsg) -> None:
        """Keep ``message`` unless it is older (capture time) than the rig's current, fresh one: history
        replayed after an outage comes before or among the live messages. A stale current one is
        always replaced (a camera restarted with an earlier clock)."""
        snapshot = RigSnapshot(message, self._clock())
        with self._lock:
            current = self._by_rig.get(message.rig_id)
            if (current is not None and message.capture_time_s < current.message.capture_time_s
                    and self._clock() - current.received_monotonic < _REPLAY_WINDOW_S):
                return
            self._by_rig[message.rig_id] = snapshot

    def rigs(self, include_stale: bool = False) -> dict[str, RigSnapshot]:
        """Rig id -> snapshot, sorted by rig id; rigs silent for ``stale_after_s`` are left out."""
        with self._lock:
            snapshots = dict(self._by_rig)
        if not include_stale and self._stale_after_s is not None:
            snapshots = {rig: snap for rig, snap in snapshots.items() if not self.is_stale(snap)}
        return dict(sorted(snapshots.items()))

    def age_s(self, snapshot: RigSnapshot) -> float:
        """Seconds since the snapshot's message arrived."""
        return self._clock() - snapshot.received_monotonic

    def is_stale(self, snapshot: RigSnapshot) -> bool:
        return self._stale_after_s is not None and self.age_s(snapshot) > self._stale_after_s

    def find(self, track_id: int) -> list[tuple[TracksMsg, Track]]:
        """Every (message, track) with this id among the fresh rigs (ids are unique per rig only)."""
        found = []
        for snapshot in self.rigs().values():
            for track in snapshot.message.tracks:
                if track.id == track_id:
                    found.append((snapshot.message, track))
        return found


# ---- history rows ----------------------------------------------------------------------------
# One row per track state per TracksMsg. The covariance is symmetric: its upper triangle is kept.
COLUMNS = ("rig_id", "track_id", "seq", "t", "status", "predicted", "x", "y", "z", "vx", "vy", "vz",
           "cxx", "cxy", "cxz", "cyy", "cyz", "czz", "age", "hits", "last_seen_s")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS track_states (
    row_id INTEGER PRIMARY KEY,
    rig_id TEXT NOT NULL,
    track_id INTEGER NOT NULL,
    seq INTEGER NOT NULL,
    t REAL NOT NULL,
    status TEXT NOT NULL,
    predicted INTEGER NOT NULL,
    x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL,
    vx REAL NOT NULL, vy REAL NOT NULL, vz REAL NOT NULL,
    cxx REAL NOT NULL, cxy REAL NOT NULL, cxz REAL NOT NULL,
    cyy REAL NOT NULL, cyz REAL NOT NULL, czz REAL NOT NULL,
    age INTEGER NOT NULL,
    hits INTEGER NOT NULL,
    last_seen_s REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS track_states_rig_track_t ON track_states (rig_id, track_id, t);
-- One state per track and frame: a TracksMsg that comes twice (history replayed by the tracker's
-- cache after an outage, see runtime.py) adds no rows.
CREATE UNIQUE INDEX IF NOT EXISTS track_states_key ON track_states (rig_id, track_id, seq);
CREATE INDEX IF NOT EXISTS track_states_t ON track_states (t);
CREATE TABLE IF NOT EXISTS rigs (
    rig_id TEXT PRIMARY KEY,
    newest_t REAL NOT NULL
);
"""
_SCHEMA_VERSION = 2  # 2: (rig_id, track_id, seq) unique
# Version 1 files may hold the same state twice: keep the first copy, so the unique index can be built.
_MIGRATE_FROM_1 = """
DELETE FROM track_states WHERE row_id NOT IN
    (SELECT min(row_id) FROM track_states GROUP BY rig_id, track_id, seq);
"""


def rows_of(message: TracksMsg) -> list[tuple]:
    """TracksMsg -> one tuple per track, in ``COLUMNS`` order."""
    rows = []
    for track in message.tracks:
        cov = track.covariance
        rows.append((message.rig_id, track.id, message.seq, message.capture_time_s, track.status,
                     int(track.predicted), *track.position, *track.velocity,
                     cov[0][0], cov[0][1], cov[0][2], cov[1][1], cov[1][2], cov[2][2],
                     track.age, track.hits, track.last_seen_s))
    return rows


#: What a cursor token looks like: unpadded url-safe base64 (``Cursor.encode``). A token of this
#: form that does not decode to a position is unknown to the API (404), not malformed (422).
CURSOR_PATTERN = r"^[A-Za-z0-9_-]{1,200}$"


@dataclass(frozen=True)
class Cursor:
    """Position in the (t, row_id) order of history; travels as an opaque url-safe token."""

    t: float
    row_id: int

    def encode(self) -> str:
        return base64.urlsafe_b64encode(f"{self.t!r}:{self.row_id}".encode()).decode().rstrip("=")

    @classmethod
    def decode(cls, token: str) -> "Cursor":
        try:
            raw = base64.b64decode(token + "=" * (-len(token) % 4), altchars=b"-_", validate=True)
            t_text, row_text = raw.decode().split(":")
            cursor = cls(float(t_text), int(row_text))
        except (ValueError, UnicodeDecodeError, binascii.Error):
            cursor = None
        # row ids are SQLite INTEGERs: a value beyond 64 bits cannot have come from this API
        if cursor is None or not math.isfinite(cursor.t) or not 0 <= cursor.row_id < 2**63:
            raise ValueError(f"cursor {token!r} is not a token returned as 'next' by this API")
        return cursor


@dataclass(frozen=True)
class Region:
    """Axis-aligned world box in metres; a state is inside when min <= position <= max. A box
    whose min exceeds its max on an axis holds nothing (the query's answer is empty, not an
    error: the OpenAPI document cannot say that one parameter must not exceed another)."""

    minimum: tuple[float, float, float]
    maximum: tuple[float, float, float]


@dataclass(frozen=True)
class HistoryQuery:
    """Filters of a history read; ``None`` means no filter. Times are capture times (inclusive)."""

    start: float | None = None
    end: float | None = None
    rig_id: str | None = None
    track_id: int | None = None
    statuses: tuple[str, ...] | None = None
    region: Region | None = None

    def where(self) -> tuple[str, list]:
        clauses, params = [], []
        if self.rig_id is not None:
            # Without a track id, "+rig_id" keeps SQLite off the (rig_id, track_id, t) index, whose
            # use would sort the whole rig per page; walking the (t) index stays in order instead.
            clauses.append("rig_id = ?" if self.track_id is not None else "+rig_id = ?")
            params.append(self.rig_id)
        if self.track_id is not None:
            clauses.append("track_id = ?")
            params.append(self.track_id)
        if self.start is not None:
            clauses.append("t >= ?")
            params.append(self.start)
        if self.end is not None:
            clauses.append("t <= ?")
            params.append(self.end)
        if self.statuses:
            clauses.append(f"status IN ({','.join('?' * len(self.statuses))})")
            params.extend(self.statuses)
        if self.region is not None:
            for axis, lo, hi in zip("xyz", self.region.minimum, self.region.maximum):
                clauses.append(f"{axis} BETWEEN ? AND ?")
                params.extend((lo, hi))
        return " AND ".join(clauses) or "1", params


class HistoryDb:
    """The SQLite history file: schema, reads, and the writer's connection."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with closing(self._connect()) as conn:
            version = conn.execute("PRAGMA user_version").fetchone()[0]
            if version not in (0, 1, _SCHEMA_VERSION):
                raise RuntimeError(f"{self.path} has history schema version {version}; this build reads "
                                   f"{_SCHEMA_VERSION}")
            conn.execute("PRAGMA journal_mode=WAL")  # persistent: readers run beside the writer
            if version == 1:
                removed = conn.execute(_MIGRATE_FROM_1).rowcount
                log.info("history %s: schema 1 -> %d (%d duplicate state(s) removed)", self.path,
                         _SCHEMA_VERSION, removed)
            conn.executescript(_SCHEMA)
            conn.execute(f"PRAGMA user_version={_SCHEMA_VERSION}")

    def _connect(self) -> sqlite3.Connection:
        # Autocommit (isolation_level=None): transactions are explicit, a read holds no snapshot open.
        conn = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False, timeout=10.0)
        conn.execute("PRAGMA synchronous=NORMAL")  # with WAL: durable across process crashes
        return conn

    def connect_writer(self) -> sqlite3.Connection:
        return self._connect()

    def connect_reader(self) -> sqlite3.Connection:
        conn = self._connect()
        conn.execute("PRAGMA query_only=1")
        return conn

    # ---- writes (writer thread only) ----
    @staticmethod
    def insert(conn: sqlite3.Connection, rows: list[tuple]) -> int:
        """Insert ``rows`` and refresh each rig's newest capture time, in one transaction. A row whose
        (rig, track, seq) is stored already is skipped (idempotent). Returns the rows added."""
        newest: dict[str, float] = {}
        for row in rows:
            rig, t = row[0], row[3]
            newest[rig] = max(t, newest.get(rig, t))
        with _transaction(conn):
            before = conn.total_changes
            conn.executemany(f"INSERT OR IGNORE INTO track_states ({','.join(COLUMNS)}) "
                             f"VALUES ({','.join('?' * len(COLUMNS))})", rows)
            added = conn.total_changes - before
            conn.executemany("INSERT INTO rigs (rig_id, newest_t) VALUES (?, ?) ON CONFLICT (rig_id) "
                             "DO UPDATE SET newest_t = max(newest_t, excluded.newest_t)", newest.items())
        return added

    @staticmethod
    def apply_retention(conn: sqlite3.Connection, max_age_s: float | None, max_rows: int | None) -> int:
        """Delete states older than ``max_age_s`` (per rig, against its newest capture time) and the
        oldest-inserted states beyond the newest ``max_rows``. Returns the number of rows deleted."""
        deleted = 0
        with _transaction(conn):
            if max_age_s is not None:
                for rig, newest_t in conn.execute("SELECT rig_id, newest_t FROM rigs").fetchall():
                    # "+rig_id": walk the (t) index over the old rows only, not the rig's index.
                    deleted += conn.execute("DELETE FROM track_states WHERE t < ? AND +rig_id = ?",
                                            (newest_t - max_age_s, rig)).rowcount
            if max_rows is not None:
                # row ids grow by one per insert, so this keeps at most the newest max_rows rows
                # (fewer where age retention left gaps) without counting the table.
                deleted += conn.execute(
                    "DELETE FROM track_states WHERE row_id <= (SELECT max(row_id) FROM track_states) - ?",
                    (max_rows,)).rowcount
        return deleted

    # ---- reads ----
    def count(self) -> int:
        with closing(self.connect_reader()) as conn:
            return conn.execute("SELECT COUNT(*) FROM track_states").fetchone()[0]

    def rigs_with_track(self, track_id: int) -> list[str]:
        """Rigs whose history holds ``track_id`` (uses the (rig_id, track_id, t) index per rig)."""
        with closing(self.connect_reader()) as conn:
            rigs = [r for (r,) in conn.execute("SELECT rig_id FROM rigs ORDER BY rig_id")]
            return [rig for rig in rigs if conn.execute(
                "SELECT 1 FROM track_states WHERE rig_id = ? AND track_id = ? LIMIT 1", (rig, track_id)
            ).fetchone()]

    def page(self, query: HistoryQuery, limit: int, after: Cursor | None = None) -> tuple[list[dict], Cursor | None]:
        """Up to ``limit`` states in (t, row_id) order after ``after``, and the cursor of the next
        page (``None`` when this page is the last)."""
        with closing(self.connect_reader()) as conn:
            rows = self._select(conn, query, limit + 1, after)
        more = len(rows) > limit
        rows = rows[:limit]
        next_cursor = Cursor(rows[-1]["t"], rows[-1]["row_id"]) if more else None
        return rows, next_cursor

    def iter_rows(self, query: HistoryQuery, chunk_rows: int = 5_000, limit: int | None = None) -> Iterator[dict]:
        """Every state matching ``query`` in (t, row_id) order, read in chunks (for exports)."""
        remaining = limit
        after = None
        with closing(self.connect_reader()) as conn:
            while remaining is None or remaining > 0:
                size = chunk_rows if remaining is None else min(chunk_rows, remaining)
                rows = self._select(conn, query, size, after)
                yield from rows
                if len(rows) < size:
                    return
                after = Cursor(rows[-1]["t"], rows[-1]["row_id"])
                if remaining is not None:
                    remaining -= len(rows)

    @staticmethod
    def _select(conn: sqlite3.Connection, query: HistoryQuery, limit: int, after: Cursor | None) -> list[dict]:
        where, params = query.where()
        if after is not None:
            where += " AND (t, row_id) > (?, ?)"
            params += [after.t, after.row_id]
        conn.row_factory = sqlite3.Row
        cursor = conn.execute(f"SELECT row_id, {','.join(COLUMNS)} FROM track_states WHERE {where} "
                              f"ORDER BY t, row_id LIMIT ?", [*params, limit])
        return [dict(row) for row in cursor]


@contextmanager
def _transaction(conn: sqlite3.Connection) -> Iterator[None]:
    conn.execute("BEGIN IMMEDIATE")
    try:
        yield
    except BaseException:
        conn.execute("ROLLBACK")
        raise
    conn.execute("COMMIT")


# ---- writer thread ---------------------------------------------------------------------------
class HistoryWriter:
    """One thread that turns queued TracksMsg into rows and commits them in batches.

    A batch is flushed when ``flush_rows`` rows are pending or its oldest row has waited
    ``flush_interval_s``. ``stop`` drains the inbox and flushes before the thread ends, so a clean
    shutdown loses nothing that was received.
    """

    def __init__(self, db: HistoryDb, writer: WriterSettings, retention: RetentionSettings,
                 counters: Counters) -> None:
        self._db = db
        self._settings = writer
        self._retention = retention
        self._counters = counters
        self._inbox: Inbox[TracksMsg] = Inbox(writer.max_queued_rows, counters, "writer",
                                              weight=lambda msg: len(msg.tracks))
        self._stopping = threading.Event()
        self._rows_lock = threading.Lock()
        self._rows = db.count()  # kept exact from here on, so /health never scans the table
        self._thread = threading.Thread(target=self._run, name="history-writer", daemon=True)

    def start(self) -> "HistoryWriter":
        self._thread.start()
        return self

    def submit(self, message: TracksMsg) -> None:
        """Queue a message (any thread; never blocks)."""
        self._inbox.put(message)

    def stop(self, timeout_s: float = 30.0) -> None:
        self._stopping.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.error("history writer did not finish within %.0f s; pending rows may be lost", timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive() and not self._stopping.is_set()

    @property
    def rows(self) -> int:
        """Rows in the history table, as committed by this writer."""
        with self._rows_lock:
            return self._rows

    @property
    def queued(self) -> int:
        return len(self._inbox)

    def _add_rows(self, n: int) -> None:
        with self._rows_lock:
            self._rows += n

    def _run(self) -> None:
        conn = self._db.connect_writer()
        pending: list[tuple] = []
        flush_at = None  # monotonic deadline of the oldest pending row
        next_retention = time.monotonic() + self._retention.interval_s
        poll_s = min(self._settings.flush_interval_s, 0.1)  # how soon stop() is noticed
        try:
            while True:
                stopping = self._stopping.is_set()
                if stopping:
                    wait_s = 0.0
                elif pending:  # wake up for the flush deadline, not a poll period after it
                    wait_s = min(poll_s, max(0.0, flush_at - time.monotonic()))
                else:
                    wait_s = poll_s
                message = self._inbox.get(timeout=wait_s)
                if message is not None:
                    if not pending:
                        flush_at = time.monotonic() + self._settings.flush_interval_s
                    pending.extend(rows_of(message))
                idle = message is None
                if pending and (len(pending) >= self._settings.flush_rows or time.monotonic() >= flush_at
                                or (stopping and idle)):
                    self._flush(conn, pending)
                    pending = []
                if time.monotonic() >= next_retention:
                    self._retain(conn)
                    next_retention = time.monotonic() + self._retention.interval_s
                if stopping and idle:
                    return
        finally:
            conn.close()

    def _flush(self, conn: sqlite3.Connection, rows: list[tuple]) -> None:
        try:
            added = self._db.insert(conn, rows)
        except sqlite3.Error:
            # The batch is lost but the writer goes on: a full disk may clear, a crash never does.
            self._counters.inc("writer.failed_rows", len(rows))
            log.exception("could not write %d history rows to %s", len(rows), self._db.path)
            return
        self._add_rows(added)
        self._counters.inc("writer.rows", added)
        if added < len(rows):
            self._counters.inc("writer.duplicates", len(rows) - added)

    def _retain(self, conn: sqlite3.Connection) -> None:
        if self._retention.max_age_s is None and self._retention.max_rows is None:
            return
        try:
            deleted = self._db.apply_retention(conn, self._retention.max_age_s, self._retention.max_rows)
        except sqlite3.Error:
            log.exception("history retention failed on %s", self._db.path)
            return
        if deleted:
            self._add_rows(-deleted)
            self._counters.inc("writer.retention_deleted", deleted)
