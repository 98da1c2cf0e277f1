"""The tracker service: 3D points of each frame, in seq order -> tracks.

Points may arrive out of order (several detectors share a stream): they are put back in order
within a bounded window before the filter sees them, since the filter's time step comes from
capture timestamps and must not run backwards. Frames the camera announces as dropped
(``keys.dropped``) are gone past at once: the window never waits for a frame that was never sent.

Restarts: with ``state_dir`` the live tracks are written to a snapshot every
``snapshot_interval_s`` (``snapshot.py``) and restored at start when at most
``snapshot_max_age_s`` old, so a restarted tracker keeps the ids of the drones it was tracking.
Tracks are published with a cache of ``history_samples`` messages (``bus.declare_cached_publisher``),
so a subscriber that was down (the API) gets what it missed.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, Inbox, declare_cached_publisher, open_session, subscribe_decoded
from swarmtrack_shared.service import Heartbeat, LatencyRecorder, PeriodicStats, default_instance_id

from .core import Tracker3D, TrackStatus
from .core.messages import measurement_arrays, tracks_message
from .ids import IdLedger
from .reorder import ReorderBuffer
from .settings import TrackerSettings
from .snapshot import SnapshotStore

log = logging.getLogger("swarmtrack.tracker")


class TrackerService:
    def __init__(self, settings: TrackerSettings) -> None:
        self.settings = settings
        self.instance = settings.instance_id or default_instance_id("tracker")
        self.counters = Counters()
        self.heartbeat = Heartbeat.from_env()
        self.latency = LatencyRecorder()
        self._alive = (0, 0)  # (tracks, confirmed tracks) after the latest frame
        self._last_capture_s: float | None = None  # newest capture time received
        self.ids = IdLedger.in_dir(settings.state_dir, settings.rig_id) if settings.state_dir else None
        self._ledger_failing = False
        self.tracker = Tracker3D(settings.tracker, first_id=self.ids.first_id() if self.ids else 1)
        if self.ids:
            log.info("track ids of rig %s start at %d (ledger %s)", settings.rig_id, self.tracker.next_id,
                     self.ids.path)
        self.snapshots = SnapshotStore.in_dir(settings.state_dir, settings.rig_id) if settings.state_dir else None
        self._last_seq: int | None = None  # the last frame tracked
        self._snapshot_due = time.monotonic() + settings.snapshot_interval_s
        self._snapshot_failing = False
        self.restored_ids: list[int] = []  # ids of the tracks taken over from the snapshot at start
        self._restore()
        self.reorder: ReorderBuffer[schemas.PointsMsg] = ReorderBuffer(settings.reorder_window,
                                                                       settings.reorder_timeout_s)
        self.inbox: Inbox = Inbox(settings.inbox_size, self.counters, "points")
        self.session = open_session(settings.bus)
        self._pub = declare_cached_publisher(self.session, keys.tracks(settings.rig_id), settings.history_samples)
        self._sub = subscribe_decoded(
            self.session, keys.points(settings.rig_id), lambda p, a: schemas.decode(schemas.PointsMsg, p, a),
            self.inbox.put, self.counters, log, "points",
        )
        # Same inbox as the points, so an announcement and the points around it keep their order.
        self._dropped_sub = subscribe_decoded(
            self.session, keys.dropped(settings.rig_id), lambda p, a: schemas.decode(schemas.FrameDroppedMsg, p, a),
            self.inbox.put, self.counters, log, "dropped",
        )
        self._token = self.session.liveliness().declare_token(
            keys.stage_alive(settings.rig_id, "tracker", self.instance))

    def _restore(self) -> None:
        """Take over the tracks of a fresh snapshot (ids kept); a stale or bad one is ignored."""
        if self.snapshots is None:
            return
        snap = self.snapshots.load(self.settings.snapshot_max_age_s)
        if snap is None:
            return
        self.tracker.restore_state(snap.state)
        self._last_capture_s = snap.state.last_t
        self.restored_ids = [int(i) for i in snap.state.tracks.ids]
        self.counters.inc("tracker.restored_tracks", len(self.restored_ids))
        log.info("restored %d track(s) from %s (written %.1f s ago, after frame %s): ids %s",
                 len(snap.state), self.snapshots.path, time.time() - snap.written_at, snap.seq, self.restored_ids)

    def _write_snapshot(self, now: float, force: bool = False) -> None:
        if self.snapshots is None or (not force and now < self._snapshot_due):
            return
        self._snapshot_due = now + self.settings.snapshot_interval_s
        try:
            self.snapshots.write(self.tracker.export_state(), self._last_seq)
        except OSError as exc:  # keep tracking; a restart then starts with no tracks (ids still fresh)
            self.counters.inc("tracker.snapshot_errors")
            if not self._snapshot_failing:
                log.error("cannot write the tracker snapshot %s: %s", self.snapshots.path, exc)
            self._snapshot_failing = True
        else:
            self._snapshot_failing = False

    def run(self, stop: threading.Event) -> None:
        stats = PeriodicStats(log, self.counters, self.settings.stats_interval_s, extra=self._extra_stats,
                              session=self.session, rig_id=self.settings.rig_id, service="tracker",
                              instance=self.instance, latency=self.latency).start()
        try:
            while not stop.is_set():
                self.heartbeat.beat()
                msg = self.inbox.get(timeout=0.02)
                now = time.monotonic()
                if isinstance(msg, schemas.FrameDroppedMsg):
                    ready = self.reorder.gone(msg.seq, now)
                elif msg is not None:
                    self._restart_if_clock_went_back(msg)
                    self.latency.observe_since_capture("tracker_in", msg.capture_time_s)
                    ready = self.reorder.push(msg.seq, msg, now)
                else:
                    ready = self.reorder.poll(now)
                for frame in ready:
                    self._track(frame)
                self._write_snapshot(time.monotonic())
        finally:
            self._write_snapshot(time.monotonic(), force=True)  # a clean stop hands over the newest state
            stats.stop()

    def _restart_if_clock_went_back(self, msg: schemas.PointsMsg) -> None:
        """A camera that restarted sends seq 0 and earlier capture times again: without this the
        reorder stage would drop every frame as late and the filter would refuse them forever.
        Tracks start over, with ids that continue after the old ones (ids are never reused)."""
        last, now_t = self._last_capture_s, msg.capture_time_s
        if self._camera_seq_went_back(msg):
            return
        if last is not None and now_t < last - self.settings.restart_after_s:
            log.warning("capture clock went back %.1fs (a camera restart?): tracks start over", last - now_t)
            self.counters.inc("tracker.restarts")
            self.tracker = Tracker3D(self.settings.tracker, first_id=self.tracker.next_id)
            self.reorder = ReorderBuffer(self.settings.reorder_window, self.settings.reorder_timeout_s)
            last = None
        self._last_capture_s = now_t if last is None else max(now_t, last)

    def _camera_seq_went_back(self, msg: schemas.PointsMsg) -> bool:
        """A camera restarted with seqs from 0 again but its capture clock going on (wall time):
        the reorder stage would drop every frame as late. Its order starts over; the tracks
        go on (time still runs forward)."""
        last_seq = self._last_seq
        if last_seq is None or msg.seq >= last_seq - 4 * self.settings.reorder_window:
            return False
        if self._last_capture_s is not None and msg.capture_time_s < self._last_capture_s - self.settings.restart_after_s:
            return False  # the capture clock went back too: the restart below handles it
        log.warning("frame seq went back from %d to %d (a camera restart?): seq order starts over", last_seq, msg.seq)
        self.counters.inc("tracker.seq_restarts")
        self.reorder = ReorderBuffer(self.settings.reorder_window, self.settings.reorder_timeout_s)
        self._last_seq = None
        self._last_capture_s = max(msg.capture_time_s, self._last_capture_s or msg.capture_time_s)
        return True

    def _track(self, msg: schemas.PointsMsg) -> None:
        positions, covariances, scores, classes = measurement_arrays(msg)
        started = time.perf_counter()
        try:
            snap = self.tracker.update(msg.capture_time_s, positions, covariances, scores, classes)
        except ValueError as exc:  # e.g. a capture time that runs backwards (a restarted camera)
            self.counters.inc("points.rejected")
            log.warning("frame %d rejected by the tracker: %s", msg.seq, exc)
            return
        self._reserve_ids()  # before any new id is published
        self._last_seq = msg.seq
        self._alive = (len(snap.ids), int(np.count_nonzero(snap.status == TrackStatus.CONFIRMED)))
        out = tracks_message(snap, msg, self.instance)
        self.latency.observe("track", time.perf_counter() - started)
        payload, attachment = schemas.encode(out)
        self._pub.put(payload, attachment=attachment)
        self.latency.observe_since_capture("tracker_out", msg.capture_time_s)
        self.counters.inc("tracks.published")
        self.counters.inc("frames.tracked")

    def _reserve_ids(self) -> None:
        if self.ids is None:
            return
        try:
            self.ids.reserve(self.tracker.next_id)
        except OSError as exc:  # keep tracking; the write is retried on the next frame
            self.counters.inc("tracker.id_ledger_errors")
            if not self._ledger_failing:
                log.error("cannot write the track id ledger %s: %s (a restart now could reuse ids)",
                          self.ids.path, exc)
            self._ledger_failing = True
        else:
            if self._ledger_failing:
                log.info("track id ledger %s written again", self.ids.path)
            self._ledger_failing = False

    def _extra_stats(self) -> dict:
        alive = self._alive
        return {"reorder.late": self.reorder.late, "reorder.duplicates": self.reorder.duplicates,
                "reorder.skipped": self.reorder.skipped,
                "reorder.gone_skipped": self.reorder.gone_skipped,
                "tracks.alive": alive[0], "tracks.confirmed": alive[1]}

    def close(self) -> None:
        self._token.undeclare()
        self._dropped_sub.undeclare()
        self._sub.undeclare()
        self._pub.undeclare()
        self.session.close()
