"""The peer trackers, wired to the same recorded points as ours (evaluation only, never in services).

Every peer named in PEER_NAMES must build here: the evaluation environment installs the
``peers`` extra and requirements-nodeps.txt (see docs/evaluation.md).
"""

import numpy as np
import pytest

from swarmtrack_eval.evaluate import run_tracker, score_outputs
from swarmtrack_eval.peers import (PEER_NAMES, OursTracker, PointsFrame, TrackedFrame, available_peers,
                                   make_tracker)


def test_every_peer_is_available():
    usable, missing = available_peers()
    assert missing == {}
    assert usable == list(PEER_NAMES)


@pytest.mark.parametrize("name", PEER_NAMES)
def test_peer_tracks_separated_drones_without_identity_errors(recording, name):
    """Six drones on parallel lines 0.6 m apart: every tracker keeps each one under one id."""
    frames = [PointsFrame.from_message(recording.points[s]) for s in sorted(recording.points)]
    outputs, times = run_tracker(make_tracker(name, recording.fps), frames)
    assert times.shape == (len(frames),) and (times > 0).all()
    score = score_outputs(name, recording.truth, outputs, sorted(recording.points)[10:])
    assert score.mot.mota > 0.9, score.mot
    assert score.mot.idf1 > 0.9
    assert score.mot.id_switches == 0
    assert score.mean_error_m < 0.05


@pytest.mark.parametrize("name", ["bytetrack", "sort", "ocsort"])
def test_image_trackers_report_the_triangulated_point_of_their_box(recording, name):
    """A 2D tracker associates left boxes; the 3D position it reports is that box's stereo point."""
    tracker = make_tracker(name, recording.fps)
    for seq in sorted(recording.points)[:15]:
        frame = PointsFrame.from_message(recording.points[seq])
        out = tracker.update(frame)
    assert len(out.ids) == len(frame.positions)
    for position in out.positions:
        assert np.min(np.linalg.norm(frame.positions - position, axis=1)) == 0.0


@pytest.mark.parametrize("name", PEER_NAMES)
def test_peer_survives_an_empty_frame(recording, name):
    tracker = make_tracker(name, recording.fps)
    tracker.update(PointsFrame.from_message(recording.points[0]))
    empty = PointsFrame(seq=1, t=recording.points[1].capture_time_s, positions=np.zeros((0, 3)),
                        covariances=np.zeros((0, 3, 3)), scores=np.zeros(0), left_boxes=np.zeros((0, 4)),
                        right_boxes=np.zeros((0, 4)))
    out = tracker.update(empty)
    assert isinstance(out, TrackedFrame) and out.positions.shape == (len(out.ids), 3)


def test_points_frame_from_message(recording):
    msg = recording.points[5]
    frame = PointsFrame.from_message(msg)
    m = len(msg.points)
    assert frame.positions.shape == (m, 3) and frame.covariances.shape == (m, 3, 3)
    assert frame.left_boxes.shape == frame.right_boxes.shape == (m, 4)
    assert frame.t == msg.capture_time_s and frame.seq == 5
    assert frame.left_boxes[0].tolist() == list(msg.points[0].left_box)


def test_bad_names_are_rejected():
    with pytest.raises(ValueError, match="unknown tracker"):
        make_tracker("deepsort", 25.0)
    with pytest.raises(ValueError, match="unknown track statuses"):
        OursTracker(statuses=("confirmed", "dead"))
