"""The history of every track state: what a history backend offers, the rows and queries it
works with, and the one writer thread that fills it. ``store_sqlite.SqliteHistory`` (a file,
the default) and ``store_postgres.PostgresHistory`` (a server shared by API replicas) are the
backends; ``open_history`` picks one from the settings.

Threads: zenoh delivers ``TracksMsg`` on its own thread; ``HistoryWriter.submit`` hands the
message to a bounded ``Inbox`` read by one writer thread, which owns the only writing connection
and commits one transaction per flush. HTTP handlers read through the backend with connections of
their own, beside the writer.
"""

from __future__ import annotations

import base64
import binascii
import logging
import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol

from swarmtrack_shared.bus import Counters, Inbox
from swarmtrack_shared.schemas import TracksMsg

from .settings import ApiSettings, RetentionSettings, WriterSettings

log = logging.getLogger("swarmtrack.api.store")

# ---- rows ------------------------------------------------------------------------------------
# One row per track state per TracksMsg. The covariance is symmetric: its upper triangle is kept.
# class_id is the track's class at that state (an OBJECT_CLASSES index), class_score its vote share.
COLUMNS = ("rig_id", "track_id", "seq", "t", "status", "predicted", "x", "y", "z", "vx", "vy", "vz",
           "cxx", "cxy", "cxz", "cyy", "cyz", "czz", "age", "hits", "last_seen_s", "class_id", "class_score")


def rows_of(message: TracksMsg) -> list[tuple]:
    """TracksMsg -> one tuple per track, in ``COLUMNS`` order."""
    rows = []
    for track in message.tracks:
        cov = track.covariance
        rows.append((message.rig_id, track.id, message.seq, message.capture_time_s, track.status,
                     int(track.predicted), *track.position, *track.velocity,
                     cov[0][0], cov[0][1], cov[0][2], cov[1][1], cov[1][2], cov[2][2],
                     track.age, track.hits, track.last_seen_s, track.class_id, track.class_score))
    return rows


# ---- queries ---------------------------------------------------------------------------------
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
        # row ids are 64-bit integers: a value beyond that cannot have come from this API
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
    """Filters of a history read; ``None`` means no filter. Times are capture times (inclusive);
    ``class_ids`` are OBJECT_CLASSES indices, matched against each state's own class."""

    start: float | None = None
    end: float | None = None
    rig_id: str | None = None
    track_id: int | None = None
    statuses: tuple[str, ...] | None = None
    region: Region | None = None
    class_ids: tuple[int, ...] | None = None


# ---- what a backend offers -------------------------------------------------------------------
class HistoryError(Exception):
    """A history backend could not read or write. ``transient``: the store may answer again (a
    server down or restarting), so the writer keeps the rows and retries; otherwise (a refused
    batch, a full disk) the writer counts the rows as failed and goes on."""

    def __init__(self, message: str, *, transient: bool = False) -> None:
        super().__init__(message)
        self.transient = transient


class HistoryWriteConnection(Protocol):
    """The writer thread's own connection, used by that thread only."""

    def insert(self, rows: list[tuple]) -> int:
        """Store ``rows`` (``COLUMNS`` order) and refresh each rig's newest capture time, in one
        transaction. A row whose (rig, track, seq) is stored already is skipped (replayed messages
        add nothing). Returns the rows added; raises ``HistoryError``."""

    def apply_retention(self, max_age_s: float | None, max_rows: int | None) -> int:
        """Delete states older than ``max_age_s`` (per rig, against its newest capture time) and the
        oldest-inserted states beyond the newest ``max_rows``. Returns the rows deleted; raises
        ``HistoryError``."""

    def close(self) -> None: ...


