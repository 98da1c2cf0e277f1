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

# The batched steps work through at most this many tracks at a time, so that their temporaries
# stay in the cache and in memory the allocator already holds: whole, ten thousand tracks'
# temporaries were fresh pages every frame (about 5,900 page faults an update), which cost a
# quarter of the update on the 2-core VM.
CHUNK_TRACKS = 2048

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


def predict_constant_velocity(states: np.ndarray, state_covs: np.ndarray, dt: float,
                              noise: np.ndarray, noise_factors: np.ndarray) -> None:
    """``predict`` with F = constant_velocity_transition(dt) and Q = noise (6, 6) (a
    white_acceleration_noise) times each track's noise_factors (N,), in place on states (N, 6)
    and state_covs (N, 6, 6).

    F P F^T in 3x3 blocks (pp' = pp + dt (pv + vp + dt vv), pv' = pv + dt vv, vp' = vp + dt vv,
    vv' = vv) and Q on the blocks' diagonals only: the stacked 6x6 matmuls and the (N, 6, 6) Q
    they need took 2.5 times as long for ten thousand tracks; and pv + vp keeps pp' as symmetric
    as pp was.
    """
    states[:, :3] += dt * states[:, 3:]
    for start in range(0, state_covs.shape[0], CHUNK_TRACKS):
        block = state_covs[start:start + CHUNK_TRACKS]
        # Component-major (6, 6, C): each block's entries are rows along the tracks, where a
        # strided (C, 3, 3) view would loop over 3 entries at a time.
        covs = np.ascontiguousarray(np.moveaxis(block, 0, -1))
        velocity_step = dt * covs[3:, 3:]
        covs[:3, :3] += dt * (covs[:3, 3:] + covs[3:, :3] + velocity_step)  # before pv and vp change
        covs[:3, 3:] += velocity_step
        covs[3:, :3] += velocity_step
        factors = noise_factors[start:start + CHUNK_TRACKS]
        for axis in range(MEAS_DIM):
            # Q is a multiple of I3 in each block (white_acceleration_noise): only diagonals change.
            for row, col in ((axis, axis), (axis, axis + 3), (axis + 3, axis), (axis + 3, axis + 3)):
                covs[row, col] += factors * noise[row, col]
        block[...] = np.moveaxis(covs, -1, 0)


# The upper triangle of a symmetric 3x3 matrix, the only entries the closed forms read.
UPPER_TRIANGLE = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _adjugate_and_determinant(a, b, c, d, e, f):
    """The upper triangle (00, 01, 02, 11, 12, 22) of the adjugate of the symmetric 3x3 matrix
    with upper triangle a, b, c, d, e, f (arrays of one shape, one entry per matrix), and its
    determinant."""
    cofactors = (d * f - e * e, c * e - b * f, b * e - c * d, a * f - c * c, b * c - a * e, a * d - b * b)
    return cofactors, a * cofactors[0] + b * cofactors[1] + c * cofactors[2]


def symmetric_3x3_inverse(matrices: np.ndarray):
    """Inverse and determinant of a stack of symmetric 3x3 matrices, in closed form.

    matrices (K, 3, 3) -> inverses (K, 3, 3), determinants (K,). Only the upper triangle is read.
    np.linalg.inv on tiny matrices is dominated by per-matrix overhead; the adjugate formula
    is a handful of vectorised multiplies and is exact enough for the well-conditioned
    innovation covariances met here (P + R with R positive definite).
    """
    (c00, c01, c02, c11, c12, c22), determinants = _adjugate_and_determinant(
        *(matrices[:, i, j] for i, j in UPPER_TRIANGLE))
    adjugate = np.stack([c00, c01, c02, c01, c11, c12, c02, c12, c22], axis=-1).reshape(-1, 3, 3)  # (K, 3, 3)
    return adjugate / determinants[:, None, None], determinants


def fuse_measurements(rows: np.ndarray, positions: np.ndarray, covariances: np.ndarray):
    """Several independent position measurements of one track as one: rows (K,) the track each
    measurement (K, 3) with covariance (K, 3, 3) is of -> the distinct rows (U,), and for each the
    information-weighted mean (U, 3) and its covariance (U, 3, 3), R = (sum R_i^-1)^-1 and
    z = R sum R_i^-1 z_i.

    With H = [I 0] and independent noise, one Kalman update with the fused measurement is the
    same as updating with each in turn (the information filter's sum). A row measured once
    keeps its measurement as given (no inversion).
    """
    unique, inverse, counts = np.unique(rows, return_inverse=True, return_counts=True)
    if unique.size == rows.size:
        order = np.argsort(rows)
        return rows[order], positions[order], covariances[order]
    fused_positions, fused_covs = np.empty((unique.size, 3)), np.empty((unique.size, 3, 3))
    single = counts[inverse] == 1  # (K,) the measurements of rows measured once
    fused_covs[inverse[single]] = covariances[single]
    fused_positions[inverse[single]] = positions[single]
    several = ~single
    informations, _ = symmetric_3x3_inverse(covariances[several])  # (S, 3, 3)
    targets = np.flatnonzero(counts > 1)  # (G,) the rows measured several times, in unique's order
    slot = np.searchsorted(targets, inverse[several])  # (S,) each measurement's group
    information = np.zeros((targets.size, 3, 3))
    np.add.at(information, slot, informations)
    weighted = np.zeros((targets.size, 3))
    np.add.at(weighted, slot, np.einsum("kij,kj->ki", informations, positions[several]))
    covs, _ = symmetric_3x3_inverse(information)
    fused_covs[targets] = covs
    fused_positions[targets] = np.einsum("kij,kj->ki", covs, weighted)
    return unique, fused_positions, fused_covs


