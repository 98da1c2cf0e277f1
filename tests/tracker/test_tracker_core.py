"""Tracker3D behaviour: identities through crossings, occlusions and score bands; API guards."""

import numpy as np
import pydantic
import pytest
from scipy.spatial import cKDTree

from swarmtrack_tracker.core import Tracker3D, TrackerConfig, TrackStatus
from swarmtrack_tracker.core.reference import FilterpyTracker3D

FRAME_DT = 0.04  # 25 fps
NOISE_STD = np.array([0.01, 0.01, 0.02])  # measurement 1-sigma per axis, m


def detections(rng, truth, scores=None):
    """Noisy measurements of truth (K, 3) in shuffled row order.

    Returns positions (K, 3), covariances (K, 3, 3), scores (K,) and target_of_row (K,).
    """
    count = truth.shape[0]
    order = rng.permutation(count)
    positions = truth[order] + rng.normal(0.0, NOISE_STD, (count, 3))
    covariances = np.tile(np.diag(NOISE_STD**2), (count, 1, 1))
    scores = np.full(count, 0.9) if scores is None else np.asarray(scores, dtype=float)[order]
    return positions, covariances, scores, order


def id_of_target(snapshot, target_of_row):
    """{target: track id} for every track that was matched to a measurement this frame."""
    rows = snapshot.det_index
    return {int(target_of_row[row]): int(track_id)
            for track_id, row in zip(snapshot.ids, rows) if row >= 0}


def track_of(snapshot, track_id):
    """Index of track_id in the snapshot, or None if it is not live."""
    where = np.flatnonzero(snapshot.ids == track_id)
    return int(where[0]) if where.size else None


def constant_velocity_targets(rng, count, spacing, speed):
    """Targets on a grid (no two closer than spacing) moving at constant velocity."""
    side = int(np.ceil(count ** (1 / 3)))
    grid = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    starts = grid[rng.permutation(grid.shape[0])[:count]] * spacing
    directions = rng.normal(size=(count, 3))
    velocities = speed * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    return starts.astype(float), velocities


@pytest.mark.parametrize("seed", range(3))
def test_crossing_targets_keep_their_ids(seed):
    """Three targets at 1 m/s from directions 120 degrees apart pass through one point, 10 cm
    apart along the noisiest axis (5 sigma of the 2 cm noise there): every confirmed match of
    a target uses the same id from its second frame to the end, and no other track is ever
    confirmed. (A rare true measurement outside the 99.9% gate may start a tentative track for
    a frame; that is not an identity change.)"""
    rng = np.random.default_rng(seed)
    angles = np.deg2rad([0.0, 120.0, 240.0])
    velocities = np.stack([np.cos(angles), np.sin(angles), np.zeros(3)], axis=1)  # (3, 3)
    offsets = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.1], [0.0, 0.0, -0.1]])
    tracker = Tracker3D()
    ids_seen = {k: set() for k in range(3)}
    for frame in range(50):
        t = frame * FRAME_DT
        truth = offsets + velocities * (t - 1.0)  # closest together at t = 1 s (frame 25)
        positions, covs, scores, target_of_row = detections(rng, truth)
        snapshot = tracker.update(t, positions, covs, scores)
        if frame == 0:
            continue
        confirmed = snapshot.status == TrackStatus.CONFIRMED
        assert set(snapshot.ids[confirmed].tolist()) <= {1, 2, 3}
        assert {1, 2, 3} <= set(snapshot.ids.tolist())
        for k in np.flatnonzero(confirmed & (snapshot.det_index >= 0)):
            ids_seen[int(target_of_row[snapshot.det_index[k]])].add(int(snapshot.ids[k]))
    assert all(len(ids) == 1 for ids in ids_seen.values())
    assert set.union(*ids_seen.values()) == {1, 2, 3}


def run_occlusion(gap, hidden_from=20, frames=70, seed=3, config=None, speed=0.8):
    """Four targets 1 m apart at constant velocity (m/s); target 0 has no detections for `gap`
    frames starting at frame `hidden_from`. Returns the per-frame snapshots, truths and
    target->id maps."""
    rng = np.random.default_rng(seed)
    starts, velocities = constant_velocity_targets(rng, 4, spacing=1.0, speed=speed)
    tracker = Tracker3D(config)
    history = []
    for frame in range(frames):
        t = frame * FRAME_DT
        truth = starts + velocities * t
        visible = np.arange(4)
        if hidden_from <= frame < hidden_from + gap:
            visible = visible[1:]
        positions, covs, scores, rows = detections(rng, truth[visible])
        snapshot = tracker.update(t, positions, covs, scores)
        history.append((snapshot, truth, id_of_target(snapshot, visible[rows])))
    return history


