"""Batched Kalman filter versus filterpy, track by track."""

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from swarmtrack_tracker.core import kalman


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
