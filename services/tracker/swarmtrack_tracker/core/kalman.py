"""Batched 3D constant-velocity Kalman filter.

State per track: x = [px, py, pz, vx, vy, vz] (metres, metres/second), covariance P (6, 6).
Measurement: a 3D position z with its own covariance R (from triangulation), H = [I3 0].
Every function works on a stack of N tracks at once; the maths is exactly that of
filterpy.kalman.KalmanFilter (predict: x = F x, P = F P F^T + Q; update with the Joseph form),
which the tests check to ~1e-9. The tracker's two steps per frame (predict_constant_velocity,
update_rows) run in numba-compiled loops over the tracks, in place: a 6x6 filter is a few hundred
flops, and numpy spent more on each step's temporaries than on them (measured in
benchmarks/bench_tracker.py). The first call compiles them (cached on disk beside this file, or
in NUMBA_CACHE_DIR).
"""

from __future__ import annotations

import numba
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


def shift_rows(states: np.ndarray, state_covs: np.ndarray, rows: np.ndarray, dt: float) -> None:
    """The tracks ``rows`` moved dt seconds along their velocity with no process noise, in place:
    x = F x, P = F P F^T (dt < 0: where they were). Shifting by -dt undoes it exactly (F(-dt)
    is F(dt)'s inverse), so a measurement of an earlier instant updates the track as it was then
    and the result moves back: the update with H = [I, -dt I], without the process noise
    of the dt in between."""
    if not rows.size:
        return
    transition = constant_velocity_transition(dt)
    states[rows] = states[rows] @ transition.T
    state_covs[rows] = transition @ state_covs[rows] @ transition.T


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
    vv' = vv) and Q on the blocks' diagonals only, one track at a time in compiled code: the
    numpy form, however batched, paid for its temporaries (ten thousand tracks' covariances
    moved to component-major and back every frame) more than for its arithmetic; and pv + vp
    keeps pp' as symmetric as pp was.
    """
    _predict_constant_velocity(states, state_covs, float(dt), np.ascontiguousarray(noise, dtype=float),
                               np.ascontiguousarray(noise_factors, dtype=float))


@numba.njit(cache=True, nogil=True)
def _predict_constant_velocity(states, state_covs, dt, noise, noise_factors):  # pragma: no cover (compiled)
    for k in range(states.shape[0]):
        covs = state_covs[k]
        for i in range(3):
            states[k, i] += dt * states[k, i + 3]
            for j in range(3):  # pp first: it reads pv and vp before they change
                covs[i, j] += dt * (covs[i, j + 3] + covs[i + 3, j] + dt * covs[i + 3, j + 3])
        for i in range(3):
            for j in range(3):
                velocity_step = dt * covs[i + 3, j + 3]
                covs[i, j + 3] += velocity_step
                covs[i + 3, j] += velocity_step
        factor = noise_factors[k]
        for axis in range(3):
            # Q is a multiple of I3 in each block (white_acceleration_noise): only diagonals change.
            covs[axis, axis] += factor * noise[axis, axis]
            covs[axis, axis + 3] += factor * noise[axis, axis + 3]
            covs[axis + 3, axis] += factor * noise[axis + 3, axis]
            covs[axis + 3, axis + 3] += factor * noise[axis + 3, axis + 3]


def damp_velocities(states: np.ndarray, state_covs: np.ndarray, rows: np.ndarray, decay: float) -> None:
    """Scale the velocities of the tracks ``rows`` (K,) by ``decay``, in place, and their
    covariance with them (the velocity rows and columns of P, the velocity block twice)."""
    _damp_velocities(states, state_covs, np.ascontiguousarray(rows, dtype=np.intp), float(decay))


@numba.njit(cache=True, nogil=True)
def _damp_velocities(states, state_covs, rows, decay):  # pragma: no cover (compiled)
    for row in rows:
        for i in range(3, 6):
            states[row, i] *= decay
            for j in range(6):
                state_covs[row, i, j] *= decay
                state_covs[row, j, i] *= decay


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


@numba.njit(cache=True, nogil=True)
def _adjugate_3x3(a, b, c, d, e, f):  # pragma: no cover (compiled)
    """``_adjugate_and_determinant`` of one matrix, for the compiled loops: the adjugate's upper
    triangle (00, 01, 02, 11, 12, 22) and the determinant. The loops that call it live in this
    file: numba's cache notices an edit of the caller's own file only."""
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    return c00, c01, c02, c11, c12, c22, a * c00 + b * c01 + c * c02


@numba.njit(cache=True, nogil=True)
def _mahalanobis_sq(a, b, c, d, e, f, y0, y1, y2):  # pragma: no cover (compiled)
    """y^T S^-1 y and |S| for the symmetric S with upper triangle a..f, on S's adjugate."""
    c00, c01, c02, c11, c12, c22, determinant = _adjugate_3x3(a, b, c, d, e, f)
    quadratic = (c00 * y0 * y0 + c11 * y1 * y1 + c22 * y2 * y2
                 + 2.0 * (c01 * y0 * y1 + c02 * y0 * y2 + c12 * y1 * y2))
    return quadratic / determinant, determinant