@pytest.mark.parametrize("gap", [5, 12, 20, 25])
def test_occluded_target_is_coasted_and_recovered_with_the_same_id(gap):
    """While hidden (up to max_lost_frames = 25 frames) the track is LOST, predicted, within
    one drone size (0.3 m) of the truth and inside its own 99.9% covariance ellipsoid; when
    seen again it is CONFIRMED with the same id. The defaults damp a lost track's velocity
    (half-life 0.5 s), so a target that flies on at 0.8 m/s outruns its prediction beyond
    about 12 frames; the longer gaps check plain constant-velocity coasting."""
    hidden_from = 20
    config = TrackerConfig() if gap <= 12 else TrackerConfig(coast_velocity_half_life_s=None)
    history = run_occlusion(gap, hidden_from, config=config)
    original_id = history[hidden_from - 1][2][0]
    for frame in range(hidden_from, hidden_from + gap):
        snapshot, truth, _ = history[frame]
        k = track_of(snapshot, original_id)
        assert k is not None
        assert snapshot.status[k] == TrackStatus.LOST and snapshot.predicted[k]
        assert snapshot.det_index[k] == -1
        error = truth[0] - snapshot.positions[k]
        assert np.linalg.norm(error) < 0.3  # one drone size, after up to 1 s of coasting
        assert error @ np.linalg.solve(snapshot.covariances[k], error) < 16.27
    for snapshot, _, ids in history[hidden_from + gap:]:
        assert ids[0] == original_id
        assert snapshot.status[track_of(snapshot, original_id)] == TrackStatus.CONFIRMED
    assert len(history[-1][0]) == 4


@pytest.mark.parametrize("gap", [26, 35])
@pytest.mark.parametrize("config", [TrackerConfig(lost_keep_max_std_m=None), TrackerConfig(lost_keep_max_std_m=0.05)],
                         ids=["paper", "implausible"])
def test_target_missing_longer_than_max_lost_frames_gets_a_new_id(gap, config):
    """After more than 25 missed frames the track is deleted (the paper's rule, or a
    prediction wider than lost_keep_max_std_m); the reappearing target starts a new track
    with a fresh, larger id, and the other targets are untouched."""
    hidden_from = 20
    history = run_occlusion(gap, hidden_from, config=config)
    original_ids = history[hidden_from - 1][2]
    deleted_at = hidden_from + 25  # 26th missed frame
    assert track_of(history[deleted_at - 1][0], original_ids[0]) is not None
    for snapshot, _, _ in history[deleted_at:]:
        assert track_of(snapshot, original_ids[0]) is None
    snapshot, _, ids = history[hidden_from + gap]
    assert ids[0] > max(original_ids.values())
    assert snapshot.status[track_of(snapshot, ids[0])] == TrackStatus.TENTATIVE
    final_snapshot, _, final_ids = history[-1]
    assert final_ids == {**original_ids, 0: ids[0]}
    assert np.all(final_snapshot.status == TrackStatus.CONFIRMED)


def test_a_lost_track_still_plausible_is_kept_past_max_lost_frames_and_keeps_its_id():
    """A slow target (0.1 m/s) hidden for 30 frames: its track's prediction stays within
    lost_keep_max_std_m (its radius grows about 1 cm a frame here), so it is kept past
    max_lost_frames (LOST, not published once its radius passes the report bound) and
    confirmed again with its id. With the paper's rule alone (lost_keep_max_std_m None) the
    same run ends the track and the target gets a new id."""
    hidden_from, gap = 20, 30
    kept = run_occlusion(gap, hidden_from, frames=80, speed=0.1)
    original_id = kept[hidden_from - 1][2][0]
    for snapshot, _, _ in kept[hidden_from + 25:hidden_from + gap]:
        k = track_of(snapshot, original_id)
        assert k is not None and snapshot.status[k] == TrackStatus.LOST
    assert all(ids[0] == original_id for _, _, ids in kept[hidden_from + gap:])
    ended = run_occlusion(gap, hidden_from, frames=80, speed=0.1, config=TrackerConfig(lost_keep_max_std_m=None))
    assert track_of(ended[hidden_from + 25][0], original_id) is None
    assert ended[-1][2][0] != original_id


def test_no_lost_track_is_kept_past_lost_keep_max_frames():
    """Hidden for 60 frames, the slow target's track is still plausible (a third of the
    default accel_std keeps its radius small) but ends after lost_keep_max_frames (50)
    missed frames."""
    hidden_from = 20
    history = run_occlusion(60, hidden_from, frames=85, speed=0.1, config=TrackerConfig(accel_std=1.0))
    original_id = history[hidden_from - 1][2][0]
    assert track_of(history[hidden_from + 49][0], original_id) is not None  # 50 missed frames
    assert track_of(history[hidden_from + 50][0], original_id) is None
    assert history[-1][2][0] > original_id


def single_target_run(tracker, scores, start_frame=0):
    """Feed one target at constant velocity with the given per-frame scores (None = no
    detection); returns the snapshots."""
    rng = np.random.default_rng(5)
    snapshots = []
    for i, score in enumerate(scores):
        t = (start_frame + i) * FRAME_DT
        truth = np.array([[0.5 * t, -0.2 * t, 1.0]])
        if score is None:
            snapshots.append(tracker.update(t, np.empty((0, 3)), np.empty((0, 3, 3)),
                                            np.empty(0)))
        else:
            positions, covs, _, _ = detections(rng, truth)
            snapshots.append(tracker.update(t, positions, covs, [score]))
    return snapshots


def test_low_score_detections_keep_a_confirmed_track_alive():
    """After confirmation, 40 frames of only 0.1-0.59 detections (longer than max_lost_frames)
    keep the same track CONFIRMED and measured, never lost."""
    scores = [0.9] * 5 + list(np.linspace(0.1, 0.59, 40))
    snapshots = single_target_run(Tracker3D(), scores)
    for snapshot in snapshots[1:]:
        assert snapshot.ids.tolist() == [1]
        assert snapshot.status.tolist() == [TrackStatus.CONFIRMED]
        assert snapshot.det_index.tolist() == [0] and not snapshot.predicted[0]
    assert snapshots[-1].hits[0] == len(scores)


