"""Record data-plane topics from the bus to an MCAP file, and replay them onto the bus.

    python -m swarmtrack_shared.recording record --out run.mcap --topics tracks,points,truth \\
        [--rig rig0] [--duration S] [--router tcp/127.0.0.1:7447]
    python -m swarmtrack_shared.recording replay run.mcap [--rate 1.0] [--topics frames] \\
        [--frames-to WORKER | --frames-to-live] [--router ...]
    python -m swarmtrack_shared.recording info run.mcap

Topics are named ``frames`` (every worker's frames, ``keys.frames_any``), ``detections``,
``points``, ``tracks`` and ``truth``; ``--rig '*'`` records every rig.

File format (MCAP, https://mcap.dev; profile ``swarmtrack``):
- one channel per zenoh key: the channel's topic is the exact key, its metadata holds
  ``{"key": <key>, "topic": <topic name>}``; its schema's name is the message kind
  (``frame``, ``detections``, ``points``, ``tracks``, ``truth``), the schema encoding is
  ``jsonschema`` and its data the pydantic JSON schema of the body (of the ``FrameHeader``
  attachment for frames, whose body is raw image bytes);
- the message encoding is ``swarmtrack.zenoh.v1``: each message's data is
  ``u32 little-endian attachment length`` (0xFFFFFFFF: no attachment), the attachment bytes,
  then the payload bytes, both exactly as received;
- ``log_time``: the receive time (ns since the epoch, monotonic within one recording: the wall
  clock at the start plus monotonic time since), so file order is receive order;
  ``publish_time``: the message's capture time (``t`` of a JSON message's attachment,
  ``capture_time_s`` of a FrameHeader; the receive time when the attachment has none);
  ``sequence``: the message's number on its channel;
- metadata ``swarmtrack.recording`` (rig selector, topics, start time, zenoh version) and
  ``swarmtrack.rigs`` (rig id -> the StereoRig JSON its camera served when its first frame was
  recorded), written when the recording is finished.

Replay publishes in file order, paced on ``log_time``: ``rate`` 1 is the recorded rate, 2 twice as
fast, 0 as fast as possible. Every replayed message is published reliably (congestion control
BLOCK, frames too), because a replay exists to reproduce a run. Frames were recorded on the key
of the detector worker they were routed to; replaying them there reaches only a worker of the same
id, so ``--frames-to WORKER`` republishes them to one named worker and ``--frames-to-live``
spreads them round-robin over the detector workers alive on the bus (their liveliness tokens).
When frames are replayed, the recorded rig is served on ``keys.rig`` so that a triangulator
started against the replay finds its geometry (``--no-rig`` turns that off). Detectors keep only
the newest frame when they fall behind, as they do live: replay frames at ``--rate 1`` or slower
to have every frame detected.
Replay onto a fresh pipeline: the capture times are the recorded ones, and a tracker refuses time
going backwards.
"""

from __future__ import annotations

import argparse
import collections
import itertools
import json
import logging
import math
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import zenoh
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from . import keys, schemas
from .bus import (
    DEFAULT_ROUTER,
    BusSettings,
    Counters,
    RateLimitedLog,
    declare_publisher,
    open_session,
    sample_bytes,
    wait_for,
)

log = logging.getLogger("swarmtrack.recording")

PROFILE = "swarmtrack"
MCAP_MAGIC = b"\x89MCAP0\r\n"
MESSAGE_ENCODING = "swarmtrack.zenoh.v1"
NO_ATTACHMENT = 0xFFFFFFFF
_PREFIX = struct.Struct("<I")
RECORDING_METADATA = "swarmtrack.recording"
RIGS_METADATA = "swarmtrack.rigs"

# topic name -> (key of a rig, message model whose JSON schema describes the recorded JSON part)
_TOPICS: dict[str, tuple[Callable[[str], str], type]] = {
    "frames": (keys.frames_any, schemas.FrameHeader),
    "detections": (keys.detections, schemas.DetectionsMsg),
    "points": (keys.points, schemas.PointsMsg),
    "tracks": (keys.tracks, schemas.TracksMsg),
    "truth": (keys.truth, schemas.TruthMsg),
}
TOPICS: tuple[str, ...] = tuple(_TOPICS)
ANY_RIG = "*"


