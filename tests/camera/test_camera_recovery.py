"""Frames a dead detector held are counted and announced as dropped; a restarted camera's seqs
never repeat (issue 13: recovery)."""

from __future__ import annotations

import logging
import threading
import time

from swarmtrack_camera.dispatch import ACK_TIMEOUT, WORKER_LOST, Dispatcher
from swarmtrack_camera.service import CameraService
from swarmtrack_camera.settings import LIVE_ACK_TIMEOUT_S, LOSSLESS_ACK_TIMEOUT_S, CameraSettings
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, subscribe_decoded, wait_for
from swarmtrack_shared.testing import client_session, client_settings


def test_frames_of_a_worker_that_left_are_lost_after_the_grace_unless_answered():
    d = Dispatcher(max_in_flight=3, ack_timeout_s=10.0, leave_grace_s=0.5)
    d.worker_joined("a")
    for seq in range(3):
        d.choose(seq, 0.0)
    assert d.worker_left("a", now=1.0) == [0, 1, 2]
    assert d.acknowledged("a", 1)  # a clean leave finishes what it holds
    assert d.take_lost(1.2) == []
    assert d.take_lost(1.5) == [(0, WORKER_LOST), (2, WORKER_LOST)]
    assert d.take_lost(9.0) == []  # each once
    assert not d.acknowledged("a", 2)  # too late: it was announced dropped
    assert (d.lost_with_worker, d.answered_after_leave) == (2, 1)


def test_frames_never_answered_expire_once_with_their_reason():
    d = Dispatcher(max_in_flight=2, ack_timeout_s=1.0)
    d.worker_joined("b")
    d.choose(5, 0.0)
    assert d.take_lost(0.5) == []
    assert d.take_lost(1.5) == [(5, ACK_TIMEOUT)] and d.expired == 1
    assert d.take_lost(3.0) == []


def test_a_detector_killed_with_frames_in_flight_has_them_announced_as_dropped(router_endpoint):
    """A detector that takes frames and never answers, then dies (its session closed, token gone):
    every frame sent to it is announced on keys.dropped (worker_lost) and counted; none vanishes."""
    settings = CameraSettings(bus=client_settings(router_endpoint), speed=1.0, max_frames=40, wait_for_detectors_s=10,
                              stats_interval_s=0, publish_truth=False, leave_grace_s=0.2, ack_timeout_s=30)
    dropped: list[schemas.FrameDroppedMsg] = []
    with client_session(router_endpoint) as session, client_session(router_endpoint) as detector:
        sub = subscribe_decoded(session, keys.dropped("rig0"), lambda p, a: schemas.decode(schemas.FrameDroppedMsg, p, a),
                                dropped.append, Counters(), logging.getLogger("test"), "dropped")
        frames_sub = detector.declare_subscriber(keys.frames("rig0", "det-x"), lambda s: None)
        token = detector.liveliness().declare_token(keys.detector_alive("rig0", "det-x"))
        service = CameraService(settings)
        stop = threading.Event()
        thread = threading.Thread(target=service.run, args=(stop,), daemon=True)
        thread.start()
        try:
            # It holds max_in_flight frames, unanswered.
            assert wait_for(lambda: service.counters.get("frames.sent") == 2, 10.0), service.counters.snapshot()
            token.undeclare()
            frames_sub.undeclare()  # "killed": gone from the bus without answering
            thread.join(20)
            assert wait_for(lambda: service.counters.get("frames.lost_with_worker") == 2, 5.0)
        finally:
            stop.set()
            thread.join(5)
            service.close()
        assert wait_for(lambda: sum(m.reason == "worker_lost" for m in dropped) == 2, 5.0)
        sub.undeclare()
    sent = service.counters.get("frames.sent")
    assert sent == 2 and service.counters.get("frames.lost_with_worker") == sent
    # Every frame is accounted for: sent and lost, or dropped for want of a detector (or skipped
    # unrendered, camera_behind, where the machine is too busy to render at 25 fps).
    assert len(dropped) == 40 and sorted(m.seq for m in dropped) == list(range(40))


