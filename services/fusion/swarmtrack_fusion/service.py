"""The fusion service: every rig's 3D points -> one world track set with global identities.

Consumes each rig's ``keys.points`` and ``keys.dropped`` (a frame a rig lost contributes
nothing to its instant, and ends the wait for it) and the liveliness tokens of every rig's
triangulator (a rig joins when its triangulator declares one and leaves when it goes: its
instants are no longer waited for). Publishes the world tracks as a ``TracksMsg`` on
``keys.tracks(world_id)``, with a cache for late subscribers like a rig's tracker, so the API,
recorders and viewers serve the world view like a rig's. A world frame's seq is its capture time
in milliseconds (never repeats across restarts, orders like the capture times).

The numerical work is in ``core`` (the world tracker, clock offsets) and ``align`` (capture-time
grouping); this module is the bus around them. Each rig's clock is measured against the
reference rig's from the drones both see; a rig off by more than ``clock_offset_warn_s`` is
logged and shows in the stats (``clock_offset_ms.<rig>``), and from
``tracker.clock_correction_min_s`` on its points are fused on the reference's clock
(``clock_corrected_ms.<rig>``).
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import zenoh
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, Inbox, declare_cached_publisher, open_session, subscribe_decoded
from swarmtrack_shared.service import Heartbeat, LatencyRecorder, PeriodicStats, default_instance_id
from swarmtrack_tracker.core import TrackStatus
from swarmtrack_tracker.core.messages import measurement_arrays, snapshot_tracks

from .align import CaptureAligner
from .core import RigPoints, WorldTracker
from .settings import FusionSettings

log = logging.getLogger("swarmtrack.fusion")


def rig_points(msg: schemas.PointsMsg) -> RigPoints:
    return RigPoints(msg.rig_id, msg.capture_time_s, *measurement_arrays(msg))


class FusionService:
    def __init__(self, settings: FusionSettings) -> None:
        self.settings = settings
        self.instance = settings.instance_id or default_instance_id("fusion")
        self.counters = Counters()
        self.heartbeat = Heartbeat.from_env()
        self.latency = LatencyRecorder()
        reference = settings.reference_rig or (settings.rigs[0] if settings.rigs else None)
        self.world = WorldTracker(settings.tracker, reference)
        self.aligner = CaptureAligner(settings.align_tolerance_s, settings.max_wait_s)
        self._lock = threading.Lock()
        self._alive: set[str] = set()  # rigs whose triangulator holds a liveliness token
        self._heard: dict[str, float] = {}  # rig -> receive clock of its newest message
        self._warned: dict[str, bool] = {}  # rig -> its clock offset is being reported
        self._tracks_alive = (0, 0)
        self.inbox: Inbox = Inbox(settings.inbox_size, self.counters, "points")
        self.session = open_session(settings.bus)
        self._pub = declare_cached_publisher(self.session, keys.tracks(settings.world_id), settings.history_samples)
        self._subs = [
            subscribe_decoded(self.session, keys.any_rig(keys.points),
                              lambda p, a: schemas.decode(schemas.PointsMsg, p, a), self.inbox.put, self.counters,
                              log, "points"),
            subscribe_decoded(self.session, keys.any_rig(keys.dropped),
                              lambda p, a: schemas.decode(schemas.FrameDroppedMsg, p, a), self.inbox.put,
                              self.counters, log, "dropped"),
        ]
        self._liveliness = self.session.liveliness().declare_subscriber(
            keys.stage_alive_any_rig("triangulator"), self._on_liveliness, history=True)
        self._token = self.session.liveliness().declare_token(
            keys.stage_alive(settings.world_id, "fusion", self.instance))

    def _follows(self, rig: str) -> bool:
        rigs = self.settings.rigs
        return rig != self.settings.world_id and (rigs is None or rig in rigs)

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        try:
            rig = keys.rig_of_health_key(sample.key_expr)
        except ValueError:
            return
        if not self._follows(rig):
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                if rig not in self._alive:
                    log.info("rig %s joined (its triangulator is alive)", rig)
                    # Waited for from now on, before its first points: an instant must not
                    # leave without a rig that has only just come.
                    self._heard[rig] = time.monotonic()
                self._alive.add(rig)
            else:
                self._alive.discard(rig)
                log.info("rig %s left (its triangulator's token went)", rig)

    def awaited(self, now: float) -> set[str]:
        """The rigs an instant waits for: a live triangulator and heard from recently."""
        with self._lock:
            return {rig for rig in self._alive if now - self._heard.get(rig, float("-inf"))
                    <= self.settings.rig_silent_after_s}

    def run(self, stop: threading.Event) -> None:
        stats = PeriodicStats(log, self.counters, self.settings.stats_interval_s, extra=self._extra_stats,
                              session=self.session, rig_id=self.settings.world_id, service="fusion",
                              instance=self.instance, latency=self.latency).start()
        try:
            while not stop.is_set():
                self.heartbeat.beat()
                msg = self.inbox.get(timeout=0.01)
                now = time.monotonic()
                if msg is not None:
                    self._take(msg, now)
                for t, sets in self.aligner.ready(self.awaited(now), now):
                    self._fuse(t, sets)
        finally:
            stats.stop()

    def _take(self, msg, now: float) -> None:
        if not self._follows(msg.rig_id):
            return
        if self.world.clocks.reference is None:
            self.world.clocks.reference = msg.rig_id
            log.info("rig %s is the clock reference", msg.rig_id)
        with self._lock:
            self._heard[msg.rig_id] = now
        if isinstance(msg, schemas.FrameDroppedMsg):
            self.counters.inc("frames.dropped_by_rig")
            self.aligner.push(RigPoints.empty(msg.rig_id, msg.capture_time_s, dropped=True), now)
            return
        self.latency.observe_since_capture("fusion_in", msg.capture_time_s)
        self.counters.inc("points.received")
        try:
            self.aligner.push(rig_points(msg), now)
        except ValueError as exc:
            self.counters.inc("points.rejected")
            log.warning("rig %s frame %d rejected: %s", msg.rig_id, msg.seq, exc)

    def _fuse(self, t: float, sets: list[RigPoints]) -> None:
        # An instant every rig lost is gone past, as a rig's tracker goes past a dropped frame: fed
        # to the world tracker, it would count a miss on every track (a tentative track dies of one).
        sets = [s for s in sets if not s.dropped]
        if not sets:
            self.counters.inc("frames.lost_by_every_rig")
            return
        started = time.perf_counter()
        try:
            snap = self.world.update(t, sets)
        except ValueError as exc:  # e.g. a non-positive-definite covariance from one rig
            self.counters.inc("frames.rejected")
            log.warning("instant %.3f rejected by the world tracker: %s", t, exc)
            return
        self.latency.observe("fuse", time.perf_counter() - started)
        self._tracks_alive = (len(snap.ids), int(np.count_nonzero(snap.status == TrackStatus.CONFIRMED)))
        out = schemas.TracksMsg(rig_id=self.settings.world_id, seq=int(round(t * 1000)), capture_time_s=t,
                                producer=self.instance, tracks=snapshot_tracks(snap, lambda row: None))
        payload, attachment = schemas.encode(out)
        self._pub.put(payload, attachment=attachment)
        self.latency.observe_since_capture("fusion_out", t)
        self.counters.inc("frames.fused")
        self.counters.inc("rigs.fused", len(sets))
        self._report_clocks()

    def _report_clocks(self) -> None:
        for rig, offset in self.world.clocks.offsets_s().items():
            off = abs(offset) > self.settings.clock_offset_warn_s
            if off != self._warned.get(rig, False):
                if off:
                    corrected = rig in self.world.corrections_s()
                    log.warning("rig %s: clock %+.0f ms off rig %s's (measured on the drones both see)%s", rig,
                                offset * 1e3, self.world.clocks.reference,
                                "; its points are fused on the reference's clock" if corrected else "")
                else:
                    log.info("rig %s: clock back within %.0f ms of rig %s's", rig,
                             self.settings.clock_offset_warn_s * 1e3, self.world.clocks.reference)
                self._warned[rig] = off

    def _extra_stats(self) -> dict:
        offsets = {f"clock_offset_ms.{rig}": round(v * 1e3, 1) for rig, v in self.world.clocks.offsets_s().items()}
        offsets |= {f"clock_corrected_ms.{rig}": round(v * 1e3, 1) for rig, v in self.world.corrections_s().items()}
        return {"align.late": self.aligner.late, "align.duplicates": self.aligner.duplicates,
                "align.incomplete": self.aligner.incomplete, "rigs.alive": len(self._alive),
                "tracks.alive": self._tracks_alive[0], "tracks.confirmed": self._tracks_alive[1], **offsets}

    def clock_offsets_s(self) -> dict[str, float]:
        return self.world.clocks.offsets_s()

    def close(self) -> None:
        self._token.undeclare()
        self._liveliness.undeclare()
        for sub in self._subs:
            sub.undeclare()
        self._pub.undeclare()
        self.session.close()