def _zenoh_version() -> str:
    from importlib.metadata import version

    return version("eclipse-zenoh")


class RecordingError(RuntimeError):
    """A recording that cannot be written or read (missing, truncated, corrupt, foreign)."""


def parse_topics(text: str | Iterable[str]) -> tuple[str, ...]:
    """``"tracks,points"`` or a list -> validated topic names, in the given order, no repeats."""
    names = [t.strip() for t in (text.split(",") if isinstance(text, str) else text) if t.strip()]
    unknown = [t for t in names if t not in _TOPICS]
    if unknown or not names:
        raise ValueError(f"unknown or no topics {unknown or names!r}; choose from {', '.join(TOPICS)}")
    return tuple(dict.fromkeys(names))


def topic_key(topic: str, rig: str) -> str:
    """The key expression a topic is recorded from: one rig, or every rig with ``rig='*'``."""
    key_of_rig = _TOPICS[topic][0]
    return keys.any_rig(key_of_rig) if rig == ANY_RIG else key_of_rig(rig)


def topic_of_key(key: str) -> str:
    """The topic name of a concrete data key (``swarmtrack/v1/data/rig0/points`` -> ``points``)."""
    expr = zenoh.KeyExpr(key)
    for topic in TOPICS:
        if zenoh.KeyExpr(topic_key(topic, ANY_RIG)).includes(expr):
            return topic
    raise ValueError(f"{key!r} is not a recordable data key")


def rig_of_frames_key(key: str) -> str:
    """The rig id in a frames key; checked by rebuilding the key with ``keys.frames``."""
    parts = key.split("/")
    rig, worker = parts[3], parts[-1]  # swarmtrack/v1/data/<rig>/frames/<worker>
    if keys.frames(rig, worker) != key:
        raise ValueError(f"{key!r} is not a frames key")
    return rig


def pack(payload: bytes, attachment: bytes | None) -> bytes:
    """(payload, attachment) -> the MCAP message data of this format."""
    if attachment is None:
        return _PREFIX.pack(NO_ATTACHMENT) + payload
    if len(attachment) >= NO_ATTACHMENT:
        raise ValueError("attachment too large to record")
    return _PREFIX.pack(len(attachment)) + attachment + payload


def unpack(data: bytes) -> tuple[bytes, bytes | None]:
    """MCAP message data -> (payload, attachment); RecordingError when it is malformed."""
    if len(data) < _PREFIX.size:
        raise RecordingError(f"message of {len(data)} bytes is shorter than its length prefix")
    (length,) = _PREFIX.unpack_from(data)
    if length == NO_ATTACHMENT:
        return data[_PREFIX.size:], None
    end = _PREFIX.size + length
    if end > len(data):
        raise RecordingError(f"attachment length {length} runs past the message's {len(data)} bytes")
    return data[end:], data[_PREFIX.size:end]


def capture_time_s(attachment: bytes | None) -> float | None:
    """Capture time from an attachment: ``t`` (JSON messages) or ``capture_time_s`` (frames)."""
    if not attachment:
        return None
    try:
        meta = json.loads(attachment)
    except (ValueError, UnicodeDecodeError):
        return None
    if not isinstance(meta, dict):
        return None
    value = meta.get("t", meta.get("capture_time_s"))
    if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    return None


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    key: str
    topic: str
    kind: str  # schema name: the message kind
    receive_time_ns: int
    capture_time_ns: int
    sequence: int  # number of the message on its channel (key), from 0
    payload: bytes
    attachment: bytes | None


# ---- recording ------------------------------------------------------------------------------
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


@dataclass
class RecordingStats:
    path: Path
    messages: dict[str, int] = field(default_factory=dict)  # topic -> messages written
    dropped: int = 0  # messages the writer could not keep up with
    bytes_written: int = 0
    duration_s: float = 0.0


