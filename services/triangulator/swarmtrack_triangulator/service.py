"""The triangulator service: detections of both views -> matched pairs -> 3D points in the world.

Stateless per frame, so frames are handled in arrival order (the tracker restores seq order).
Unmatched detections are counted, never turned into points.
"""

from __future__ import annotations

import logging
import threading
import time


from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, Inbox, declare_publisher, open_session, query_rig, subscribe_decoded
from swarmtrack_shared.rig import StereoRig
from swarmtrack_shared.service import Heartbeat, LatencyRecorder, PeriodicStats, default_instance_id

from .core import points_message
from .settings import TriangulatorSettings

log = logging.getLogger("swarmtrack.triangulator")


def fetch_rig(session, rig_id: str, timeout_s: float, stop: threading.Event | None = None) -> StereoRig:
    """Ask the camera for its rig description, retrying until ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not (stop and stop.is_set()):
        replies = query_rig(session, rig_id, 2.0)
        if replies:
            return StereoRig.model_validate_json(replies[0])
        time.sleep(0.2)
    raise TimeoutError(f"no camera answered for rig {rig_id!r} within {timeout_s:.0f}s "
                       "(start the camera, or set SWARMTRACK_TRIANGULATOR_RIG_FILE)")


class TriangulatorService:
    def __init__(self, settings: TriangulatorSettings) -> None:
        self.settings = settings
        self.instance = settings.instance_id or default_instance_id("triangulator")
        self.counters = Counters()
        self.heartbeat = Heartbeat.from_env()
        self.latency = LatencyRecorder()
        self.session = open_session(settings.bus)
        # Subscribe before asking the camera for the rig: the camera starts sending frames as
        # soon as it answers, and detections of those first frames must not be missed.
        self.inbox: Inbox = Inbox(settings.inbox_size, self.counters, "detections")
        self._pub = declare_publisher(self.session, keys.points(settings.rig_id))
        self._sub = subscribe_decoded(
            self.session, keys.detections(settings.rig_id),
            lambda p, a: schemas.decode(schemas.DetectionsMsg, p, a), self.inbox.put, self.counters, log,
            "detections",
        )
        self._token = self.session.liveliness().declare_token(
            keys.stage_alive(settings.rig_id, "triangulator", self.instance))
        if settings.rig_file is not None:
            self.rig = StereoRig.from_file(settings.rig_file)
        else:
            self.rig = fetch_rig(self.session, settings.rig_id, settings.rig_query_timeout_s)
        if self.rig.rig_id != settings.rig_id:
            raise ValueError(f"rig file describes rig {self.rig.rig_id!r}, settings say {settings.rig_id!r}")
        log.info("rig %s: fx=%.1f baseline=%.3fm", self.rig.rig_id, self.rig.fx, self.rig.baseline_m)

    def run(self, stop: threading.Event) -> None:
        stats = PeriodicStats(log, self.counters, self.settings.stats_interval_s, session=self.session,
                              rig_id=self.settings.rig_id, service="triangulator", instance=self.instance,
                              latency=self.latency).start()
        try:
            while not stop.is_set():
                self.heartbeat.beat()
                msg = self.inbox.get(timeout=0.1)
                if msg is None:
                    continue
                self.latency.observe_since_capture("triangulator_in", msg.capture_time_s)
                started = time.perf_counter()
                out = points_message(msg, self.rig, self.settings.matching, self.instance)
                self.latency.observe("triangulate", time.perf_counter() - started)
                payload, attachment = schemas.encode(out)
                self._pub.put(payload, attachment=attachment)
                self.latency.observe_since_capture("triangulator_out", msg.capture_time_s)
                self.counters.inc("points.published", len(out.points))
                self.counters.inc("detections.unmatched", out.unmatched_left + out.unmatched_right)
        finally:
            stats.stop()

    def close(self) -> None:
        self._token.undeclare()
        self._sub.undeclare()
        self._pub.undeclare()
        self.session.close()