def test_low_score_detections_do_not_revive_a_lost_track():
    """Stage 2 only serves confirmed tracks: a LOST track stays lost under 0.3 detections and
    is recovered, same id, by a high-score one."""
    snapshots = single_target_run(Tracker3D(), [0.9] * 5 + [None] * 3 + [0.3] * 4 + [0.9])
    for snapshot in snapshots[5:12]:
        assert snapshot.status.tolist() == [TrackStatus.LOST] and snapshot.predicted[0]
    assert snapshots[-1].ids.tolist() == [1]
    assert snapshots[-1].status.tolist() == [TrackStatus.CONFIRMED]


@pytest.mark.parametrize("score", [0.1, 0.3, 0.59, 0.6, 0.65, 0.699])
def test_detections_below_new_track_score_never_start_a_track(score):
    """Repeated detections scored under new_track_score (0.7) start no track."""
    snapshots = single_target_run(Tracker3D(), [score] * 10)
    assert all(len(snapshot) == 0 for snapshot in snapshots)


def test_detection_at_new_track_score_starts_a_tentative_track_confirmed_next_frame():
    """A 0.7 detection starts track 1 (tentative, age 0, one hit); the next match confirms it
    (min_hits = 2); a 0.65 follow-up is a high detection and also matches."""
    snapshots = single_target_run(Tracker3D(), [0.7, 0.65, 0.65])
    first, second, third = snapshots
    assert first.ids.tolist() == [1] and first.status.tolist() == [TrackStatus.TENTATIVE]
    assert first.ages.tolist() == [0] and first.hits.tolist() == [1]
    assert first.det_index.tolist() == [0] and not first.predicted[0]
    assert second.status.tolist() == [TrackStatus.CONFIRMED] and second.hits.tolist() == [2]
    assert third.ages.tolist() == [2] and third.last_seen[0] == pytest.approx(2 * FRAME_DT)


def test_unmatched_tentative_track_is_removed():
    """A tentative track that misses its second frame is deleted, not kept as lost."""
    snapshots = single_target_run(Tracker3D(), [0.9, None, None])
    assert len(snapshots[0]) == 1 and len(snapshots[1]) == 0 and len(snapshots[2]) == 0


def test_scores_below_low_score_are_ignored():
    """Detections under 0.1 neither update a confirmed track (it turns LOST) nor start one."""
    snapshots = single_target_run(Tracker3D(), [0.9] * 4 + [0.05] * 3)
    for snapshot in snapshots[4:]:
        assert snapshot.status.tolist() == [TrackStatus.LOST]
        assert snapshot.det_index.tolist() == [-1]


def separated_targets(rng, count, spacing, speed, frames, min_separation):
    """Constant-velocity targets that stay at least min_separation apart for `frames` frames:
    random grid starts and directions, redrawing the velocities of any pair that gets closer
    (a closer pass would be a physically ambiguous crossing, not a tracker error)."""
    starts, velocities = constant_velocity_targets(rng, count, spacing, speed)
    times = np.arange(frames) * FRAME_DT
    for _ in range(100):
        too_close = set()
        for t in times:
            too_close |= cKDTree(starts + velocities * t).query_pairs(min_separation)
        if not too_close:
            return starts, velocities
        redraw = np.unique(np.array(sorted(too_close)).ravel())
        directions = rng.normal(size=(redraw.size, 3))
        velocities[redraw] = speed * directions / np.linalg.norm(directions, axis=1,
                                                                 keepdims=True)
    raise RuntimeError("could not separate the targets")


def run_many_targets(config, num_targets=500, frames=50):
    """num_targets targets (0.5 m grid, 1 m/s in random directions, never closer than 15 cm,
    noise 1-2 cm). Returns per-frame snapshots and {target: set of ids it was matched to},
    and the number of target-frames in which a target's measurement was not matched to it."""
    rng = np.random.default_rng(8)
    starts, velocities = separated_targets(rng, num_targets, spacing=0.5, speed=1.0,
                                           frames=frames, min_separation=0.15)
    tracker = Tracker3D(config)
    snapshots, ids_of_target, missed = [], {k: set() for k in range(num_targets)}, 0
    for frame in range(frames):
        positions, covs, scores, rows = detections(rng, starts + velocities * frame * FRAME_DT)
        snapshot = tracker.update(frame * FRAME_DT, positions, covs, scores)
        matched = id_of_target(snapshot, rows)
        for target, track_id in matched.items():
            if track_id <= num_targets:  # ids beyond that are fresh tracks for missed matches
                ids_of_target[target].add(track_id)
        missed += sum(1 for track_id in matched.values() if track_id > num_targets)
        snapshots.append(snapshot)
    return snapshots, ids_of_target, missed


def test_many_targets_all_confirmed_without_id_switches():
    """500 targets for 50 frames: from the second frame every target has a confirmed track
    matched to it, and each keeps one id throughout. The gate is widened to the 1 - 1e-6
    chi-square quantile (30.66) because 25,000 gate tests at 99.9% would, by design, miss about
    25 true measurements; the default gate is covered by the next test."""
    snapshots, ids_of_target, missed = run_many_targets(TrackerConfig(gate=30.66))
    assert missed == 0
    assert all(len(ids) == 1 for ids in ids_of_target.values())
    assert sorted(set.union(*ids_of_target.values())) == list(range(1, 501))
    for snapshot in snapshots[1:]:
        assert len(snapshot) == 500 and np.all(snapshot.status == TrackStatus.CONFIRMED)