class Recorder:
    """Subscribes to topics and writes every sample to an MCAP file from a writer thread.

    Zenoh callbacks run on the session's receiving thread, so samples of all topics are queued in
    the order they arrived; they only timestamp and queue (that thread must not wait on
    compression or the disk); when more than ``max_queue_bytes`` are waiting, new samples
    are dropped and counted (``stats.dropped``, logged), never silently.
    """

    def __init__(self, session: zenoh.Session, out: str | Path, topics: Sequence[str], rig: str = "rig0",
                 compression: str = "zstd", max_queue_bytes: int = 512 * 2**20,
                 rig_query_timeout_s: float = 1.0) -> None:
        self.topics = parse_topics(topics)
        if rig != ANY_RIG:
            keys.rig(rig)  # validates the id
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}")
        if max_queue_bytes <= 0:
            raise ValueError("max_queue_bytes must be > 0")
        self.session, self.rig, self.path = session, rig, Path(out)
        self._compression, self._max_queue_bytes = _COMPRESSION[compression], max_queue_bytes
        self._rig_query_timeout_s = rig_query_timeout_s
        self._queue: collections.deque = collections.deque()
        self._queued_bytes = 0
        self._cond = threading.Condition()
        self._closing = False
        self._wall0_ns, self._mono0_ns = time.time_ns(), time.monotonic_ns()
        self.counters = Counters()
        self._subscribers: list[zenoh.Subscriber] = []
        self._thread = threading.Thread(target=self._write_loop, name="recorder", daemon=True)
        self._writer: Writer | None = None
        self._file = None
        self._rigs: dict[str, str] = {}
        self._write_error: BaseException | None = None
        self._warn = RateLimitedLog(log)

    def __enter__(self) -> "Recorder":
        return self.start()

    def __exit__(self, *exc_info) -> None:
        self.stop()

    def start(self) -> "Recorder":
        try:
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise RecordingError(f"cannot write recording {self.path}: {exc}") from None
        self._writer = Writer(self._file, compression=self._compression)
        self._writer.start(profile=PROFILE, library="swarmtrack")
        self._writer.add_metadata(RECORDING_METADATA, {
            "rig": self.rig, "topics": ",".join(self.topics), "schema_version": str(schemas.SCHEMA_VERSION),
            "started_at": datetime.now(timezone.utc).isoformat(), "zenoh": _zenoh_version(),
        })
        self._thread.start()
        for topic in self.topics:
            # indirect=False runs the callback on zenoh's receiving thread. The default hands each
            # subscriber's samples to its own Python thread, which loses the order between topics.
            callback = zenoh.handlers.Callback(lambda sample, topic=topic: self._on_sample(topic, sample), indirect=False)
            self._subscribers.append(self.session.declare_subscriber(topic_key(topic, self.rig), callback))
        log.info("recording %s of rig %s to %s", ",".join(self.topics), self.rig, self.path)
        return self

    def _query_rig(self, rig_id: str) -> None:
        """Ask the camera of ``rig_id`` for its rig (from the writer thread, at its first frame:
        the camera is surely up then), so that a replay of the frames can serve it."""
        for reply in self.session.get(keys.rig(rig_id), timeout=self._rig_query_timeout_s):
            if reply.ok is None:
                continue
            text = reply.ok.payload.to_bytes().decode()
            try:
                self._rigs[str(json.loads(text)["rig_id"])] = text
            except (ValueError, KeyError, TypeError):
                log.warning("ignored a malformed rig description from %s", reply.ok.key_expr)
        if rig_id not in self._rigs:
            log.warning("no camera described rig %s; a replay of its frames cannot serve the rig", rig_id)

    def _receive_time_ns(self) -> int:
        return self._wall0_ns + (time.monotonic_ns() - self._mono0_ns)

    def _on_sample(self, topic: str, sample: zenoh.Sample) -> None:
        payload, attachment = sample_bytes(sample)
        size = len(payload) + len(attachment or b"")
        with self._cond:  # timestamps taken under the lock, so queue order is time order
            if self._closing:
                return
            if self._queued_bytes + size > self._max_queue_bytes:
                self.counters.inc("dropped")
                self._warn.warning("recorder falls behind: %d message(s) dropped so far", self.counters.get("dropped"))
                return
            self._queue.append((topic, str(sample.key_expr), self._receive_time_ns(), payload, attachment))
            self._queued_bytes += size
            self._cond.notify()

    def _write_loop(self) -> None:
        try:
            self._write_queued()
        except Exception as exc:  # the disk, the writer: stop queueing and report it from stop()
            log.exception("recording to %s failed", self.path)
            with self._cond:
                self._write_error, self._closing = exc, True
                self._queue.clear()

    def _write_queued(self) -> None:
        channels: dict[str, int] = {}
        schema_ids: dict[str, int] = {}
        sequences: dict[int, itertools.count] = {}
        while True:
            with self._cond:
                while not self._queue and not self._closing:
                    self._cond.wait()
                if not self._queue:
                    return
                topic, key, receive_ns, payload, attachment = self._queue.popleft()
                self._queued_bytes -= len(payload) + len(attachment or b"")
            if key not in channels:
                model = _TOPICS[topic][1]
                if topic not in schema_ids:
                    schema_ids[topic] = self._writer.register_schema(
                        model.kind, "jsonschema", json.dumps(model.model_json_schema()).encode())
                channels[key] = self._writer.register_channel(
                    key, MESSAGE_ENCODING, schema_ids[topic], {"key": key, "topic": topic})
                sequences[channels[key]] = itertools.count()
                rig_id = rig_of_frames_key(key) if topic == "frames" else None
                if rig_id is not None and rig_id not in self._rigs and self._rig_query_timeout_s > 0:
                    self._query_rig(rig_id)
            channel = channels[key]
            t = capture_time_s(attachment)
            capture_ns = receive_ns if t is None else int(round(t * 1e9))
            self._writer.add_message(channel, log_time=receive_ns, data=pack(payload, attachment),
                                     publish_time=max(capture_ns, 0), sequence=next(sequences[channel]))
            self.counters.inc(f"messages.{topic}")

    def stop(self) -> RecordingStats:
        """Stop listening, write what is queued, finish the file (summary, indexes)."""
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self._subscribers.clear()
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if self._thread.is_alive():
            self._thread.join()
        if self._writer is not None:
            try:
                if self._write_error is None:
                    self._writer.add_metadata(RIGS_METADATA, self._rigs)
                    self._writer.finish()
            finally:
                self._file.close()
                self._writer = None
        if self._write_error is not None:
            raise RecordingError(f"recording to {self.path} failed: {self._write_error}") from self._write_error
        snapshot = self.counters.snapshot()
        return RecordingStats(
            path=self.path, dropped=snapshot.get("dropped", 0),
            messages={t: snapshot.get(f"messages.{t}", 0) for t in self.topics},
            bytes_written=self.path.stat().st_size if self.path.exists() else 0,
            duration_s=(time.monotonic_ns() - self._mono0_ns) / 1e9,
        )


