"""``swarmtrack record``: subscribe to data-plane topics and write their samples to an MCAP file.

    swarmtrack record --out run.mcap --topics tracks,points,truth [--rig rig0] [--duration S] \\
        [--frames] [--image-rate 10] [--router tcp/127.0.0.1:7447]

``--rig '*'`` records every rig. The file format is described in ``mcap_io``; beside the samples
the file holds Foxglove's pictures of them (``views``: images, boxes, the 3D scene of the tracks,
the rig's pose), unless ``--no-views``.

Raw stereo frames (a few MB each, compressed: ``benchmarks/measure_recording_size.py`` measures
both ways) are kept only with ``--frames``, as a replay needs them to feed detectors again; by
default the frames topic gives only its pictures: JPEG images at most ``--image-rate`` times a
second per rig (0: every frame), the calibrations and ``/tf``.
"""

from __future__ import annotations

import collections
import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import zenoh

from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import RateLimitedLog, query_rig
from swarmtrack_shared.rig import StereoRig

from .edge import BusEdge, Sample
from .mcap_io import RecordingError, RecordingWriter
from .topics import parse_topics
from .views import ViewBuilder

log = logging.getLogger("swarmtrack.recording")


def _zenoh_version() -> str:
    from importlib.metadata import version

    return version("eclipse-zenoh")


@dataclass
class RecordingStats:
    path: Path
    messages: dict[str, int] = field(default_factory=dict)  # topic -> messages written
    dropped: int = 0  # messages the writer could not keep up with
    images: int = 0  # frames pictured as JPEG views
    bytes_written: int = 0
    duration_s: float = 0.0