def mahalanobis_sq(residuals: np.ndarray, innovation_covs: np.ndarray):
    """Squared Mahalanobis distance y^T S^-1 y and ln|S| per pair.

    residuals (K, 3), innovation_covs (K, 3, 3) -> (K,), (K,).
    """
    return mahalanobis_sq_of_entries(tuple(residuals[:, i] for i in range(3)),
                                     tuple(innovation_covs[:, i, j] for i, j in UPPER_TRIANGLE))


def mahalanobis_sq_of_entries(residuals, innovation_covs):
    """``mahalanobis_sq`` from the residuals' 3 entries and the innovation covariances' upper
    triangle (UPPER_TRIANGLE's 6 entries), (K,) each. The quadratic form is taken on the
    adjugate's six distinct entries, without building S^-1."""
    (c00, c01, c02, c11, c12, c22), determinants = _adjugate_and_determinant(*innovation_covs)
    y0, y1, y2 = residuals
    quadratic = (c00 * y0 * y0 + c11 * y1 * y1 + c22 * y2 * y2
                 + 2.0 * (c01 * y0 * y1 + c02 * y0 * y2 + c12 * y1 * y2))
    return quadratic / determinants, np.log(determinants)


def update(states: np.ndarray, state_covs: np.ndarray, positions: np.ndarray,
           covariances: np.ndarray):
    """Measurement update of K tracks with one position each.

    states (K, 6), state_covs (K, 6, 6), positions (K, 3), covariances (K, 3, 3) -> updated
    states (K, 6), state covariances (K, 6, 6) (a view of a component-major array).
    The Joseph form keeps P symmetric positive definite over long runs, as filterpy does.
    """
    covs = np.ascontiguousarray(np.moveaxis(state_covs, 0, -1))  # (6, 6, K)
    updated_states = _update_component_major(states, covs, positions, covariances)
    return updated_states, np.moveaxis(covs, -1, 0)


def update_rows(states: np.ndarray, state_covs: np.ndarray, rows: np.ndarray, positions: np.ndarray,
                covariances: np.ndarray) -> None:
    """``update`` of the tracks ``rows`` (K,) of states (N, 6) and state_covs (N, 6, 6), in place,
    with positions (K, 3) and covariances (K, 3, 3); in chunks of CHUNK_TRACKS (see there)."""
    for start in range(0, rows.size, CHUNK_TRACKS):
        chunk = slice(start, start + CHUNK_TRACKS)
        covs = np.ascontiguousarray(np.moveaxis(np.take(state_covs, rows[chunk], axis=0), 0, -1))  # (6, 6, C)
        states[rows[chunk]] = _update_component_major(states[rows[chunk]], covs, positions[chunk], covariances[chunk])
        state_covs[rows[chunk]] = np.moveaxis(covs, -1, 0)


def _update_component_major(states: np.ndarray, covs: np.ndarray, positions: np.ndarray,
                            covariances: np.ndarray) -> np.ndarray:
    """The update of states (K, 6) (returned, updated) and covs (6, 6, K) (updated in place).

    The products run component-major (one entry of every track's matrix per contiguous row), so
    numpy's loops run along the tracks: a stack of 6x6 and 3x3 matmuls spends most of its time
    in per-matrix overhead. The (6, 6, K) arrays are updated in place: on the 2-core VM a fresh
    array of ten thousand tracks' covariances costs more in page faults than its arithmetic.
    """
    measured_covs = np.ascontiguousarray(np.moveaxis(covariances, 0, -1))  # (3, 3, K) R
    innovation_covs = covs[:3, :3] + measured_covs  # (3, 3, K) S = H P H^T + R
    (c00, c01, c02, c11, c12, c22), determinants = _adjugate_and_determinant(
        *(innovation_covs[i, j] for i, j in UPPER_TRIANGLE))
    inverse_innovation = np.array([[c00, c01, c02], [c01, c11, c12], [c02, c12, c22]]) / determinants  # (3, 3, K)
    gains = np.einsum("ijk,jlk->ilk", covs[:, :3], inverse_innovation)  # (6, 3, K) P H^T S^-1
    residuals = positions - states[:, :3]  # (K, 3)
    updated_states = states + np.einsum("ijk,kj->ki", gains, residuals)  # (K, 6)
    # Joseph form A P A^T + K R K^T with A = I - K H, factored: A P = P - K (H P), and
    # (A P) A^T + K R K^T = A P - (A P H^T - K R) K^T (for the optimal K the bracket is rounding).
    product = np.einsum("ijk,jlk->ilk", gains, covs[:3])  # (6, 6, K) K H P
    covs -= product  # A P
    bracket = covs[:, :3] - np.einsum("ijk,jlk->ilk", gains, measured_covs)  # (6, 3, K)
    covs -= np.einsum("ijk,ljk->ilk", bracket, gains, out=product)  # A P A^T + K R K^T
    return updated_states