def test_many_targets_default_gate_has_no_id_switches():
    """With the default 99.9% gate an occasional true measurement falls outside the gate (the
    track coasts one frame, a spurious tentative track appears and dies); that must stay rare
    (< 0.5% of target-frames, 0.1% expected) and must never switch an id."""
    snapshots, ids_of_target, missed = run_many_targets(TrackerConfig())
    assert missed < 0.005 * 500 * 50
    assert all(len(ids) == 1 for ids in ids_of_target.values())
    original_ids = set(range(1, 501))
    assert all(original_ids <= set(snapshot.ids.tolist()) for snapshot in snapshots)


@pytest.mark.parametrize("overrides", [{}, {"robust_update_nis": 3.0}], ids=["default", "robust_update"])
def test_matches_the_filterpy_reference_tracker_on_a_messy_scene(overrides):
    """Batched tracker == per-track filterpy tracker with dense association, field by field,
    on a dense scene with jittered frame times, 10% misses, clutter, mixed scores and
    occlusions; also with the robust update (a low limit, so that many points are weighted)."""
    rng = np.random.default_rng(21)
    num_targets = 40
    starts = rng.uniform(-1.0, 1.0, (num_targets, 3))
    velocities = rng.normal(0.0, 0.5, (num_targets, 3))
    config = TrackerConfig(**overrides)
    fast, reference, default = Tracker3D(config), FilterpyTracker3D(config), Tracker3D()
    t = 0.0
    saw_lost = saw_low_match = saw_held_back = differs_from_default = False
    for frame in range(80):
        t += FRAME_DT * rng.uniform(0.8, 1.2)
        visible = rng.random(num_targets) > 0.1
        if 30 <= frame < 45:
            visible[:3] = False
        truth = starts[visible] + velocities[visible] * t
        clutter = rng.uniform(-1.5, 1.5, (3, 3))
        scores = np.concatenate([rng.uniform(0.05, 1.0, truth.shape[0]),
                                 rng.uniform(0.6, 1.0, 3)])
        positions, covs, scores, _ = detections(rng, np.concatenate([truth, clutter]), scores)
        got = fast.update(t, positions, covs, scores)
        expected = reference.update(t, positions, covs, scores)
        plain = default.update(t, positions, covs, scores)
        differs_from_default |= (plain.positions.shape != got.positions.shape
                                 or not np.allclose(plain.positions, got.positions, rtol=0, atol=1e-9))
        for name in ("ids", "status", "ages", "hits", "last_seen", "predicted", "det_index",
                     "reported"):
            np.testing.assert_array_equal(getattr(got, name), getattr(expected, name), name)
        for name in ("positions", "velocities", "covariances"):
            np.testing.assert_allclose(getattr(got, name), getattr(expected, name), rtol=0,
                                       atol=1e-9, err_msg=name)
        saw_lost |= bool(np.any(got.status == TrackStatus.LOST))
        saw_held_back |= bool(np.any(~got.reported))
        matched = got.det_index[got.det_index >= 0]
        saw_low_match |= bool(np.any(scores[matched] < 0.6))
    assert saw_lost and saw_low_match and saw_held_back
    assert differs_from_default == bool(overrides)


def test_timestamps_must_increase():
    """A repeated or earlier timestamp raises ValueError naming the two times."""
    tracker = Tracker3D()
    empty = (np.empty((0, 3)), np.empty((0, 3, 3)), np.empty(0))
    tracker.update(1.0, *empty)
    with pytest.raises(ValueError, match="timestamps must increase"):
        tracker.update(1.0, *empty)
    with pytest.raises(ValueError, match="after t=1.0"):
        tracker.update(0.5, *empty)
    with pytest.raises(ValueError, match="finite"):
        tracker.update(float("nan"), *empty)


def test_empty_frames_coast_tracks_and_accept_plain_lists():
    """M == 0 (arrays or empty lists) is a normal frame: confirmed tracks go LOST and are
    predicted along their velocity."""
    tracker = Tracker3D()
    snapshots = single_target_run(tracker, [0.9] * 10)
    snapshot = tracker.update(10 * FRAME_DT, [], [], [])
    assert snapshot.status.tolist() == [TrackStatus.LOST] and snapshot.predicted[0]
    step = snapshot.positions[0] - snapshots[-1].positions[0]
    np.testing.assert_allclose(step, snapshots[-1].velocities[0] * FRAME_DT, atol=1e-12)
    assert len(Tracker3D().update(0.0, [], [], [])) == 0


def test_gap_longer_than_max_dt_ends_all_tracks():
    """A stall longer than max_dt drops every track; the next detections start new ids."""
    tracker = Tracker3D(TrackerConfig(max_dt=0.5))
    single_target_run(tracker, [0.9] * 3)
    snapshot = single_target_run(tracker, [0.9], start_frame=100)[0]
    assert snapshot.ids.tolist() == [2]
    assert snapshot.status.tolist() == [TrackStatus.TENTATIVE]


