"""The detector service over a real zenoh router: frames in, one DetectionsMsg per frame out, in order."""

from __future__ import annotations

import contextlib
import logging
import threading

import pytest

from swarmtrack_camera.sim import Simulator, load_scenario
from swarmtrack_detector.service import DetectorService
from swarmtrack_detector.settings import DetectorSettings
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, declare_publisher, subscribe_decoded, wait_for
from swarmtrack_shared.testing import client_session, client_settings

FRAMES = 8


@pytest.fixture(scope="module")
def frames():
    scenario = load_scenario("paper_10")
    sim = Simulator(scenario, scenario.build_rig())
    return [sim.step() for _ in range(FRAMES)]


def frame_publisher(session):
    """A blocking, reliable publisher to the worker's frames key, once the worker's subscriber is
    routed to it: the test's frames must all arrive (the camera's own are lossy on purpose)."""
    publisher = declare_publisher(session, keys.frames("rig0", "det-test"))
    assert wait_for(lambda: publisher.matching_status.matching, 10.0)
    return publisher


def send_frame(publisher, frame, seq: int | None = None) -> None:
    """The simulator's frame, as frame ``seq`` (default its own)."""
    payload, attachment = schemas.encode_frame(
        {"rig_id": "rig0", "seq": frame.seq if seq is None else seq, "capture_time_s": frame.t, "producer": "test"},
        frame.left, frame.right)
    publisher.put(payload, attachment=attachment)


@contextlib.contextmanager
def running_worker(endpoint: str, settings: DetectorSettings):
    """A worker of ``settings`` running on its own thread -> (the service, a client session, the
    DetectionsMsgs its rig's key carries, in arrival order); stopped and closed on exit."""
    received: list[schemas.DetectionsMsg] = []
    service = DetectorService(settings)
    stop = threading.Event()
    runner = threading.Thread(target=service.run, args=(stop,))
    with client_session(endpoint) as session:
        sub = subscribe_decoded(session, keys.detections("rig0"),
                                lambda p, a: schemas.decode(schemas.DetectionsMsg, p, a), received.append,
                                Counters(), logging.getLogger("test"), "detections")
        runner.start()
        try:
            yield service, session, received
        finally:
            stop.set()
            runner.join(10.0)
            service.close()
            sub.undeclare()


def detect_over_the_bus(endpoint: str, frames, overlap_stereo: bool) -> list[schemas.DetectionsMsg]:
    """Every frame sent at once to one worker (an inbox that holds them all) -> its DetectionsMsgs in arrival order."""
    settings = DetectorSettings(bus=client_settings(endpoint), instance_id="det-test", overlap_stereo=overlap_stereo,
                                inbox_size=FRAMES, preview_interval_s=0, stats_interval_s=0)
    with running_worker(endpoint, settings) as (_, session, received):
        publisher = frame_publisher(session)
        for f in frames:
            send_frame(publisher, f)
        assert wait_for(lambda: len(received) == len(frames), 60.0), len(received)
    return received


def test_overlapped_stereo_step_keeps_the_order_and_the_results(router_endpoint, frames):
    """Guards overlap_stereo: the stereo step of frame n runs beside the CNN pass of frame n+1, yet
    results leave in frame order, one per frame, exactly what the serial worker publishes."""
    overlapped = detect_over_the_bus(router_endpoint, frames, overlap_stereo=True)
    serial = detect_over_the_bus(router_endpoint, frames, overlap_stereo=False)
    assert [m.seq for m in overlapped] == [f.seq for f in frames] == [m.seq for m in serial]
    for a, b in zip(overlapped, serial):
        assert len(a.left) >= 5 and a.left == b.left and a.right == b.right
        assert all(d.disparity_px is not None for d in a.left if d.score > 0.7)
        assert a.detect_ms > 0


def test_an_error_in_the_overlapped_step_stops_the_worker(router_endpoint, frames, monkeypatch):
    """A failure on the stereo thread is not swallowed: the worker's run raises it (its supervisor
    restarts it), as the serial worker would."""
    import swarmtrack_detector.service as service_module

    def broken(*args, **kwargs):
        raise RuntimeError("stereo step failed")

    settings = DetectorSettings(bus=client_settings(router_endpoint), instance_id="det-test", preview_interval_s=0,
                                stats_interval_s=0)
    service = DetectorService(settings)  # warmed up with the real function
    monkeypatch.setattr(service_module, "stereo_disparities", broken)
    try:
        with client_session(router_endpoint) as session:
            errors: list[BaseException] = []
            stop = threading.Event()

            def run() -> None:
                try:
                    service.run(stop)
                except RuntimeError as exc:
                    errors.append(exc)

            runner = threading.Thread(target=run)
            runner.start()
            send_frame(frame_publisher(session), frames[0])
            assert wait_for(lambda: bool(errors), 30.0)
            runner.join(5.0)
            assert "stereo step failed" in str(errors[0])
    finally:
        stop.set()
        service.close()


