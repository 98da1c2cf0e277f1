"""Stone Soup as a peer (swarmtrack_eval/stonesoup_peer.py): real Stone Soup on scripted points."""

import sys
from datetime import timedelta

import numpy as np
import pytest

from swarmtrack_eval.peers import PointsFrame, available_peers, make_tracker
from swarmtrack_eval.stonesoup_peer import EPOCH, POSITION, BoundGater, StoneSoupConfig, StoneSoupTracker

FPS = 25.0


def points(t: float, positions, sigmas, scores=None, seq: int = 0) -> PointsFrame:
    """A frame of points at ``positions`` (M, 3), each with a diagonal covariance of std ``sigmas`` (3,)."""
    positions = np.asarray(positions, float).reshape(-1, 3)
    m = len(positions)
    cov = np.tile(np.diag(np.asarray(sigmas, float) ** 2), (m, 1, 1))
    scores = np.ones(m) if scores is None else np.asarray(scores, float)
    return PointsFrame(seq, t, positions, cov, scores, np.zeros((m, 4)), np.zeros((m, 4)))


def empty(t: float, seq: int = 0) -> PointsFrame:
    return points(t, np.zeros((0, 3)), [0.01] * 3, seq=seq)


def straight_line(frames: int, start, velocity):
    """(F, 3) true positions of a constant-velocity target, and the frame times."""
    t = np.arange(frames) / FPS
    return np.asarray(start, float) + np.outer(t, velocity), t


@pytest.mark.parametrize("associator", ["gnn", "jpda"])
def test_two_separated_targets_keep_two_ids_within_a_few_cm(associator):
    rng = np.random.default_rng(1)
    one, t = straight_line(60, [-0.5, 0.0, 0.0], [0.5, 0.0, 0.2])
    two, _ = straight_line(60, [0.5, 0.5, 0.0], [-0.3, 0.0, -0.2])
    tracker = StoneSoupTracker(FPS, StoneSoupConfig(associator=associator))
    ids_seen, errors = set(), []
    for k in range(60):
        truth = np.stack([one[k], two[k]])
        out = tracker.update(points(t[k], truth + rng.normal(0, 0.01, (2, 3)), [0.01] * 3, seq=k))
        if k >= 5:
            assert len(out.ids) == 2, (k, out)
            ids_seen |= set(out.ids.tolist())
            nearest = np.linalg.norm(out.positions[:, None] - truth[None], axis=2).min(axis=1)  # (2,)
            errors.extend(nearest)
    assert len(ids_seen) == 2  # the same two ids all along
    assert np.mean(errors) < 0.02 and np.max(errors) < 0.05


def _error_along(frames: list[list[PointsFrame]], truth: np.ndarray, fused: bool, rig: int = 0) -> float:
    tracker = StoneSoupTracker(FPS)
    errors = []
    for k, rigs in enumerate(frames):
        out = tracker.update_rigs(rigs) if fused else tracker.update(rigs[rig])
        assert len(out.ids) <= 1  # never a duplicate of the one target
        if k >= 10:
            assert len(out.ids) == 1
            errors.append(np.linalg.norm(out.positions[0] - truth[k]))
    return float(np.mean(errors))


def test_two_rigs_with_complementary_covariances_beat_either_rig_alone():
    """One rig's points are 6 cm uncertain along x, the other's along y (each rig's line of sight):
    fused with their own covariances, the pair locates the target better than either rig."""
    rng = np.random.default_rng(2)
    truth, t = straight_line(80, [0.0, 0.0, 0.0], [0.4, -0.3, 0.1])
    long_x, long_y = np.array([0.06, 0.005, 0.005]), np.array([0.005, 0.06, 0.005])
    frames = [[points(t[k], truth[k] + rng.normal(0, s), s, seq=k) for s in (long_x, long_y)] for k in range(80)]
    alone = [_error_along(frames, truth, fused=False, rig=r) for r in (0, 1)]
    together = _error_along(frames, truth, fused=True)
    assert together < 0.6 * min(alone), (together, alone)


def test_a_target_both_rigs_see_from_the_first_frame_is_one_track():
    rng = np.random.default_rng(3)
    truth, t = straight_line(20, [0.2, 0.1, 0.0], [0.0, 0.5, 0.0])
    tracker = StoneSoupTracker(FPS)
    ids = set()
    for k in range(20):
        out = tracker.update_rigs([points(t[k], truth[k] + rng.normal(0, 0.01, 3), [0.01] * 3, seq=k)
                                   for _ in range(2)])
        assert len(out.ids) <= 1
        ids |= set(out.ids.tolist())
    assert len(ids) == 1


