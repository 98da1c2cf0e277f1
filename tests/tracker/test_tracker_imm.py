"""The IMM motion model (imm.py): against filterpy's IMMEstimator, and its behaviour in the tracker."""

import numpy as np
import pytest
from filterpy.kalman import IMMEstimator, KalmanFilter
from pydantic import ValidationError

from swarmtrack_tracker.core import Tracker3D, TrackerConfig, TrackerState, kalman
from swarmtrack_tracker.core.imm import InteractingMultipleModel
from swarmtrack_tracker.core.state import TrackTable
from swarmtrack_tracker.core.tracker import TRACK_COLUMNS

DT = 0.04


def table(model, positions, covariances):
    columns = {**TRACK_COLUMNS, **model.columns}
    return TrackTable.empty(columns).extend(len(positions), **model.initiate(positions, covariances))


def test_each_mode_and_the_posterior_equal_filterpys_imm_over_alternating_steps():
    """Per track, the modes' filters, the mode probabilities and the combined posterior equal one
    filterpy IMMEstimator (same modes, same Markov matrix) over 150 predict/update steps, with a
    turn half way. (filterpy combines the prior with the posterior odds, the textbook with the
    predicted ones, so the combined prior is not compared.)"""
    rng = np.random.default_rng(3)
    config = TrackerConfig(motion_model="imm", imm_accel_stds=(0.8, 5.0), imm_mode_dwell_s=0.5, init_velocity_std=1.5)
    model = InteractingMultipleModel(config)
    count = 5
    positions = rng.uniform(-1, 1, (count, 3))
    covariances = np.tile(1e-4 * np.eye(3), (count, 1, 1))
    tracks = table(model, positions, covariances)
    estimators = []
    for k in range(count):
        filters = []
        for std in config.imm_accel_stds:
            kf = KalmanFilter(dim_x=6, dim_z=3)
            kf.x, kf.P = tracks.states[k].copy(), tracks.state_covs[k].copy()
            kf.F, kf.Q = kalman.constant_velocity_transition(DT), kalman.white_acceleration_noise(DT, std)
            kf.H = kalman.MEASUREMENT_MATRIX.copy()
            filters.append(kf)
        estimators.append(IMMEstimator(filters, np.array([0.5, 0.5]), model.transition(DT)))
    velocity = rng.normal(0, 1, (count, 3))
    truth = positions.copy()
    rows = np.arange(count)
    for step in range(150):
        if step == 75:
            velocity = -velocity  # a reversal: the manoeuvring mode must take over
        truth = truth + DT * velocity
        model.predict(tracks, DT, np.ones(count))
        measured = truth + rng.normal(0, 0.01, truth.shape)
        measured_covs = np.tile(1e-4 * np.eye(3), (count, 1, 1))
        model.update(tracks, rows, measured, measured_covs)
        for k, imm in enumerate(estimators):
            imm.predict()
            imm.R = measured_covs[k]
            for f in imm.filters:
                f.R = measured_covs[k]
            imm.update(measured[k])
            np.testing.assert_allclose(tracks.mode_probs[k], imm.mu, rtol=1e-7, atol=1e-9)
            for m, f in enumerate(imm.filters):
                np.testing.assert_allclose(tracks.mode_states[k, m], f.x, rtol=1e-8, atol=1e-10)
                np.testing.assert_allclose(tracks.mode_covs[k, m], f.P, rtol=1e-8, atol=1e-12)
            np.testing.assert_allclose(tracks.states[k], imm.x, rtol=1e-8, atol=1e-10)
            np.testing.assert_allclose(tracks.state_covs[k], imm.P, rtol=1e-8, atol=1e-12)
        if step == 74:
            calm_before = tracks.mode_probs[:, 0].copy()
        if step == 77:
            assert np.all(tracks.mode_probs[:, 1] > 0.75), tracks.mode_probs  # the reversal: manoeuvring
    # Straight flight: calm (at most about 0.92 here: a mode is left at 1 - exp(-DT / 0.5) a frame).
    assert calm_before.mean() > 0.8, calm_before
    assert tracks.mode_probs[:, 0].mean() > 0.8, tracks.mode_probs  # straight again