@pytest.fixture(scope="module")
def far_hd_frames():
    scenario = load_scenario("hd_far_30")  # 30 drones of about 35 px in 1920x1080 frames
    sim = Simulator(scenario, scenario.build_rig())
    return [sim.step() for _ in range(4)]


def test_a_roi_worker_tiles_its_frames_guided_by_its_pool(router_endpoint, far_hd_frames):
    """ROI mode over the bus: the first frame is detected whole; a pool member's published
    detections guide this worker's next frame (it never saw the one before); a malformed message on
    the detections key is counted and dropped, and the worker goes on."""
    settings = DetectorSettings(bus=client_settings(router_endpoint), instance_id="det-test", inbox_size=FRAMES,
                                preview_interval_s=0, stats_interval_s=0, roi={"enabled": True})
    with running_worker(router_endpoint, settings) as (service, session, received):
        publisher = frame_publisher(session)
        send_frame(publisher, far_hd_frames[0])
        assert wait_for(lambda: len(received) == 1, 60.0)
        assert service.counters.get("roi.whole_frames") == 1 and len(received[0].left) >= 25
        # Frame 13 comes after a frame (12) that another worker of the pool detected, and this
        # worker's own frame 0 is beyond guide_frames (8): only the pool's boxes (here this
        # worker's of frame 0, republished as the other's) can guide it.
        assert settings.roi.guide_frames < 13
        other = received[0].model_copy(update={"seq": 12, "producer": "det-other"})
        detections_pub = declare_publisher(session, keys.detections("rig0"))
        detections_pub.put(b"{not json", attachment=b'{"v": 1}')
        payload, attachment = schemas.encode(other)
        detections_pub.put(payload, attachment=attachment)
        assert wait_for(lambda: service.counters.get("guides.received") >= 3, 10.0)  # frame 0's own, two more
        assert service.counters.get("guides.malformed") == 1
        # Simulator frames 1 and 2 go out as seq 13 and 14.
        send_frame(publisher, far_hd_frames[1], seq=13)
        send_frame(publisher, far_hd_frames[2], seq=14)
        assert wait_for(lambda: len([m for m in received if m.producer == "det-test"]) == 3, 60.0)
        assert service.counters.get("roi.whole_frames") == 1 and service.counters.get("roi.tiled_frames") == 2
        assert service.counters.get("roi.tiles") >= 2
        ours = [m for m in received if m.producer == "det-test"]
        assert [m.seq for m in ours] == [0, 13, 14]
        assert all(len(m.left) >= 25 for m in ours)
        assert all(d.disparity_px is not None for d in ours[-1].left if d.score > 0.7)


def test_a_backend_setting_from_the_environment_without_a_type_is_the_default_backends(monkeypatch):
    """SWARMTRACK_DETECTOR_BACKEND__MERGE_NESTED=false alone (no __TYPE) turns the default ONNX
    backend's fold off; a type still picks another backend; a bad value names the field."""
    from swarmtrack_detector.backends import ClassicalConfig, OnnxConfig

    monkeypatch.setenv("SWARMTRACK_DETECTOR_BACKEND__MERGE_NESTED", "false")
    monkeypatch.setenv("SWARMTRACK_DETECTOR_BACKEND__LARGE_OBJECT_PASS", "false")
    backend = DetectorSettings().backend
    assert isinstance(backend, OnnxConfig) and not backend.merge_nested and not backend.large_object_pass
    monkeypatch.delenv("SWARMTRACK_DETECTOR_BACKEND__MERGE_NESTED")
    monkeypatch.delenv("SWARMTRACK_DETECTOR_BACKEND__LARGE_OBJECT_PASS")
    monkeypatch.setenv("SWARMTRACK_DETECTOR_BACKEND__TYPE", "classical")
    assert isinstance(DetectorSettings().backend, ClassicalConfig)
    monkeypatch.delenv("SWARMTRACK_DETECTOR_BACKEND__TYPE")
    monkeypatch.setenv("SWARMTRACK_DETECTOR_BACKEND__INTRA_OP_THREADS", "-1")
    with pytest.raises(ValueError, match="intra_op_threads"):
        DetectorSettings()