# ---- reading --------------------------------------------------------------------------------
@dataclass(frozen=True)
class ChannelInfo:
    key: str
    topic: str
    kind: str
    messages: int


class RecordingReader:
    """Opens a recording and checks that it is a complete swarmtrack MCAP file.

    Opening reads the header and the summary at the end of the file: a file cut short (a
    recorder killed before it finished) has no summary and is refused here with a clear error;
    corruption inside the data is found while reading messages (chunk CRCs are checked).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise RecordingError(f"recording not found: {self.path}")
        self._check_magic()
        try:
            with self.path.open("rb") as handle:
                reader = SeekingReader(handle, validate_crcs=True)
                header = reader.get_header()
                summary = reader.get_summary()
                metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except RecordingError:
            raise
        except Exception as exc:  # any failure to parse the frame of the file means a bad file
            raise RecordingError(f"{self.path} is not a complete MCAP recording (truncated or corrupt?): "
                                 f"{type(exc).__name__}: {exc}") from None
        if header.profile != PROFILE:
            raise RecordingError(f"{self.path} is an MCAP file of profile {header.profile!r}, "
                                 f"not a swarmtrack recording")
        if summary is None:
            raise RecordingError(f"{self.path} has no summary: the recording was not finished (truncated?)")
        self.metadata: dict[str, dict[str, str]] = metadata
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        self.channels: list[ChannelInfo] = []
        for channel_id, channel in sorted(summary.channels.items()):
            if channel.message_encoding != MESSAGE_ENCODING:
                raise RecordingError(f"{self.path}: channel {channel.topic!r} has message encoding "
                                     f"{channel.message_encoding!r}, expected {MESSAGE_ENCODING!r}")
            schema = summary.schemas.get(channel.schema_id)
            self.channels.append(ChannelInfo(channel.topic, channel.metadata.get("topic", ""),
                                             schema.name if schema else "", counts.get(channel_id, 0)))
        self.message_count = summary.statistics.message_count if summary.statistics else 0
        stats = summary.statistics
        self.duration_s = (stats.message_end_time - stats.message_start_time) / 1e9 if stats and stats.message_count else 0.0

    def _check_magic(self) -> None:
        size = self.path.stat().st_size
        with self.path.open("rb") as handle:
            head = handle.read(len(MCAP_MAGIC))
            handle.seek(max(0, size - len(MCAP_MAGIC)))
            tail = handle.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            raise RecordingError(f"{self.path} is not an MCAP file (it does not start with the MCAP magic)")
        if tail != MCAP_MAGIC or size < 2 * len(MCAP_MAGIC):
            raise RecordingError(f"{self.path} is truncated: it does not end with the MCAP magic "
                                 f"(the recorder did not finish the file, or it was cut short)")

    @property
    def rigs(self) -> dict[str, str]:
        """Rig id -> StereoRig JSON as served by the camera when recording started."""
        return self.metadata.get(RIGS_METADATA, {})

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RecordedMessage]:
        """Every message in file (= receive) order, optionally only some topics."""
        wanted = None if topics is None else set(parse_topics(topics))
        schemas_by_id: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        try:
            with self.path.open("rb") as handle:
                for record in StreamReader(handle, validate_crcs=True).records:
                    if isinstance(record, Schema):
                        schemas_by_id[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                    elif isinstance(record, Message):
                        channel = channels.get(record.channel_id)
                        if channel is None:
                            raise RecordingError(f"message on unknown channel {record.channel_id}")
                        topic = channel.metadata.get("topic", "")
                        if wanted is not None and topic not in wanted:
                            continue
                        payload, attachment = unpack(record.data)
                        schema = schemas_by_id.get(channel.schema_id)
                        yield RecordedMessage(channel.topic, topic, schema.name if schema else "", record.log_time,
                                              record.publish_time, record.sequence, payload, attachment)
        except RecordingError as exc:
            raise RecordingError(f"{self.path}: {exc}") from None
        except Exception as exc:  # a chunk that fails its CRC or does not decompress: a corrupt file
            raise RecordingError(f"{self.path} is corrupt: {type(exc).__name__}: {exc}") from None


# ---- replay ---------------------------------------------------------------------------------
@dataclass
class ReplayStats:
    published: dict[str, int] = field(default_factory=dict)  # topic -> messages published
    frames_dropped_no_worker: int = 0
    duration_s: float = 0.0


class _LiveWorkers:
    """Detector workers alive on the bus for some rigs (liveliness tokens), round-robin."""

    def __init__(self, session: zenoh.Session, rigs: Iterable[str]) -> None:
        self._workers: dict[str, list[str]] = {rig: [] for rig in rigs}
        self._lock = threading.Lock()
        self._turn = collections.Counter()
        self._subscribers = [
            session.liveliness().declare_subscriber(keys.detectors_alive(rig),
                                                    lambda s, rig=rig: self._on_token(rig, s), history=True)
            for rig in self._workers
        ]

    def _on_token(self, rig: str, sample: zenoh.Sample) -> None:
        worker = keys.worker_of_detector_key(sample.key_expr)
        with self._lock:
            workers = self._workers[rig]
            if sample.kind == zenoh.SampleKind.PUT and worker not in workers:
                workers.append(worker)
                workers.sort()
            elif sample.kind == zenoh.SampleKind.DELETE and worker in workers:
                workers.remove(worker)

    def workers(self, rig: str) -> list[str]:
        with self._lock:
            return list(self._workers.get(rig) or [])

    def next_worker(self, rig: str, ready: Callable[[str], bool]) -> str | None:
        """The next live worker in turn that is ``ready`` (its frame subscriber is seen: a token
        can arrive before the subscription, and a frame put in between would vanish)."""
        workers = self.workers(rig)
        with self._lock:
            turn = self._turn[rig]
        for offset in range(len(workers)):
            worker = workers[(turn + offset) % len(workers)]
            if ready(worker):
                with self._lock:
                    self._turn[rig] = turn + offset + 1
                return worker
        return None

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()


def replay(session: zenoh.Session, recording: RecordingReader | str | Path, rate: float = 1.0,
           topics: Iterable[str] | None = None, frames_to: str | None = None, frames_to_live: bool = False,
           serve_rig: bool = True, wait_for_detectors_s: float = 10.0,
           stop: threading.Event | None = None) -> ReplayStats:
    """Publish a recording's messages onto the bus in recorded order, paced by ``rate``.

    ``rate`` 1: the recorded pace; 2: twice as fast; 0: as fast as possible. ``frames_to``
    sends every frame to that detector worker; ``frames_to_live`` round-robin to the live ones
    (waiting up to ``wait_for_detectors_s`` for the first; later frames with none alive are
    dropped and counted). Otherwise frames go to the keys they were recorded on.
    """
    if not rate >= 0 or math.isinf(rate):
        raise ValueError(f"rate must be a finite number >= 0, got {rate}")
    if frames_to is not None and frames_to_live:
        raise ValueError("frames_to and frames_to_live exclude each other")
    if frames_to is not None:
        keys.frames("rig0", frames_to)  # validates the worker id
    reader = recording if isinstance(recording, RecordingReader) else RecordingReader(recording)
    wanted = parse_topics(topics) if topics is not None else TOPICS
    replays_frames = "frames" in wanted and any(c.topic == "frames" for c in reader.channels)
    frame_rigs = sorted({rig_of_frames_key(c.key) for c in reader.channels if c.topic == "frames"})
    stop = stop or threading.Event()
    stats = ReplayStats(published={t: 0 for t in wanted})
    publishers: dict[str, zenoh.Publisher] = {}
    queryables: list[zenoh.Queryable] = []
    live: _LiveWorkers | None = None

    def publisher_for(key: str) -> zenoh.Publisher:
        if key not in publishers:
            publishers[key] = declare_publisher(session, key)
        return publishers[key]

    def subscribed(rig: str) -> Callable[[str], bool]:
        """Whether this session sees a worker's frame subscriber (only then is it routed to)."""
        return lambda worker: publisher_for(keys.frames(rig, worker)).matching_status.matching

    def routable_everywhere() -> bool:
        return all(any(map(subscribed(rig), live.workers(rig))) for rig in frame_rigs)

    try:
        if serve_rig and replays_frames:
            for rig_id, rig_json in reader.rigs.items():
                queryables.append(session.declare_queryable(
                    keys.rig(rig_id), lambda query, rig_id=rig_id, rig_json=rig_json: query.reply(keys.rig(rig_id), rig_json)))
        if frames_to_live and replays_frames:
            live = _LiveWorkers(session, frame_rigs)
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
            if message.topic == "frames" and (frames_to is not None or live is not None):
                rig = rig_of_frames_key(key)
                worker = frames_to if frames_to is not None else live.next_worker(rig, subscribed(rig))
                if worker is None:
                    stats.frames_dropped_no_worker += 1
                    continue
                key = keys.frames(rig, worker)
            publisher = publisher_for(key)
            if message.attachment is None:
                publisher.put(message.payload)
            else:
                publisher.put(message.payload, attachment=message.attachment)
            stats.published[message.topic] += 1
        stats.duration_s = time.monotonic() - start_mono
    finally:
        if live is not None:
            live.close()
        for entity in (*queryables, *publishers.values()):
            entity.undeclare()
    return stats


