"""The history of every track state: what a history backend offers, the rows and queries it
works with, and the one writer thread that fills it. ``store_sqlite.SqliteHistory`` is the
backend; another (a server database) implements the same ``History`` beside it.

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

from .settings import RetentionSettings, WriterSettings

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
    """A history backend could not write (a full disk, a lost server): the writer counts the rows
    and goes on."""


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
        self._rows = history.count()  # kept exact from here on, so /health never scans the table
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

    def _add_rows(self, n: int) -> None:
        with self._rows_lock:
            self._rows += n

    def _run(self) -> None:
        conn = self._history.open_writer()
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

    def _flush(self, conn: HistoryWriteConnection, rows: list[tuple]) -> None:
        try:
            added = conn.insert(rows)
        except HistoryError:
            # The batch is lost but the writer goes on: a full disk may clear, a crash never does.
            self._counters.inc("writer.failed_rows", len(rows))
            log.exception("could not write %d history rows to %s", len(rows), self._history.location)
            return
        self._add_rows(added)
        self._counters.inc("writer.rows", added)
        if added < len(rows):
            self._counters.inc("writer.duplicates", len(rows) - added)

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