def test_clock_origin_seqs_of_a_restarted_camera_lie_above_the_earlier_run(router_endpoint):
    runs = []
    for _ in range(2):
        settings = CameraSettings(bus=client_settings(router_endpoint), speed=1.0, max_frames=3, seq_origin="clock",
                                  wait_for_detectors_s=0, stats_interval_s=0, publish_truth=False)
        dropped: list[int] = []
        with client_session(router_endpoint) as session:
            sub = subscribe_decoded(session, keys.dropped("rig0"),
                                    lambda p, a: schemas.decode(schemas.FrameDroppedMsg, p, a),
                                    lambda m: dropped.append(m.seq), Counters(), logging.getLogger("test"), "dropped")
            service = CameraService(settings)
            try:
                service.run(threading.Event())
                assert wait_for(lambda: len(dropped) == 3, 5.0)
            finally:
                service.close()
                sub.undeclare()
        runs.append(dropped)
        time.sleep(0.01)
    first, second = runs
    assert first == list(range(first[0], first[0] + 3)) and first[0] > 1.7e12  # ms since the epoch
    assert min(second) > max(first)


def test_the_ack_timeout_waits_longer_for_lossless_delivery():
    assert CameraSettings(speed=1.0).ack_timeout == LIVE_ACK_TIMEOUT_S
    assert CameraSettings(speed=0).ack_timeout == LOSSLESS_ACK_TIMEOUT_S > LIVE_ACK_TIMEOUT_S
    assert CameraSettings(speed=0, ack_timeout_s=3).ack_timeout == 3


def _run_to_its_end(service: CameraService) -> None:
    thread = threading.Thread(target=service.run, args=(threading.Event(),), daemon=True)
    thread.start()
    thread.join(30)
    assert not thread.is_alive(), "the camera did not end with its frames"


def test_a_camera_at_its_last_frame_waits_for_the_answers_to_the_frames_in_flight(router_endpoint, fake_detector):
    """The source ends while the detector still works on two frames: the camera returns only once
    both are answered, so closing its session right after cuts off nothing and leaves nothing unsaid."""
    settings = CameraSettings(bus=client_settings(router_endpoint), speed=0, max_frames=3, wait_for_detectors_s=10,
                              stats_interval_s=0, publish_truth=False)
    with client_session(router_endpoint) as worker:
        detector = fake_detector(worker, work_s=0.3)
        service = CameraService(settings)
        try:
            started = time.monotonic()
            _run_to_its_end(service)
            assert time.monotonic() - started >= 3 * 0.3  # it waited for the last answer
            assert service.dispatcher.outstanding() == 0
            assert detector.count() == 3 and service.counters.get("frames.ack_expired") == 0
        finally:
            service.close()
            detector.close()


def test_frames_unanswered_at_the_end_are_announced_dropped_before_the_camera_returns(router_endpoint,
                                                                                     fake_detector):
    settings = CameraSettings(bus=client_settings(router_endpoint), speed=0, max_frames=2, wait_for_detectors_s=10,
                              stats_interval_s=0, publish_truth=False, ack_timeout_s=0.5)
    dropped: list[schemas.FrameDroppedMsg] = []
    with client_session(router_endpoint) as session, client_session(router_endpoint) as worker:
        sub = subscribe_decoded(session, keys.dropped("rig0"), lambda p, a: schemas.decode(schemas.FrameDroppedMsg, p, a),
                                dropped.append, Counters(), logging.getLogger("test"), "dropped")
        detector = fake_detector(worker, answer=False)
        service = CameraService(settings)
        try:
            _run_to_its_end(service)
            assert service.counters.get("frames.ack_expired") == 2 and service.dispatcher.outstanding() == 0
            assert wait_for(lambda: len(dropped) == 2, 5.0)
        finally:
            service.close()
            detector.close()
            sub.undeclare()
    assert sorted((m.seq, m.reason) for m in dropped) == [(0, ACK_TIMEOUT), (1, ACK_TIMEOUT)]


def test_a_lossless_camera_behind_its_frame_clock_skips_no_frame(router_endpoint, fake_detector):
    """Guards the accuracy checks that run lossless at a pace: a detector three frame intervals a
    frame (a loaded machine) keeps the camera waiting, and every frame still goes to it (a live,
    lossy camera would skip the overdue ones; the end-to-end check lost its last frame that way)."""
    settings = CameraSettings(bus=client_settings(router_endpoint), speed=1.0, lossless=True, max_frames=12,
                              max_in_flight=1, wait_for_detectors_s=10, stats_interval_s=0, publish_truth=False)
    with client_session(router_endpoint) as worker:
        detector = fake_detector(worker, work_s=0.12)  # 25 fps: 3 intervals a frame
        service = CameraService(settings)
        try:
            _run_to_its_end(service)
            assert sorted(h.seq for h, _, _ in detector.frames) == list(range(12))
            assert service.counters.get("frames.skipped_behind") == 0
        finally:
            service.close()
            detector.close()