class History(Protocol):
    """Every stored track state. Rows read back are dicts of ``COLUMNS`` plus ``row_id``, an
    integer that grows with each insert and orders states of equal capture time. States stored
    before the history knew classes read back as drones (class_id 0, class_score 1.0)."""

    @property
    def location(self) -> str:
        """Where the history lives, for logs (a file's path, a server's address)."""

    def open_writer(self) -> HistoryWriteConnection: ...

    def close(self) -> None:
        """Release what reads hold (a server's connection pool); the writer closes its own."""

    def count(self) -> int:
        """States stored."""

    def answers(self) -> bool:
        """Whether a read succeeds now (the readiness probe)."""

    def rigs_with_track(self, track_id: int) -> list[str]:
        """Rigs whose history holds ``track_id``, sorted."""

    def page(self, query: HistoryQuery, limit: int, after: Cursor | None = None) -> tuple[list[dict], Cursor | None]:
        """Up to ``limit`` states in (t, row_id) order after ``after``, and the cursor of the next
        page (``None`` when this page is the last)."""

    def iter_rows(self, query: HistoryQuery, chunk_rows: int = 5_000, limit: int | None = None) -> Iterator[dict]:
        """Every state matching ``query`` (at most ``limit``) in (t, row_id) order, read in chunks
        (for exports)."""


def open_history(settings: ApiSettings) -> History:
    """The history the settings name: a PostgreSQL server (db_url) or the SQLite file (db_path).
    Each backend is imported here, so that a SQLite deployment never loads the server driver."""
    if settings.db_url is not None:
        from .store_postgres import PostgresHistory
        pg = settings.postgres
        return PostgresHistory(settings.db_url.get_secret_value(), partition_s=pg.partition_s, pool_size=pg.pool_size,
                               connect_timeout_s=pg.connect_timeout_s)
    from .store_sqlite import SqliteHistory
    return SqliteHistory(settings.db_path)


