"""End to end: every service in its own process over a real zenoh router on loopback.

The simulated rig flies the paper's first scenario (10 drones, 2 m cube, rig 3 m away, 800x800,
25 fps); the API must then report 10 confirmed tracks close to the ground truth.
"""

import json
import subprocess
import sys
import time

import httpx
import pytest

from swarmtrack_camera.sim import load_scenario
from swarmtrack_cli.processes import ServiceProcess, service_env
from swarmtrack_eval.metrics import score_tracking
from swarmtrack_eval.pipeline import Pipeline
from swarmtrack_shared.bus import wait_for
from swarmtrack_shared.rig import StereoRig
from swarmtrack_triangulator.core import StereoMatchConfig

pytestmark = pytest.mark.integration
# Half real time: the tracker's clock is the capture timestamps, so tracking is unchanged.
SPEED = 0.5
# The camera runs lossless (it waits for a free detector and publishes reliably instead of
# dropping): these tests check accuracy and routing, which must not depend on how busy the CI
# machine is. Under load, live mode drops frames, and the tracker then coasts and may re-birth
# a track (seen on a loaded 2-core box: 11 tracks held for 10 drones). Throughput and drops
# under load are measured by benchmarks/bench_pipeline.py.
LOSSLESS = {"camera_extra": {"lossless": True}}
ROUTING = dict(backend={"type": "classical"}, **LOSSLESS)


def report(name: str, score, rig: StereoRig) -> None:
    sigma_d = StereoMatchConfig().measured_disparity_sigma_px
    floor = (f"; stereo depth noise floor at 3 m (Z^2/(f B) x disparity error): {float(rig.depth_sigma(3.0, sigma_d)) * 100:.1f} cm "
             f"with measured disparities ({sigma_d} px), {float(rig.depth_sigma(3.0)) * 100:.1f} cm from box centres")
    print(f"\n[{name}] frames={score.frames} mean 3D error={score.mean_error_m * 100:.2f} cm "
          f"(std {score.std_error_m * 100:.2f} cm), detection rate={score.detection_rate:.3f}, "
          f"false tracks/frame={score.false_tracks_per_frame:.2f}, confirmed ids={score.distinct_ids}{floor}")


@pytest.mark.parametrize(("backend", "stereo_mode"), [("onnx", "left_only"), ("classical", "left_only"),
                                                     ("onnx", "both")])
def test_ten_drones_end_to_end_through_the_api(tmp_path, backend, stereo_mode):
    """The paper's first scenario with the shipped model (the default) and the classical detector,
    detecting in the left image only (the default) and in both views (the paper's); /metrics
    carries the per-hop latency breakdown."""
    with Pipeline("paper_10", tmp_path, max_frames=150, with_api=True, speed=SPEED, backend={"type": backend},
                  detector_extra={"stereo_mode": stereo_mode}, **LOSSLESS) as run:
        run.wait_for_camera()
        # Services report their stats every 2 s: wait for the tracker's last hop to be in.
        assert wait_for(lambda: "since_capture.tracker_out" in httpx.get(f"{run.api_url}/metrics", timeout=10).text,
                        10.0)
        metrics = httpx.get(f"{run.api_url}/metrics", timeout=10).text
        tracks = httpx.get(f"{run.api_url}/api/v1/tracks", timeout=10).json()
        history = httpx.get(f"{run.api_url}/api/v1/history", params={"limit": 50}, timeout=10).json()
        health = httpx.get(f"{run.api_url}/health", timeout=10).json()
        score = score_tracking(run.recorder.truth, run.recorder.tracks, warmup_frames=15)
        assert all(p.running() for p in run.processes[:-1]), run.logs()
    report(f"{backend}, {stereo_mode}, 10 drones", score, load_scenario("paper_10").build_rig())
    for hop in ("camera_out", "detector_in", "detector_out", "triangulator_in", "triangulator_out", "tracker_in",
                "tracker_out"):
        assert f'stage="since_capture.{hop}"' in metrics, hop
    assert 'swarmtrack_api_stage_latency_ms_count{stage="since_capture.api_in"}' in metrics
    # Every drone has one track; at any instant one may be coasting (lost) through a missed detection.
    held = [t for t in tracks["data"] if t["status"] in ("confirmed", "lost")]
    assert len(held) == 10 and len({t["id"] for t in held}) == 10, tracks
    assert sum(t["status"] == "confirmed" for t in held) >= 8
    assert len(history["data"]) == 50
    assert health["status"] == "ok"
    assert score.detection_rate > 0.95
    assert score.mean_error_m < 0.03  # metres; the paper reported 0.068 for 10 drones
    assert score.std_error_m < 0.03
    assert score.false_tracks_per_frame < 0.5
    assert score.distinct_ids <= 11  # stable ids: at most one re-birth over 6 s of flight