@pytest.mark.parametrize("kwargs, field", [
    ({"high_score": 1.5}, "high_score"),
    ({"max_lost_frames": -1}, "max_lost_frames"),
    ({"gate": 0.0}, "gate"),
    ({"accel_std": float("inf")}, "accel_std"),
    ({"min_hits": 0}, "min_hits"),
    ({"low_score": 0.65}, "low_score"),
    ({"new_track_score": 0.5}, "new_track_score"),
    ({"gating": 9.0}, "gating"),
    ({"max_lost_frames": 60}, "lost_keep_max_frames"),
    ({"lost_keep_max_std_m": 0.0}, "lost_keep_max_std_m"),
])
def test_config_validation_errors_name_the_field(kwargs, field):
    """Out-of-range values, misordered thresholds and unknown keys are rejected by name."""
    with pytest.raises(pydantic.ValidationError, match=field):
        TrackerConfig(**kwargs)


@pytest.mark.parametrize("positions, covariances, scores, message", [
    (np.zeros((2, 2)), np.tile(np.eye(3), (2, 1, 1)), np.ones(2), "positions"),
    (np.zeros((2, 3)), np.tile(np.eye(3), (3, 1, 1)), np.ones(2), "covariances"),
    (np.zeros((2, 3)), np.tile(np.eye(3), (2, 1, 1)), np.ones(3), "scores"),
    (np.full((1, 3), np.nan), np.eye(3)[None], np.ones(1), "finite"),
    (np.zeros((1, 3)), np.diag([1.0, 1.0, -1.0])[None], np.ones(1), "positive definite"),
    (np.zeros((1, 3)), np.array([[[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]]]), np.ones(1),
     "symmetric"),
])
def test_malformed_detections_raise(positions, covariances, scores, message):
    """Wrong shapes, non-finite values and invalid covariances raise ValueError."""
    with pytest.raises(ValueError, match=message):
        Tracker3D().update(0.0, positions, covariances, scores)


# ---- bounded coasting (issue 12) ------------------------------------------------------------
def fast_target_then_gone(config, speed=2.9, seen_frames=30, frames=60):
    """One target flying straight at ``speed`` m/s, seen for ``seen_frames`` frames, then never
    again; returns the snapshots and its last true position."""
    tracker = Tracker3D(config)
    rng = np.random.default_rng(3)
    snapshots, last_truth = [], None
    for frame in range(frames):
        t = frame * FRAME_DT
        if frame < seen_frames:
            last_truth = np.array([[speed * t - 1.0, 0.0, 0.5]])
            positions, covs, scores, _ = detections(rng, last_truth)
        else:
            positions, covs, scores = np.empty((0, 3)), np.empty((0, 3, 3)), np.empty(0)
        snapshots.append(tracker.update(t, positions, covs, scores))
    return snapshots, last_truth[0]


def test_a_lost_track_never_coasts_far_from_its_last_measurement():
    """Regression: a lost track's constant-velocity prediction flew on for max_lost_frames
    (8.7 m away from the swarm at 2.9 m/s was seen). Every published lost track now stays
    within max_coast_distance_m of where it was last measured, and one that would stray
    farther ends before max_lost_frames."""
    config = TrackerConfig(max_coast_distance_m=1.0)
    snapshots, last_truth = fast_target_then_gone(config)
    lost = [s for s in snapshots[30:] if len(s)]
    assert lost, "the track is coasted for a while"
    for snapshot in lost:
        assert np.all(snapshot.status == TrackStatus.LOST)
        assert np.linalg.norm(snapshot.positions[0] - last_truth) < config.max_coast_distance_m + 0.1
    undamped = TrackerConfig(coast_velocity_half_life_s=None, max_coast_distance_m=1.0)
    snapshots, _ = fast_target_then_gone(undamped)
    alive = [len(s) for s in snapshots[30:]]
    assert 0 in alive[:config.max_lost_frames], "strayed 1 m in 9 frames: ended early"


def test_default_coasting_is_bounded_in_space():
    """Regression for the 8.7 m excursion: with the defaults (velocity half-life 0.5 s) a track
    lost at 2.9 m/s coasts at most 2.9 * 0.5 / ln 2 = 2.1 m, not 25 frames * 0.116 m = 2.9 m."""
    snapshots, last_truth = fast_target_then_gone(TrackerConfig())
    farthest = max(np.linalg.norm(s.positions[0] - last_truth) for s in snapshots[30:] if len(s))
    assert farthest < 2.9 * 0.5 / np.log(2)


def test_a_lost_tracks_velocity_halves_every_half_life():
    """While lost, the velocity decays by 0.5 ** (dt / coast_velocity_half_life_s) a frame, so
    the coasted path is bounded (speed * half_life / ln 2 at most)."""
    config = TrackerConfig(max_coast_distance_m=None, coast_velocity_half_life_s=0.48)
    snapshots, _ = fast_target_then_gone(config, speed=1.0)
    speed_at_loss = np.linalg.norm(snapshots[30].velocities[0])
    half_life_frames = round(config.coast_velocity_half_life_s / FRAME_DT)
    later = np.linalg.norm(snapshots[30 + half_life_frames].velocities[0])
    assert later == pytest.approx(speed_at_loss / 2, rel=0.01)
    path = np.linalg.norm(snapshots[29 + config.max_lost_frames].positions[0]
                          - snapshots[30].positions[0])
    assert path < speed_at_loss * config.coast_velocity_half_life_s / np.log(2)


