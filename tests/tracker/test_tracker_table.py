"""The track table and the motion-model seam (pure logic, no I/O).

Guards: a per-track column declared once is carried by every table operation and by the saved
state, so a new per-track field is a one-line change; a motion model passed to Tracker3D does
every filter step and may keep columns of its own through births and deletions.
"""

import json

import numpy as np
import pytest

from swarmtrack_tracker.core import ConstantVelocity, Tracker3D, TrackerConfig, TrackerState, TrackTable
from swarmtrack_tracker.core.state import TRACK_COLUMNS, Column

# A further per-track column (as the class votes were added): one line beside the shipped columns.
WITH_VOTES = {**TRACK_COLUMNS, "shape_votes": Column((4,), fill=0.25)}


def test_a_new_column_survives_empty_extend_select_and_the_saved_state():
    tracks = TrackTable.empty(WITH_VOTES)
    assert len(tracks) == 0 and tracks.shape_votes.shape == (0, 4)
    votes = np.arange(12.0).reshape(3, 4)
    tracks = tracks.extend(3, ids=[1, 2, 3], shape_votes=votes)
    tracks = tracks.extend(2, ids=[4, 5])  # not given: its fill
    np.testing.assert_array_equal(tracks.shape_votes, np.vstack([votes, np.full((2, 4), 0.25)]))
    np.testing.assert_array_equal(tracks.hits, [1, 1, 1, 1, 1])  # the shipped columns' fills too
    kept = tracks.select(np.array([False, True, False, True, True]))
    np.testing.assert_array_equal(kept.ids, [2, 4, 5])
    np.testing.assert_array_equal(kept.shape_votes, [votes[1], [0.25] * 4, [0.25] * 4])

    state = TrackerState(last_t=1.0, next_id=6, tracks=kept.saved())
    data = json.loads(json.dumps(state.to_dict()))
    assert "shape_votes" in data and "nis" not in data  # saved, and not saved
    again = TrackerState.from_dict(data, WITH_VOTES)
    for name in again.tracks.columns:
        np.testing.assert_array_equal(getattr(again.tracks, name), getattr(kept, name), err_msg=name)


def test_extend_refuses_a_column_the_table_does_not_have():
    with pytest.raises(ValueError, match="shape_votes"):
        TrackTable.empty().extend(1, shape_votes=[[1.0, 0.0, 0.0, 0.0]])


class CountingModel(ConstantVelocity):
    """The shipped filter, counting each track's updates in a column of its own (saved, so the
    exported state shows it)."""

    columns = {"updates": Column(dtype=np.int64)}

    def update(self, tracks, rows, measured, measured_covs):
        super().update(tracks, rows, measured, measured_covs)
        tracks.updates[rows] += 1


def scene(frames=60, seed=3):
    """Six targets on parallel lines, each missed one frame in 7 once confirmed; the first gone
    from frame 40, a seventh appearing at frame 30."""
    rng = np.random.default_rng(seed)
    start = np.column_stack([np.zeros(6), 0.5 * np.arange(6), np.full(6, 3.0)])
    for frame in range(frames):
        truth = start + [0.02 * frame, 0.0, 0.0]
        truth = truth[((np.arange(6) != frame % 7) | (frame < 5)) & ((np.arange(6) > 0) | (frame < 40))]
        if frame >= 30:
            truth = np.vstack([truth, [2.0, 2.0, 3.0]])
        noise = rng.normal(0.0, 0.005, truth.shape)
        yield 0.04 * frame, truth + noise, np.tile(2.5e-5 * np.eye(3), (len(truth), 1, 1)), np.full(len(truth), 0.9)


def test_a_motion_model_with_a_column_of_its_own_plugs_in_and_keeps_it_through_births_and_deaths():
    config = TrackerConfig(max_lost_frames=3, lost_keep_max_std_m=None, lost_keep_max_frames=3)
    shipped, counting = Tracker3D(config), Tracker3D(config, motion_model=CountingModel)
    for t, positions, covariances, scores in scene():
        ours, theirs = shipped.update(t, positions, covariances, scores), counting.update(t, positions, covariances, scores)
        np.testing.assert_array_equal(theirs.ids, ours.ids)
        np.testing.assert_array_equal(theirs.positions, ours.positions)
        # Born with one hit and no update; each match adds one to both.
        np.testing.assert_array_equal(counting.export_state().tracks.updates, theirs.hits - 1)
    assert ours.ids.tolist() == [2, 3, 4, 5, 6, 7]  # the late target born, the first one's track ended


