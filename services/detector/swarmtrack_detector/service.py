"""The detector service: one worker of a pool that shares a rig's frame stream.

Consumes the frames the camera routes to this worker (keys.frames(rig, worker)); announces itself
with a liveliness token only once it is ready, and withdraws the token before it stops, then
finishes the frames it already holds, so a worker can leave without losing frames.
Publishes one DetectionsMsg per frame (which also acknowledges the frame to the camera).
Each frame goes through two steps: the backend's pass (the CNN), then the stereo step (each box's
disparity and right partner) and the publish; with ``overlap_stereo`` the stereo step of one frame
runs on a second thread while the backend takes the next, one frame at most in each, in order.
"""

from __future__ import annotations

import logging
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, Inbox, declare_publisher, open_session, subscribe_decoded
from swarmtrack_shared.service import Heartbeat, LatencyRecorder, PeriodicStats, default_instance_id

from .backends import create_backend
from .core import detections_message
from .roi import RoiDetector
from .stereo import right_partners, stereo_disparities
from .settings import DetectorSettings

log = logging.getLogger("swarmtrack.detector")


def prepare(settings: DetectorSettings) -> dict:
    """The warmed backend, built before the bus is touched (a warm standby stops after this)."""
    backend = create_backend(settings.backend)
    backend.warmup()  # the first inference is slow: do it before announcing ourselves
    if settings.stereo_mode == "left_only":  # a batch of one is another shape to warm up
        backend.detect(np.full((800, 800, 3), 200, np.uint8))
    # One measurement on a synthetic pair, so the first real frames are not the slow ones.
    image = np.full((64, 128, 3), 200, np.uint8)
    image[28:36, 60:70] = 40
    stereo_disparities(image, image, np.array([[58.0, 26.0, 72.0, 38.0, 1.0, 0.0]]), *settings.disparity_search_px)
    return {"backend": backend}