class Recorder(BusEdge):
    """Subscribes to topics and writes every sample to an MCAP file from a writer thread; frames
    only with ``frames``, else only their views, at most ``image_rate_hz`` a second per rig.

    Samples of all topics are queued in the order they arrived (``edge``); when more than
    ``max_queue_bytes`` are waiting, new samples are dropped and counted (``stats.dropped``,
    logged), never silently. ``stop()`` writes what is queued, then finishes the file.
    """

    def __init__(self, session: zenoh.Session, out: str | Path, topics: Sequence[str], rig: str = "rig0",
                 compression: str = "zstd", max_queue_bytes: int = 512 * 2**20,
                 rig_query_timeout_s: float = 1.0, views: bool = True, frames: bool = False,
                 image_rate_hz: float = 10.0) -> None:
        topics = parse_topics(topics)
        if not frames and not views:  # frames would be neither stored nor pictured
            topics = tuple(t for t in topics if t != "frames")
            if not topics:
                raise ValueError("nothing to record: frames alone need --frames, or the views")
        super().__init__(session, topics, rig, "recorder")
        self._writer = RecordingWriter(out, compression)  # validates the compression
        if max_queue_bytes <= 0:
            raise ValueError("max_queue_bytes must be > 0")
        self.path = Path(out)
        self._max_queue_bytes = max_queue_bytes
        self._rig_query_timeout_s = rig_query_timeout_s
        self._queue: collections.deque = collections.deque()
        self._queued_bytes = 0
        self._rigs: dict[str, str] = {}
        self._write_error: BaseException | None = None
        self._warn = RateLimitedLog(log)
        self._views = ViewBuilder() if views else None
        self._keep_frames = frames
        self._image_period_ns = int(1e9 / image_rate_hz) if image_rate_hz > 0 else 0
        self._last_image_ns: dict[str, int] = {}  # rig -> receive time of its last pictured frame
        self._rigs_asked: set[str] = set()
        # the topics whose samples the file holds (frames only with --frames)
        self.recorded_topics = tuple(t for t in self.topics if t != "frames" or frames)

    def start(self) -> "Recorder":
        self._writer.open({
            "rig": self.rig, "topics": ",".join(self.recorded_topics), "schema_version": str(schemas.SCHEMA_VERSION),
            "started_at": datetime.now(timezone.utc).isoformat(), "zenoh": _zenoh_version(),
        })
        super().start()
        pictured = "" if self._keep_frames or "frames" not in self.topics else " and images of the frames"
        log.info("recording %s%s of rig %s to %s", ",".join(self.recorded_topics), pictured, self.rig, self.path)
        return self

    def _query_rig(self, rig_id: str) -> None:
        """Ask the camera of ``rig_id`` for its rig (from the writer thread, at its first frame:
        the camera is surely up then), so that a replay of the frames can serve it."""
        for reply in query_rig(self.session, rig_id, self._rig_query_timeout_s):
            try:
                text = reply.decode()
                self._rigs[str(json.loads(text)["rig_id"])] = text
                if self._views is not None:
                    self._views.set_rig(StereoRig.model_validate_json(text))
            except (ValueError, KeyError, TypeError):
                log.warning("ignored a malformed rig description from %s", keys.rig(rig_id))
        if rig_id not in self._rigs:
            log.warning("no camera described rig %s; a replay of its frames cannot serve the rig", rig_id)

    def _image_due(self, key: str, receive_ns: int) -> bool:
        """Whether a frame is pictured: at most one per ``image_rate_hz`` period and rig."""
        rig_id = keys.rig_of_frames_key(key)
        if receive_ns - self._last_image_ns.get(rig_id, -self._image_period_ns) < self._image_period_ns:
            return False
        self._last_image_ns[rig_id] = receive_ns
        return True

    def _accept(self, sample: Sample) -> bool:  # zenoh's thread, under the lock
        is_frame = sample[0] == "frames"
        pictured = self._views is not None and (not is_frame or self._image_due(sample[1], sample[2]))
        if is_frame and not self._keep_frames and not pictured:
            return False  # neither stored nor pictured: not even queued
        size = len(sample[3]) + len(sample[4] or b"")
        if self._queued_bytes + size > self._max_queue_bytes:
            self.counters.inc("dropped")
            self._warn.warning("recorder falls behind: %d message(s) dropped so far", self.counters.get("dropped"))
            return False
        self._queue.append((sample, pictured))
        self._queued_bytes += size
        return True

    def _work(self) -> None:
        try:
            self._write_queued()
        except Exception as exc:  # the disk, the writer: stop queueing and report it from stop()
            log.exception("recording to %s failed", self.path)
            with self._cond:
                self._write_error, self._closing = exc, True
                self._queue.clear()

    def _write_queued(self) -> None:
        while True:
            with self._cond:
                while not self._queue and not self._closing:
                    self._cond.wait()
                if not self._queue:
                    return
                (topic, key, receive_ns, payload, attachment), pictured = self._queue.popleft()
                self._queued_bytes -= len(payload) + len(attachment or b"")
            if topic == "frames":
                rig_id = keys.rig_of_frames_key(key)
                if rig_id not in self._rigs_asked and self._rig_query_timeout_s > 0:
                    self._rigs_asked.add(rig_id)
                    self._query_rig(rig_id)
            if topic != "frames" or self._keep_frames:
                self._writer.add(topic, key, receive_ns, payload, attachment)
                self.counters.inc(f"messages.{topic}")
            if pictured:
                if topic == "frames":
                    self.counters.inc("images")
                self._write_views(topic, receive_ns, payload, attachment)

    def _write_views(self, topic: str, receive_ns: int, payload: bytes, attachment: bytes | None) -> None:
        try:
            views = self._views.views(topic, payload, attachment)
        except Exception:  # a view is a picture: its failure never costs the sample
            self.counters.inc("views_failed")
            self._warn.warning("could not build the viewer messages of a %s sample", topic)
            return
        for view in views:
            self._writer.add_view(view, receive_ns)

    def stop(self) -> RecordingStats:
        """Stop listening, write what is queued, finish the file (summary, indexes)."""
        self._close()
        if self._writer.is_open:
            if self._write_error is None:
                self._writer.finish(self._rigs)
            else:
                self._writer.close()
        if self._write_error is not None:
            raise RecordingError(f"recording to {self.path} failed: {self._write_error}") from self._write_error
        snapshot = self.counters.snapshot()
        return RecordingStats(
            path=self.path, dropped=snapshot.get("dropped", 0), images=snapshot.get("images", 0),
            messages={t: snapshot.get(f"messages.{t}", 0) for t in self.recorded_topics},
            bytes_written=self.path.stat().st_size if self.path.exists() else 0,
            duration_s=(time.monotonic_ns() - self._mono0_ns) / 1e9,
        )