def test_a_lost_track_leaving_the_coast_volume_ends():
    """With coast_volume set, a lost track whose prediction leaves the box ends at once."""
    config = TrackerConfig(coast_volume=((-1.0, -1.0, -1.0), (0.2, 1.0, 1.0)),
                           coast_velocity_half_life_s=None, max_coast_distance_m=None)
    snapshots, _ = fast_target_then_gone(config, speed=1.0, seen_frames=25)
    # Last measured near x = -0.04; the prediction crosses x = 0.2 after about 6 frames.
    alive = [len(s) for s in snapshots[25:]]
    assert alive[:3] == [1, 1, 1] and 0 in alive[:10]
    assert all(np.all(s.positions[:, 0] <= 0.2) for s in snapshots)


def test_coast_volume_must_be_ordered():
    with pytest.raises(pydantic.ValidationError, match="coast_volume"):
        TrackerConfig(coast_volume=((1.0, 0.0, 0.0), (0.0, 1.0, 1.0)))


def circling_drones(tracker: Tracker3D, speed_mps: float, radius_m: float, frames: int = 150) -> set[int]:
    """Two drones circling 1 m apart (centripetal acceleration speed^2 / radius), measured to
    1 cm: the ids the tracker gave them."""
    rng = np.random.default_rng(4)
    ids: set[int] = set()
    for frame in range(frames):
        t = frame * FRAME_DT
        angle = speed_mps / radius_m * t
        centre = np.array([[0.0, 0.0, 3.0], [0.0, 1.0, 3.0]])
        truth = centre + radius_m * np.array([np.cos(angle), np.sin(angle), 0.0])
        positions = truth + rng.normal(0.0, 0.01, truth.shape)
        snapshot = tracker.update(t, positions, np.broadcast_to(np.eye(3) * 1e-4, (2, 3, 3)), np.full(2, 0.9))
        ids |= set(snapshot.ids[(snapshot.status == TrackStatus.CONFIRMED) & ~snapshot.predicted].tolist())
    return ids


# The detections' covariances as given in the gate (the default scales them), to test what the
# filter's own covariance does.
GATE_AS_GIVEN = {"gate_cov_scale": 1.0}


def test_process_noise_adapts_to_drones_manoeuvring_harder_than_accel_std():
    """2.8 m/s on a 1 m circle is 7.8 m/s^2, far above accel_std 3: with a fixed process noise the
    confident filter lags the turn, loses the measurement and starts new tracks; the adaptive
    one widens its own noise and keeps both drones on their first ids."""
    fixed = circling_drones(Tracker3D(TrackerConfig(adaptive_accel_max_scale=None, **GATE_AS_GIVEN)), 2.8, 1.0)
    adaptive = circling_drones(Tracker3D(TrackerConfig(**GATE_AS_GIVEN)), 2.8, 1.0)
    assert len(fixed) > 2, fixed
    assert adaptive == {1, 2}, adaptive
    # Drones within accel_std keep the configured noise: the same tracks either way.
    assert circling_drones(Tracker3D(TrackerConfig(**GATE_AS_GIVEN)), 0.5, 1.0) == {1, 2}


def test_scaled_gate_keeps_drones_that_outrun_the_filters_covariance():
    """Circling at 4 m/s (16 m/s^2), beyond what even the adapted process noise covers: with the
    detections' covariances as given the gate rejects the lagging drone's measurements and ids
    change; the default gate_cov_scale (4) keeps both drones on their first ids, also with a
    fixed process noise at 2.8 m/s."""
    assert len(circling_drones(Tracker3D(TrackerConfig(**GATE_AS_GIVEN)), 4.0, 1.0)) > 2
    assert TrackerConfig().gate_cov_scale == 4.0
    assert circling_drones(Tracker3D(TrackerConfig()), 4.0, 1.0) == {1, 2}
    assert circling_drones(Tracker3D(TrackerConfig(adaptive_accel_max_scale=None)), 2.8, 1.0) == {1, 2}


def swarm_position_variance(tracker: Tracker3D, circling: int, frames: int = 100) -> float:
    """Eight drones 1 m apart, measured to 1 cm; the first ``circling`` fly 2 m/s circles of 1 m
    radius (4 m/s^2), the others fly straight at 1 m/s. Returns the mean predicted position
    variance (trace of P's position block, m^2) of the straight flyers' tracks after five frames coasted,
    matched by nearest track."""
    rng = np.random.default_rng(5)
    starts = np.array([[x, y, 3.0] for x in (0.0, 1.0, 2.0, 3.0) for y in (0.0, 1.0)])  # (8, 3)
    truth = starts
    for frame in range(frames):
        t = frame * FRAME_DT
        truth = starts + np.array([t, 0.0, 0.0])
        angle = 2.0 * t
        truth[:circling] = starts[:circling] + np.array([np.cos(angle) - 1.0, np.sin(angle), 0.0])
        positions = truth + rng.normal(0.0, 0.01, truth.shape)
        snapshot = tracker.update(t, positions, np.broadcast_to(np.eye(3) * 1e-4, (8, 3, 3)), np.full(8, 0.9))
    # Five frames without detections: every track's covariance is its coasted prediction's.
    for frame in range(frames, frames + 5):
        snapshot = tracker.update(frame * FRAME_DT, np.empty((0, 3)), np.empty((0, 3, 3)), np.empty(0))
    rows = cKDTree(snapshot.positions).query(truth[circling:])[1]
    return float(np.trace(snapshot.covariances[rows], axis1=1, axis2=2).mean())


