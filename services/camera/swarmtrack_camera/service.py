"""The camera service: runs the simulated stereo rig, or plays a real frame source, and routes
each frame to one live detector.

Publishes: frames (to one worker each), ground truth (simulator only), and the rig description
(queryable): the scenario's rig, or for a real source its rig file / rectified calibration.
Consumes: detector liveliness tokens (who is alive) and detections (acknowledgements).

Live (a camera, or a paced file or simulator): a frame no detector can take is dropped and counted,
and frames travel lossy (newest wins). Lossless (by default an unpaced file or simulator, speed 0):
every frame is processed; the camera waits for a free detector slot and publishes reliably.
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import (
    Counters,
    declare_publisher,
    declare_rig_queryable,
    open_session,
    shm_pool_for,
    subscribe_decoded,
    wait_for,
)
from swarmtrack_shared.service import Heartbeat, LatencyRecorder, PeriodicStats, default_instance_id

from .dispatch import CAMERA_BEHIND, WORKER_LOST, Dispatcher
from .providers import FrameProvider, ProvidedFrame, SimulatedProvider, SourceProvider
from .settings import CameraSettings

log = logging.getLogger("swarmtrack.camera")


def truth_message(frame, rig_id: str, capture_time_s: float, producer: str, seq: int | None = None) -> schemas.TruthMsg:
    def box(row):
        return None if any(v != v for v in row) else tuple(float(v) for v in row)  # NaN: out of view

    drones = [
        schemas.TruthDrone(
            id=int(frame.ids[i]), position=tuple(map(float, frame.positions_world[i])),
            velocity=tuple(map(float, frame.velocities_world[i])),
            box_left=box(frame.boxes_left[i]), box_right=box(frame.boxes_right[i]),
            visible_left=float(frame.visible_left[i]), visible_right=float(frame.visible_right[i]),
        )
        for i in range(len(frame.ids))
    ]
    return schemas.TruthMsg(rig_id=rig_id, seq=frame.seq if seq is None else seq, capture_time_s=capture_time_s,
                            producer=producer, drones=drones)


def make_provider(settings: CameraSettings) -> FrameProvider:
    """The simulator of ``settings.scenario``, or the real source when ``settings.source`` is set."""
    if settings.source is not None:
        return SourceProvider(settings.source, settings.rig_file)
    return SimulatedProvider(settings.scenario, settings.scenario_rig, settings.prerender_frames)  # a name or a path


def prepare(settings: CameraSettings) -> dict:
    """The simulator, built before the bus is touched (a warm standby stops after this). A real
    source is opened only by the live process: a standby must not take the live one's devices."""
    return {} if settings.source is not None else {"provider": make_provider(settings)}