# ---- writer thread ---------------------------------------------------------------------------
class HistoryWriter:
    """One thread that turns queued TracksMsg into rows and commits them in batches.

    A batch is flushed when ``flush_rows`` rows are pending or its oldest row has waited
    ``flush_interval_s``. ``stop`` drains the inbox and flushes before the thread ends, so a clean
    shutdown loses nothing that was received.
    """

    def __init__(self, history: History, writer: WriterSettings, retention: RetentionSettings,
                 counters: Counters) -> None:
        self._history = history
        self._settings = writer
        self._retention = retention
        self._counters = counters
        self._inbox: Inbox[TracksMsg] = Inbox(writer.max_queued_rows, counters, "writer",
                                              weight=lambda msg: len(msg.tracks))
        self._stopping = threading.Event()
        self._rows_lock = threading.Lock()
        try:
            self._rows = history.count()  # kept exact from here on, so /health never scans the table
        except HistoryError as exc:  # a server down at start: count what this writer adds
            log.warning("history %s does not answer (%s): counting its rows from 0", history.location, exc)
            self._rows = 0
        self._pending: list[tuple] = []  # rows taken from the inbox, not stored yet, oldest first (writer thread)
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
        """Rows in the history, as committed by this writer."""
        with self._rows_lock:
            return self._rows

    @property
    def queued(self) -> int:
        return len(self._inbox)

    @property
    def backlog(self) -> int:
        """Rows taken from the queue and not stored yet (most while the store is unreachable)."""
        return len(self._pending)

    def _add_rows(self, n: int) -> None:
        with self._rows_lock:
            self._rows += n

    def _run(self) -> None:
        conn = self._history.open_writer()
        pending = self._pending
        flush_at = None  # monotonic deadline of the oldest pending row
        outage = _Outage(self._settings.retry_max_s)
        next_retention = time.monotonic() + self._retention.interval_s
        poll_s = min(self._settings.flush_interval_s, 0.1)  # how soon stop() is noticed
        try:
            while True:
                stopping = self._stopping.is_set()
                now = time.monotonic()
                if stopping:
                    wait_s = 0.0
                elif pending:  # wake up for the flush deadline (or the retry), not a poll period after it
                    wait_s = min(poll_s, max(0.0, max(flush_at, outage.retry_at) - now))
                else:
                    wait_s = poll_s
                message = self._inbox.get(timeout=wait_s)
                if message is not None:
                    if not pending:
                        flush_at = time.monotonic() + self._settings.flush_interval_s
                    pending.extend(rows_of(message))
                    self._bound_backlog()
                idle = message is None
                now = time.monotonic()
                due = len(pending) >= self._settings.flush_rows or (pending and now >= flush_at) or stopping and idle
                if pending and due and (now >= outage.retry_at or stopping):
                    self._flush(conn, outage)
                if now >= next_retention and not outage.active:
                    self._retain(conn)
                    next_retention = time.monotonic() + self._retention.interval_s
                if stopping and idle:
                    if pending:  # the store stayed unreachable to the end
                        self._counters.inc("writer.failed_rows", len(pending))
                        log.error("history %s unreachable at stop: %d rows lost", self._history.location,
                                  len(pending))
                    return
        finally:
            pending.clear()  # stored, or counted as lost above
            conn.close()

    def _bound_backlog(self) -> None:
        """Keep at most max_backlog_rows unstored rows: the oldest beyond go, counted and logged."""
        excess = len(self._pending) - self._settings.max_backlog_rows
        if excess > 0:
            del self._pending[:excess]
            self._counters.inc("writer.overflow_rows", excess)
            log.error("history backlog full (%d rows): dropped the oldest %d", self._settings.max_backlog_rows,
                      excess)

    def _flush(self, conn: HistoryWriteConnection, outage: "_Outage") -> None:
        """Store the pending rows in batches of flush_rows, removing what is done (stored or refused);
        while the store is unreachable the rest stays for the next try."""
        pending = self._pending
        while pending:
            batch = pending[:self._settings.flush_rows]
            try:
                added = conn.insert(batch)
            except HistoryError as exc:
                if exc.transient:
                    if not outage.active:
                        log.error("history %s unreachable (%s): keeping up to %d rows, retrying", self._history.location,
                                  exc, self._settings.max_backlog_rows)
                    outage.failed()
                    self._counters.inc("writer.retries")
                    return
                # Refused (a full disk, a bad row): the batch is lost but the writer goes on.
                self._counters.inc("writer.failed_rows", len(batch))
                log.exception("could not write %d history rows to %s", len(batch), self._history.location)
            else:
                self._add_rows(added)
                self._counters.inc("writer.rows", added)
                if added < len(batch):
                    self._counters.inc("writer.duplicates", len(batch) - added)
            del pending[:len(batch)]
        if outage.active:
            log.warning("history %s answers again after %.1f s; the rows kept meanwhile are stored",
                        self._history.location, outage.recovered())

    def _retain(self, conn: HistoryWriteConnection) -> None:
        if self._retention.max_age_s is None and self._retention.max_rows is None:
            return
        try:
            deleted = conn.apply_retention(self._retention.max_age_s, self._retention.max_rows)
        except HistoryError:
            log.exception("history retention failed on %s", self._history.location)
            return
        if deleted:
            self._add_rows(-deleted)
            self._counters.inc("writer.retention_deleted", deleted)


class _Outage:
    """Retry timing while the store is unreachable: 0.2 s after the first failure, doubling up to
    ``retry_max_s``."""

    def __init__(self, retry_max_s: float) -> None:
        self._retry_max_s = retry_max_s
        self._delay_s = 0.0
        self._since: float | None = None
        self.retry_at = 0.0

    @property
    def active(self) -> bool:
        return self._since is not None

    def failed(self) -> None:
        now = time.monotonic()
        if self._since is None:
            self._since = now
        self._delay_s = min(self._retry_max_s, max(0.2, 2 * self._delay_s))
        self.retry_at = now + self._delay_s

    def recovered(self) -> float:
        """Ends the outage; returns how long it lasted."""
        lasted = time.monotonic() - self._since
        self._since, self._delay_s, self.retry_at = None, 0.0, 0.0
        return lasted
