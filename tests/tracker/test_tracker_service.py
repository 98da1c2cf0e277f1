"""The tracker service over a real zenoh router: order restored, camera restarts survived."""

import logging
import threading
import time

import pytest

from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, declare_publisher, subscribe_decoded, wait_for
from swarmtrack_shared.settings import build_settings
from swarmtrack_shared.testing import client_session
from swarmtrack_tracker.service import TrackerService
from swarmtrack_tracker.settings import TrackerSettings

EYE = ((1e-4, 0.0, 0.0), (0.0, 1e-4, 0.0), (0.0, 0.0, 1e-4))


def points(seq: int, t: float, x: float) -> schemas.PointsMsg:
    point = schemas.Point3D(position=(x, 0.0, 0.0), covariance=EYE, score=0.9, disparity_px=20.0,
                            left_box=(0, 0, 1, 1), right_box=(0, 0, 1, 1))
    return schemas.PointsMsg(rig_id="rig0", seq=seq, capture_time_s=t, points=[point])


@pytest.fixture
def tracker_service(router_endpoint):
    settings = build_settings(TrackerSettings, {}, bus={"connect": [router_endpoint]}, stats_interval_s=0,
                              reorder_timeout_s=0.1)
    service = TrackerService(settings)
    stop = threading.Event()
    thread = threading.Thread(target=service.run, args=(stop,), daemon=True)
    thread.start()
    yield service
    stop.set()
    thread.join(5)
    service.close()


def test_out_of_order_points_are_tracked_in_order_and_a_restart_starts_over(router_endpoint, tracker_service):
    received: list[schemas.TracksMsg] = []
    with client_session(router_endpoint) as session:
        sub = subscribe_decoded(session, keys.tracks("rig0"), lambda p, a: schemas.decode(schemas.TracksMsg, p, a),
                                received.append, Counters(), logging.getLogger("test"), "tracks")
        pub = declare_publisher(session, keys.points("rig0"))
        time.sleep(0.5)
        order = [0, 2, 1, 3, 5, 4, 6, 7]  # as two detectors might deliver them
        for seq in order:
            payload, attachment = schemas.encode(points(seq, 1000.0 + seq * 0.04, 0.01 * seq))
            pub.put(payload, attachment=attachment)
        assert wait_for(lambda: len(received) == 8, 5.0)
        assert [m.seq for m in received] == list(range(8))
        first_ids = {t.id for m in received for t in m.tracks}
        # The camera restarts: seq and capture time start again from the beginning.
        for seq in range(4):
            payload, attachment = schemas.encode(points(seq, 500.0 + seq * 0.04, 0.0))
            pub.put(payload, attachment=attachment)
        assert wait_for(lambda: len(received) == 12, 5.0), ([m.seq for m in received], tracker_service.counters.snapshot())
        sub.undeclare()
    after = {t.id for m in received[8:] for t in m.tracks}
    assert after and min(after) > max(first_ids)  # a new track with a fresh id, never a reused one
    assert tracker_service.counters.get("tracker.restarts") == 1


def run_tracker_over(router_endpoint, state_dir, frames: list[schemas.PointsMsg], **extra) -> list[schemas.TracksMsg]:
    """One tracker process's life: start, track ``frames``, stop."""
    settings = build_settings(TrackerSettings, {}, bus={"connect": [router_endpoint]}, stats_interval_s=0,
                              reorder_timeout_s=0.1, state_dir=state_dir, **extra)
    service = TrackerService(settings)
    stop = threading.Event()
    thread = threading.Thread(target=service.run, args=(stop,), daemon=True)
    thread.start()
    received: list[schemas.TracksMsg] = []
    try:
        with client_session(router_endpoint) as session:
            sub = subscribe_decoded(session, keys.tracks("rig0"),
                                    lambda p, a: schemas.decode(schemas.TracksMsg, p, a), received.append,
                                    Counters(), logging.getLogger("test"), "tracks")
            pub = declare_publisher(session, keys.points("rig0"))
            time.sleep(0.5)
            for msg in frames:
                payload, attachment = schemas.encode(msg)
                pub.put(payload, attachment=attachment)
            assert wait_for(lambda: len(received) == len(frames), 5.0)
            sub.undeclare()
    finally:
        stop.set()
        thread.join(5)
        service.close()
    return received


def test_track_ids_go_on_after_a_tracker_restart_with_a_state_dir(router_endpoint, tmp_path):
    """The history is keyed by track id: a restarted tracker must not hand out the old ids again.
    Without a state dir each run starts at 1 (the documented default)."""
    frames = [points(seq, 1000.0 + seq * 0.04, 0.01 * seq) for seq in range(6)]
    # snapshot_max_age_s=0: no tracks are taken over (test_tracker_snapshot.py covers that), only the ledger acts.
    first = {t.id for m in run_tracker_over(router_endpoint, tmp_path, frames, snapshot_max_age_s=0) for t in m.tracks}
    second = {t.id for m in run_tracker_over(router_endpoint, tmp_path, frames, snapshot_max_age_s=0)
              for t in m.tracks}
    assert first and second and min(second) > max(first)
    fresh = {t.id for m in run_tracker_over(router_endpoint, None, frames) for t in m.tracks}
    assert fresh == {1}


def test_a_frame_the_camera_dropped_is_not_waited_for(router_endpoint):
    """Guards the capture-to-tracks latency: seq 1 was announced dropped (keys.dropped), so seq 2
    is tracked at once although the reorder timeout is 2 s (the first frame waits it out: an
    earlier one could still come); a malformed announcement is counted and dropped."""
    settings = build_settings(TrackerSettings, {}, bus={"connect": [router_endpoint]}, stats_interval_s=0,
                              reorder_timeout_s=2.0)
    service = TrackerService(settings)
    stop = threading.Event()
    thread = threading.Thread(target=service.run, args=(stop,), daemon=True)
    thread.start()
    received: list[schemas.TracksMsg] = []
    try:
        with client_session(router_endpoint) as session:
            sub = subscribe_decoded(session, keys.tracks("rig0"),
                                    lambda p, a: schemas.decode(schemas.TracksMsg, p, a), received.append,
                                    Counters(), logging.getLogger("test"), "tracks")
            pub = declare_publisher(session, keys.points("rig0"))
            dropped_pub = declare_publisher(session, keys.dropped("rig0"))
            time.sleep(0.5)
            _put(pub, points(0, 1000.0, 0.0))
            assert wait_for(lambda: len(received) == 1, 5.0)
            dropped_pub.put(b"{not json", attachment=b'{"v":1,"type":"dropped","seq":1}')
            dropped = schemas.FrameDroppedMsg(rig_id="rig0", seq=1, capture_time_s=1000.04, reason="no_detector")
            _put(dropped_pub, dropped)
            sent = time.monotonic()
            _put(pub, points(2, 1000.08, 0.02))
            assert wait_for(lambda: len(received) == 2, 4.0)
            assert time.monotonic() - sent < 1.0
            assert [m.seq for m in received] == [0, 2]
            assert wait_for(lambda: service.counters.get("dropped.malformed") == 1, 2.0)
            assert service.counters.get("dropped.received") == 2
            assert service.reorder.gone_skipped == 1 and service.reorder.skipped == 0
            sub.undeclare()
            pub.undeclare()
            dropped_pub.undeclare()
    finally:
        stop.set()
        thread.join(5)
        service.close()


def _put(publisher, msg) -> None:
    payload, attachment = schemas.encode(msg)
    publisher.put(payload, attachment=attachment)
