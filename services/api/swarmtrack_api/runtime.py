"""The running service: bus session, subscriptions, current state, history writer, broadcast.

Created and closed by the app's lifespan; HTTP handlers reach it as ``app.state.runtime``.
"""

from __future__ import annotations

import asyncio
import logging

import zenoh
from swarmtrack_shared import bus, keys, schemas
from swarmtrack_shared.bus import Counters

from .broadcast import TracksBroadcast
from .settings import ApiSettings
from .store import CurrentTracks, HistoryDb, HistoryWriter

log = logging.getLogger("swarmtrack.api")
COUNTER_PREFIX = "tracks"  # counters tracks.received / tracks.malformed / tracks.handler_errors


class ApiRuntime:
    def __init__(self, settings: ApiSettings) -> None:
        self.settings = settings
        self.counters = Counters()
        self.current = CurrentTracks(settings.stale_after_s)
        self.db = HistoryDb(settings.db_path)
        self.writer = HistoryWriter(self.db, settings.writer, settings.retention, self.counters)
        self.broadcast = TracksBroadcast(settings.stream, self.counters)
        self.session: zenoh.Session | None = None
        self._subscribers: list[zenoh.Subscriber] = []

    def subscription_keys(self) -> list[str]:
        if self.settings.rigs is None:
            return [keys.any_rig(keys.tracks)]
        return [keys.tracks(rig) for rig in self.settings.rigs]

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        """Start the writer, open the bus and subscribe; on failure undo what was started."""
        self.writer.start()
        self.broadcast.bind(loop)
        try:
            self.session = bus.open_session(self.settings.bus)
            for key in self.subscription_keys():
                self._subscribers.append(bus.subscribe_decoded(
                    self.session, key, decode=lambda p, a: schemas.decode(schemas.TracksMsg, p, a),
                    deliver=self._on_tracks, counters=self.counters, logger=log, name=COUNTER_PREFIX))
        except Exception:
            log.error("could not open the bus (%s, connect=%s)", self.settings.bus.mode, self.settings.bus.connect)
            self.close()
            raise
        log.info("subscribed to %s; history in %s (%d rows)", ", ".join(self.subscription_keys()),
                 self.db.path, self.writer.rows)

    def _on_tracks(self, message: schemas.TracksMsg) -> None:
        # zenoh thread: each step only takes a lock or schedules work elsewhere.
        self.current.update(message)
        self.writer.submit(message)
        self.broadcast.publish_threadsafe(message)

    def bus_connected(self) -> bool:
        if self.session is None or self.session.is_closed():
            return False
        info = self.session.info
        return bool(info.routers_zid() or info.peers_zid()) or self.settings.bus.mode == "router"

    def close(self) -> None:
        """Stop input first, then flush the history: nothing received is lost on a clean stop."""
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self._subscribers.clear()
        if self.session is not None:
            self.session.close()
        self.writer.stop()
        log.info("closed; history holds %d rows", self.writer.rows)
