"""Batched Kalman filter versus filterpy, track by track."""

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from swarmtrack_tracker.core import Tracker3D, TrackerConfig, kalman


def random_spd(rng, count, scale):
    """count random symmetric positive definite 3x3 matrices with entries ~ scale."""
    factors = rng.normal(0.0, scale, (count, 3, 3))
    return factors @ factors.transpose(0, 2, 1) + scale**2 * 0.1 * np.eye(3)


def test_process_noise_matches_filterpy_white_noise():
    """Q from white_acceleration_noise equals filterpy's discrete white noise for [p, v]."""
    for dt, accel_std in [(0.04, 5.0), (0.3, 0.7), (1.0, 2.0)]:
        expected = Q_discrete_white_noise(dim=2, dt=dt, var=accel_std**2, block_size=3,
                                          order_by_dim=False)
        np.testing.assert_allclose(kalman.white_acceleration_noise(dt, accel_std), expected,
                                   rtol=1e-13, atol=0)


def test_symmetric_inverse_matches_numpy():
    """The closed-form 3x3 inverse and determinant agree with np.linalg."""
    rng = np.random.default_rng(1)
    matrices = random_spd(rng, 200, 0.3)
    inverses, determinants = kalman.symmetric_3x3_inverse(matrices)
    np.testing.assert_allclose(inverses, np.linalg.inv(matrices), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(determinants, np.linalg.det(matrices), rtol=1e-10)


def test_batched_filter_equals_filterpy_over_many_random_steps():
    """Predict/update on a stack of tracks equals one filterpy KalmanFilter per track (same F,
    Q, H and per-measurement R, varying dt, random subsets updated) to ~1e-9 over 300 steps."""
    rng = np.random.default_rng(7)
    num_tracks, accel_std = 12, 3.0
    start_positions = rng.uniform(-1.0, 1.0, (num_tracks, 3))
    start_covs = random_spd(rng, num_tracks, 0.05)
    states, covs = kalman.initiate(start_positions, start_covs, velocity_std=2.0)

    filters = []
    for i in range(num_tracks):
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x = states[i].copy()
        kf.P = covs[i].copy()
        kf.H = kalman.MEASUREMENT_MATRIX.copy()
        filters.append(kf)

    truth_velocity = rng.normal(0.0, 1.0, (num_tracks, 3))
    truth = start_positions.copy()
    for _ in range(300):
        dt = rng.uniform(0.01, 0.2)
        transition = kalman.constant_velocity_transition(dt)
        noise = kalman.white_acceleration_noise(dt, accel_std)
        states, covs = kalman.predict(states, covs, transition, noise)
        for kf in filters:
            kf.predict(F=transition, Q=noise)

        truth += truth_velocity * dt
        rows = np.flatnonzero(rng.random(num_tracks) < 0.7)
        meas_covs = random_spd(rng, rows.size, 0.02)
        measured = truth[rows] + rng.normal(0.0, 0.02, (rows.size, 3))
        states[rows], covs[rows] = kalman.update(states[rows], covs[rows], measured, meas_covs)
        for k, row in enumerate(rows):
            filters[row].update(measured[k], R=meas_covs[k])

        expected_states = np.array([kf.x for kf in filters])
        expected_covs = np.array([kf.P for kf in filters])
        np.testing.assert_allclose(states, expected_states, rtol=0, atol=1e-9)
        np.testing.assert_allclose(covs, expected_covs, rtol=0, atol=1e-9)
    # The run exercised a filter that has learnt velocities, not just the wide prior.
    assert np.all(covs[:, 3, 3] < 0.25 * 2.0**2)


def random_spd6(rng, count):
    factors = rng.normal(0.0, 0.1, (count, 6, 6))
    return factors @ factors.transpose(0, 2, 1) + 1e-3 * np.eye(6)


def test_in_place_constant_velocity_prediction_equals_the_matrix_form():
    """predict_constant_velocity (3x3 blocks, Q on the diagonals, in place, compiled) equals
    predict with F and each track's scaled Q."""
    rng = np.random.default_rng(3)
    count = 4113
    states, covs = rng.normal(size=(count, 6)), random_spd6(rng, count)
    covs = (covs + covs.transpose(0, 2, 1)) / 2.0  # exactly symmetric
    factors = rng.uniform(0.25, 9.0, count)
    dt, noise = 0.04, kalman.white_acceleration_noise(0.04, 3.0)
    expected_states, expected_covs = kalman.predict(
        states, covs, kalman.constant_velocity_transition(dt), noise[None] * factors[:, None, None])
    kalman.predict_constant_velocity(states, covs, dt, noise, factors)
    np.testing.assert_allclose(states, expected_states, rtol=0, atol=1e-12)
    np.testing.assert_allclose(covs, expected_covs, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(covs[:, :3, :3], covs[:, :3, :3].transpose(0, 2, 1))  # still exactly


def test_update_of_rows_in_place_equals_filterpy_and_leaves_the_other_rows():
    """update_rows (in place, rows in any order) gives each measured row what filterpy's update
    gives it and leaves every other track as it was."""
    rng = np.random.default_rng(4)
    count = 6144
    states, covs = rng.normal(size=(count, 6)), random_spd6(rng, count)
    rows = rng.permutation(np.flatnonzero(rng.random(count) < 0.8))
    measured, measured_covs = rng.normal(size=(rows.size, 3)), random_spd(rng, rows.size, 0.02)
    before_states, before_covs = states.copy(), covs.copy()
    kalman.update_rows(states, covs, rows, measured, measured_covs)
    for k in rng.choice(rows.size, 60, replace=False):
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x, kf.P, kf.H = before_states[rows[k]].copy(), before_covs[rows[k]].copy(), kalman.MEASUREMENT_MATRIX.copy()
        kf.update(measured[k], R=measured_covs[k])
        np.testing.assert_allclose(states[rows[k]], kf.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(covs[rows[k]], kf.P, rtol=0, atol=1e-9)
    others = np.setdiff1d(np.arange(count), rows)
    np.testing.assert_array_equal(states[others], before_states[others])
    np.testing.assert_array_equal(covs[others], before_covs[others])


def test_fused_measurements_update_as_filterpy_updating_with_each_in_turn():
    """One update with fuse_measurements' result equals filterpy's sequential updates with every
    measurement of a track (one to three per track, some tracks measured once, in any order)."""
    rng = np.random.default_rng(11)
    count = 40
    states, covs = rng.normal(size=(count, 6)), random_spd6(rng, count)
    rows = np.concatenate([np.arange(count), rng.integers(0, count, 25), rng.integers(0, count // 2, 10)])
    rng.shuffle(rows)
    rows = rows[rows % 7 != 3]  # some tracks not measured at all
    measured, measured_covs = rng.normal(size=(rows.size, 3)), random_spd(rng, rows.size, 0.05)
    fused_rows, fused, fused_covs = kalman.fuse_measurements(rows, measured, measured_covs)
    assert fused_rows.tolist() == sorted(set(rows.tolist()))
    got_states, got_covs = states.copy(), covs.copy()
    got_states[fused_rows], got_covs[fused_rows] = kalman.update(states[fused_rows], covs[fused_rows], fused, fused_covs)
    for row in range(count):
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x, kf.P, kf.H = states[row].copy(), covs[row].copy(), kalman.MEASUREMENT_MATRIX.copy()
        for k in np.flatnonzero(rows == row):
            kf.update(measured[k], R=measured_covs[k])
        np.testing.assert_allclose(got_states[row], kf.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got_covs[row], kf.P, rtol=0, atol=1e-9)
    once = [row for row in fused_rows if np.count_nonzero(rows == row) == 1]  # kept exactly as given
    assert once
    for row in once:
        k, u = np.flatnonzero(rows == row)[0], np.flatnonzero(fused_rows == row)[0]
        assert np.array_equal(fused[u], measured[k]) and np.array_equal(fused_covs[u], measured_covs[k])


def test_damped_velocities_scale_the_velocity_rows_and_columns_of_the_covariance():
    """damp_velocities(decay) on some rows: v * decay, the position-velocity blocks of P times
    decay, the velocity block times decay squared (P stays the covariance of the damped
    state); the other rows are left as they are."""
    rng = np.random.default_rng(12)
    states, covs = rng.normal(size=(50, 6)), random_spd6(rng, 50)
    rows, decay = np.array([3, 17, 42, 0]), 0.8
    expected_states, expected_covs = states.copy(), covs.copy()
    damping = np.diag([1.0, 1.0, 1.0, decay, decay, decay])
    expected_states[rows] = states[rows] @ damping
    expected_covs[rows] = damping @ covs[rows] @ damping
    kalman.damp_velocities(states, covs, rows, decay)
    np.testing.assert_allclose(states, expected_states, rtol=1e-15, atol=0)
    np.testing.assert_allclose(covs, expected_covs, rtol=1e-15, atol=0)


def test_innovation_statistics_match_numpy_linalg():
    """innovation_statistics: y^T S^-1 y, |y|^2 and trace(S) of each measured row's innovation
    (y = z - H x, S = H P H^T + R), rows in any order, equal np.linalg's."""
    rng = np.random.default_rng(13)
    states, covs = rng.normal(size=(80, 6)), random_spd6(rng, 80)
    rows = rng.permutation(80)[:30]
    measured, measured_covs = rng.normal(size=(30, 3)), random_spd(rng, 30, 0.05)
    nis, residuals_sq, traces = kalman.innovation_statistics(states, covs, rows, measured, measured_covs)
    residuals = measured - states[rows, :3]
    innovation_covs = covs[rows, :3, :3] + measured_covs
    expected = np.einsum("ki,ki->k", residuals, np.linalg.solve(innovation_covs, residuals[..., None])[..., 0])
    np.testing.assert_allclose(nis, expected, rtol=1e-9)
    np.testing.assert_allclose(residuals_sq, np.sum(residuals**2, axis=1), rtol=1e-12)
    np.testing.assert_allclose(traces, np.trace(innovation_covs, axis1=1, axis2=2), rtol=1e-12)


@pytest.mark.parametrize("motion_model", ["constant_velocity", "imm"])
def test_a_lagged_set_is_the_kalman_update_of_a_measurement_of_the_past(motion_model):
    """update_sets' lags: a point of where the drone was lag seconds before t updates the track
    as z = H x with H = [I, -lag I] (its prediction to t, no process noise over the lag), and a
    shift back and forth leaves every other track as it was (the IMM's too, mode by mode)."""
    lag, cov = 0.06, np.diag([4e-4, 1e-4, 9e-4])
    trackers = [Tracker3D(TrackerConfig(motion_model=motion_model)) for _ in range(2)]
    path = lambda t: np.array([[1.0 * t, 0.5 - 0.8 * t, 2.0], [3.0, -1.0, 0.2 * t]])  # noqa: E731
    for k in range(6):
        for tracker in trackers:
            tracker.update(k / 25, path(k / 25), np.tile(cov, (2, 1, 1)), np.full(2, 0.9))
    t = 6 / 25
    seen = path(t - lag)[:1] + np.array([[0.01, -0.02, 0.005]])  # only the first drone, lagged
    lagged, predicted = trackers
    lagged.update_sets(t, [(seen, cov[None], np.array([0.9]), None)], lags_s=[lag])
    predicted.update_sets(t, [])  # the same prediction, no update
    before, after = predicted.export_state().tracks, lagged.export_state().tracks
    if motion_model == "constant_velocity":
        x, p = before.states[0], before.state_covs[0]
        h = np.hstack([np.eye(3), -lag * np.eye(3)])
        gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + cov)
        np.testing.assert_allclose(after.states[0], x + gain @ (seen[0] - h @ x), rtol=0, atol=1e-10)
        np.testing.assert_allclose(after.state_covs[0], (np.eye(6) - gain @ h) @ p, rtol=0, atol=1e-10)
    else:  # the lagged point moved the first track towards where it says the drone is now
        now = path(t)[0] + np.array([0.01, -0.02, 0.005])
        assert np.linalg.norm(after.states[0, :3] - now) < np.linalg.norm(before.states[0, :3] - now)
    np.testing.assert_allclose(after.states[1], before.states[1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(after.state_covs[1], before.state_covs[1], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="lags_s"):
        lagged.update_sets(t + 0.04, [(seen, cov[None], np.array([0.9]), None)], lags_s=[lag, 0.0])