# ---- command line ---------------------------------------------------------------------------
def _bus(router: str) -> BusSettings:
    return BusSettings(mode="client", connect=[router])


def _stop_event() -> threading.Event:
    from .service import stop_on_signals

    if threading.current_thread() is threading.main_thread():
        return stop_on_signals()
    return threading.Event()


def _record(args: argparse.Namespace) -> int:
    stop = _stop_event()
    session = open_session(_bus(args.router))
    try:
        recorder = Recorder(session, args.out, args.topics, rig=args.rig, compression=args.compression).start()
        try:
            stop.wait(args.duration or None)  # None: until a signal
        finally:
            stats = recorder.stop()
    finally:
        session.close()
    counts = ", ".join(f"{topic} {n}" for topic, n in stats.messages.items())
    print(f"recorded {counts} message(s) in {stats.duration_s:.1f}s to {stats.path} "
          f"({stats.bytes_written / 2**20:.1f} MiB, {stats.dropped} dropped)", flush=True)
    return 0


def _replay(args: argparse.Namespace) -> int:
    reader = RecordingReader(args.recording)  # a bad file fails before the bus is touched
    stop = _stop_event()
    session = open_session(_bus(args.router))
    try:
        stats = replay(session, reader, rate=args.rate, topics=args.topics, frames_to=args.frames_to,
                       frames_to_live=args.frames_to_live, serve_rig=not args.no_rig,
                       wait_for_detectors_s=args.wait_detectors, stop=stop)
    finally:
        session.close()
    counts = ", ".join(f"{topic} {n}" for topic, n in stats.published.items())
    dropped = f", {stats.frames_dropped_no_worker} frame(s) with no live detector" if stats.frames_dropped_no_worker else ""
    print(f"replayed {counts} message(s) in {stats.duration_s:.1f}s{dropped}", flush=True)
    return 0