def test_two_detectors_share_one_stream_exactly_once(tmp_path):
    with Pipeline("paper_10", tmp_path, max_frames=120, detectors=2, speed=SPEED, **ROUTING) as run:
        run.wait_for_camera()
        detections = dict(run.recorder.detections)
        truth = dict(run.recorder.truth)
    assert len(truth) == 120
    per_seq = {seq: len(copies) for seq, copies in detections.items()}
    assert set(per_seq) == set(range(120)), f"frames without detections: {sorted(set(range(120)) - set(per_seq))}"
    assert set(per_seq.values()) == {1}, "a frame was detected twice"
    workers = [copies[0].producer for copies in detections.values()]
    assert set(workers) == {"detector-0", "detector-1"}
    assert min(workers.count("detector-0"), workers.count("detector-1")) >= 30  # both really work


def test_detectors_join_and_leave_without_losing_frames(tmp_path):
    """A detector joins mid-run and the first one leaves (SIGTERM): no frame is lost.

    Each step waits for what it needs (the first detector working, the joiner working), not for
    a fixed time: under CI load a detector's start-up alone took over 8 s, and the first one was
    stopped before it had detected anything."""

    def detected_by(worker: str) -> int:
        return sum(1 for copies in list(run.recorder.detections.values()) if copies[0].producer == worker)

    FRAMES = 300  # 24 s at half speed: room for a slow detector start-up before the camera is done
    with Pipeline("paper_10", tmp_path, max_frames=FRAMES, speed=SPEED, **ROUTING) as run:
        endpoint = json.loads(run.camera.env["SWARMTRACK_CAMERA_BUS__CONNECT"])[0]
        assert wait_for(lambda: detected_by("detector-0") >= 10, 60.0), run.logs()
        joiner = ServiceProcess("detector-late", "swarmtrack_detector",
                                service_env("DETECTOR", endpoint, instance_id="detector-late",
                                            backend={"type": "classical"}),
                                tmp_path / "late.log").start()
        run.processes.insert(0, joiner)
        assert wait_for(lambda: detected_by("detector-late") >= 5, 60.0), run.logs()
        run.processes[1 + [p.name for p in run.processes[1:]].index("detector-0")].stop()
        run.wait_for_camera()
        detections = dict(run.recorder.detections)
    assert set(detections) == set(range(FRAMES)), f"lost: {sorted(set(range(FRAMES)) - set(detections))}"
    assert all(len(c) == 1 for c in detections.values())
    workers = {c[0].producer for c in detections.values()}
    assert workers == {"detector-0", "detector-late"}


VANDAL = """
import sys, time, zenoh
from swarmtrack_shared import keys
from swarmtrack_shared.bus import declare_publisher
from swarmtrack_shared.testing import client_session
with client_session(sys.argv[1]) as session:
    targets = (keys.frames("rig0", "detector-0"), keys.detections("rig0"), keys.points("rig0"),
               keys.tracks("rig0"), keys.truth("rig0"))
    publishers = [declare_publisher(session, key) for key in targets]
    time.sleep(1.0)
    for _ in range(3):
        for publisher in publishers:
            for payload, attachment in [(b"not json", b'{"v":1}'), (b"{}", None), (b"\\x00" * 10, b"\\xff")]:
                publisher.put(payload, attachment=attachment)
        time.sleep(0.5)
"""


