"""A read-only tap on the bus for the viewer bridges (Foxglove, Rerun, ROS 2).

Subscribes to some data topics of one rig (or every rig), hands each sample to one handler on one
worker thread (zenoh's receiving thread only queues), and asks a rig's camera for its geometry
at the rig's first sample. Viewers must never slow the pipeline: the queue is bounded (frames:
the newest ``frame_slots`` only; other samples: ``max_queued``, then dropped and counted).
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable, Sequence

import zenoh

from swarmtrack_shared import keys
from swarmtrack_shared.bus import Counters, RateLimitedLog, sample_bytes
from swarmtrack_shared.rig import StereoRig

from .mcap_io import ANY_RIG, parse_topics, topic_key

log = logging.getLogger("swarmtrack.viewers")

# (topic, key, receive time ns, payload, attachment)
Handler = Callable[[str, str, int, bytes, "bytes | None"], None]


def rig_of_key(key: str) -> str:
    return str(key).split("/")[3]  # swarmtrack/v1/data/<rig>/...


class BusTap:
    """``start()`` subscribes; ``handler`` runs on the tap's thread; ``on_rig`` gets each rig's
    ``StereoRig`` once (asked of its camera at the rig's first sample; none when no camera answers)."""

    def __init__(self, session: zenoh.Session, topics: Sequence[str], handler: Handler, rig: str = ANY_RIG,
                 on_rig: Callable[[StereoRig], None] | None = None, frame_rate_hz: float = 0.0,
                 frame_slots: int = 2, max_queued: int = 1000, rig_query_timeout_s: float = 1.0) -> None:
        self.topics = parse_topics(topics)
        if rig != ANY_RIG:
            keys.rig(rig)  # validates the id
        self.session, self.rig, self.handler, self.on_rig = session, rig, handler, on_rig
        self._frame_period_s = 1.0 / frame_rate_hz if frame_rate_hz > 0 else 0.0
        self._frame_slots, self._max_queued = frame_slots, max_queued
        self._rig_query_timeout_s = rig_query_timeout_s
        self._frames: collections.deque = collections.deque(maxlen=frame_slots)
        self._others: collections.deque = collections.deque()
        self._cond = threading.Condition()
        self._closing = False
        self._last_frame = float("-inf")
        self._rigs_asked: set[str] = set()
        self.counters = Counters()
        self._warn = RateLimitedLog(log)
        self._subscribers: list[zenoh.Subscriber] = []
        self._thread = threading.Thread(target=self._loop, name="bus-tap", daemon=True)

    def start(self) -> "BusTap":
        self._thread.start()
        for topic in self.topics:
            callback = zenoh.handlers.Callback(lambda s, topic=topic: self._on_sample(topic, s), indirect=False)
            self._subscribers.append(self.session.declare_subscriber(topic_key(topic, self.rig), callback))
        return self

    def __enter__(self) -> "BusTap":
        return self.start()

    def __exit__(self, *exc_info) -> None:
        self.stop()

    def _on_sample(self, topic: str, sample: zenoh.Sample) -> None:  # zenoh's thread: queue only
        payload, attachment = sample_bytes(sample)
        item = (topic, str(sample.key_expr), time.time_ns(), payload, attachment)
        with self._cond:
            if self._closing:
                return
            if topic == "frames":
                now = time.monotonic()
                if now - self._last_frame < self._frame_period_s:
                    self.counters.inc("frames_skipped")
                    return
                self._last_frame = now
                if len(self._frames) == self._frame_slots:
                    self.counters.inc("frames_skipped")
                self._frames.append(item)
            elif len(self._others) >= self._max_queued:
                self.counters.inc("dropped")
                self._warn.warning("viewer falls behind: %d sample(s) dropped", self.counters.get("dropped"))
                return
            else:
                self._others.append(item)
            self._cond.notify()

    def _loop(self) -> None:
        while True:
            with self._cond:
                while not self._frames and not self._others and not self._closing:
                    self._cond.wait()
                if self._closing:
                    return
                # oldest first across both queues, so a frame's boxes follow its image
                if self._frames and (not self._others or self._frames[0][2] <= self._others[0][2]):
                    item = self._frames.popleft()
                else:
                    item = self._others.popleft()
            self._ask_rig(rig_of_key(item[1]))
            try:
                self.handler(*item)
                self.counters.inc(f"handled.{item[0]}")
            except Exception:  # a viewer's failure never stops the tap
                self.counters.inc("failed")
                log.exception("viewer could not handle a %s sample", item[0])

    def _ask_rig(self, rig_id: str) -> None:
        if self.on_rig is None or rig_id in self._rigs_asked or self._rig_query_timeout_s <= 0:
            return
        self._rigs_asked.add(rig_id)
        try:
            for reply in self.session.get(keys.rig(rig_id), timeout=self._rig_query_timeout_s):
                if reply.ok is not None:
                    self.on_rig(StereoRig.model_validate_json(reply.ok.payload.to_bytes()))
                    return
        except (ValueError, zenoh.ZError) as exc:
            log.warning("rig %s: no usable geometry from its camera: %s", rig_id, exc)

    def stop(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self._subscribers.clear()
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout=10.0)
