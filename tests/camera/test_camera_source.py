"""The camera service playing a real frame source instead of the simulator.

Real zenoh router, real video files in tmp_path, and a fake detector worker that declares its
liveliness token, receives the frames routed to it and acknowledges each with a detections
message, as a real detector does.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
from swarmtrack_camera.providers import SourceProvider
from swarmtrack_camera.service import CameraService
from swarmtrack_camera.settings import CameraSettings
from swarmtrack_camera.sources import VideoPairConfig
from swarmtrack_cli.processes import service_env
from swarmtrack_shared import keys
from swarmtrack_shared.bus import wait_for
from swarmtrack_shared.rig import StereoRig
from swarmtrack_shared.settings import ConfigError, build_settings
from swarmtrack_shared.testing import client_session, client_settings, rig_replies

RIG = "rig0"
WORKER = "det-fake"  # FakeDetector's (conftest.py)
SIZE = (64, 48)  # (width, height)
N_FRAMES = 8
LEVEL_STEP = 20  # grey level per frame index: left 20 i + 20, right 20 i + 30


def write_video(path: Path, levels: list[int]) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, SIZE)
    assert writer.isOpened()
    for level in levels:
        writer.write(np.full((SIZE[1], SIZE[0], 3), level, np.uint8))
    writer.release()
    return path


def frame_index(image: np.ndarray, offset: int) -> int:
    centre = image[10:-10, 10:-10]  # away from the borders a rectification may blacken
    return int(round((float(centre.mean()) - offset) / LEVEL_STEP))


@pytest.fixture
def videos(tmp_path) -> tuple[Path, Path]:
    left = write_video(tmp_path / "left.avi", [LEVEL_STEP * i + 20 for i in range(N_FRAMES)])
    right = write_video(tmp_path / "right.avi", [LEVEL_STEP * i + 30 for i in range(N_FRAMES)])
    return left, right


def test_camera_service_plays_rectified_video_pair(router_endpoint, videos, tmp_path, toy_calibration,
                                                  fake_detector):
    """Every pair of two video files reaches the live detector once, in order, rectified, with
    the calibration's rectified rig served on keys.rig; no ground truth is published; the
    service ends by itself at the end of the files. Unpaced (speed 0), nothing is dropped even
    though the detector is slower than the files and may hold only one frame: the camera waits."""
    left, right = videos
    calibration = toy_calibration(*SIZE)
    calibration.save(tmp_path / "rig.yaml")
    source = VideoPairConfig(left=left, right=right, calibration=tmp_path / "rig.yaml")
    settings = CameraSettings(bus=client_settings(router_endpoint), source=source, speed=0,
                              max_in_flight=1, wait_for_detectors_s=10, stats_interval_s=0)
    with client_session(router_endpoint) as worker_session:
        detector = fake_detector(worker_session, work_s=0.03)
        truth: list = []
        truth_sub = worker_session.declare_subscriber(keys.truth(RIG), truth.append)
        service = CameraService(settings)
        try:
            served = rig_replies(worker_session, RIG)
            stop = threading.Event()
            runner = threading.Thread(target=service.run, args=(stop,))
            runner.start()
            runner.join(30)
            assert not runner.is_alive(), "the service did not end with its source"
            wait_for(lambda: detector.count() >= N_FRAMES, 5.0)
        finally:
            service.close()
            truth_sub.undeclare()
            detector.close()
    assert served == [calibration.rectified_rig()]
    assert [h.seq for h, _, _ in detector.frames] == list(range(N_FRAMES))
    assert [frame_index(left_img, 20) for _, left_img, _ in detector.frames] == list(range(N_FRAMES))
    assert [frame_index(right_img, 30) for _, _, right_img in detector.frames] == list(range(N_FRAMES))
    first_left = detector.frames[0][1]
    assert first_left[:, :3].max() == 0 and first_left[:, 3:].min() > 0  # shifted 3 px by rectification
    assert truth == []
    capture = [h.capture_time_s for h, _, _ in detector.frames]
    assert np.allclose(np.diff(capture), 1 / 25, atol=1e-3)  # media time, anchored at the start
    assert service.counters.get("frames.sent") == N_FRAMES
    assert service.counters.get("frames.dropped_no_worker") == 0
    assert service.counters.get("frames.waited_for_detector") > 0  # 30 ms a frame: it had to wait


def test_a_detector_is_routed_to_only_once_its_frame_subscriber_is_seen(router_endpoint, videos, tmp_path):
    """A liveliness token alone does not make a detector routable: the token and the frame
    subscription travel separately, and a frame put before the subscription is known would vanish.
    With a token and no subscriber, every frame is counted as dropped, none as sent; a subscriber
    declared later is then routed to."""
    left, right = videos
    StereoRig(rig_id=RIG, width=SIZE[0], height=SIZE[1], fx=50, fy=50, cx=32, cy=24, baseline_m=0.1).to_file(tmp_path / "rig.json")
    settings = CameraSettings(bus=client_settings(router_endpoint), source=VideoPairConfig(left=left, right=right),
                              rig_file=tmp_path / "rig.json", speed=1.0, max_in_flight=N_FRAMES, wait_for_detectors_s=1.0, stats_interval_s=0)
    with client_session(router_endpoint) as worker_session:
        token = worker_session.liveliness().declare_token(keys.detector_alive(RIG, WORKER))
        service = CameraService(settings)
        try:
            stop = threading.Event()
            service.run(stop)  # 8 frames at 25 fps after waiting 1 s for a routable detector
            assert service.counters.get("frames.sent") == 0
            assert service.counters.get("frames.dropped_no_worker") == N_FRAMES
            sub = worker_session.declare_subscriber(keys.frames(RIG, WORKER), lambda sample: None)
            assert wait_for(service._admit_ready_workers, 5.0)
            assert service.dispatcher.workers == [WORKER]
            sub.undeclare()
        finally:
            service.close()
            token.undeclare()


def test_camera_process_from_env_with_rig_file(router_endpoint, videos, tmp_path, fake_detector):
    """``python -m swarmtrack_camera`` with SWARMTRACK_CAMERA_SOURCE (JSON) and a rig file sends
    the video pairs, paced at the video's 25 fps, and exits 0 when the files end. Lossless, so
    that a frame dropped by a loaded machine cannot fail a test of pacing and settings."""
    left, right = videos
    rig = StereoRig(rig_id=RIG, width=SIZE[0], height=SIZE[1], fx=50, fy=50, cx=32, cy=24, baseline_m=0.1)
    rig.to_file(tmp_path / "rig.json")
    source = {"type": "video_pair", "left": str(left), "right": str(right)}
    env = {**os.environ, **service_env("CAMERA", router_endpoint, source=source, rig_file=str(tmp_path / "rig.json"),
                                       lossless=True, wait_for_detectors_s=20, stats_interval_s=0)}
    with client_session(router_endpoint) as worker_session:
        detector = fake_detector(worker_session)
        result = subprocess.run([sys.executable, "-m", "swarmtrack_camera"], env=env, capture_output=True,
                                text=True, timeout=60)
        wait_for(lambda: detector.count() >= N_FRAMES, 5.0)
        detector.close()
    assert result.returncode == 0, result.stderr
    assert [h.seq for h, _, _ in detector.frames] == list(range(N_FRAMES))
    assert [frame_index(img, 20) for _, img, _ in detector.frames] == list(range(N_FRAMES))
    assert detector.frames[0][0].width == SIZE[0]
    # Paced at 25 fps on the frame clock, which starts with the first frame: no frame leaves
    # before its capture time (frame k at the first's + k / 25 s), so the last arrives at least
    # (N - 1) / 25 s after the first frame's capture. Unpaced, all would arrive within a few ms;
    # process start-up does not count (the old check, elapsed > 0.28 s, counted it).
    headers = [h for h, _, _ in detector.frames]
    early = [round(h.capture_time_s - wall, 4) for h, wall in zip(headers, detector.arrivals_wall) if wall < h.capture_time_s]
    assert not early, f"frames arrived before their capture time by {early} s"
    assert [h.capture_time_s - headers[0].capture_time_s for h in headers] == pytest.approx(
        [k / 25 for k in range(N_FRAMES)], abs=1e-6)
    assert detector.arrivals_wall[-1] - headers[0].capture_time_s >= (N_FRAMES - 1) / 25


def test_source_settings_are_validated(videos, tmp_path):
    """A rig file without a source, a source without any rig, a lossless live camera and a rig
    for another image size are configuration errors, not silent misbehaviour."""
    left, right = videos
    source = json.dumps({"type": "video_pair", "left": str(left), "right": str(right)})
    with pytest.raises(ConfigError, match="rig_file describes a real source"):
        build_settings(CameraSettings, {"SWARMTRACK_CAMERA_RIG_FILE": str(tmp_path / "rig.json")})
    with pytest.raises(ConfigError, match="needs rig_file or source.calibration"):
        build_settings(CameraSettings, {"SWARMTRACK_CAMERA_SOURCE": source})
    with pytest.raises(ConfigError, match="source"):
        build_settings(CameraSettings, {"SWARMTRACK_CAMERA_SOURCE": json.dumps({"type": "tape", "path": "x"})})
    live = json.dumps({"type": "live", "left": 0, "right": 1, "calibration": str(tmp_path / "rig.yaml")})
    with pytest.raises(ConfigError, match="lossless: a live camera does not wait"):
        build_settings(CameraSettings, {"SWARMTRACK_CAMERA_SOURCE": live, "SWARMTRACK_CAMERA_LOSSLESS": "true"})
    unpaced_live = build_settings(CameraSettings, {"SWARMTRACK_CAMERA_SOURCE": live, "SWARMTRACK_CAMERA_SPEED": "0"})
    assert not unpaced_live.lossless_delivery  # speed paces files only; a live camera stays live
    assert build_settings(CameraSettings, {"SWARMTRACK_CAMERA_SPEED": "0"}).lossless_delivery  # the simulator
    assert not build_settings(CameraSettings, {}).lossless_delivery
    assert build_settings(CameraSettings, {"SWARMTRACK_CAMERA_LOSSLESS": "1"}).lossless_delivery
    StereoRig(rig_id=RIG, width=80, height=60, cx=40, cy=30).to_file(tmp_path / "big.json")
    settings = build_settings(CameraSettings, {"SWARMTRACK_CAMERA_SOURCE": source,
                                               "SWARMTRACK_CAMERA_RIG_FILE": str(tmp_path / "big.json")})
    provider = SourceProvider(settings.source, settings.rig_file)
    with pytest.raises(ValueError, match="64x48 but rig rig0 is 80x60"):
        provider.next_frame()
    provider.close()