class CameraService:
    """Owns the bus objects of one rig; ``run`` is the frame loop."""

    def __init__(self, settings: CameraSettings, provider: FrameProvider | None = None) -> None:
        """``provider``: one from :func:`prepare` (made here when None)."""
        self.settings = settings
        self.instance = settings.instance_id or default_instance_id("camera")
        self.provider = provider if provider is not None else make_provider(settings)
        self.rig = self.provider.rig
        self.rig_id = self.rig.rig_id
        self.counters = Counters()
        self.heartbeat = Heartbeat.from_env()
        self.latency = LatencyRecorder()
        self.dispatcher = Dispatcher(settings.max_in_flight, settings.ack_timeout, settings.leave_grace_s)
        # Added to the provider's frame numbers (see CameraSettings.seq_origin).
        self.seq_offset = int(time.time() * 1000) if settings.seq_origin == "clock" else 0
        self._capture_of: dict[int, float] = {}  # seq -> capture time of frames sent, not yet answered
        self._lock = threading.Lock()  # dispatcher state: frame loop vs zenoh callbacks
        self._slot_freed = threading.Condition(self._lock)  # an acknowledgement or a leave
        # Unpaced file or simulator frames are work to finish, not a live feed to keep up with:
        # wait for a detector's free slot and publish reliably rather than drop.
        self.lossless = settings.lossless_delivery
        # Detectors whose token has arrived but whose frame subscriber this session does not see
        # yet: the token and the subscription reach us by different paths, and a frame put before
        # the subscription arrives is dropped on our side without an error.
        self._pending: set[str] = set()
        bus = settings.bus
        if bus.shm_pool_bytes is None:  # room for two raw stereo pairs (a 4K one does not fit zenoh's default)
            pair_bytes = schemas.raw_pair_bytes(self.rig.width, self.rig.height)
            bus = bus.model_copy(update={"shm_pool_bytes": shm_pool_for(pair_bytes)})
        self.session = open_session(bus)
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._truth_pub = declare_publisher(self.session, keys.truth(self.rig_id))
        self._dropped_pub = declare_publisher(self.session, keys.dropped(self.rig_id))
        self._rig_queryable = declare_rig_queryable(self.session, self.rig)
        self._acks = subscribe_decoded(
            self.session, keys.detections(self.rig_id),
            lambda p, a: schemas.decode(schemas.DetectionsMsg, p, a), self._on_detections,
            self.counters, log, "detections",
        )
        self._alive = self.session.liveliness().declare_subscriber(
            keys.detectors_alive(self.rig_id), self._on_liveliness, history=True
        )

    # ---- callbacks (zenoh threads) --------------------------------------------------------
    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        worker = keys.worker_of_detector_key(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._pending.add(worker)
            else:
                self._pending.discard(worker)
                lost = self.dispatcher.worker_left(worker, time.monotonic())
                self.counters.inc("frames.unacknowledged_at_leave", len(lost))
                self._slot_freed.notify_all()
                log.info("detector %s left with %d frame(s) in flight", worker, len(lost))

    def _on_detections(self, msg: schemas.DetectionsMsg) -> None:
        with self._lock:
            if self.dispatcher.acknowledged(msg.producer, msg.seq):
                self._capture_of.pop(msg.seq, None)
            else:
                self.counters.inc("detections.unexpected")
            self._slot_freed.notify_all()

    # ---- frame loop -----------------------------------------------------------------------
    def _admit_ready_workers(self) -> bool:
        """Route to a pending detector once its frames key has a subscriber we can see. Runs on
        the frame loop's thread (publishers are declared here, not in zenoh callbacks).
        -> whether any detector is routable."""
        with self._lock:
            pending = sorted(self._pending)
        for worker in pending:
            if self._publisher_for(worker).matching_status.matching:
                with self._lock:
                    if worker in self._pending:  # it may have left meanwhile
                        self._pending.discard(worker)
                        self.dispatcher.worker_joined(worker)
                        log.info("detector %s joined", worker)
        with self._lock:
            return bool(self.dispatcher.workers)

    def _publisher_for(self, worker: str) -> zenoh.Publisher:
        if worker not in self._publishers:
            self._publishers[worker] = declare_publisher(self.session, keys.frames(self.rig_id, worker),
                                                         lossy=not self.lossless)
        return self._publishers[worker]

    def run(self, stop: threading.Event) -> None:
        settings = self.settings
        if settings.wait_for_detectors_s > 0:
            found = wait_for(lambda: self._admit_ready_workers() or stop.is_set(), settings.wait_for_detectors_s)
            if not found:
                log.warning("no detector after %.1fs; frames %s until one joins", settings.wait_for_detectors_s,
                            "wait" if self.lossless else "are dropped")
        stats = PeriodicStats(log, self.counters, settings.stats_interval_s,
                              extra=lambda: {"detectors": len(self.dispatcher.workers)}, session=self.session,
                              rig_id=self.rig_id, service="camera", instance=self.instance,
                              latency=self.latency).start()
        # The frame clock: (wall, monotonic) time at which the first frame went out. It starts
        # then, not at start-up, so a first frame that waits for a route (lossless) does not
        # make the frames due meanwhile burst out unpaced. Frame k is due k / fps / speed later.
        anchor: tuple[float, float] | None = None
        provider = self.provider
        log.info("rig %s: %s, speed %s", self.rig_id, provider.describe(), settings.speed)
        first_t = None
        if settings.frame_clock_epoch_s is not None:  # t = 0 at the shared epoch: skip to now
            epoch = settings.frame_clock_epoch_s
            anchor, first_t = (epoch, time.monotonic() - (time.time() - epoch)), 0.0
        try:
            generated = 0
            while not stop.is_set() and (settings.max_frames == 0 or generated < settings.max_frames):
                self.heartbeat.beat()
                paced = settings.speed > 0 and provider.relative_time
                # Lossless runs skip nothing: there the camera itself waits for a busy detector,
                # so it falls behind the frame clock by design (a check of accuracy and routing
                # lost its last frames that way on a loaded machine).
                if paced and not self.lossless and anchor is not None and first_t is not None:
                    # Skipped frames count as the source's frames: max_frames bounds the seqs.
                    left = None if settings.max_frames == 0 else settings.max_frames - generated
                    generated += self._skip_overdue(provider, anchor, first_t, left)
                    if settings.max_frames and generated >= settings.max_frames:
                        break
                started = time.perf_counter()
                frame = provider.next_frame()
                self.latency.observe("capture", time.perf_counter() - started)
                if frame is None:
                    log.info("source ended after %d frame(s)", generated)
                    break
                first_t = frame.t_s if first_t is None else first_t
                if paced and anchor is not None:  # wait for the frame's time on the frame clock
                    delay = anchor[1] + (frame.t_s - first_t) / settings.speed - time.monotonic()
                    if delay > 0 and stop.wait(delay):
                        break
                self.counters.inc("frames.generated")
                seq = frame.seq + self.seq_offset
                worker = self._choose_worker(seq, stop)
                if anchor is None:
                    anchor = (time.time(), time.monotonic())
                # Sim/media clock anchored at the first frame: the capture time is when the frame
                # is due, and a paced frame never leaves before it.
                capture_time = provider.capture_time(frame, anchor[0])
                self._publish(frame, seq, capture_time, worker)
                self._announce_lost()
                generated += 1
            self._settle_in_flight(stop)
        finally:
            stats.stop()

    def _settle_in_flight(self, stop: threading.Event) -> None:
        """At the source's end, wait until every frame sent is answered or announced as dropped.

        Closing the session at once would leave the last frames' fate unsaid (the tracker would
        wait for them in vain) and may cut off a frame still on its way. Bounded: each frame is
        answered, expires after the ack timeout, or goes with its detector after the grace.
        """
        while not stop.is_set():
            self.heartbeat.beat()
            self._announce_lost()
            with self._lock:
                if not self.dispatcher.outstanding():
                    return
                self._slot_freed.wait(0.05)

    def _skip_overdue(self, provider: FrameProvider, anchor: tuple[float, float], first_t: float,
                      limit: int | None) -> int:
        """Skip, unrendered, every frame already a whole frame interval overdue on the frame clock.

        A simulated rig that renders slower than its frame rate (a busy machine, many drones)
        would otherwise send ever older frames, their capture times further and further in the
        past: seconds of latency that no stage caused, and a queue a camera never builds. Each
        skipped frame is counted and announced as dropped, so the tracker does not wait for it.
        Sources that cannot skip (files, live cameras) hand over every frame as before. Returns
        how many it skipped (at most ``limit``, None: no limit).
        """
        skipped = 0
        if provider.frame_interval_s is None:
            return skipped
        speed = self.settings.speed
        while (limit is None or skipped < limit) and (t_next := provider.next_t_s()) is not None:
            due = anchor[1] + (t_next - first_t) / speed
            if time.monotonic() - due < provider.frame_interval_s / speed:
                break
            seq, t_s = provider.skip()
            skipped += 1
            self.counters.inc("frames.skipped_behind")
            self._announce_dropped(seq + self.seq_offset, anchor[0] + t_s, CAMERA_BEHIND)
        return skipped

    def _announce_lost(self) -> None:
        """Frames sent to a detector that died, or never answered: counted and announced as dropped
        (once each), so the tracker goes past them and no frame vanishes unaccounted."""
        with self._lock:
            lost = [(seq, reason, self._capture_of.pop(seq, None))
                    for seq, reason in self.dispatcher.take_lost(time.monotonic())]
        for seq, reason, capture_time in lost:
            self.counters.inc("frames.lost_with_worker" if reason == WORKER_LOST else "frames.ack_expired")
            self._announce_dropped(seq, time.time() if capture_time is None else capture_time, reason)
        if lost:
            log.info("%d frame(s) lost with their detector or unanswered, announced as dropped: %s",
                     len(lost), [(seq, reason) for seq, reason, _ in lost])

    def _announce_dropped(self, seq: int, capture_time: float, reason: str) -> None:
        """Tell the tracker that frame ``seq`` will bring no points, so it does not wait for it."""
        msg = schemas.FrameDroppedMsg(rig_id=self.rig_id, seq=seq, capture_time_s=capture_time,
                                      producer=self.instance, reason=reason)
        payload, attachment = schemas.encode(msg)
        self._dropped_pub.put(payload, attachment=attachment)

    def _choose_worker(self, seq: int, stop: threading.Event) -> str | None:
        """The detector for frame ``seq``; None drops the frame. Live: None when every detector is
        busy (real time wins). Lossless: wait until one has a free slot (or until stopped)."""
        waited = False
        while True:
            self.heartbeat.beat()  # waiting on detectors is not hanging
            self._admit_ready_workers()
            self._announce_lost()
            with self._lock:
                worker = self.dispatcher.choose(seq, time.monotonic())
                if worker is not None or not self.lossless or stop.is_set():
                    return worker
                if not waited:
                    waited = True
                    self.counters.inc("frames.waited_for_detector")
                # Re-check now and then: a pending detector may become routable, and frames
                # never acknowledged expire after ack_timeout_s.
                self._slot_freed.wait(0.05)

    def _publish(self, frame: ProvidedFrame, seq: int, capture_time: float, worker: str | None) -> None:
        """Truth (simulator), then frame ``seq`` to ``worker``; None: the frame is dropped, and said so."""
        fields = {"rig_id": self.rig_id, "seq": seq, "capture_time_s": capture_time, "producer": self.instance}
        if self.settings.publish_truth and frame.truth is not None:
            truth, truth_meta = schemas.encode(truth_message(frame.truth, self.rig_id, capture_time, self.instance,
                                                             seq))
            self._truth_pub.put(truth, attachment=truth_meta)
        if worker is None:
            self.counters.inc("frames.dropped_no_worker")
            self._announce_dropped(seq, capture_time, "no_detector")
            return
        payload, attachment = schemas.encode_frame(fields, frame.left, frame.right, self.settings.encoding,
                                                   self.settings.jpeg_quality)
        with self._lock:  # popped when answered or handed out as lost (only this thread hands out)
            self._capture_of[seq] = capture_time
        self._publisher_for(worker).put(payload, attachment=attachment)
        self.latency.observe_since_capture("camera_out", capture_time)
        self.counters.inc("frames.sent")

    def close(self) -> None:
        for entity in (self._alive, self._acks, self._rig_queryable, self._truth_pub, self._dropped_pub,
                       *self._publishers.values()):
            entity.undeclare()
        self.session.close()
        self.provider.close()