def pair_distances(track_positions, track_covs, det_positions, det_covs, track_idx, det_idx):
    """(K,) each for the pairs (track_idx, det_idx) (K,) of tracks (positions (N, 3), position
    covariances (N, 3, 3)) and detections ((M, 3), (M, 3, 3)): the squared Mahalanobis distance
    y^T S^-1 y, ln|S| and the squared metric distance |y|^2, with y = z_j - x_i and S = P_i + R_j."""
    return _pair_distances(track_positions, track_covs, det_positions, det_covs, track_idx, det_idx)


@numba.njit(cache=True, nogil=True)
def _pair_distances(track_positions, track_covs, det_positions, det_covs, track_idx, det_idx):  # pragma: no cover
    count = track_idx.size
    distances_sq, log_dets, metric_sq = np.empty(count), np.empty(count), np.empty(count)
    for k in range(count):
        i, j = track_idx[k], det_idx[k]
        y0 = det_positions[j, 0] - track_positions[i, 0]
        y1 = det_positions[j, 1] - track_positions[i, 1]
        y2 = det_positions[j, 2] - track_positions[i, 2]
        distances_sq[k], determinant = _mahalanobis_sq(
            track_covs[i, 0, 0] + det_covs[j, 0, 0], track_covs[i, 0, 1] + det_covs[j, 0, 1],
            track_covs[i, 0, 2] + det_covs[j, 0, 2], track_covs[i, 1, 1] + det_covs[j, 1, 1],
            track_covs[i, 1, 2] + det_covs[j, 1, 2], track_covs[i, 2, 2] + det_covs[j, 2, 2], y0, y1, y2)
        log_dets[k] = np.log(determinant)
        metric_sq[k] = y0 * y0 + y1 * y1 + y2 * y2
    return distances_sq, log_dets, metric_sq


def innovation_statistics(states: np.ndarray, state_covs: np.ndarray, rows: np.ndarray, positions: np.ndarray,
                          covariances: np.ndarray):
    """For the tracks ``rows`` (K,) of states (N, 6), state_covs (N, 6, 6) and their measured
    positions (K, 3), covariances (K, 3, 3), before the update: the squared Mahalanobis distance
    of each innovation y^T S^-1 y (the normalised innovation squared), |y|^2 and trace(S), (K,)
    each, with y = z - H x and S = H P H^T + R. The quadratic form is taken on the adjugate's six
    distinct entries, without building S^-1."""
    return _innovation_statistics(states, state_covs, np.ascontiguousarray(rows, dtype=np.intp),
                                  np.ascontiguousarray(positions, dtype=float),
                                  np.ascontiguousarray(covariances, dtype=float))


@numba.njit(cache=True, nogil=True)
def _innovation_statistics(states, state_covs, rows, positions, covariances):  # pragma: no cover (compiled)
    count = rows.size
    distances_sq, residuals_sq, traces = np.empty(count), np.empty(count), np.empty(count)
    for k in range(count):
        covs, measured_cov = state_covs[rows[k]], covariances[k]
        y0 = positions[k, 0] - states[rows[k], 0]
        y1 = positions[k, 1] - states[rows[k], 1]
        y2 = positions[k, 2] - states[rows[k], 2]
        a, b, c = covs[0, 0] + measured_cov[0, 0], covs[0, 1] + measured_cov[0, 1], covs[0, 2] + measured_cov[0, 2]
        d, e, f = covs[1, 1] + measured_cov[1, 1], covs[1, 2] + measured_cov[1, 2], covs[2, 2] + measured_cov[2, 2]
        distances_sq[k], _ = _mahalanobis_sq(a, b, c, d, e, f, y0, y1, y2)
        residuals_sq[k] = y0 * y0 + y1 * y1 + y2 * y2
        traces[k] = a + d + f
    return distances_sq, residuals_sq, traces


