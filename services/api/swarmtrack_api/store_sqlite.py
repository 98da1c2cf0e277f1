"""The history in one SQLite file (``store.History``): schema, migration, reads and the writer's
connection. WAL mode lets HTTP handlers read with connections of their own beside the writer.
"""

from __future__ import annotations

import logging
import sqlite3
from collections.abc import Iterator
from contextlib import closing, contextmanager
from pathlib import Path

from .store import COLUMNS, Cursor, HistoryError, HistoryQuery

log = logging.getLogger("swarmtrack.api.store")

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
    last_seen_s REAL NOT NULL,
    class_id INTEGER NOT NULL DEFAULT 0,
    class_score REAL NOT NULL DEFAULT 1.0
);
CREATE INDEX IF NOT EXISTS track_states_rig_track_t ON track_states (rig_id, track_id, t);
-- One state per track and frame: a TracksMsg that comes twice (history replayed by the tracker's
-- cache after an outage, see runtime.py) adds no rows.
CREATE UNIQUE INDEX IF NOT EXISTS track_states_key ON track_states (rig_id, track_id, seq);
CREATE INDEX IF NOT EXISTS track_states_t ON track_states (t);
-- Every default read asks for one class (drones): walked in (t, row_id) order per class.
CREATE INDEX IF NOT EXISTS track_states_class_t ON track_states (class_id, t);
CREATE TABLE IF NOT EXISTS rigs (
    rig_id TEXT PRIMARY KEY,
    newest_t REAL NOT NULL
);
"""
_SCHEMA_VERSION = 3  # 2: (rig_id, track_id, seq) unique; 3: each state's class
# What takes a file of version v to v + 1, before _SCHEMA adds what is missing (tables, indexes).
_MIGRATIONS = {
    # Version 1 files may hold the same state twice: keep the first copy, so the unique index can be built.
    1: """
DELETE FROM track_states WHERE row_id NOT IN
    (SELECT min(row_id) FROM track_states GROUP BY rig_id, track_id, seq);
""",
    # States stored before the detector knew classes were all drones (a constant default: no rewrite).
    2: """
ALTER TABLE track_states ADD COLUMN class_id INTEGER NOT NULL DEFAULT 0;
ALTER TABLE track_states ADD COLUMN class_score REAL NOT NULL DEFAULT 1.0;
""",
}


def _where(query: HistoryQuery) -> tuple[str, list]:
    """The query's filters as an SQL condition and its parameters."""
    clauses, params = [], []
    if query.rig_id is not None:
        # Without a track id, "+rig_id" keeps SQLite off the (rig_id, track_id, t) index, whose
        # use would sort the whole rig per page; walking the (t) index stays in order instead.
        clauses.append("rig_id = ?" if query.track_id is not None else "+rig_id = ?")
        params.append(query.rig_id)
    if query.track_id is not None:
        clauses.append("track_id = ?")
        params.append(query.track_id)
    if query.start is not None:
        clauses.append("t >= ?")
        params.append(query.start)
    if query.end is not None:
        clauses.append("t <= ?")
        params.append(query.end)
    if query.statuses:
        clauses.append(f"status IN ({','.join('?' * len(query.statuses))})")
        params.extend(query.statuses)
    if query.class_ids is not None:
        # One class walks the (class_id, t) index in order. Several classes ("+": off that index,
        # whose IN would merge them with a sort of every match per page) walk (t); a track id
        # walks the rig's track index, and never a whole class.
        if len(query.class_ids) == 1 and query.track_id is None:
            clauses.append("class_id = ?")
        else:
            clauses.append(f"+class_id IN ({','.join('?' * len(query.class_ids))})")
        params.extend(query.class_ids)
    if query.region is not None:
        for axis, lo, hi in zip("xyz", query.region.minimum, query.region.maximum):
            clauses.append(f"{axis} BETWEEN ? AND ?")
            params.extend((lo, hi))
    return " AND ".join(clauses) or "1", params


def page_sql(query: HistoryQuery, limit: int, after: Cursor | None = None) -> tuple[str, list]:
    """The SELECT of up to ``limit`` states matching ``query`` after ``after``, in (t, row_id)
    order, and its parameters (tests read its query plan)."""
    where, params = _where(query)
    if after is not None:
        where += " AND (t, row_id) > (?, ?)"
        params += [after.t, after.row_id]
    return (f"SELECT row_id, {','.join(COLUMNS)} FROM track_states WHERE {where} ORDER BY t, row_id LIMIT ?",
            [*params, limit])