def test_equal_modes_are_one_constant_velocity_filter():
    """With both modes' noise alike the mixture is the one filter: the tracker's tracks equal
    the constant-velocity tracker's, positions and covariances, frame by frame."""
    rng = np.random.default_rng(5)
    imm = Tracker3D(TrackerConfig(motion_model="imm", imm_accel_stds=(3.0, 3.0)))
    cv = Tracker3D(TrackerConfig())
    start, velocity = rng.uniform(-1, 1, (8, 3)), rng.normal(0, 0.5, (8, 3))
    for frame in range(60):
        seen = rng.random(8) > 0.2
        points = (start + DT * frame * velocity + rng.normal(0, 0.005, start.shape))[seen]
        args = (DT * frame, points, np.tile(2.5e-5 * np.eye(3), (len(points), 1, 1)), np.full(len(points), 0.9))
        ours, theirs = imm.update(*args), cv.update(*args)
        np.testing.assert_array_equal(ours.ids, theirs.ids)
        np.testing.assert_allclose(ours.positions, theirs.positions, rtol=0, atol=1e-9)
        np.testing.assert_allclose(ours.covariances, theirs.covariances, rtol=1e-7, atol=1e-14)


def test_a_lost_track_drifts_to_even_odds_and_its_covariance_grows_faster_than_the_calm_filters():
    config = TrackerConfig(motion_model="imm", imm_accel_stds=(0.5, 6.0), imm_mode_dwell_s=0.5,
                           adaptive_accel_max_scale=None, coast_velocity_half_life_s=None)
    model = InteractingMultipleModel(config)
    tracks = table(model, np.zeros((1, 3)), np.tile(1e-4 * np.eye(3), (1, 1, 1)))
    for step in range(50):  # straight flight, measured: calm
        model.predict(tracks, DT, np.ones(1))
        model.update(tracks, np.array([0]), np.array([[0.04 * step, 0.0, 0.0]]), np.tile(1e-4 * np.eye(3), (1, 1, 1)))
    assert tracks.mode_probs[0, 0] > 0.75
    calm_state, calm_cov = tracks.mode_states[:, 0].copy(), tracks.mode_covs[:, 0].copy()
    for _ in range(25):  # hidden for a second
        model.predict(tracks, DT, np.ones(1))
        calm_state, calm_cov = kalman.predict(calm_state, calm_cov, kalman.constant_velocity_transition(DT),
                                              kalman.white_acceleration_noise(DT, 0.5))
    assert abs(tracks.mode_probs[0, 0] - 0.5) < 0.05  # about even: the dwell time is 0.5 s
    # Wider than the calm filter alone would be: room for a turn made while hidden.
    assert tracks.state_covs[0, 0, 0] > 5 * calm_cov[0, 0, 0]


def test_a_restored_imm_tracker_starts_its_tracks_modes_from_their_saved_estimates():
    config = TrackerConfig(motion_model="imm")
    tracker = Tracker3D(config)
    for frame in range(10):
        points = np.array([[0.02 * frame, 0.0, 3.0], [1.0, 0.01 * frame, 3.0]])
        tracker.update(DT * frame, points, np.tile(1e-4 * np.eye(3), (2, 1, 1)), np.full(2, 0.9))
    saved = TrackerState.from_dict(tracker.export_state().to_dict(), {**TRACK_COLUMNS, **tracker.motion.columns})
    assert "mode_probs" not in saved.tracks.columns  # the modes are not saved
    restored = Tracker3D(config)
    restored.restore_state(saved)
    points = np.array([[0.2, 0.0, 3.0], [1.0, 0.1, 3.0]])
    snap = restored.update(DT * 10, points, np.tile(1e-4 * np.eye(3), (2, 1, 1)), np.full(2, 0.9))
    assert snap.ids.tolist() == saved.tracks.ids.tolist()
    assert np.all(snap.det_index >= 0)
    np.testing.assert_allclose(restored._tracks.mode_probs.sum(axis=1), 1.0)
    np.testing.assert_allclose(snap.positions, points, atol=0.01)


@pytest.mark.parametrize("stds", [(3.0, 1.0), (0.0, 1.0), (-1.0, 2.0)])
def test_imm_modes_must_be_calm_then_manoeuvring_and_positive(stds):
    with pytest.raises(ValidationError, match="imm_accel_stds"):
        TrackerConfig(motion_model="imm", imm_accel_stds=stds)