def update(states: np.ndarray, state_covs: np.ndarray, positions: np.ndarray,
           covariances: np.ndarray):
    """Measurement update of K tracks with one position each.

    states (K, 6), state_covs (K, 6, 6), positions (K, 3), covariances (K, 3, 3) -> updated
    copies of states (K, 6) and state covariances (K, 6, 6).
    The Joseph form keeps P symmetric positive definite over long runs, as filterpy does.
    """
    updated_states, updated_covs = np.array(states, dtype=float), np.array(state_covs, dtype=float)
    update_rows(updated_states, updated_covs, np.arange(updated_states.shape[0]), positions, covariances)
    return updated_states, updated_covs


def update_rows(states: np.ndarray, state_covs: np.ndarray, rows: np.ndarray, positions: np.ndarray,
                covariances: np.ndarray) -> None:
    """``update`` of the tracks ``rows`` (K,) of states (N, 6) and state_covs (N, 6, 6), in place,
    with positions (K, 3) and covariances (K, 3, 3); the other rows are left as they are.

    One track at a time in compiled code (see predict_constant_velocity); the products are
    those of filterpy's Joseph form, factored: with A = I - K H, A P = P - K (H P), and
    (A P) A^T + K R K^T = A P - (A P H^T - K R) K^T (for the optimal K the bracket is rounding).
    """
    _update_rows(states, state_covs, np.ascontiguousarray(rows, dtype=np.intp),
                 np.ascontiguousarray(positions, dtype=float), np.ascontiguousarray(covariances, dtype=float))


@numba.njit(cache=True, nogil=True)
def _update_rows(states, state_covs, rows, positions, covariances):  # pragma: no cover (compiled)
    gain = np.empty((6, 3))  # K = P H^T S^-1
    inverse = np.empty((3, 3))  # S^-1
    applied = np.empty((6, 6))  # A P
    bracket = np.empty((6, 3))  # A P H^T - K R
    for k in range(rows.size):
        row = rows[k]
        covs, measured_cov = state_covs[row], covariances[k]
        a, b, c = covs[0, 0] + measured_cov[0, 0], covs[0, 1] + measured_cov[0, 1], covs[0, 2] + measured_cov[0, 2]
        d, e, f = covs[1, 1] + measured_cov[1, 1], covs[1, 2] + measured_cov[1, 2], covs[2, 2] + measured_cov[2, 2]
        c00, c01, c02, c11, c12, c22, determinant = _adjugate_3x3(a, b, c, d, e, f)
        inverse[0, 0], inverse[0, 1], inverse[0, 2] = c00 / determinant, c01 / determinant, c02 / determinant
        inverse[1, 1], inverse[1, 2], inverse[2, 2] = c11 / determinant, c12 / determinant, c22 / determinant
        inverse[1, 0], inverse[2, 0], inverse[2, 1] = inverse[0, 1], inverse[0, 2], inverse[1, 2]
        for i in range(6):
            for j in range(3):
                gain[i, j] = covs[i, 0] * inverse[0, j] + covs[i, 1] * inverse[1, j] + covs[i, 2] * inverse[2, j]
        residual0 = positions[k, 0] - states[row, 0]
        residual1 = positions[k, 1] - states[row, 1]
        residual2 = positions[k, 2] - states[row, 2]
        for i in range(6):
            states[row, i] += gain[i, 0] * residual0 + gain[i, 1] * residual1 + gain[i, 2] * residual2
        for i in range(6):
            for j in range(6):
                applied[i, j] = covs[i, j] - (gain[i, 0] * covs[0, j] + gain[i, 1] * covs[1, j] + gain[i, 2] * covs[2, j])
        for i in range(6):
            for j in range(3):
                bracket[i, j] = applied[i, j] - (gain[i, 0] * measured_cov[0, j] + gain[i, 1] * measured_cov[1, j]
                                                 + gain[i, 2] * measured_cov[2, j])
        for i in range(6):
            for j in range(6):
                covs[i, j] = applied[i, j] - (bracket[i, 0] * gain[j, 0] + bracket[i, 1] * gain[j, 1]
                                              + bracket[i, 2] * gain[j, 2])


# ---- the IMM's steps (imm.py), compiled here beside the loops they share ----------------------


def imm_mix(mode_probs: np.ndarray, mode_states: np.ndarray, mode_covs: np.ndarray, transition: np.ndarray) -> None:
    """The IMM's interaction, in place: mode_probs (N, M) become the predicted odds c_j =
    sum_i p_ij mu_i, and each mode's state (N, M, 6) and covariance (N, M, 6, 6) the mixture of
    all modes weighted by mu_i|j = p_ij mu_i / c_j (its spread included); ``transition`` (M, M)."""
    _imm_mix(mode_probs, mode_states, mode_covs, np.ascontiguousarray(transition, dtype=float))