def _info(args: argparse.Namespace) -> int:
    reader = RecordingReader(args.recording)
    meta = reader.metadata.get(RECORDING_METADATA, {})
    print(f"{reader.path}: {reader.message_count} message(s) over {reader.duration_s:.2f}s, "
          f"rig {meta.get('rig', '?')}, started {meta.get('started_at', '?')}, rigs served: "
          f"{', '.join(reader.rigs) or 'none'}")
    for channel in reader.channels:
        print(f"  {channel.messages:8d}  {channel.kind:<10s} {channel.key}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m swarmtrack_shared.recording",
                                     description="Record bus topics to MCAP and replay them.")
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="record topics from the bus to a file")
    rec.add_argument("--out", type=Path, required=True, help="MCAP file to write")
    rec.add_argument("--topics", type=parse_topics, default=TOPICS, help=f"comma list of {','.join(TOPICS)} (default all)")
    rec.add_argument("--rig", default="rig0", help="rig id, or '*' for every rig")
    rec.add_argument("--duration", type=float, default=0.0, help="seconds to record (0: until Ctrl-C)")
    rec.add_argument("--compression", choices=sorted(_COMPRESSION), default="zstd")
    rec.add_argument("--router", default=DEFAULT_ROUTER)
    rep = sub.add_parser("replay", help="publish a recording onto the bus")
    rep.add_argument("recording", type=Path)
    rep.add_argument("--rate", type=float, default=1.0, help="1 = recorded pace, 2 = twice as fast, 0 = max")
    rep.add_argument("--topics", type=parse_topics, default=None, help="replay only these topics (default all)")
    frames = rep.add_mutually_exclusive_group()
    frames.add_argument("--frames-to", metavar="WORKER", help="send every frame to this detector worker")
    frames.add_argument("--frames-to-live", action="store_true", help="spread frames over live detector workers")
    rep.add_argument("--wait-detectors", type=float, default=10.0, help="with --frames-to-live: seconds to wait")
    rep.add_argument("--no-rig", action="store_true", help="do not serve the recorded rig on keys.rig")
    rep.add_argument("--router", default=DEFAULT_ROUTER)
    inf = sub.add_parser("info", help="print what a recording holds")
    inf.add_argument("recording", type=Path)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Exit status 0 on success, 2 on a bad command line, file or setting."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level="INFO", format="%(asctime)s %(levelname)s recording: %(message)s")
    try:
        return {"record": _record, "replay": _replay, "info": _info}[args.command](args)
    except (RecordingError, ValueError) as exc:
        print(f"{parser.prog} {args.command}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