FIXED_NOISE = {"adaptive_accel_max_scale": None}


def test_a_smoothly_flying_swarm_predicts_with_less_than_accel_std():
    """Every drone flies straight: the tracks' process noise adapts below accel_std, so a lost
    track's prediction (and its gate) stays as tight as its drone's flight allows."""
    fixed = swarm_position_variance(Tracker3D(TrackerConfig(**FIXED_NOISE)), circling=0)
    adaptive = swarm_position_variance(Tracker3D(TrackerConfig()), circling=0)
    assert adaptive < 0.6 * fixed, (adaptive, fixed)
    # With a floor of 1 (before issue 12's swarm floor) the noise never falls below accel_std.
    floor_one = swarm_position_variance(Tracker3D(TrackerConfig(adaptive_accel_min_scale=1.0)), circling=0)
    assert floor_one >= fixed * (1 - 1e-9), (floor_one, fixed)


def test_a_manoeuvring_swarm_keeps_accel_std_for_its_straight_flyers():
    """A quarter of the swarm circles at 4 m/s^2: the swarm's floor (swarm_accel_quantile 0.75)
    keeps the straight flyers' process noise at accel_std or above, where each track on its own
    would have lowered it."""
    fixed = swarm_position_variance(Tracker3D(TrackerConfig(**FIXED_NOISE)), circling=3)
    swarm = swarm_position_variance(Tracker3D(TrackerConfig()), circling=3)
    alone = swarm_position_variance(Tracker3D(TrackerConfig(swarm_accel_quantile=None)), circling=3)
    assert swarm >= fixed * (1 - 1e-6), (swarm, fixed)
    assert alone < 0.6 * fixed, (alone, fixed)


def test_spaced_births_takes_the_surest_and_keeps_clear_of_measured_tracks():
    """Candidates within min_separation of a measured track, or of a surer candidate taken before
    them, start no track; ties go to the lower index."""
    from swarmtrack_tracker.core.tracker import spaced_births

    candidates = np.array([[0.0, 0, 0], [0.1, 0, 0], [1.0, 0, 0], [1.05, 0, 0], [2.0, 0, 0], [3.0, 0, 0], [3.1, 0, 0]])
    scores = np.array([0.8, 0.9, 0.9, 0.9, 0.95, 0.7, 0.7])
    occupied = np.array([[2.1, 0.0, 0.0]])
    keep = spaced_births(candidates, scores, occupied, 0.2)
    assert keep.tolist() == [False, True, True, False, False, True, False]
    assert spaced_births(candidates, scores, np.empty((0, 3)), 0.05).all()


def test_second_point_on_a_tracked_drone_starts_no_track():
    """A second high-score point 0.1 m from a drone (another box on the same drone) starts no
    track, every frame, while two drones 0.35 m apart get one track each from the first frame;
    without the separation the second point makes a track of its own."""
    rng = np.random.default_rng(5)
    for separation, expected_tracks in ((0.2, 2), (None, 3)):
        tracker = Tracker3D(TrackerConfig(min_birth_separation_m=separation))
        for frame in range(10):
            truth = np.array([[0.0, 0.0, 0.0], [0.35, 0.0, 0.0]]) + 0.02 * frame
            duplicate = truth[:1] + [0.0, 0.1, 0.0]
            positions, covs, scores, _ = detections(rng, np.concatenate([truth, duplicate]))
            snapshot = tracker.update(frame * FRAME_DT, positions, covs, scores)
            if frame == 0:
                assert len(snapshot) == expected_tracks
        assert len(snapshot) == expected_tracks


def test_birth_separation_matches_the_reference():
    """The filterpy reference starts (and withholds) exactly the tracks Tracker3D does when boxes
    double up on drones."""
    rng = np.random.default_rng(8)
    starts = rng.uniform(-1.0, 1.0, (20, 3))
    velocities = rng.normal(0.0, 0.4, (20, 3))
    fast, reference = Tracker3D(), FilterpyTracker3D()
    for frame in range(40):
        t = frame * FRAME_DT
        truth = starts + velocities * t
        doubled = truth[rng.random(20) < 0.3] + rng.normal(0.0, 0.08, (1, 3))
        positions, covs, scores, _ = detections(rng, np.concatenate([truth, doubled]),
                                                rng.uniform(0.5, 1.0, 20 + len(doubled)))
        got, expected = fast.update(t, positions, covs, scores), reference.update(t, positions, covs, scores)
        for name in ("ids", "status", "det_index", "reported"):
            np.testing.assert_array_equal(getattr(got, name), getattr(expected, name), name)
        np.testing.assert_allclose(got.positions, expected.positions, rtol=0, atol=1e-9)


