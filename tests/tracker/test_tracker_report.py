"""Issue 12: the report policy for lost (coasting) tracks: kept, but published only while plausible."""

import numpy as np
import pytest
from swarmtrack_shared import schemas

from swarmtrack_tracker.core import Tracker3D, TrackerConfig, TrackStatus
from swarmtrack_tracker.core.messages import tracks_message
from swarmtrack_tracker.core.reference import FilterpyTracker3D

FRAME_DT = 0.04  # 25 fps
MEAS_VAR = 1e-4  # 1 cm 1-sigma per axis
# A calm filter (small fixed process noise): a hidden drone's lost track keeps a tight covariance.
CALM = {"accel_std": 0.3, "adaptive_accel_max_scale": None}


def measure(tracker, t, truth):
    truth = np.asarray(truth, float).reshape(-1, 3)
    count = truth.shape[0]
    return tracker.update(t, truth, np.broadcast_to(MEAS_VAR * np.eye(3), (count, 3, 3)), np.full(count, 0.9))


def hidden_then_moved(config: TrackerConfig, offset, hidden_frames: int = 10, tracker_type=Tracker3D):
    """A hovering drone at the origin measured 20 frames, unseen for ``hidden_frames`` frames,
    then measured at ``offset`` for 5 frames. Returns the tracker and every snapshot."""
    tracker = tracker_type(config)
    snapshots, t = [], 0.0
    for frame in range(20 + hidden_frames + 5):
        t = frame * FRAME_DT
        if frame < 20:
            snapshots.append(measure(tracker, t, [0.0, 0.0, 3.0]))
        elif frame < 20 + hidden_frames:
            snapshots.append(measure(tracker, t, np.empty((0, 3))))
        else:
            snapshots.append(measure(tracker, t, np.array([0.0, 0.0, 3.0]) + offset))
    return tracker, snapshots


def test_a_lost_track_is_published_only_while_its_prediction_is_plausible():
    """A lost track stays live for max_lost_frames but is reported only while its position's
    1-sigma radius is within report_lost_max_std_m: then it is held back (not in the TracksMsg),
    and when its drone comes back it is matched, with its id, and published again."""
    config = TrackerConfig(report_lost_max_std_m=0.05)
    _, snapshots = hidden_then_moved(config, np.zeros(3), hidden_frames=15)
    lost = snapshots[20:35]
    assert all(s.ids.tolist() == [1] and s.status.tolist() == [TrackStatus.LOST] for s in lost)
    std = [float(np.sqrt(np.trace(s.covariances[0]))) for s in lost]
    reported = [bool(s.reported[0]) for s in lost]
    assert reported == [r <= 0.05 for r in std]
    assert reported[0] and not reported[-1]  # published at first, held back later
    assert snapshots[35].ids.tolist() == [1] and snapshots[35].reported.tolist() == [True]
    assert snapshots[35].status.tolist() == [TrackStatus.CONFIRMED]

    held_back = next(s for s in lost if not s.reported[0])
    msg = schemas.PointsMsg(rig_id="rig0", seq=7, capture_time_s=held_back.t, points=[])
    assert tracks_message(held_back, msg, "tracker").tracks == []
    shown = tracks_message(lost[0], msg, "tracker").tracks
    assert [(tr.id, tr.status, tr.predicted) for tr in shown] == [(1, "lost", True)]


def test_report_policy_off_and_by_missed_frames():
    """report_lost_max_std_m=None publishes a lost track for all of max_lost_frames (the
    behaviour before issue 12); report_lost_frames bounds it by missed frames instead."""
    _, always = hidden_then_moved(TrackerConfig(report_lost_max_std_m=None), np.zeros(3), hidden_frames=15)
    assert all(s.reported.all() for s in always)
    _, by_frames = hidden_then_moved(TrackerConfig(report_lost_max_std_m=None, report_lost_frames=4),
                                     np.zeros(3), hidden_frames=15)
    assert [bool(s.reported[0]) for s in by_frames[20:35]] == [True] * 4 + [False] * 11


