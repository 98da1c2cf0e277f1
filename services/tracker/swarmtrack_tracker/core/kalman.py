"""Batched 3D constant-velocity Kalman filter.

State per track: x = [px, py, pz, vx, vy, vz] (metres, metres/second), covariance P (6, 6).
Measurement: a 3D position z with its own covariance R (from triangulation), H = [I3 0].
Every function works on a stack of N tracks at once; the maths is exactly that of
filterpy.kalman.KalmanFilter (predict: x = F x, P = F P F^T + Q; update with the Joseph form),
which the tests check to ~1e-9.
"""

from __future__ import annotations

import numpy as np

STATE_DIM = 6
MEAS_DIM = 3

# H = [I3 0]: the filter observes position only.
MEASUREMENT_MATRIX = np.hstack([np.eye(MEAS_DIM), np.zeros((MEAS_DIM, MEAS_DIM))])  # (3, 6)


def constant_velocity_transition(dt: float) -> np.ndarray:
    """F for a time step of dt seconds: p' = p + dt v, v' = v."""
    transition = np.eye(STATE_DIM)  # (6, 6)
    transition[:3, 3:] = dt * np.eye(3)
    return transition


def white_acceleration_noise(dt: float, accel_std: float) -> np.ndarray:
    """Q for piecewise-constant white acceleration of std accel_std (m/s^2) on each axis.

    The acceleration over one step enters as G a with G = [dt^2/2, dt] per axis, so
    Q = accel_std^2 G G^T; this equals filterpy's Q_discrete_white_noise(2, dt, var,
    block_size=3, order_by_dim=False).
    """
    var = accel_std**2
    eye3 = np.eye(3)
    noise = np.empty((STATE_DIM, STATE_DIM))  # (6, 6)
    noise[:3, :3] = var * dt**4 / 4.0 * eye3
    noise[:3, 3:] = var * dt**3 / 2.0 * eye3
    noise[3:, :3] = var * dt**3 / 2.0 * eye3
    noise[3:, 3:] = var * dt**2 * eye3
    return noise


def initiate(positions: np.ndarray, covariances: np.ndarray, velocity_std: float):
    """New tracks at measured positions, at rest, with a wide isotropic velocity prior.

    positions (M, 3), covariances (M, 3, 3) -> states (M, 6), state covariances (M, 6, 6).
    """
    count = positions.shape[0]
    states = np.zeros((count, STATE_DIM))  # (M, 6)
    states[:, :3] = positions
    state_covs = np.zeros((count, STATE_DIM, STATE_DIM))  # (M, 6, 6)
    state_covs[:, :3, :3] = covariances
    state_covs[:, 3:, 3:] = velocity_std**2 * np.eye(3)
    return states, state_covs


def predict(states: np.ndarray, state_covs: np.ndarray, transition: np.ndarray,
            process_noise: np.ndarray):
    """One prediction step for every track: states (N, 6), state_covs (N, 6, 6)."""
    predicted_states = states @ transition.T  # (N, 6)
    predicted_covs = transition @ state_covs @ transition.T + process_noise  # (N, 6, 6)
    return predicted_states, predicted_covs


def symmetric_3x3_inverse(matrices: np.ndarray):
    """Inverse and determinant of a stack of symmetric 3x3 matrices, in closed form.

    matrices (K, 3, 3) -> inverses (K, 3, 3), determinants (K,). Only the upper triangle is read.
    np.linalg.inv on tiny matrices is dominated by per-matrix overhead; the adjugate formula
    is a handful of vectorised multiplies and is exact enough for the well-conditioned
    innovation covariances met here (P + R with R positive definite).
    """
    a, b, c = matrices[:, 0, 0], matrices[:, 0, 1], matrices[:, 0, 2]
    d, e, f = matrices[:, 1, 1], matrices[:, 1, 2], matrices[:, 2, 2]
    cof_00 = d * f - e * e
    cof_01 = c * e - b * f
    cof_02 = b * e - c * d
    cof_11 = a * f - c * c
    cof_12 = b * c - a * e
    cof_22 = a * d - b * b
    determinants = a * cof_00 + b * cof_01 + c * cof_02  # (K,)
    adjugate = np.stack(
        [cof_00, cof_01, cof_02, cof_01, cof_11, cof_12, cof_02, cof_12, cof_22], axis=-1
    ).reshape(-1, 3, 3)  # (K, 3, 3)
    return adjugate / determinants[:, None, None], determinants


def mahalanobis_sq(residuals: np.ndarray, innovation_covs: np.ndarray):
    """Squared Mahalanobis distance y^T S^-1 y and ln|S| per pair.

    residuals (K, 3), innovation_covs (K, 3, 3) -> (K,), (K,).
    """
    inverses, determinants = symmetric_3x3_inverse(innovation_covs)
    distances_sq = np.einsum("ki,kij,kj->k", residuals, inverses, residuals)  # (K,)
    return distances_sq, np.log(determinants)


def update(states: np.ndarray, state_covs: np.ndarray, positions: np.ndarray,
           covariances: np.ndarray):
    """Measurement update of K tracks with one position each.

    states (K, 6), state_covs (K, 6, 6), positions (K, 3), covariances (K, 3, 3).
    The Joseph form keeps P symmetric positive definite over long runs, as filterpy does.
    """
    innovation_covs = state_covs[:, :3, :3] + covariances  # (K, 3, 3) S = H P H^T + R
    inverse_innovation, _ = symmetric_3x3_inverse(innovation_covs)
    cross_covs = state_covs[:, :, :3]  # (K, 6, 3) P H^T
    gains = cross_covs @ inverse_innovation  # (K, 6, 3)
    residuals = positions - states[:, :3]  # (K, 3)
    updated_states = states + np.einsum("kij,kj->ki", gains, residuals)  # (K, 6)
    identity_minus_kh = np.broadcast_to(np.eye(STATE_DIM), state_covs.shape).copy()  # (K, 6, 6)
    identity_minus_kh[:, :, :3] -= gains
    updated_covs = (
        identity_minus_kh @ state_covs @ identity_minus_kh.transpose(0, 2, 1)
        + gains @ covariances @ gains.transpose(0, 2, 1)
    )  # (K, 6, 6)
    return updated_states, updated_covs
