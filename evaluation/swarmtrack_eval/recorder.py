"""Collects what the pipeline publishes (truth, detections, points, tracks, dropped frames) by seq, from a
zenoh session."""

from __future__ import annotations

import logging
import threading
import time

from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, subscribe_decoded

log = logging.getLogger("swarmtrack.eval")


class Recorder:
    """Subscribes to one rig's truth, detections, points, tracks and dropped-frame notices; keeps every
    message by seq."""

    def __init__(self, session, rig_id: str = "rig0") -> None:
        self.counters = Counters()
        self._lock = threading.Lock()
        self.truth: dict[int, schemas.TruthMsg] = {}
        self.points: dict[int, schemas.PointsMsg] = {}
        self.tracks: dict[int, schemas.TracksMsg] = {}
        self.detections: dict[int, list[schemas.DetectionsMsg]] = {}  # every copy: exactly-once checks
        self.arrivals: dict[int, float] = {}  # wall-clock arrival of each frame's tracks (latency)
        self.truth_arrivals: dict[int, float] = {}  # wall-clock arrival of each frame's truth (camera pace)
        # Wall-clock arrival of each frame's first detections and its points (per-hop latency).
        self.detection_arrivals: dict[int, float] = {}
        self.points_arrivals: dict[int, float] = {}
        self.dropped: dict[int, schemas.FrameDroppedMsg] = {}  # frames announced dropped, with the reason
        self._subs = [
            subscribe_decoded(session, keys.truth(rig_id), lambda p, a: schemas.decode(schemas.TruthMsg, p, a),
                              self._keep_truth, self.counters, log, "truth"),
            subscribe_decoded(session, keys.points(rig_id), lambda p, a: schemas.decode(schemas.PointsMsg, p, a),
                              self._keep_points, self.counters, log, "points"),
            subscribe_decoded(session, keys.tracks(rig_id), lambda p, a: schemas.decode(schemas.TracksMsg, p, a),
                              self._keep_tracks, self.counters, log, "tracks"),
            subscribe_decoded(session, keys.detections(rig_id),
                              lambda p, a: schemas.decode(schemas.DetectionsMsg, p, a), self._keep_all,
                              self.counters, log, "detections"),
            subscribe_decoded(session, keys.dropped(rig_id),
                              lambda p, a: schemas.decode(schemas.FrameDroppedMsg, p, a), self._keep(self.dropped),
                              self.counters, log, "dropped"),
        ]

    def _keep(self, store: dict):
        def keep(msg) -> None:
            with self._lock:
                store[msg.seq] = msg
        return keep

    def _keep_points(self, msg: schemas.PointsMsg) -> None:
        with self._lock:
            self.points[msg.seq] = msg
            self.points_arrivals[msg.seq] = time.time()

    def _keep_truth(self, msg: schemas.TruthMsg) -> None:
        with self._lock:
            self.truth[msg.seq] = msg
            self.truth_arrivals[msg.seq] = time.time()

    def _keep_tracks(self, msg: schemas.TracksMsg) -> None:
        with self._lock:
            self.tracks[msg.seq] = msg
            self.arrivals[msg.seq] = time.time()

    def _keep_all(self, msg: schemas.DetectionsMsg) -> None:
        with self._lock:
            self.detections.setdefault(msg.seq, []).append(msg)
            self.detection_arrivals.setdefault(msg.seq, time.time())

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