class DetectorService:
    def __init__(self, settings: DetectorSettings, backend=None) -> None:
        """``backend``: one from :func:`prepare` (built and warmed here when None)."""
        self.settings = settings
        self.instance = settings.instance_id or default_instance_id("detector")
        self.counters = Counters()
        self.heartbeat = Heartbeat.from_env()
        self.latency = LatencyRecorder()
        self._last_preview = 0.0
        self.backend = backend if backend is not None else prepare(settings)["backend"]
        self.inbox: Inbox = Inbox(settings.inbox_size, self.counters, "frames")
        self._stereo_pool = ThreadPoolExecutor(1, "stereo") if settings.overlap_stereo else None
        self._stereo_step: Future | None = None  # the previous frame's stereo step, when overlapped
        self.session = open_session(settings.bus)
        self._pub = declare_publisher(self.session, keys.detections(settings.rig_id))
        self._preview_pub = declare_publisher(self.session, keys.preview(settings.rig_id), lossy=True)
        self._sub = subscribe_decoded(self.session, keys.frames(settings.rig_id, self.instance),
                                      schemas.decode_frame, self.inbox.put, self.counters, log, "frames")
        self.roi: RoiDetector | None = None
        self._guides_sub = None
        if settings.roi.enabled:
            # The pool's detections guide this worker's tiles as its own do (a worker sees every n-th frame).
            self.roi = RoiDetector(self.backend, settings.roi)
            self._guides_sub = subscribe_decoded(
                self.session, keys.detections(settings.rig_id),
                lambda payload, attachment: schemas.decode(schemas.DetectionsMsg, payload, attachment),
                self._remember_guides, self.counters, log, "guides")
        self._token = self.session.liveliness().declare_token(keys.detector_alive(settings.rig_id, self.instance))
        log.info("worker %s ready for rig %s with backend %s", self.instance, settings.rig_id,
                 settings.backend.type)

    def run(self, stop: threading.Event) -> None:
        stats = PeriodicStats(log, self.counters, self.settings.stats_interval_s, session=self.session,
                              rig_id=self.settings.rig_id, service="detector", instance=self.instance,
                              latency=self.latency).start()
        try:
            while not stop.is_set():
                self.heartbeat.beat()
                item = self.inbox.get(timeout=0.1)
                if item is not None:
                    self._detect(*item)
                elif self._stereo_step is not None:  # idle: collect the last step (it published itself), raise its error
                    self._finish_stereo_step()
            # Leave cleanly: stop being chosen, then finish what was already routed here.
            self._token.undeclare()
            self._token = None
            deadline = time.monotonic() + self.settings.drain_timeout_s
            idle_since = time.monotonic()
            # Frames routed just before the camera saw the token go arrive within milliseconds.
            while time.monotonic() < deadline and time.monotonic() - idle_since < 0.3:
                item = self.inbox.get(timeout=0.05)
                if item is not None:
                    self._detect(*item)
                    idle_since = time.monotonic()
            self._finish_stereo_step()
        finally:
            stats.stop()

    def _detect(self, header: schemas.FrameHeader, left, right) -> None:
        self.latency.observe_since_capture("detector_in", header.capture_time_s)
        started = time.perf_counter()
        if self.roi is not None:
            left_rows, right_rows = self.roi.detect(left, header.seq), None
            plan = self.roi.last_plan
            self.counters.inc("roi.whole_frames" if plan.whole_frame else "roi.tiled_frames")
            self.counters.inc("roi.tiles", len(plan.tiles))
        elif self.settings.stereo_mode == "left_only":
            left_rows, right_rows = self.backend.detect(left), None
        else:
            left_rows, right_rows = self.backend.detect_pair(left, right)
        backend_s = time.perf_counter() - started
        self._finish_stereo_step()  # the previous frame's goes out first: results stay in order
        if self._stereo_pool is None:
            self._stereo_and_publish(header, left, right, left_rows, right_rows, backend_s)
        else:
            self._stereo_step = self._stereo_pool.submit(self._stereo_and_publish, header, left, right, left_rows,
                                                         right_rows, backend_s)

    def _remember_guides(self, msg: schemas.DetectionsMsg) -> None:
        if msg.producer != self.instance:  # this worker's own boxes are remembered when found
            rows = np.array([(*d.box, d.score) for d in msg.left], dtype=np.float32).reshape(-1, 5)
            self.roi.memory.remember(msg.seq, rows)

    def _finish_stereo_step(self) -> None:
        """Wait for the overlapped stereo step of the previous frame (its error, if any, is raised here)."""
        step, self._stereo_step = self._stereo_step, None
        if step is not None:
            step.result()

    def _stereo_and_publish(self, header: schemas.FrameHeader, left, right, left_rows, right_rows,
                            backend_s: float) -> None:
        """Disparities and right partners of the backend's boxes, then the frame's DetectionsMsg."""
        started = time.perf_counter()
        disparities = None
        if self.settings.stereo_mode == "left_only":
            disparities, residuals = stereo_disparities(left, right, left_rows, *self.settings.disparity_search_px,
                                                        return_residuals=True)
            right_rows = right_partners(left_rows, disparities, residuals, self.settings.max_match_residual)
        elif self.settings.measure_disparity:
            disparities = stereo_disparities(left, right, left_rows, *self.settings.disparity_search_px)
        elapsed = backend_s + time.perf_counter() - started  # this pair's own work, not its wait between steps
        self.latency.observe("detect", elapsed)
        msg = detections_message(header, left_rows, right_rows, disparities, self.instance, elapsed * 1e3)
        payload, attachment = schemas.encode(msg)
        self._pub.put(payload, attachment=attachment)
        self.latency.observe_since_capture("detector_out", header.capture_time_s)
        self.counters.inc("frames.detected")
        now = time.monotonic()
        if self.settings.preview_interval_s > 0 and now - self._last_preview >= self.settings.preview_interval_s:
            self._last_preview = now
            jpeg, meta = schemas.encode_preview(schemas.carried_header(header, self.instance), left, msg.left)
            self._preview_pub.put(jpeg, attachment=meta)

    def close(self) -> None:
        if self._stereo_pool is not None:
            self._stereo_pool.shutdown(wait=True)
        if self._token is not None:
            self._token.undeclare()
        self._sub.undeclare()
        if self._guides_sub is not None:
            self._guides_sub.undeclare()
        self._pub.undeclare()
        self._preview_pub.undeclare()
        self.session.close()
