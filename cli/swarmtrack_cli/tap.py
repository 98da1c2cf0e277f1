"""A read-only tap on the bus for the viewer bridges (Foxglove, Rerun, ROS 2).

Subscribes to some data topics of one rig (or every rig), hands each sample to one handler on one
worker thread (zenoh's receiving thread only queues), and asks a rig's camera for its geometry
at the rig's first sample. Viewers must never slow the pipeline: the queue is bounded (frames:
the newest ``frame_slots`` only; other samples: ``max_queued``, then dropped and counted).
"""

from __future__ import annotations

import collections
import logging
import time
from collections.abc import Callable, Sequence

import zenoh

from swarmtrack_shared import keys
from swarmtrack_shared.bus import RateLimitedLog, query_rig
from swarmtrack_shared.rig import StereoRig

from .edge import BusEdge, Sample
from .topics import ANY_RIG

log = logging.getLogger("swarmtrack.viewers")

# (topic, key, receive time ns, payload, attachment)
Handler = Callable[[str, str, int, bytes, "bytes | None"], None]


class BusTap(BusEdge):
    """``start()`` subscribes; ``handler`` runs on the tap's thread; ``on_rig`` gets each rig's
    ``StereoRig`` once (asked of its camera at the rig's first sample; none when no camera answers)."""

    def __init__(self, session: zenoh.Session, topics: Sequence[str], handler: Handler, rig: str = ANY_RIG,
                 on_rig: Callable[[StereoRig], None] | None = None, frame_rate_hz: float = 0.0,
                 frame_slots: int = 2, max_queued: int = 1000, rig_query_timeout_s: float = 1.0) -> None:
        super().__init__(session, topics, rig, "bus-tap")
        self.handler, self.on_rig = handler, on_rig
        self._frame_period_s = 1.0 / frame_rate_hz if frame_rate_hz > 0 else 0.0
        self._frame_slots, self._max_queued = frame_slots, max_queued
        self._rig_query_timeout_s = rig_query_timeout_s
        self._frames: collections.deque = collections.deque(maxlen=frame_slots)
        self._others: collections.deque = collections.deque()
        self._last_frame = float("-inf")
        self._rigs_asked: set[str] = set()
        self._warn = RateLimitedLog(log)

    def _accept(self, sample: Sample) -> bool:  # zenoh's thread, under the lock
        if sample[0] == "frames":
            now = time.monotonic()
            if now - self._last_frame < self._frame_period_s:
                self.counters.inc("frames_skipped")
                return False
            self._last_frame = now
            if len(self._frames) == self._frame_slots:
                self.counters.inc("frames_skipped")
            self._frames.append(sample)
        elif len(self._others) >= self._max_queued:
            self.counters.inc("dropped")
            self._warn.warning("viewer falls behind: %d sample(s) dropped", self.counters.get("dropped"))
            return False
        else:
            self._others.append(sample)
        return True

    def _work(self) -> None:
        while True:
            with self._cond:
                while not self._frames and not self._others and not self._closing:
                    self._cond.wait()
                if self._closing:
                    return
                # oldest first across both queues, so a frame's boxes follow its image
                if self._frames and (not self._others or self._frames[0][2] <= self._others[0][2]):
                    sample = self._frames.popleft()
                else:
                    sample = self._others.popleft()
            self._ask_rig(keys.rig_of_data_key(sample[1]))
            try:
                self.handler(*sample)
                self.counters.inc(f"handled.{sample[0]}")
            except Exception:  # a viewer's failure never stops the tap
                self.counters.inc("failed")
                log.exception("viewer could not handle a %s sample", sample[0])

    def _ask_rig(self, rig_id: str) -> None:
        if self.on_rig is None or rig_id in self._rigs_asked or self._rig_query_timeout_s <= 0:
            return
        self._rigs_asked.add(rig_id)
        try:
            replies = query_rig(self.session, rig_id, self._rig_query_timeout_s)
            if replies:
                self.on_rig(StereoRig.model_validate_json(replies[0]))
        except (ValueError, zenoh.ZError) as exc:
            log.warning("rig %s: no usable geometry from its camera: %s", rig_id, exc)

    def stop(self) -> None:
        self._close(join_timeout_s=10.0)