def test_update_sets_is_update_with_every_sensor_of_one_instant():
    """One set is exactly ``update``; an empty second set changes nothing; a track only the second
    set measures counts as measured (not lost)."""
    from swarmtrack_tracker.core import Tracker3D

    rng = np.random.default_rng(5)
    cov = np.repeat((np.eye(3) * 1e-4)[None], 3, 0)
    single, multi = Tracker3D(), Tracker3D()
    for k in range(30):
        t = k / 25
        points = np.array([[t, 0.0, 0.0], [0.0, t, 1.0], [1.0, 1.0, t]]) + rng.normal(0, 0.005, (3, 3))
        scores = np.full(3, 0.9)
        a = single.update(t, points, cov, scores)
        empty = (np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), None)
        # From frame 20, the second sensor alone sees the third drone.
        if k < 20:
            sets = [(points, cov, scores, None), empty]
        else:
            sets = [(points[:2], cov[:2], scores[:2], None), (points[2:], cov[2:], scores[2:], None)]
        b = multi.update_sets(t, sets)
        if k < 20:
            assert np.array_equal(a.ids, b.ids) and np.allclose(a.positions, b.positions, atol=1e-12)
            assert np.array_equal(a.det_index, b.det_index)
    assert np.all(b.status == 1) and not np.any(b.predicted)
    assert b.set_det_index[1].tolist().count(0) == 1 and b.det_index.tolist() == [0, 1, 2]


def test_update_sets_with_no_set_predicts_and_counts_a_miss():
    """No sensor reported this instant (none at all, not empty ones): every track is a miss."""
    from swarmtrack_tracker.core import Tracker3D

    tracker = Tracker3D()
    cov = np.repeat((np.eye(3) * 1e-4)[None], 2, 0)
    for k in range(5):
        tracker.update(k / 25, np.array([[0.0, 0, 0], [1.0, 0, 0]]) + 0.01 * k, cov, np.full(2, 0.9))
    snapshot = tracker.update_sets(5 / 25, [])
    assert len(snapshot) == 2 and np.all(snapshot.status == 2) and np.all(snapshot.det_index == -1)


def straight_flyer_then(tracker: Tracker3D, last_sets, frames: int = 30):
    """A drone at 1 m/s along x measured to 1 cm for ``frames`` frames, then the sets
    ``last_sets(truth)`` (update_sets' (positions, covariances, scores, classes)) one frame later;
    returns (snapshot, truth of that frame)."""
    rng = np.random.default_rng(11)
    cov = (np.eye(3) * 1e-4)[None]
    for k in range(frames):
        t = k * FRAME_DT
        tracker.update(t, np.array([[t, 0.0, 3.0]]) + rng.normal(0, 0.01, (1, 3)), cov, np.array([0.9]))
    t = frames * FRAME_DT
    truth = np.array([t, 0.0, 3.0])
    return tracker.update_sets(t, last_sets(truth)), truth


def test_robust_update_keeps_an_outlier_on_its_track_but_barely_moves_it():
    """A point 8 cm off a 1 cm-confident track passes the (scaled) gate: as given, it drags the
    track by centimetres; with robust_update_nis its covariance is inflated by NIS / limit, the
    track keeps it (same id, measured) and moves about half as far. The process noise adapts to
    the point as given either way."""
    cov = (np.eye(3) * 1e-4)[None]

    def outlier(truth):
        return [(truth[None] + np.array([0.0, 0.08, 0.0]), cov, np.array([0.9]), None)]

    plain_tracker, robust_tracker = Tracker3D(), Tracker3D(TrackerConfig(robust_update_nis=7.81))
    plain, truth = straight_flyer_then(plain_tracker, outlier)
    robust, _ = straight_flyer_then(robust_tracker, outlier)
    for snapshot in (plain, robust):
        assert snapshot.ids.tolist() == [1] and snapshot.det_index.tolist() == [0]
    plain_off = np.linalg.norm(plain.positions[0] - truth)
    robust_off = np.linalg.norm(robust.positions[0] - truth)
    assert plain_off > 0.03, plain_off
    assert robust_off < 0.6 * plain_off, (robust_off, plain_off)
    np.testing.assert_allclose(robust_tracker._tracks.accel_scale, plain_tracker._tracks.accel_scale)


def test_robust_update_leaves_points_within_the_limit_as_given_and_weighs_each_rigs_point():
    """A point its track expects is taken as given (the same state as without the rule); of two
    rigs' points of one drone, only the far one is inflated, so the fused track stays near the
    good one."""
    cov = (np.eye(3) * 1e-4)[None]
    good = lambda truth: [(truth[None], cov, np.array([0.9]), None)]  # noqa: E731
    plain, _ = straight_flyer_then(Tracker3D(), good)
    robust, _ = straight_flyer_then(Tracker3D(TrackerConfig(robust_update_nis=7.81)), good)
    np.testing.assert_allclose(robust.positions, plain.positions, rtol=0, atol=1e-12)

    def two_rigs(truth):
        return [(truth[None], cov, np.array([0.9]), None),
                (truth[None] + np.array([0.0, 0.08, 0.0]), cov, np.array([0.9]), None)]

    fused_plain, truth = straight_flyer_then(Tracker3D(), two_rigs)
    fused_robust, _ = straight_flyer_then(Tracker3D(TrackerConfig(robust_update_nis=7.81)), two_rigs)
    assert fused_robust.set_det_index[:, 0].tolist() == [0, 0]  # both rigs' points measured it
    assert np.linalg.norm(fused_plain.positions[0] - truth) > 0.02
    assert np.linalg.norm(fused_robust.positions[0] - truth) < 0.4 * np.linalg.norm(fused_plain.positions[0] - truth)