def test_default_report_policy_holds_back_a_long_coasting_track():
    """With the defaults a drone unseen for 25 frames (1 s) is held back before it is dropped."""
    _, snapshots = hidden_then_moved(TrackerConfig(), np.zeros(3), hidden_frames=24)
    lost = snapshots[20:44]
    assert all(s.ids.tolist() == [1] for s in lost)
    assert lost[0].reported[0] and not lost[-1].reported[0]


@pytest.mark.parametrize("offset, hidden", [((0.0, 0.0, 0.0), 10), ((0.05, 0.0, 0.0), 20),
                                            ((0.0, 0.6, 0.1), 20)])
def test_report_policy_matches_the_reference(offset, hidden):
    """The filterpy reference reports (and holds back) exactly the tracks Tracker3D does."""
    config = TrackerConfig(**CALM, report_lost_max_std_m=0.015, report_lost_frames=15)
    _, fast = hidden_then_moved(config, np.array(offset), hidden)
    _, slow = hidden_then_moved(config, np.array(offset), hidden, tracker_type=FilterpyTracker3D)
    for got, expected in zip(fast, slow):
        for name in ("ids", "status", "hits", "predicted", "det_index", "reported"):
            np.testing.assert_array_equal(getattr(got, name), getattr(expected, name), name)
        np.testing.assert_allclose(got.positions, expected.positions, rtol=0, atol=1e-9)
    assert any(not s.reported.all() for s in fast)


def frames_reported_after_refinds(refind_offset_m: float | None, config: TrackerConfig) -> int:
    """Six hovering drones 1 m apart; each is hidden for 4 frames and measured again
    ``refind_offset_m`` from where it was (twice over), so the swarm learns how far its lost
    tracks are found from their predictions. Then drone 0 is hidden for good: the number of
    frames its lost track is still published."""
    tracker = Tracker3D(config)
    home = np.array([[x, 0.0, 3.0] for x in range(6)], dtype=float)  # (6, 3)
    truth, frame = home.copy(), 0

    def step(visible):
        nonlocal frame
        frame += 1
        return measure(tracker, frame * FRAME_DT, truth[visible])

    for _ in range(20):
        step(np.ones(6, bool))
    for drone in list(range(6)) * 2:
        hidden = np.arange(6) != drone
        for _ in range(4):
            step(hidden)
        truth[drone, 0] += refind_offset_m or 0.0
        for _ in range(6):
            step(np.ones(6, bool))
    assert len(tracker.update(frame * FRAME_DT + 1e-3, truth, np.broadcast_to(MEAS_VAR * np.eye(3), (6, 3, 3)),
                              np.full(6, 0.9)).ids) == 6  # no re-find started a new track
    frame += 1
    reported = 0
    for _ in range(25):
        snapshot = step(np.arange(6) != 0)
        reported += int(snapshot.reported[snapshot.ids == 1].any())
    return reported


def test_the_report_bound_follows_how_far_the_swarm_s_lost_tracks_were_found():
    """Lost tracks found again right where predicted let the next lost track be published for
    longer than with no calibration; found 6 cm off (about four times their predicted spread),
    for fewer frames. CALM's fixed process noise keeps the offsets from changing the spread."""
    config = {**CALM, "report_lost_max_std_m": 0.03}
    uncalibrated = frames_reported_after_refinds(None, TrackerConfig(**config, report_calibration_weight=None))
    on_target = frames_reported_after_refinds(0.0, TrackerConfig(**config))
    off_target = frames_reported_after_refinds(0.06, TrackerConfig(**config))
    assert off_target < uncalibrated < on_target < 25
    assert frames_reported_after_refinds(0.06, TrackerConfig(**config, report_calibration_weight=None)) == uncalibrated
