"""Gated global-nearest-neighbour association of predicted tracks with 3D detections.

A pair (track i, detection j) is admissible when its squared Mahalanobis distance
d2 = y^T S^-1 y, with y = z_j - H x_i and S = H P_i H^T + R_j, is within the chi-square gate.
Among admissible pairs the assignment takes the largest number of pairs and, among those,
the smallest total cost d2 + ln|S| (twice the Gaussian negative log-likelihood up to a
constant). The ln|S| term matters: with d2 alone a track whose covariance has grown (a lost
track being coasted) looks close to everything and would steal the detections of confident
neighbours.

``associate`` avoids the dense N x M problem: a KD-tree gives candidate pairs within a
Euclidean radius that provably contains the gate, Mahalanobis distances are evaluated only
for those, and the admissible pairs split into connected components that are solved
independently (single-pair components directly, vectorised). ``associate_dense`` solves the
same problem in one dense matrix and is the reference it is tested against.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .kalman import mahalanobis_sq

_EMPTY = np.empty(0, dtype=np.intp)


def _solve_pairs(track_idx: np.ndarray, det_idx: np.ndarray, costs: np.ndarray,
                 max_cardinality: bool = True):
    """Max-cardinality, then min-cost matching over the given admissible pairs (K,) each.

    Inadmissible cells get a cost C larger than any gain from reshuffling admissible ones
    (C > k * spread with k = min(rows, cols)), so the solver never trades an admissible pair
    for a cheaper arrangement with fewer pairs; assignments landing on C cells are dropped.
    With ``max_cardinality=False`` the costs are taken as they are (negative: worth matching)
    and inadmissible cells cost 0, so the solver minimises the total cost alone.
    """
    rows, row_of_pair = np.unique(track_idx, return_inverse=True)
    cols, col_of_pair = np.unique(det_idx, return_inverse=True)
    if max_cardinality:
        shifted = costs - costs.min()  # (K,) >= 0; a common shift does not change the optimum
        forbidden_cost = min(rows.size, cols.size) * (shifted.max() + 1.0) + 1.0
    else:
        shifted, forbidden_cost = np.minimum(costs, 0.0), 0.0
    matrix = np.full((rows.size, cols.size), forbidden_cost)  # (R, C)
    matrix[row_of_pair, col_of_pair] = shifted
    admissible = np.zeros(matrix.shape, dtype=bool)
    admissible[row_of_pair, col_of_pair] = True
    assigned_rows, assigned_cols = linear_sum_assignment(matrix)
    keep = admissible[assigned_rows, assigned_cols]
    return rows[assigned_rows[keep]], cols[assigned_cols[keep]]


@dataclass(frozen=True)
class GateOptions:
    """How pairs are gated and costed (the defaults are the classical chi-square gate).

    - ``log_det``: add ln|S| to the cost d2 (the Gaussian negative log-likelihood);
    - ``min_gate_m``: a pair this close in metres is admissible whatever d2 (a metric floor:
      an over-confident covariance cannot reject a detection within one drone's reach);
    - ``max_gate_m``: a pair farther than this in metres is never admissible (a metric ceiling:
      a track with a grown covariance cannot reach across the swarm);
    - ``max_cardinality``: first the most pairs, then the least cost; False: the least total
      of d2 - gate over the matched pairs (no ln|S|; a pair admitted by the metric floor beyond
      the gate counts as at the gate), as a plain cost-thresholded assignment does.
    """

    log_det: bool = True
    min_gate_m: float = 0.0
    max_gate_m: float = math.inf
    max_cardinality: bool = True


DEFAULT_GATE_OPTIONS = GateOptions()


def _pair_costs(track_positions, track_covs, det_positions, det_covs, track_idx, det_idx, gate,
                options: GateOptions = DEFAULT_GATE_OPTIONS):
    """Cost of the given pairs and whether each is admissible (see GateOptions)."""
    residuals = det_positions[det_idx] - track_positions[track_idx]  # (K, 3)
    innovation_covs = track_covs[track_idx] + det_covs[det_idx]  # (K, 3, 3)
    distances_sq, log_dets = mahalanobis_sq(residuals, innovation_covs)
    inside = distances_sq <= gate
    if options.min_gate_m > 0.0 or options.max_gate_m < math.inf:
        metric_sq = np.einsum("ki,ki->k", residuals, residuals)  # (K,)
        inside |= metric_sq <= options.min_gate_m**2
        inside &= metric_sq <= options.max_gate_m**2
    return _costs(distances_sq, log_dets, gate, options), inside


def _costs(distances_sq, log_dets, gate, options: GateOptions):
    if not options.max_cardinality:
        return np.minimum(distances_sq, gate) - gate - 1e-9  # < 0: every admissible pair pays
    return distances_sq + log_dets if options.log_det else distances_sq


def candidate_pairs(track_positions: np.ndarray, track_covs: np.ndarray,
                    det_positions: np.ndarray, det_covs: np.ndarray, gate: float,
                    min_radius_m: float = 0.0):
    """All pairs that could pass the gate, found by a KD-tree radius search.

    d2 >= |y|^2 / lambda_max(S) and lambda_max(S) <= trace(P_i) + max_j trace(R_j), so
    |y| <= sqrt(gate * (trace(P_i) + max_j trace(R_j))) holds for every admissible pair: the
    per-track radius never misses one. Returns track indices (K,) and detection indices (K,).
    """
    if track_positions.shape[0] == 0 or det_positions.shape[0] == 0:
        return _EMPTY, _EMPTY
    max_det_trace = np.trace(det_covs, axis1=1, axis2=2).max()
    radii = np.sqrt(gate * (np.trace(track_covs, axis1=1, axis2=2) + max_det_trace))  # (N,)
    radii = np.maximum(radii, min_radius_m)
    neighbours = cKDTree(det_positions).query_ball_point(track_positions, radii)
    counts = np.fromiter(map(len, neighbours), dtype=np.intp, count=len(neighbours))  # (N,)
    det_idx = np.fromiter(itertools.chain.from_iterable(neighbours), dtype=np.intp,
                          count=int(counts.sum()))
    track_idx = np.repeat(np.arange(track_positions.shape[0]), counts)
    return track_idx, det_idx


def associate(track_positions: np.ndarray, track_covs: np.ndarray,
              det_positions: np.ndarray, det_covs: np.ndarray, gate: float,
              options: GateOptions = DEFAULT_GATE_OPTIONS):
    """Match N predicted tracks to M detections; returns matched (track, detection) indices.

    track_positions (N, 3), track_covs (N, 3, 3) position block of P, det_positions (M, 3),
    det_covs (M, 3, 3). Each track and each detection appears at most once in the result.
    """
    track_idx, det_idx = candidate_pairs(track_positions, track_covs, det_positions, det_covs,
                                         gate, options.min_gate_m)
    if track_idx.size == 0:
        return _EMPTY, _EMPTY
    costs, inside = _pair_costs(track_positions, track_covs, det_positions, det_covs,
                                track_idx, det_idx, gate, options)
    track_idx, det_idx, costs = track_idx[inside], det_idx[inside], costs[inside]
    if track_idx.size == 0:
        return _EMPTY, _EMPTY

    # Components of the bipartite graph of admissible pairs (tracks first, then detections).
    num_tracks = track_positions.shape[0]
    num_nodes = num_tracks + det_positions.shape[0]
    graph = coo_matrix((np.ones(track_idx.size), (track_idx, num_tracks + det_idx)),
                       shape=(num_nodes, num_nodes))
    _, node_labels = connected_components(graph, directed=False)
    pair_labels = node_labels[track_idx]  # (K,)
    pairs_per_component = np.bincount(pair_labels)

    # A component with a single admissible pair is one track and one detection: match it.
    lone = pairs_per_component[pair_labels] == 1
    matched_tracks, matched_dets = [track_idx[lone]], [det_idx[lone]]
    shared = np.flatnonzero(~lone)
    if shared.size:
        shared = shared[np.argsort(pair_labels[shared], kind="stable")]
        boundaries = np.flatnonzero(np.diff(pair_labels[shared])) + 1
        for group in np.split(shared, boundaries):
            rows, cols = _solve_pairs(track_idx[group], det_idx[group], costs[group],
                                      options.max_cardinality)
            matched_tracks.append(rows)
            matched_dets.append(cols)
    return np.concatenate(matched_tracks), np.concatenate(matched_dets)


def associate_dense(track_positions: np.ndarray, track_covs: np.ndarray,
                    det_positions: np.ndarray, det_covs: np.ndarray, gate: float,
                    options: GateOptions = DEFAULT_GATE_OPTIONS):
    """Reference for ``associate``: every pair evaluated with np.linalg, one dense solve."""
    num_tracks, num_dets = track_positions.shape[0], det_positions.shape[0]
    if num_tracks == 0 or num_dets == 0:
        return _EMPTY, _EMPTY
    residuals = det_positions[None, :, :] - track_positions[:, None, :]  # (N, M, 3)
    innovation_covs = track_covs[:, None] + det_covs[None, :]  # (N, M, 3, 3)
    solved = np.linalg.solve(innovation_covs, residuals[..., None])[..., 0]  # (N, M, 3)
    distances_sq = np.sum(residuals * solved, axis=-1)  # (N, M)
    _, log_dets = np.linalg.slogdet(innovation_covs)  # (N, M)
    metric_sq = np.sum(residuals**2, axis=-1)  # (N, M)
    inside = ((distances_sq <= gate) | (metric_sq <= options.min_gate_m**2)) \
        & (metric_sq <= options.max_gate_m**2)
    track_idx, det_idx = np.nonzero(inside)
    if track_idx.size == 0:
        return _EMPTY, _EMPTY
    costs = _costs(distances_sq[track_idx, det_idx], log_dets[track_idx, det_idx], gate, options)
    return _solve_pairs(track_idx, det_idx, costs, options.max_cardinality)
