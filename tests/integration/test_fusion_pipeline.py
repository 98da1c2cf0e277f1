"""End to end with two rigs: each rig's camera, detector, triangulator and tracker in their own
processes, the fusion joining them, the API serving the world view; one rig cut off mid-run (its
triangulator killed, so its liveliness token goes) and brought back."""

import os
import signal

import httpx
import pytest

from swarmtrack_camera.sim import load_scenario
from swarmtrack_eval.evaluate import score_outputs, tracks_frame
from swarmtrack_eval.multirig import union_truth
from swarmtrack_eval.multirig_pipeline import MultiRigPipeline
from swarmtrack_shared.bus import wait_for

pytestmark = pytest.mark.integration
SCENARIO, FRAMES, SPEED = "crisscross_2rigs", 150, 0.5
KILL_AT, BACK_AT = 50, 90  # frames: rig1's link to the world (its triangulator) is gone in between


def test_two_rigs_give_one_world_track_per_drone_that_outlives_a_rig(tmp_path):
    fps = load_scenario(SCENARIO).fps
    # Lossless cameras wait for their detectors: on a loaded machine one rig's points of an instant
    # may come seconds after the other's, and the fusion waits for them.
    with MultiRigPipeline(SCENARIO, tmp_path, max_frames=FRAMES, backend={"type": "classical"}, speed=SPEED,
                          with_api=True, fusion_extra={"max_wait_s": 10.0}) as run:
        def reached(frame: int) -> bool:
            last = max((m.capture_time_s for m in list(run.world.tracks.values())), default=0.0)
            return last >= run.epoch_s + frame / fps - 1e-3

        assert wait_for(lambda: reached(KILL_AT), 180.0, 0.02), run.logs()
        triangulator = run.process("triangulator-rig1")
        os.kill(triangulator.pid, signal.SIGKILL)
        assert wait_for(lambda: reached(BACK_AT), 120.0, 0.02), run.logs()
        triangulator.start()  # rig1 is back
        run.wait_for_cameras()
        tracks = httpx.get(f"{run.api_url}/api/v1/tracks", params={"rig": "world"}, timeout=10).json()
        rigs = httpx.get(f"{run.api_url}/api/v1/rigs", timeout=10)
        world = dict(run.world.tracks)
        truths = {rig: dict(run.recorders[rig].truth) for rig in run.rigs}
        per_rig = {rig: dict(run.recorders[rig].tracks) for rig in run.rigs}
        rig1_points = sorted(run.recorders["rig1"].points)
        assert all(p.running() for p in run.processes if not p.name.startswith("camera")), run.logs()
    # World frames keyed by frame index, as the rigs' truth is (seq = capture time in ms).
    by_frame = {round((m.capture_time_s - run.epoch_s) * fps): m for m in world.values()}
    truth = union_truth(truths)
    frames = sorted(k for k in by_frame if k >= 15 and k in truth)
    assert len(frames) >= 0.9 * (FRAMES - 15), len(frames)
    fused = score_outputs("fused", truth, {k: tracks_frame(m) for k, m in by_frame.items()}, frames)
    print(f"\n[fusion, 2 rigs, rig1 cut off at frame {KILL_AT}, back at {BACK_AT}] detection rate "
          f"{fused.detection_rate:.3f}, MOTA {fused.mot.mota:.3f}, IDF1 {fused.mot.idf1:.3f}, "
          f"switches {fused.mot.id_switches}, mean 3D error {fused.mean_error_m * 100:.2f} cm, "
          f"false tracks/frame {fused.false_tracks_per_frame:.2f}")
    assert fused.detection_rate > 0.95
    assert fused.mot.idf1 > 0.9 and fused.mot.id_switches <= 3  # one identity per drone, through the outage
    assert fused.false_tracks_per_frame < 0.3  # the rig back: no duplicates
    # rig1 was really gone, and really back.
    assert any(KILL_AT + 5 < k < BACK_AT for k in range(FRAMES) if k not in rig1_points) and rig1_points[-1] > BACK_AT + 20
    # Where both rigs see a drone the fused position is better than rig0's alone.
    both = [k for k in frames if k < KILL_AT]
    alone = score_outputs("rig0", truths["rig0"], {s: tracks_frame(m) for s, m in per_rig["rig0"].items()}, both)
    together = score_outputs("fused", truth, {k: tracks_frame(m) for k, m in by_frame.items()}, both)
    assert together.mean_error_m < alone.mean_error_m, (together.mean_error_m, alone.mean_error_m)
    # The API serves the world view like a rig's.
    held = [t for t in tracks["data"] if t["status"] in ("confirmed", "lost")]
    assert 9 <= len(held) <= 11 and {t["rig_id"] for t in held} == {"world"}, tracks
    assert rigs.status_code == 200 and "world" in rigs.text
