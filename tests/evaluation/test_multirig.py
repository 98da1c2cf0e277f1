"""multirig.score_multirig on hand-made recordings: a clock offset injected into the fused view."""

import numpy as np
import pytest

from swarmtrack_eval.evaluate import Recording
from swarmtrack_eval.multirig import FusedOurs, score_multirig
from swarmtrack_shared import schemas
from swarmtrack_shared.rig import StereoRig

FPS = 25.0


def drones(t: float) -> np.ndarray:
    """Four drones crossing at 1.5 m/s, two along x and two along y."""
    return np.array([[-1.5 + 1.5 * t, 0.2, 0.0], [1.5 - 1.5 * t, -0.2, 0.3],
                     [0.2, -1.5 + 1.5 * t, -0.3], [-0.2, 1.5 - 1.5 * t, 0.1]])


def velocities() -> np.ndarray:
    return np.array([[1.5, 0, 0], [-1.5, 0, 0], [0, 1.5, 0], [0, -1.5, 0]], float)


def recording(rig: str, axis: int, frames: int, rng) -> Recording:
    """Rig ``rig``, looking along world ``axis`` (4 cm along it, 4 mm across), its points of
    every frame."""
    sigmas = np.full(3, 0.004)
    sigmas[axis] = 0.04
    cov = tuple(map(tuple, np.diag(sigmas**2)))
    truth, points = {}, {}
    for seq in range(frames):
        t = seq / FPS
        truth[seq] = schemas.TruthMsg(rig_id=rig, seq=seq, capture_time_s=t, drones=[
            schemas.TruthDrone(id=k + 1, position=tuple(p), velocity=tuple(v), box_left=(0, 0, 9, 9),
                               box_right=(0, 0, 9, 9), visible_left=1.0, visible_right=1.0)
            for k, (p, v) in enumerate(zip(drones(t), velocities()))])
        points[seq] = schemas.PointsMsg(rig_id=rig, seq=seq, capture_time_s=t, points=[
            schemas.Point3D(position=tuple(p), covariance=cov, score=0.9, disparity_px=30.0,
                            left_box=(0, 0, 9, 9), right_box=(0, 0, 9, 9))
            for p in drones(t) + rng.normal(0.0, sigmas, (4, 3))])
    return Recording(scenario="crossing", rig=StereoRig(rig_id=rig), fps=FPS, frames_sent=frames, truth=truth,
                     points=points, tracks={}, detected_seqs=frozenset(truth), truth_arrivals={})


def test_a_late_rig_is_fused_on_the_reference_clock_and_scored_against_the_same_truth():
    rng = np.random.default_rng(0)
    recs = {"rig0": recording("rig0", 1, 120, rng), "rig1": recording("rig1", 0, 120, rng)}
    corrected, as_sent = FusedOurs(), FusedOurs(config=FusedOurs().world.tracker.config.model_copy(
        update={"clock_correction_min_s": None}))
    result = score_multirig("crossing", recs, {"corrected": corrected, "as sent": as_sent}, rig_trackers={},
                            late_frames={"rig1": 2})
    assert corrected.world.corrections_s()["rig1"] == pytest.approx(2 / FPS, abs=0.015)
    assert as_sent.world.corrections_s() == {} and as_sent.world.clocks.offsets_s()["rig1"] == pytest.approx(
        2 / FPS, abs=0.015)
    # 80 ms at 1.5 m/s is 12 cm along each drone's path, the axis the other rig sees precisely.
    assert result.fused["as sent"].mean_error_m > 2.5 * result.fused["corrected"].mean_error_m, result.fused
    with pytest.raises(ValueError, match="rig7"):
        score_multirig("crossing", recs, {"x": FusedOurs()}, rig_trackers={}, late_frames={"rig7": 1})


def test_bench_fusion_coverage_counts_the_drone_frames_every_rig_missed(tmp_path):
    """Both rigs miss drone 4 on frames 60-64: those five drone-frames are covered only by its
    coasting track, with no rig's point near it; the rest by confirmed tracks."""
    import pickle
    import subprocess
    import sys
    from pathlib import Path

    rng = np.random.default_rng(1)
    recs = {"rig0": recording("rig0", 1, 100, rng), "rig1": recording("rig1", 0, 100, rng)}
    for rec in recs.values():
        for seq in range(60, 65):
            rec.points[seq] = rec.points[seq].model_copy(update={"points": rec.points[seq].points[:3]})
    path = tmp_path / "crossing.pkl"
    path.write_bytes(pickle.dumps({"scenario": "crossing", "backend": "classical", "recordings": recs}))
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, "benchmarks/bench_fusion.py", "coverage", str(path)], cwd=root,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "crossing (classical detector, 2 rigs): 360 drone-frames, 5 (1.4 %) without a confirmed track: " \
           "5 covered by a coasting track, 0 by none" in done.stdout, done.stdout
    assert "rigs with a point within 10 cm of the drone: 0: 5, 1: 0, 2: 0" in done.stdout, done.stdout