def test_a_motion_model_may_not_redefine_a_column_of_the_tracker():
    class Clashing(ConstantVelocity):
        columns = {"hits": Column()}

    with pytest.raises(ValueError, match="hits"):
        Tracker3D(motion_model=Clashing)


def test_the_motion_model_does_the_prediction():
    """A model that never moves a track (a random walk) in place of constant velocity."""

    class Stationary(ConstantVelocity):
        def predict(self, tracks, dt, noise_scales):
            tracks.state_covs = tracks.state_covs + 1e-4 * dt * np.eye(6)

    moved = {}
    for name, tracker in (("shipped", Tracker3D()), ("stationary", Tracker3D(motion_model=Stationary))):
        tracker.update(0.0, [[0.0, 0.0, 3.0]], [1e-4 * np.eye(3)], [0.9])
        measured = tracker.update(0.04, [[0.04, 0.0, 3.0]], [1e-4 * np.eye(3)], [0.9])
        coasted = tracker.update(0.08, np.empty((0, 3)), np.empty((0, 3, 3)), np.empty(0))
        assert coasted.predicted.all()
        moved[name] = float(coasted.positions[0, 0] - measured.positions[0, 0])
    assert moved["stationary"] == 0.0 and moved["shipped"] > 0.001


def test_a_track_takes_the_class_its_measurements_vote_for():
    """A track's class is the score-weighted vote of its measurements: a bird track stays a bird
    through a few frames read as drone, a track born on a misreading turns to its object's class,
    the share says how sure; association ignores the class (no track breaks on a misreading);
    without classes every track is a drone."""
    from swarmtrack_shared.schemas import DRONE_CLASS, class_id_of

    from swarmtrack_tracker.core import Tracker3D

    bird = class_id_of("bird")
    tracker = Tracker3D()
    positions = np.array([[0.0, 0.0, 3.0], [1.0, 0.0, 3.0]])
    covs = np.repeat(np.eye(3)[None] * 1e-4, 2, axis=0)
    scores = np.array([0.9, 0.9])
    # Track 1 a bird throughout but for three drone readings; track 2 born on a bird misreading.
    readings = [[bird, bird]] + [[bird, DRONE_CLASS]] * 9 + [[DRONE_CLASS, DRONE_CLASS]] * 3 + [[bird, DRONE_CLASS]] * 5
    for k, classes in enumerate(readings):
        snap = tracker.update(0.04 * k, positions, covs, scores, np.array(classes))
    assert snap.ids.tolist() == [1, 2]
    assert snap.class_ids.tolist() == [bird, DRONE_CLASS]
    assert 0.6 < snap.class_scores[0] < 1.0 and 0.8 < snap.class_scores[1] < 1.0
    plain = Tracker3D()
    for k in range(3):
        snap = plain.update(0.04 * k, positions, covs, scores)
    assert snap.class_ids.tolist() == [DRONE_CLASS, DRONE_CLASS] and snap.class_scores.tolist() == [1.0, 1.0]
    with pytest.raises(ValueError, match="class ids"):
        plain.update(1.0, positions, covs, scores, np.array([0, 9]))


def test_a_state_saved_before_the_class_votes_restores_its_tracks_as_drones():
    """An upgrade keeps the tracks: a saved state without class votes loads, its tracks drones."""
    from swarmtrack_tracker.core import Tracker3D
    from swarmtrack_tracker.core.state import TrackerState

    tracker = Tracker3D()
    positions, covs = np.array([[0.0, 0.0, 3.0]]), np.eye(3)[None] * 1e-4
    for k in range(3):
        tracker.update(0.04 * k, positions, covs, np.array([0.9]), np.array([2]))
    data = tracker.export_state().to_dict()
    assert "class_votes" in data
    del data["class_votes"]
    restored = Tracker3D()
    restored.restore_state(TrackerState.from_dict(data))
    snap = restored.update(0.2, positions, covs, np.array([0.9]))
    assert snap.ids.tolist() == [1] and snap.class_ids.tolist() == [0]
