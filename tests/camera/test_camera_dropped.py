"""The camera announces every frame it sends to no detector, so the tracker need not wait for it."""

from __future__ import annotations

import logging
import threading

from swarmtrack_camera.service import CameraService
from swarmtrack_camera.settings import CameraSettings
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, subscribe_decoded, wait_for
from swarmtrack_shared.testing import client_session, client_settings


def test_frames_no_detector_takes_are_announced_on_keys_dropped(router_endpoint):
    """Guards the tracker's latency: with no detector, each of the 5 frames is counted as dropped
    and announced once, by seq and capture time, as a strictly decoded FrameDroppedMsg."""
    settings = CameraSettings(bus=client_settings(router_endpoint), speed=1.0, max_frames=5,
                              wait_for_detectors_s=0, stats_interval_s=0, publish_truth=False)
    dropped: list[schemas.FrameDroppedMsg] = []
    with client_session(router_endpoint) as session:
        counters = Counters()
        sub = subscribe_decoded(session, keys.dropped("rig0"),
                                lambda p, a: schemas.decode(schemas.FrameDroppedMsg, p, a), dropped.append,
                                counters, logging.getLogger("test"), "dropped")
        service = CameraService(settings)
        try:
            service.run(threading.Event())
            assert wait_for(lambda: len(dropped) == 5, 5.0), dropped
        finally:
            service.close()
            sub.undeclare()
    assert [m.seq for m in dropped] == list(range(5))
    assert all(m.reason == "no_detector" and m.rig_id == "rig0" for m in dropped)
    assert all(b.capture_time_s > a.capture_time_s for a, b in zip(dropped, dropped[1:]))
    assert service.counters.get("frames.dropped_no_worker") == 5 and counters.get("dropped.malformed") == 0
