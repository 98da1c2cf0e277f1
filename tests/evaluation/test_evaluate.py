"""Scoring a recorded run: the paper's metric, the MOT metrics, the noise floor, the peers' harness."""

import dataclasses

import numpy as np
import pytest

from conftest import scripted_recording
from swarmtrack_eval.evaluate import (box_stats, disparity_errors, noise_floor, score_outputs, score_run,
                                      tracks_frame)
from swarmtrack_eval.metrics import score_tracking
from swarmtrack_eval.peers import OursTracker
from swarmtrack_shared import schemas


def test_paper_metric_agrees_with_score_tracking(recording):
    """score_outputs' mean/std error, detection rate and false tracks equal metrics.score_tracking's."""
    seqs = sorted(recording.tracks)[10:]
    ours = score_outputs("x", recording.truth, {s: tracks_frame(m) for s, m in recording.tracks.items()}, seqs, 0.3)
    reference = score_tracking(recording.truth, recording.tracks, warmup_frames=10, gate_m=0.3)
    assert ours.frames == reference.frames == len(seqs)
    assert ours.mean_error_m == pytest.approx(reference.mean_error_m)
    assert ours.std_error_m == pytest.approx(reference.std_error_m)
    assert ours.detection_rate == pytest.approx(reference.detection_rate)
    assert ours.false_tracks_per_frame == pytest.approx(reference.false_tracks_per_frame)
    assert len(ours.per_frame["mean_error_m"]) == len(seqs)


def test_measured_disparity_noise_and_depth_floor(recording):
    """Box centres jittered by 0.25 px per view: sigma_d ~ sqrt(2) * 0.25 px, and the floor is
    Z^2 / (f B) * sigma_d at the drones' depth (3 m here)."""
    floor = noise_floor(recording.truth, recording.points, recording.rig)
    rig = recording.rig
    assert floor.pairs == sum(len(m.points) for m in recording.points.values())
    assert floor.disparity_sigma_px == pytest.approx(np.sqrt(2) * 0.25, rel=0.2)
    assert abs(floor.disparity_bias_px) < 0.1
    assert floor.rms_depth_m == pytest.approx(3.0, abs=0.05)
    assert floor.depth_sigma_m == pytest.approx(3.0**2 / (rig.fx * rig.baseline_m) * np.sqrt(2) * 0.25, rel=0.2)
    assert floor.nominal_depth_sigma_m == pytest.approx(float(rig.depth_sigma(3.0)), rel=0.03)


def test_noise_floor_grows_with_distance_squared():
    """The same pixel noise at 6 m instead of 3 m: four times the depth floor."""
    near = noise_floor(*_parts(scripted_recording(frames=30, distance_m=3.0)))
    far = noise_floor(*_parts(scripted_recording(frames=30, distance_m=6.0)))
    assert far.nominal_depth_sigma_m / near.nominal_depth_sigma_m == pytest.approx(4.0, rel=0.05)
    assert far.depth_sigma_m / near.depth_sigma_m == pytest.approx(4.0, rel=0.35)


def _parts(rec):
    return rec.truth, rec.points, rec.rig


def test_disparity_errors_pair_by_left_box_so_gross_depth_errors_are_measured(recording):
    """A right box shifted by 3 px (a 40 cm depth error at 3 m) is still paired and measured."""
    seq = 20
    msg = recording.points[seq]
    point = msg.points[0]
    shifted = point.model_copy(update={"disparity_px": point.disparity_px + 3.0})
    points = {seq: msg.model_copy(update={"points": [shifted, *msg.points[1:]]})}
    before, _ = disparity_errors({seq: recording.truth[seq]}, {seq: msg}, recording.rig)
    after, _ = disparity_errors({seq: recording.truth[seq]}, points, recording.rig)
    assert len(after) == len(before) == len(msg.points)
    assert np.sort(after - before)[::-1].tolist() == pytest.approx([3.0] + [0.0] * (len(msg.points) - 1))


def test_score_run_bus_equals_our_core_in_process(recording):
    """The harness feeds the recorded points to a fresh Tracker3D: it reproduces the published tracks."""
    score = score_run(recording, {"ours": OursTracker()}, warmup_frames=10)
    ours = score.trackers["ours"]
    assert score.frames_scored == len(recording.tracks) - 10
    assert ours.mot == score.bus.mot
    assert ours.mean_error_m == score.bus.mean_error_m
    assert ours.ms_per_frame > 0 and score.bus.ms_per_frame is None
    assert score.bus.mot.mota > 0.95 and score.bus.mot.idf1 > 0.95
    assert score.realtime_factor == pytest.approx(1.0)
    assert score.as_dict()["trackers"]["ours"]["mot"]["mota"] == ours.mot.mota


def test_frames_lost_on_the_way_are_counted_and_not_scored():
    """A frame no detector took (no points, no tracks) is counted as not detected, named with the
    reason it was announced dropped for, and left unscored."""
    rec = scripted_recording(frames=40)
    lost = 25
    rec = dataclasses.replace(
        rec, points={s: m for s, m in rec.points.items() if s != lost},
        tracks={s: m for s, m in rec.tracks.items() if s != lost}, detected_seqs=rec.detected_seqs - {lost},
        dropped={lost: "ack_timeout"})
    score = score_run(rec, {"ours": OursTracker()})
    assert (score.frames_sent, score.frames_detected, score.frames_tracked) == (40, 39, 39)
    assert score.frames_undetected == [lost] and score.dropped_by_reason == {"ack_timeout": 1}
    assert lost not in score.bus.per_frame["seq"]
    assert score.trackers["ours"].frames == score.bus.frames == 29


def test_score_run_needs_scorable_frames(recording):
    empty = dataclasses.replace(recording, tracks={})
    with pytest.raises(ValueError, match="no frame"):
        score_run(empty)


def test_tracks_frame_filters_statuses(recording):
    msg = recording.tracks[30]
    lost = msg.tracks[0].model_copy(update={"status": "lost"})
    msg = msg.model_copy(update={"tracks": [lost, *msg.tracks[1:]]})
    assert len(tracks_frame(msg).ids) == len(msg.tracks)
    assert lost.id not in tracks_frame(msg, ("confirmed",)).ids
    assert isinstance(msg, schemas.TracksMsg)


def test_box_stats():
    stats = box_stats(np.array([1.0, 2.0, 3.0, 4.0, 100.0]))
    assert (stats["q1"], stats["med"], stats["q3"], stats["n"]) == (2.0, 3.0, 4.0, 5)
    assert stats["whishi"] == 4.0  # 100 lies beyond q3 + 1.5 IQR: an outlier, not the whisker
    assert box_stats(np.zeros(0))["n"] == 0