def test_rigs_recorded_one_after_the_other_are_fused_on_one_clock():
    """Each rig of a multi-rig run is recorded on its own (multirig.record_rigs): frame k is the
    same instant in both, but their capture times differ by minutes. On their own clocks, a track
    the second rig misses is predicted minutes ahead and back, and Stone Soup loses it (14
    identities for these 3 targets); put on the first rig's clock (multirig.one_instant), each
    target keeps one track."""
    from swarmtrack_eval.multirig import one_instant

    rng = np.random.default_rng(4)
    paths = [straight_line(40, start, velocity)[0] for start, velocity in
             (([0, 0, 0], [0.5, 0.2, 0]), ([0.6, 0, 0], [-0.4, 0.3, 0]), ([0, 0.6, 0.3], [0.2, -0.5, 0]))]
    t = np.arange(40) / FPS
    tracker = StoneSoupTracker(FPS)
    ids = set()
    for k in range(40):
        truth = np.stack([path[k] for path in paths])
        seen_by_second = truth[1:] if k % 3 == 0 else truth  # it misses the first target every third frame
        rigs = [points(t[k], truth + rng.normal(0, 0.01, truth.shape), [0.01] * 3, seq=k),
                points(t[k] + 105.2, seen_by_second + rng.normal(0, 0.01, seen_by_second.shape), [0.01] * 3, seq=k)]
        same = one_instant(rigs)
        assert [f.t for f in same] == [t[k], t[k]] and same[1].seq == k
        np.testing.assert_array_equal(same[1].positions, rigs[1].positions)
        out = tracker.update_rigs(same)
        if k >= 5:
            assert len(out.ids) == 3
            ids |= set(out.ids.tolist())
    assert len(ids) == 3


def test_without_points_tracks_coast_then_are_deleted():
    config = StoneSoupConfig()
    tracker = StoneSoupTracker(FPS, config)
    assert len(tracker.update(empty(0.0)).ids) == 0  # nothing yet: no crash
    truth, t = straight_line(15, [0.0, 0.0, 0.0], [0.5, 0.0, 0.0])
    for k in range(15):
        out = tracker.update(points(t[k], truth[k], [0.01] * 3, seq=k))
    (track_id,) = out.ids
    last = t[-1]
    coasting = tracker.update(empty(last + 1 / FPS))
    assert coasting.ids.tolist() == [track_id]  # coasting at its prediction, further along x
    assert coasting.positions[0, 0] > truth[-1, 0]
    gone = [len(tracker.update(empty(last + k / FPS)).ids) for k in range(2, 60)]
    assert gone[-1] == 0
    assert sum(gone) <= config.max_coast_s * FPS  # deleted within max_coast_s of its last update


def test_low_score_points_are_not_fed():
    """A target scored below 0.1 never starts a track; one scored above it beside it does."""
    tracker = StoneSoupTracker(FPS)
    for k in range(20):
        frame = points(k / FPS, [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], [0.01] * 3, scores=[0.05, 0.5], seq=k)
        out = tracker.update(frame)
    assert len(out.ids) == 1
    assert np.linalg.norm(out.positions[0] - [1.0, 0.0, 0.0]) < 0.02


def test_bound_gater_keeps_every_point_inside_the_gate():
    """The pre-gate only saves work: with random elongated covariances, the wrapped hypothesiser
    returns the same hypotheses as the plain one."""
    from stonesoup.hypothesiser.distance import DistanceHypothesiser
    from stonesoup.measures import Mahalanobis
    from stonesoup.models.measurement.linear import LinearGaussian
    from stonesoup.models.transition.linear import CombinedLinearGaussianTransitionModel, ConstantVelocity
    from stonesoup.predictor.kalman import KalmanPredictor
    from stonesoup.types.detection import Detection
    from stonesoup.types.state import GaussianState
    from stonesoup.types.track import Track
    from stonesoup.updater.kalman import KalmanUpdater

    rng = np.random.default_rng(4)
    predictor = KalmanPredictor(CombinedLinearGaussianTransitionModel([ConstantVelocity(0.5)] * 3))
    updater = KalmanUpdater(LinearGaussian(ndim_state=6, mapping=POSITION, noise_covar=np.eye(3)))
    plain = DistanceHypothesiser(predictor, updater, Mahalanobis(), missed_distance=4.0)
    gated = BoundGater(hypothesiser=plain, predictor=predictor, gate=4.0)
    now = EPOCH + timedelta(seconds=1)
    track = Track([GaussianState(np.zeros(6), np.diag([0.01, 0.1] * 3), timestamp=now - timedelta(seconds=0.04))])
    detections = set()
    for _ in range(400):
        axes = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        cov = axes @ np.diag(rng.uniform(0.005, 0.1, 3) ** 2) @ axes.T
        detections.add(Detection(rng.normal(0, 0.3, (3, 1)), timestamp=now,
                                 measurement_model=LinearGaussian(ndim_state=6, mapping=POSITION, noise_covar=cov)))
    want = {h.measurement for h in plain.hypothesise(track, detections, now) if h}
    got = {h.measurement for h in gated.hypothesise(track, detections, now) if h}
    assert got == want and 0 < len(want) < len(detections)


def test_missing_stonesoup_is_reported_not_raised(monkeypatch):
    """Where stonesoup is not importable, available_peers leaves both Stone Soup peers out with the reason."""
    for name in [m for m in sys.modules if m == "stonesoup" or m.startswith("stonesoup.")]:
        monkeypatch.setitem(sys.modules, name, None)  # None in sys.modules: import raises ImportError
    monkeypatch.setitem(sys.modules, "stonesoup", None)
    monkeypatch.delitem(sys.modules, "swarmtrack_eval.stonesoup_peer")
    usable, missing = available_peers(("ours", "stonesoup", "stonesoup-jpda"))
    assert usable == ["ours"]
    assert set(missing) == {"stonesoup", "stonesoup-jpda"}
    assert all("stonesoup" in why and why.startswith("not installed") for why in missing.values())


def test_named_peers_use_their_associator():
    assert make_tracker("stonesoup", FPS).config.associator == "gnn"
    assert make_tracker("stonesoup-jpda", FPS).config.associator == "jpda"
