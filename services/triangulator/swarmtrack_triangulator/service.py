"""The triangulator service: detections of both views -> matched pairs -> 3D points in the world.

Stateless per frame, so frames are handled in arrival order (the tracker restores seq order).
Unmatched detections are counted, never turned into points.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, Inbox, declare_publisher, open_session, subscribe_decoded
from swarmtrack_shared.rig import StereoRig
from swarmtrack_shared.service import Heartbeat, LatencyRecorder, PeriodicStats, default_instance_id

from .core import StereoMatchConfig, match_stereo, triangulate
from .settings import TriangulatorSettings

log = logging.getLogger("swarmtrack.triangulator")


def detections_array(dets: list[schemas.Detection]) -> tuple[np.ndarray, np.ndarray]:
    """Message detections -> rows (K, 6) float x1, y1, x2, y2, score, class_id, and the
    measured disparities (K,) (NaN where the detector measured none)."""
    rows = np.zeros((len(dets), 6), dtype=np.float64)
    disparities = np.full(len(dets), np.nan)
    for i, det in enumerate(dets):
        rows[i, :4], rows[i, 4], rows[i, 5] = det.box, det.score, det.class_id
        if det.disparity_px is not None:
            disparities[i] = det.disparity_px
    return rows, disparities


def points_message(msg: schemas.DetectionsMsg, rig: StereoRig, cfg: StereoMatchConfig,
                   producer: str) -> schemas.PointsMsg:
    """One frame's detections -> its PointsMsg in world coordinates."""
    (left, measured), (right, _) = detections_array(msg.left), detections_array(msg.right)
    pairs = match_stereo(left, right, rig, cfg, measured)  # (P, 2)
    points: list[schemas.Point3D] = []
    if len(pairs):
        pl, pr, pm = left[pairs[:, 0]], right[pairs[:, 1]], measured[pairs[:, 0]]
        uv_left = np.stack([(pl[:, 0] + pl[:, 2]) / 2, (pl[:, 1] + pl[:, 3]) / 2], axis=1)  # (P, 2)
        has = np.isfinite(pm)
        # Depth from the measured disparity where there is one (sub-pixel), else from box centres.
        u_right = np.where(has, uv_left[:, 0] - np.where(has, pm, 0.0), (pr[:, 0] + pr[:, 2]) / 2)  # (P,)
        sigma_d = np.where(has, cfg.measured_disparity_sigma_px, np.nan)
        xyz_cam, cov_cam = triangulate(uv_left, u_right, rig, sigma_d)
        xyz, cov = rig.camera_to_world(xyz_cam), rig.covariance_to_world(cov_cam)  # (P, 3), (P, 3, 3)
        cov = cov + cfg.position_sigma_floor_m**2 * np.eye(3)
        scores = np.minimum(pl[:, 4], pr[:, 4])  # a point is as sure as its weaker view
        for i in range(len(pairs)):
            points.append(schemas.Point3D(
                position=tuple(map(float, xyz[i])), covariance=tuple(tuple(map(float, r)) for r in cov[i]),
                score=float(scores[i]), disparity_px=float(uv_left[i, 0] - u_right[i]),
                left_box=tuple(map(float, pl[i, :4])), right_box=tuple(map(float, pr[i, :4])),
            ))
    return schemas.PointsMsg(
        rig_id=msg.rig_id, seq=msg.seq, capture_time_s=msg.capture_time_s, producer=producer,
        points=points, unmatched_left=len(left) - len(pairs), unmatched_right=len(right) - len(pairs),
    )


def fetch_rig(session, rig_id: str, timeout_s: float, stop: threading.Event | None = None) -> StereoRig:
    """Ask the camera for its rig description, retrying until ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not (stop and stop.is_set()):
        for reply in session.get(keys.rig(rig_id), timeout=2.0):
            if reply.ok is not None:
                return StereoRig.model_validate_json(reply.ok.payload.to_bytes())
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
                started = time.perf_counter()
                out = points_message(msg, self.rig, self.settings.matching, self.instance)
                self.latency.observe("triangulate", time.perf_counter() - started)
                payload, attachment = schemas.encode(out)
                self._pub.put(payload, attachment=attachment)
                self.counters.inc("points.published", len(out.points))
                self.counters.inc("detections.unmatched", out.unmatched_left + out.unmatched_right)
        finally:
            stats.stop()

    def close(self) -> None:
        self._sub.undeclare()
        self._pub.undeclare()
        self.session.close()