class SqliteHistory:
    """The history file; opening it creates or migrates its schema."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with closing(self._connect()) as conn:
            version = conn.execute("PRAGMA user_version").fetchone()[0]
            if not 0 <= version <= _SCHEMA_VERSION:
                raise RuntimeError(f"{self.path} has history schema version {version}; this build reads "
                                   f"{_SCHEMA_VERSION}")
            conn.execute("PRAGMA journal_mode=WAL")  # persistent: readers run beside the writer
            # Version 0 is a new file (_SCHEMA makes it whole). One transaction: a migration that
            # fails half-way (a full disk) leaves the file as it was, at its old version.
            steps = [_MIGRATIONS[v] for v in range(version, _SCHEMA_VERSION)] if version else []
            if steps:  # indexing every stored state's class: seconds for millions of rows
                log.info("history %s: migrating schema %d -> %d", self.path, version, _SCHEMA_VERSION)
            before = conn.total_changes
            conn.executescript(f"BEGIN IMMEDIATE; {''.join(steps)} {_SCHEMA} "
                               f"PRAGMA user_version={_SCHEMA_VERSION}; COMMIT;")
            if steps:
                log.info("history %s: now schema %d (%d duplicate state(s) removed)", self.path, _SCHEMA_VERSION,
                         conn.total_changes - before)

    @property
    def location(self) -> str:
        return str(self.path)

    def _connect(self) -> sqlite3.Connection:
        # Autocommit (isolation_level=None): transactions are explicit, a read holds no snapshot open.
        conn = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False, timeout=10.0)
        conn.execute("PRAGMA synchronous=NORMAL")  # with WAL: durable across process crashes
        return conn

    def _connect_reader(self) -> sqlite3.Connection:
        conn = self._connect()
        conn.execute("PRAGMA query_only=1")
        return conn

    def open_writer(self) -> "SqliteWriteConnection":
        return SqliteWriteConnection(self._connect())

    def close(self) -> None:
        """Nothing to release: every read opens and closes its own connection."""

    # ---- reads ----
    def count(self) -> int:
        with closing(self._connect_reader()) as conn:
            return conn.execute("SELECT COUNT(*) FROM track_states").fetchone()[0]

    def answers(self) -> bool:
        try:
            with closing(self._connect_reader()) as conn:
                conn.execute("SELECT 1 FROM track_states LIMIT 1").fetchall()
            return True
        except sqlite3.Error:
            return False

    def rigs_with_track(self, track_id: int) -> list[str]:
        """Rigs whose history holds ``track_id`` (uses the (rig_id, track_id, t) index per rig)."""
        with closing(self._connect_reader()) as conn:
            rigs = [r for (r,) in conn.execute("SELECT rig_id FROM rigs ORDER BY rig_id")]
            return [rig for rig in rigs if conn.execute(
                "SELECT 1 FROM track_states WHERE rig_id = ? AND track_id = ? LIMIT 1", (rig, track_id)
            ).fetchone()]

    def page(self, query: HistoryQuery, limit: int, after: Cursor | None = None) -> tuple[list[dict], Cursor | None]:
        with closing(self._connect_reader()) as conn:
            rows = self._select(conn, query, limit + 1, after)
        more = len(rows) > limit
        rows = rows[:limit]
        next_cursor = Cursor(rows[-1]["t"], rows[-1]["row_id"]) if more else None
        return rows, next_cursor

    def iter_rows(self, query: HistoryQuery, chunk_rows: int = 5_000, limit: int | None = None) -> Iterator[dict]:
        remaining = limit
        after = None
        with closing(self._connect_reader()) as conn:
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
        conn.row_factory = sqlite3.Row
        return [dict(row) for row in conn.execute(*page_sql(query, limit, after))]


class SqliteWriteConnection:
    """The writer thread's connection (``store.HistoryWriteConnection``); SQLite's errors come out
    as ``HistoryError``."""

    def __init__(self, conn: sqlite3.Connection) -> None:
        self._conn = conn

    def insert(self, rows: list[tuple]) -> int:
        newest: dict[str, float] = {}
        for row in rows:
            rig, t = row[0], row[3]
            newest[rig] = max(t, newest.get(rig, t))
        with self._transaction() as conn:
            before = conn.total_changes
            conn.executemany(f"INSERT OR IGNORE INTO track_states ({','.join(COLUMNS)}) "
                             f"VALUES ({','.join('?' * len(COLUMNS))})", rows)
            added = conn.total_changes - before
            conn.executemany("INSERT INTO rigs (rig_id, newest_t) VALUES (?, ?) ON CONFLICT (rig_id) "
                             "DO UPDATE SET newest_t = max(newest_t, excluded.newest_t)", newest.items())
        return added

    def apply_retention(self, max_age_s: float | None, max_rows: int | None) -> int:
        deleted = 0
        with self._transaction() as conn:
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

    def close(self) -> None:
        self._conn.close()

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        conn = self._conn
        try:
            conn.execute("BEGIN IMMEDIATE")
            try:
                yield conn
            except BaseException:
                conn.execute("ROLLBACK")
                raise
            conn.execute("COMMIT")
        except sqlite3.Error as exc:
            raise HistoryError(str(exc)) from exc