@numba.njit(cache=True, nogil=True)
def _imm_mix(probs, states, covs, transition):  # pragma: no cover (compiled)
    count, modes = probs.shape
    predicted = np.empty(modes)
    weights = np.empty((modes, modes))  # [i, j]: mu_i|j
    mixed_states = np.empty((modes, 6))
    mixed_covs = np.empty((modes, 6, 6))
    for n in range(count):
        for j in range(modes):
            odds = 0.0
            for i in range(modes):
                odds += probs[n, i] * transition[i, j]
            predicted[j] = odds
            for i in range(modes):
                weights[i, j] = probs[n, i] * transition[i, j] / odds
        for j in range(modes):
            _mixture(weights[:, j], states[n], covs[n], mixed_states[j], mixed_covs[j])
        for j in range(modes):  # after every mode's mixture: each reads the modes as they were
            probs[n, j] = predicted[j]
            for d in range(6):
                states[n, j, d] = mixed_states[j, d]
                for e in range(6):
                    covs[n, j, d, e] = mixed_covs[j, d, e]


def imm_combine(rows: np.ndarray, mode_probs: np.ndarray, mode_states: np.ndarray, mode_covs: np.ndarray,
                states: np.ndarray, state_covs: np.ndarray) -> None:
    """The tracks ``rows`` (K,): their states (N, 6) and state_covs (N, 6, 6) set, in place, to
    the moment-matched mixture of their modes (mode_probs (N, M), mode_states, mode_covs)."""
    _imm_combine(np.ascontiguousarray(rows, dtype=np.intp), mode_probs, mode_states, mode_covs, states, state_covs)


@numba.njit(cache=True, nogil=True)
def _imm_combine(rows, probs, mode_states, mode_covs, states, state_covs):  # pragma: no cover (compiled)
    for k in range(rows.size):
        n = rows[k]
        _mixture(probs[n], mode_states[n], mode_covs[n], states[n], state_covs[n])


@numba.njit(cache=True, nogil=True)
def _mixture(weights, means, covs, mean, cov):  # pragma: no cover (compiled)
    """The moment-matched Gaussian of components (M, 6), (M, 6, 6) weighted by weights (M,),
    summing to 1, into mean (6,) and cov (6, 6): sum w_m (P_m + (x_m - x)(x_m - x)^T)."""
    components = weights.size
    for d in range(6):
        value = 0.0
        for m in range(components):
            value += weights[m] * means[m, d]
        mean[d] = value
    for d in range(6):
        for e in range(6):
            value = 0.0
            for m in range(components):
                value += weights[m] * (covs[m, d, e] + (means[m, d] - mean[d]) * (means[m, e] - mean[e]))
            cov[d, e] = value


def imm_posterior(rows: np.ndarray, positions: np.ndarray, covariances: np.ndarray, mode_probs: np.ndarray,
                  mode_states: np.ndarray, mode_covs: np.ndarray) -> None:
    """Before the tracks ``rows`` (K,) are updated with positions (K, 3), covariances (K, 3, 3):
    their mode odds (mode_probs (N, M)) times each mode's likelihood of its point, N(y; 0, S) with
    y = z - H x_m and S = H P_m H^T + R, normalised, in place."""
    _imm_posterior(np.ascontiguousarray(rows, dtype=np.intp), np.ascontiguousarray(positions, dtype=float),
                   np.ascontiguousarray(covariances, dtype=float), mode_probs, mode_states, mode_covs)


@numba.njit(cache=True, nogil=True)
def _imm_posterior(rows, positions, covariances, probs, mode_states, mode_covs):  # pragma: no cover (compiled)
    modes = probs.shape[1]
    log_posterior = np.empty(modes)
    for k in range(rows.size):
        n, measured_cov = rows[k], covariances[k]
        best = -np.inf
        for m in range(modes):
            covs = mode_covs[n, m]
            distance_sq, determinant = _mahalanobis_sq(
                covs[0, 0] + measured_cov[0, 0], covs[0, 1] + measured_cov[0, 1], covs[0, 2] + measured_cov[0, 2],
                covs[1, 1] + measured_cov[1, 1], covs[1, 2] + measured_cov[1, 2], covs[2, 2] + measured_cov[2, 2],
                positions[k, 0] - mode_states[n, m, 0], positions[k, 1] - mode_states[n, m, 1],
                positions[k, 2] - mode_states[n, m, 2])
            log_posterior[m] = np.log(max(probs[n, m], 1e-300)) - 0.5 * (distance_sq + np.log(determinant))
            best = max(best, log_posterior[m])
        total = 0.0
        for m in range(modes):
            log_posterior[m] = np.exp(log_posterior[m] - best)
            total += log_posterior[m]
        for m in range(modes):
            probs[n, m] = log_posterior[m] / total
