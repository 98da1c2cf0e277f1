"""The running service: bus session, subscriptions, the live state of each rig (current tracks,
previews with the tracks of their frames), the history and its writer, the broadcast, and the
other services' stats reports.

Created and closed by the app's lifespan; HTTP handlers reach it as ``app.state.runtime``.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Callable

import zenoh
from swarmtrack_shared import bus, keys, schemas
from swarmtrack_shared.bus import Counters
from swarmtrack_shared.rig_poses import RigPoses
from swarmtrack_shared.service import LatencyRecorder

from .analytics import analyse_frame
from .broadcast import TracksBroadcast
from .classes import class_ids
from .live import LiveState
from .service_stats import ServiceStatsStore, decode_stats
from .settings import ApiSettings
from .store import HistoryWriter, open_history

log = logging.getLogger("swarmtrack.api")
COUNTER_PREFIX = "tracks"  # counters tracks.received / tracks.malformed / tracks.handler_errors
# Counters of the other subscriptions: preview.received / .malformed / .handler_errors, stats.*
PREVIEW_PREFIX, STATS_PREFIX = "preview", "stats"


def _decode_tracks(payload: bytes, attachment: bytes | None) -> schemas.TracksMsg:
    return schemas.decode(schemas.TracksMsg, payload, attachment)


class ApiRuntime:
    def __init__(self, settings: ApiSettings) -> None:
        self.settings = settings
        self.counters = Counters()
        self.latency = LatencyRecorder()  # since_capture.api_in: the last hop of /metrics' latency breakdown
        self.live = LiveState(settings.stale_after_s, settings.preview.previews_kept, settings.preview.tracks_frames)
        self.history = open_history(settings)
        self.writer = HistoryWriter(self.history, settings.writer, settings.retention, self.counters)
        self.broadcast = TracksBroadcast(settings.stream, self.counters)
        self.services = ServiceStatsStore(settings.services, settings.rigs)
        self.rig_poses = RigPoses(self._rig_keys(keys.rig), settings.rig_poses_interval_s, self.counters)
        self.session: zenoh.Session | None = None
        self._subscribers: list[zenoh.Subscriber] = []
        self._analytics_stop = threading.Event()
        self._analytics_thread = threading.Thread(target=self._publish_analytics, name="analytics", daemon=True)

    def _rig_keys(self, key_of_rig) -> list[str]:
        if self.settings.rigs is None:
            return [keys.any_rig(key_of_rig)]
        return [key_of_rig(rig) for rig in self.settings.rigs]

    def _subscriptions(self) -> list[tuple[str, Callable, Callable, str, int | None]]:
        """(key, decode, deliver, counter prefix, history) of every subscription. Tracks come with
        history: what the tracker's cache holds that this API missed (down, restarting, cut off) is
        fetched at start and after any gap, and replayed messages already stored add no rows."""
        history = self.settings.history_samples
        return [
            *((key, _decode_tracks, self._on_tracks, COUNTER_PREFIX, history) for key in self._rig_keys(keys.tracks)),
            *((key, schemas.decode_preview, self._on_preview, PREVIEW_PREFIX, None)
              for key in self._rig_keys(keys.preview)),
            # Stats keys cannot be narrowed per rig (keys.stats wants concrete chunks): the store
            # ignores reports of rigs not followed.
            (keys.stats_any(), decode_stats, self.services.update, STATS_PREFIX, None),
        ]

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        """Start the writer, open the bus and subscribe; on failure undo what was started."""
        self.writer.start()
        self.broadcast.bind(loop)
        try:
            self.session = bus.open_session(self.settings.bus)
            for key, decode, deliver, prefix, history in self._subscriptions():
                self._subscribers.append(bus.subscribe_decoded(
                    self.session, key, decode=decode, deliver=deliver, counters=self.counters, logger=log,
                    name=prefix, history=history))
        except Exception:
            log.error("could not open the bus (%s, connect=%s)", self.settings.bus.mode, self.settings.bus.connect)
            self.close()
            raise
        if self.settings.analytics.interval_s > 0:
            self._analytics_thread.start()
        self.rig_poses.start(self.session)
        log.info("subscribed to %s; history in %s (%d rows)", ", ".join(k for k, *_ in self._subscriptions()),
                 self.history.location, self.writer.rows)

    def _on_tracks(self, message: schemas.TracksMsg) -> None:
        # zenoh thread: each step only takes a lock or schedules work elsewhere.
        self.latency.observe_since_capture("api_in", message.capture_time_s)
        self.live.add_tracks(message)
        self.writer.submit(message)
        self.broadcast.publish_threadsafe(message)

    def _publish_analytics(self) -> None:
        """Each interval, every rig's swarm figures of its newest frame on keys.analytics(rig): its
        confirmed tracks of the analytics_classes (drones by default)."""
        cfg = self.settings.analytics
        classes = class_ids(self.settings.analytics_classes)
        publishers: dict[str, zenoh.Publisher] = {}
        last_seq: dict[str, int] = {}
        while not self._analytics_stop.wait(cfg.interval_s):
            for rig_id, snapshot in self.live.current().items():
                if last_seq.get(rig_id) == snapshot.message.seq:
                    continue  # nothing new for this rig
                msg, _ = analyse_frame(snapshot.message, {"confirmed"}, classes, cfg.separation_m,
                                       cfg.horizon_s, cfg.max_alerts, producer="api")
                if rig_id not in publishers:
                    publishers[rig_id] = bus.declare_publisher(self.session, keys.analytics(rig_id))
                payload, attachment = schemas.encode(msg)
                publishers[rig_id].put(payload, attachment=attachment)
                last_seq[rig_id] = snapshot.message.seq
                self.counters.inc("analytics.published")
        for publisher in publishers.values():
            publisher.undeclare()

    def _on_preview(self, preview: tuple[schemas.PreviewHeader, bytes]) -> None:
        self.live.add_preview(*preview)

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
        self._analytics_stop.set()
        if self._analytics_thread.is_alive():
            self._analytics_thread.join(timeout=5)
        self.rig_poses.stop()
        if self.session is not None:
            self.session.close()
        self.writer.stop()
        log.info("closed; history holds %d rows", self.writer.rows)
        self.history.close()
