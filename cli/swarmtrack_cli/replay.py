"""``swarmtrack replay``: publish a recording's messages onto the bus, in recorded order.

    swarmtrack replay run.mcap [--rate 1.0] [--topics frames] [--frames-to WORKER | --frames-to-live \\
        [--max-in-flight N]] [--restamp] [--router tcp/127.0.0.1:7447]

Replay publishes in file order, paced on ``log_time``: ``rate`` 1 is the recorded rate, 2 twice as
fast, 0 as fast as possible. Every replayed message is published reliably (congestion control
BLOCK, frames too), because a replay exists to reproduce a run. Frames were recorded on the key
of the detector worker they were routed to; replaying them there reaches only a worker of the same
id, so ``--frames-to WORKER`` republishes them to one named worker and ``--frames-to-live``
spreads them over the detector workers alive on the bus (their liveliness tokens), routed by the
camera's ``Dispatcher``. When frames are replayed, the recorded rig is served on ``keys.rig`` so
that a triangulator started against the replay finds its geometry (``--no-rig`` turns that off).
Detectors keep only the newest frame when they fall behind, as they do live: replay frames at
``--rate 1`` or slower to have every frame detected.
Replay onto a fresh pipeline: the capture times are the recorded ones, and a tracker refuses time
going backwards. ``--restamp`` (frames only) gives each frame the wall-clock time it is published
as its capture time, as a live camera stamps its frames: the recording then feeds a running
pipeline (or one that ran before), and latency from capture is measured as for a camera.
"""

from __future__ import annotations

import itertools
import logging
import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from swarmtrack_camera.dispatch import Dispatcher
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, declare_publisher, declare_rig_queryable, subscribe_decoded, wait_for

from .mcap_io import RecordingReader
from .topics import TOPICS, parse_topics

log = logging.getLogger("swarmtrack.recording")


@dataclass
class ReplayStats:
    published: dict[str, int] = field(default_factory=dict)  # topic -> messages published
    frames_dropped_no_worker: int = 0
    frames_dropped_busy: int = 0  # with max_in_flight: every live worker held that many (announced dropped)
    frames_not_restamped: int = 0  # with restamp: frames without a valid header, published as recorded
    duration_s: float = 0.0