def test_malformed_messages_are_counted_and_dropped(tmp_path):
    with Pipeline("paper_10", tmp_path, max_frames=175, with_api=True, speed=SPEED, **LOSSLESS) as run:
        endpoint = json.loads(run.camera.env["SWARMTRACK_CAMERA_BUS__CONNECT"])[0]
        # Tracks flowing means every stage has subscribed; before that (a slow start on a loaded
        # machine) the bad messages could reach a service that is not listening yet.
        assert wait_for(lambda: len(run.recorder.tracks) > 0, 90.0), run.logs()
        # The bad producer is a process of its own, as it would be in a deployment.
        vandal = subprocess.run([sys.executable, "-c", VANDAL, endpoint], capture_output=True, text=True, timeout=60)
        assert vandal.returncode == 0, vandal.stderr
        run.wait_for_camera()
        health = httpx.get(f"{run.api_url}/health", timeout=10).json()
        tracks = httpx.get(f"{run.api_url}/api/v1/tracks", timeout=10).json()
        alive = {p.name: p.running() for p in run.processes if p.name != "camera"}
        logs = {p.name: p.output() for p in run.processes}
        score = score_tracking(run.recorder.truth, run.recorder.tracks, warmup_frames=15)
    assert all(alive.values()), alive
    for name in ("detector-0", "triangulator", "tracker", "camera"):
        assert "dropped malformed message" in logs[name], f"{name} did not report the bad input"
    assert "malformed" in json.dumps(health)
    # ...and the system still tracks every drone (a track may be coasting through a missed frame).
    assert sum(t["status"] in ("confirmed", "lost") for t in tracks["data"]) == 10
    assert score.detection_rate > 0.95 and score.mean_error_m < 0.03


def test_a_recording_replayed_in_place_of_the_camera_is_tracked_frame_by_frame(tmp_path):
    """``Pipeline(replay=...)``: a recording of the simulated rig's frames (simulated_recording, as
    ``swarmtrack record --frames`` stores a camera's) fed by ``swarmtrack replay --restamp`` is
    tracked like the camera's frames: every frame, in order, stamped when it was replayed (the
    recording's capture times start at 0), with the rig the recording carries."""
    from swarmtrack_eval.pipeline import simulated_recording

    frames = 60
    recording = simulated_recording("paper_10", tmp_path / "paper_10.mcap", frames)
    started = time.time()
    with Pipeline("paper_10", tmp_path, max_frames=frames, speed=SPEED, replay=recording, **ROUTING) as run:
        run.wait_for_camera()
        tracks = dict(run.recorder.tracks)
        arrivals = dict(run.recorder.arrivals)
    assert run.camera.name == "replay" and run.camera.returncode == 0
    assert set(tracks) == set(range(frames)), f"frames without tracks: {sorted(set(range(frames)) - set(tracks))}"
    times = [tracks[seq].capture_time_s for seq in range(frames)]
    assert times == sorted(times) and times[0] > started
    assert 0.9 * (frames - 1) * 0.04 / SPEED < times[-1] - times[0] < 2 * (frames - 1) * 0.04 / SPEED  # paced
    assert all(0 < arrivals[seq] - tracks[seq].capture_time_s < 2.0 for seq in range(frames))  # latency from capture
    held = [t for t in tracks[frames - 1].tracks if t.status in ("confirmed", "lost")]
    assert len(held) == 10  # the ten drones (one may be hidden by another, coasting)
    assert len({t.id for seq in range(30, frames) for t in tracks[seq].tracks if t.status == "confirmed"}) <= 11
