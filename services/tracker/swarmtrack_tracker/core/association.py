"""Gated global-nearest-neighbour association of predicted tracks with 3D detections.

A pair (track i, detection j) is admissible when its squared Mahalanobis distance
d2 = y^T S^-1 y, with y = z_j - H x_i and S = H P_i H^T + R_j, is within the chi-square gate.
Among admissible pairs the assignment takes the largest number of pairs and, among those,
the smallest total cost d2 + ln|S| (twice the Gaussian negative log-likelihood up to a
constant). The ln|S| term matters: with d2 alone a track whose covariance has grown (a lost
track being coasted) looks close to everything and would steal the detections of confident
neighbours.

``associate`` avoids the dense N x M problem: a grid search (neighbours.py) gives candidate
pairs within a Euclidean radius that provably contains the gate, Mahalanobis distances are
evaluated only for those (``gated_pairs``), and the admissible pairs split into connected
components that are solved independently (``solve_pairs``: components with one track or one
detection, nearly all of them, in one compiled pass; the others by linear_sum_assignment each).
``associate_dense`` solves the same problem in one dense matrix and is the reference it is
tested against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy.optimize import linear_sum_assignment

from .kalman import pair_distances
from .neighbours import pairs_within

_EMPTY = np.empty(0, dtype=np.intp)
_NO_COSTS = np.empty(0)


def _solve_pairs(track_idx: np.ndarray, det_idx: np.ndarray, costs: np.ndarray,
                 max_cardinality: bool = True):
    """Max-cardinality, then min-cost matching over the given admissible pairs (K,) each.

    Inadmissible cells get a cost C larger than any gain from reshuffling admissible ones
    (C > k * spread with k = min(rows, cols)), so the solver never trades an admissible pair
    for a cheaper arrangement with fewer pairs; assignments landing on C cells are dropped.
    With ``max_cardinality=False`` the costs are taken as they are (negative: worth matching)
    and inadmissible cells cost 0, so the solver minimises the total cost alone.
    """
    # np.unique's return_inverse costs three times this on a component's few pairs.
    rows, cols = np.unique(track_idx), np.unique(det_idx)
    row_of_pair, col_of_pair = np.searchsorted(rows, track_idx), np.searchsorted(cols, det_idx)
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
    distances_sq, log_dets, metric_sq = pair_distances(track_positions, track_covs, det_positions, det_covs,
                                                       track_idx, det_idx)
    inside = distances_sq <= gate
    if options.min_gate_m > 0.0 or options.max_gate_m < math.inf:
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
    """All pairs that could pass the gate, found by a radius search (neighbours.pairs_within).

    d2 >= |y|^2 / lambda_max(S) and lambda_max(S) <= trace(P_i) + max_j trace(R_j), so
    |y| <= sqrt(gate * (trace(P_i) + max_j trace(R_j))) holds for every admissible pair: the
    per-track radius never misses one. Returns track indices (K,) and detection indices (K,).
    """
    if track_positions.shape[0] == 0 or det_positions.shape[0] == 0:
        return _EMPTY, _EMPTY
    max_det_trace = (det_covs[:, 0, 0] + det_covs[:, 1, 1] + det_covs[:, 2, 2]).max()
    radii = np.sqrt(gate * (track_covs[:, 0, 0] + track_covs[:, 1, 1] + track_covs[:, 2, 2] + max_det_trace))  # (N,)
    return pairs_within(track_positions, np.maximum(radii, min_radius_m), det_positions)


def gated_pairs(track_positions: np.ndarray, track_covs: np.ndarray,
                det_positions: np.ndarray, det_covs: np.ndarray, gate: float,
                options: GateOptions = DEFAULT_GATE_OPTIONS):
    """The admissible (track, detection) pairs and their costs: (K,) track indices, (K,)
    detection indices, (K,) costs. Arguments as for ``associate``."""
    track_idx, det_idx = candidate_pairs(track_positions, track_covs, det_positions, det_covs,
                                         gate, options.min_gate_m)
    if track_idx.size == 0:
        return _EMPTY, _EMPTY, _NO_COSTS
    costs, inside = _pair_costs(track_positions, track_covs, det_positions, det_covs,
                                track_idx, det_idx, gate, options)
    return track_idx[inside], det_idx[inside], costs[inside]


def associate(track_positions: np.ndarray, track_covs: np.ndarray,
              det_positions: np.ndarray, det_covs: np.ndarray, gate: float,
              options: GateOptions = DEFAULT_GATE_OPTIONS):
    """Match N predicted tracks to M detections; returns matched (track, detection) indices.

    track_positions (N, 3), track_covs (N, 3, 3) position block of P, det_positions (M, 3),
    det_covs (M, 3, 3). Each track and each detection appears at most once in the result.
    """
    return solve_pairs(*gated_pairs(track_positions, track_covs, det_positions, det_covs, gate, options),
                       options.max_cardinality)


def solve_pairs(track_idx: np.ndarray, det_idx: np.ndarray, costs: np.ndarray,
                max_cardinality: bool = True):
    """The assignment (see the module docstring) over the admissible pairs track_idx (K,),
    det_idx (K,) with their costs (K,); returns the matched (track, detection) indices.

    Any subset of a frame's pairs may be given (the tracker's stages each take theirs): each
    connected component is solved on its own, its rows and columns in index order, so the result
    does not depend on which other tracks and detections exist.
    """
    if track_idx.size == 0:
        return _EMPTY, _EMPTY
    matched_tracks, matched_dets, in_star = _lone_and_stars(track_idx, det_idx, costs, max_cardinality)
    matched_tracks, matched_dets = [matched_tracks], [matched_dets]
    rest = np.flatnonzero(~in_star)
    if rest.size:
        pair_labels = _component_labels(track_idx[rest], det_idx[rest])
        by_component = np.argsort(pair_labels, kind="stable")
        rest, pair_labels = rest[by_component], pair_labels[by_component]
        for group in np.split(rest, np.flatnonzero(np.diff(pair_labels)) + 1):
            rows, cols = _solve_pairs(track_idx[group], det_idx[group], costs[group], max_cardinality)
            matched_tracks.append(rows)
            matched_dets.append(cols)
    return np.concatenate(matched_tracks), np.concatenate(matched_dets)


def _component_labels(track_idx: np.ndarray, det_idx: np.ndarray) -> np.ndarray:
    """(K,) for pairs (K,) of a bipartite graph: the connected component of each, as the least
    track index in it. Each round takes every detection's least track label over its pairs, then
    every track's least over its detections'; the few small components left after the stars
    settle in a few rounds, at a fraction of the overhead of a scipy sparse graph."""
    track_labels = np.arange(track_idx.max() + 1)
    det_labels = np.empty(det_idx.max() + 1, dtype=track_labels.dtype)
    while True:
        det_labels.fill(track_labels.size)
        np.minimum.at(det_labels, det_idx, track_labels[track_idx])
        settled = track_labels.copy()
        np.minimum.at(track_labels, track_idx, det_labels[det_idx])
        if np.array_equal(track_labels, settled):
            return track_labels[track_idx]


@numba.njit(cache=True, nogil=True)
def _lone_and_stars(track_idx, det_idx, costs, max_cardinality):  # pragma: no cover (compiled)
    """The components with one track or one detection (a star: it matches one pair; a lone pair
    is one), told from the pairs' degrees without labelling the graph: their matched tracks (S,)
    and detections (S,), and (K,) whether each pair is in one. A star's pair is the one
    ``_solve_pairs`` would choose: the least cost as its matrix holds it (max_cardinality: less
    the star's least; else min(cost, 0)), ties to the lowest index on the star's many side, as
    linear_sum_assignment breaks them."""
    num_tracks, num_dets = track_idx.max() + 1, det_idx.max() + 1
    pairs_of_track, pairs_of_det = np.zeros(num_tracks, np.int64), np.zeros(num_dets, np.int64)
    for k in range(track_idx.size):
        pairs_of_track[track_idx[k]] += 1
        pairs_of_det[det_idx[k]] += 1
    # A track's pairs whose detection has no other track (and the converse): all of them, a star.
    exclusive_of_track, exclusive_of_det = np.zeros(num_tracks, np.int64), np.zeros(num_dets, np.int64)
    for k in range(track_idx.size):
        if pairs_of_det[det_idx[k]] == 1:
            exclusive_of_track[track_idx[k]] += 1
        if pairs_of_track[track_idx[k]] == 1:
            exclusive_of_det[det_idx[k]] += 1
    # A star labelled by its one track, or by its one detection after all track numbers.
    labels = np.full(track_idx.size, -1, np.int64)
    least = np.full(num_tracks + num_dets, np.inf)
    for k in range(track_idx.size):
        track, det = track_idx[k], det_idx[k]
        if exclusive_of_track[track] == pairs_of_track[track]:
            labels[k] = track
        elif exclusive_of_det[det] == pairs_of_det[det]:
            labels[k] = num_tracks + det
        if labels[k] >= 0:
            least[labels[k]] = min(least[labels[k]], costs[k])
    best = np.full(num_tracks + num_dets, -1, np.int64)
    best_cost = np.empty(num_tracks + num_dets)
    count = 0
    for k in range(track_idx.size):
        label = labels[k]
        if label < 0:
            continue
        cost = costs[k] - least[label] if max_cardinality else min(costs[k], 0.0)
        many = det_idx[k] if label < num_tracks else track_idx[k]
        chosen = best[label]
        if chosen < 0:
            count += 1
        if chosen < 0 or cost < best_cost[label] or (
                cost == best_cost[label] and many < (det_idx[chosen] if label < num_tracks else track_idx[chosen])):
            best[label], best_cost[label] = k, cost
    matched_tracks, matched_dets = np.empty(count, np.intp), np.empty(count, np.intp)
    count = 0
    for label in range(best.size):
        if best[label] >= 0:
            matched_tracks[count], matched_dets[count] = track_idx[best[label]], det_idx[best[label]]
            count += 1
    return matched_tracks, matched_dets, labels >= 0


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
