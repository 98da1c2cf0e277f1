"""The camera announces every frame it sends to no detector, so the tracker need not wait for it."""

from __future__ import annotations

import logging
import threading
import time

from swarmtrack_camera.providers import SimulatedProvider
from swarmtrack_camera.service import CameraService
from swarmtrack_camera.settings import CameraSettings
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, subscribe_decoded, wait_for
from swarmtrack_shared.testing import client_session, client_settings


def run_without_detectors(router_endpoint, settings: CameraSettings, expected: int, provider=None, rig: str = "rig0"):
    """Run the camera to its max_frames with no detector -> the FrameDroppedMsgs announced (once
    ``expected`` arrived), the subscriber's counters, the service and the time its run ended."""
    dropped: list[schemas.FrameDroppedMsg] = []
    with client_session(router_endpoint) as session:
        counters = Counters()
        sub = subscribe_decoded(session, keys.dropped(rig),
                                lambda p, a: schemas.decode(schemas.FrameDroppedMsg, p, a), dropped.append,
                                counters, logging.getLogger("test"), "dropped")
        service = CameraService(settings, provider=provider)
        try:
            service.run(threading.Event())
            ended = time.time()
            assert wait_for(lambda: len(dropped) == expected, 5.0), dropped
        finally:
            service.close()
            sub.undeclare()
    return dropped, counters, service, ended


def test_frames_no_detector_takes_are_announced_on_keys_dropped(router_endpoint):
    """Guards the tracker's latency: with no detector, each of the 5 frames is counted as dropped
    and announced once, by seq and capture time, as a strictly decoded FrameDroppedMsg."""
    settings = CameraSettings(bus=client_settings(router_endpoint), speed=1.0, max_frames=5,
                              wait_for_detectors_s=0, stats_interval_s=0, publish_truth=False)
    dropped, counters, service, _ = run_without_detectors(router_endpoint, settings, 5)
    assert [m.seq for m in dropped] == list(range(5))
    assert all(m.reason == "no_detector" and m.rig_id == "rig0" for m in dropped)
    assert all(b.capture_time_s > a.capture_time_s for a, b in zip(dropped, dropped[1:]))
    assert service.counters.get("frames.dropped_no_worker") == 5 and counters.get("dropped.malformed") == 0


class SlowRenderer(SimulatedProvider):
    """The simulated rig on a machine too busy to render at the frame rate."""

    def __init__(self, render_s: float) -> None:
        super().__init__("paper_10")
        self.render_s = render_s

    def next_frame(self):
        time.sleep(self.render_s)
        return super().next_frame()


def test_a_rig_behind_its_frame_clock_skips_frames_instead_of_sending_the_past(router_endpoint):
    """Guards the latency of a busy machine: rendering 3 frame intervals a frame, the camera used to
    send ever older frames (seconds behind after a minute). Now it skips what is a whole interval
    overdue, announces each skipped seq once as camera_behind, and what it sends stays fresh."""
    settings = CameraSettings(bus=client_settings(router_endpoint), speed=1.0, max_frames=60,
                              wait_for_detectors_s=0, stats_interval_s=0, publish_truth=False)
    received, _, service, ended = run_without_detectors(
        router_endpoint, settings, 60, SlowRenderer(render_s=0.12))  # 25 fps: 3 intervals a frame
    rendered = [m for m in received if m.reason == "no_detector"]
    skipped = [m for m in received if m.reason == "camera_behind"]
    seqs = sorted(m.seq for m in received)
    assert seqs == list(range(seqs[-1] + 1)), "every seq is sent or announced skipped, once"
    assert service.counters.get("frames.skipped_behind") == len(skipped)
    # The frame clock, not the rendering, sets the seqs: the 60 frames of the source pass in about
    # 60 x 0.04 = 2.4 s, 20 of them rendered (every frame rendered: 60 in 7.2 s).
    assert seqs == list(range(60)) and len(rendered) <= 30, [m.seq for m in rendered]
    # And what is sent is fresh: the last rendered one within about one render time of its capture
    # time (without skipping, 60 x 0.08 s = 4.8 s behind).
    assert ended - rendered[-1].capture_time_s < 0.6


def test_rigs_sharing_a_frame_clock_epoch_stamp_each_instant_alike(router_endpoint):
    """Guards multi-rig fusion: simulated rigs of one swarm started apart agree on what a seq is
    and when it was captured, because both count from the shared epoch (frames before the start
    are skipped, announced camera_behind)."""
    epoch = time.time() - 1.0  # the scenario started a second ago
    stamps = {}
    for rig in ("rig0", "rig1"):
        settings = CameraSettings(bus=client_settings(router_endpoint), scenario="crisscross_2rigs", scenario_rig=rig,
                                  frame_clock_epoch_s=epoch, max_frames=30, wait_for_detectors_s=0,
                                  stats_interval_s=0, publish_truth=False)
        received, _, _, _ = run_without_detectors(router_endpoint, settings, 30, rig=rig)
        assert {m.rig_id for m in received} == {rig}
        stamps[rig] = {m.seq: m.capture_time_s for m in received}
        assert all(abs(t - (epoch + seq / 25.0)) < 1e-6 for seq, t in stamps[rig].items())
        skipped = [m.seq for m in received if m.reason == "camera_behind"]
        assert len(skipped) >= 20, "a second of frames was due before the camera started"
    assert stamps["rig0"] == stamps["rig1"]