class LiveDetectors:
    """The detector workers alive on the bus for some rigs, each rig's frames routed by a
    ``Dispatcher`` as the camera routes them.

    A worker's liveliness token makes it pending; it is routed to once ``ready`` says this
    session sees its frame subscriber (token and subscription travel separately, and a frame put
    in between would vanish). A frame is in flight at its worker until that worker's detections
    of it come back (the camera's acknowledgement), so each frame goes to the worker with the
    fewest in flight, then the longest since its last frame: a worker slow on one frame is not
    handed the next one while another is idle. With ``max_in_flight`` None no frame is dropped for
    want of a free worker (the least busy takes it); with a number, a frame that finds every
    worker holding that many is dropped, as the live camera drops it.
    """

    def __init__(self, session: zenoh.Session, rigs: Iterable[str], max_in_flight: int | None = None) -> None:
        self._lock = threading.Lock()
        cap = 1 << 30 if max_in_flight is None else max_in_flight
        self._dispatchers = {rig: Dispatcher(max_in_flight=cap) for rig in rigs}
        self._pending: dict[str, set[str]] = {rig: set() for rig in self._dispatchers}
        self._numbers = itertools.count()  # stand-in numbers for frames whose header has no seq
        self._subscribers = [
            session.liveliness().declare_subscriber(keys.detectors_alive(rig),
                                                    lambda s, rig=rig: self._on_token(rig, s), history=True)
            for rig in self._dispatchers
        ]
        self._subscribers += [
            subscribe_decoded(session, keys.detections(rig), lambda p, a: schemas.decode(schemas.DetectionsMsg, p, a),
                              lambda msg, rig=rig: self._on_detections(rig, msg), Counters(), log, "acks")
            for rig in self._dispatchers
        ]

    def _on_detections(self, rig: str, msg: schemas.DetectionsMsg) -> None:  # a zenoh thread
        with self._lock:
            self._dispatchers[rig].acknowledged(msg.producer, msg.seq)

    def _on_token(self, rig: str, sample: zenoh.Sample) -> None:  # a zenoh thread
        worker = keys.worker_of_detector_key(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._pending[rig].add(worker)
            else:
                self._pending[rig].discard(worker)
                self._dispatchers[rig].worker_left(worker)

    def admit(self, rig: str, ready: Callable[[str], bool]) -> bool:
        """Route to the pending workers of ``rig`` that are ``ready``; -> whether any is routable.
        Runs on the replay's thread (``ready`` may declare publishers)."""
        with self._lock:
            pending = sorted(self._pending[rig])
        for worker in pending:
            if ready(worker):
                with self._lock:
                    if worker in self._pending[rig]:  # it may have left meanwhile
                        self._pending[rig].discard(worker)
                        self._dispatchers[rig].worker_joined(worker)
        return self.routable(rig)

    def next_worker(self, rig: str, ready: Callable[[str], bool], seq: int | None = None) -> str | None:
        """The worker for frame ``seq`` of ``rig`` (None: a frame without a readable header, which
        no acknowledgement will settle: it expires from the count); None when no worker is
        routable or every one holds ``max_in_flight`` frames (``routable`` tells which)."""
        self.admit(rig, ready)
        number = seq if seq is not None else -1 - next(self._numbers)
        with self._lock:
            dispatcher = self._dispatchers[rig]
            worker = dispatcher.choose(number, time.monotonic())
            dispatcher.take_lost(time.monotonic())  # unanswered frames leave the count; nobody announces them
            return worker

    def routable(self, rig: str) -> bool:
        """Whether ``rig`` has a worker frames can be routed to."""
        with self._lock:
            return bool(self._dispatchers[rig].workers)

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()


def frame_header(attachment: bytes | None) -> schemas.FrameHeader | None:
    """A recorded frame's header; None when it has no valid one."""
    try:
        return schemas.FrameHeader.model_validate_json(attachment or b"")
    except ValueError:
        return None


def replay(session: zenoh.Session, recording: RecordingReader | str | Path, rate: float = 1.0,
           topics: Iterable[str] | None = None, frames_to: str | None = None, frames_to_live: bool = False,
           serve_rig: bool = True, wait_for_detectors_s: float = 10.0, restamp: bool = False,
           max_in_flight: int | None = None, stop: threading.Event | None = None) -> ReplayStats:
    """Publish a recording's messages onto the bus in recorded order, paced by ``rate``.

    ``rate`` 1: the recorded pace; 2: twice as fast; 0: as fast as possible. ``frames_to``
    sends every frame to that detector worker; ``frames_to_live`` to the live one with the fewest
    frames unanswered (waiting up to ``wait_for_detectors_s`` for the first; later frames with none alive are
    dropped and counted). Otherwise frames go to the keys they were recorded on. ``restamp``: each
    frame's capture time is the wall-clock time it is published (only frames may be replayed then:
    the other topics' messages would keep their recorded times). ``max_in_flight`` (with
    ``frames_to_live``): a frame that finds every live worker holding that many unanswered is
    dropped and announced on ``keys.dropped`` (reason ``no_detector``), as the live camera does, so
    the tracker does not wait for it; None: every frame is sent.
    """
    if not rate >= 0 or math.isinf(rate):
        raise ValueError(f"rate must be a finite number >= 0, got {rate}")
    if frames_to is not None and frames_to_live:
        raise ValueError("frames_to and frames_to_live exclude each other")
    if frames_to is not None:
        keys.frames("rig0", frames_to)  # validates the worker id
    reader = recording if isinstance(recording, RecordingReader) else RecordingReader(recording)
    wanted = parse_topics(topics) if topics is not None else TOPICS
    if max_in_flight is not None and (max_in_flight < 1 or not frames_to_live):
        raise ValueError(f"max_in_flight must be >= 1 and go with frames_to_live, got {max_in_flight}")
    if restamp and tuple(wanted) != ("frames",):
        raise ValueError(f"restamp replays frames only (topics frames), got topics {','.join(wanted)}")
    replays_frames = "frames" in wanted and any(c.topic == "frames" for c in reader.channels)
    frame_rigs = sorted({keys.rig_of_frames_key(c.key) for c in reader.channels if c.topic == "frames"})
    stop = stop or threading.Event()
    stats = ReplayStats(published={t: 0 for t in wanted})
    publishers: dict[str, zenoh.Publisher] = {}
    queryables: list[zenoh.Queryable] = []
    live: LiveDetectors | None = None

    def publisher_for(key: str) -> zenoh.Publisher:
        if key not in publishers:
            publishers[key] = declare_publisher(session, key)
        return publishers[key]

    def subscribed(rig: str) -> Callable[[str], bool]:
        """Whether this session sees a worker's frame subscriber (only then is it routed to)."""
        return lambda worker: publisher_for(keys.frames(rig, worker)).matching_status.matching

    def routable_everywhere() -> bool:
        return all(live.admit(rig, subscribed(rig)) for rig in frame_rigs)

    try:
        if serve_rig and replays_frames:
            queryables.extend(declare_rig_queryable(session, rig_json) for rig_json in reader.rigs.values())
        if frames_to_live and replays_frames:
            live = LiveDetectors(session, frame_rigs, max_in_flight)
        if live is not None and not wait_for(lambda: routable_everywhere() or stop.is_set(), wait_for_detectors_s):
            log.warning("no live detector for rig(s) %s after %.1fs; frames are dropped until one joins",
                        ",".join(frame_rigs), wait_for_detectors_s)
        if frames_to is not None and replays_frames:  # let the named worker's route settle first
            routes = [publisher_for(keys.frames(rig, frames_to)) for rig in frame_rigs]
            if not wait_for(lambda: all(r.matching_status.matching for r in routes) or stop.is_set(), 5.0):
                log.warning("no subscriber seen for worker %s; sending anyway", frames_to)
        start_mono, first_ns = time.monotonic(), None
        for message in reader.messages(wanted):
            if stop.is_set():
                break
            if first_ns is None:
                first_ns = message.receive_time_ns
            if rate > 0:
                delay = start_mono + (message.receive_time_ns - first_ns) / 1e9 / rate - time.monotonic()
                if delay > 0 and stop.wait(delay):
                    break
            key = message.key
            # A frame's header, read once where routing or restamping needs it.
            header = frame_header(message.attachment) if message.topic == "frames" and (live is not None or restamp) else None
            seq = header.seq if header is not None else None
            if message.topic == "frames" and (frames_to is not None or live is not None):
                rig = keys.rig_of_frames_key(key)
                worker = frames_to if frames_to is not None else live.next_worker(rig, subscribed(rig), seq)
                if worker is None and live is not None and live.routable(rig):  # every worker busy: dropped
                    stats.frames_dropped_busy += 1
                    if seq is not None:  # as the camera drops it: told, so the tracker does not wait for it
                        payload, attachment = schemas.encode(schemas.FrameDroppedMsg(
                            rig_id=rig, seq=seq, capture_time_s=time.time(), producer="replay", reason="no_detector"))
                        publisher_for(keys.dropped(rig)).put(payload, attachment=attachment)
                    continue
                if worker is None:
                    stats.frames_dropped_no_worker += 1
                    continue
                key = keys.frames(rig, worker)
            publisher = publisher_for(key)
            attachment = message.attachment
            if restamp and message.topic == "frames":
                if header is not None:
                    attachment = header.model_copy(update={"capture_time_s": time.time()}).model_dump_json().encode()
                else:  # published as recorded: its detector counts it malformed
                    stats.frames_not_restamped += 1
                    log.warning("frame %d of %s has no valid FrameHeader: kept as recorded", stats.published["frames"], key)
            if attachment is None:
                publisher.put(message.payload)
            else:
                publisher.put(message.payload, attachment=attachment)
            stats.published[message.topic] += 1
        stats.duration_s = time.monotonic() - start_mono
    finally:
        if live is not None:
            live.close()
        for entity in (*queryables, *publishers.values()):
            entity.undeclare()
    return stats
