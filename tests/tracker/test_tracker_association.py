"""Sparse (KD-tree + components) association versus the dense reference."""

import numpy as np
import pytest

from swarmtrack_tracker.core.association import GateOptions, associate, associate_dense, candidate_pairs

GATE = 16.27


def random_spd(rng, count, scale):
    factors = rng.normal(0.0, scale, (count, 3, 3))
    return factors @ factors.transpose(0, 2, 1) + scale**2 * 0.1 * np.eye(3)


def clustered_scene(rng, num_tracks, num_dets, num_clusters):
    """Tracks and detections packed into a few tight clusters, so that many tracks compete
    for the same detections (large connected components), plus anisotropic covariances."""
    centres = rng.uniform(-2.0, 2.0, (num_clusters, 3))
    track_positions = centres[rng.integers(num_clusters, size=num_tracks)] + rng.normal(
        0.0, 0.1, (num_tracks, 3))
    det_positions = centres[rng.integers(num_clusters, size=num_dets)] + rng.normal(
        0.0, 0.1, (num_dets, 3))
    track_covs = random_spd(rng, num_tracks, 0.03)
    track_covs[:: 7] *= 30.0  # a few coasted tracks with wide covariances
    det_covs = random_spd(rng, num_dets, 0.02)
    return track_positions, track_covs, det_positions, det_covs


def as_pairs(track_idx, det_idx):
    return sorted(zip(track_idx.tolist(), det_idx.tolist()))


@pytest.mark.parametrize("seed", range(6))
def test_sparse_association_equals_dense_reference(seed):
    """KD-tree candidates + per-component solving gives exactly the dense optimum."""
    rng = np.random.default_rng(seed)
    scene = clustered_scene(rng, num_tracks=60, num_dets=55, num_clusters=8)
    expected = as_pairs(*associate_dense(*scene, GATE))
    assert len(expected) > 20  # the scene really has competing admissible pairs
    assert as_pairs(*associate(*scene, GATE)) == expected


def test_candidates_contain_every_pair_inside_the_gate():
    """The Euclidean radius search never drops a pair whose Mahalanobis distance is gated."""
    rng = np.random.default_rng(11)
    track_positions, track_covs, det_positions, det_covs = clustered_scene(rng, 80, 80, 4)
    residuals = det_positions[None] - track_positions[:, None]  # (N, M, 3)
    innovation = track_covs[:, None] + det_covs[None]
    d2 = np.einsum("nmi,nmi->nm", residuals,
                   np.linalg.solve(innovation, residuals[..., None])[..., 0])
    gated = set(zip(*np.nonzero(d2 <= GATE)))
    candidates = set(zip(*candidate_pairs(track_positions, track_covs, det_positions, det_covs,
                                          GATE)))
    assert len(gated) > 100
    assert gated <= candidates


def test_wide_coasted_track_does_not_steal_a_confident_tracks_detection():
    """A track with a large covariance (lost, coasting) is close to everything in d^2 alone;
    the ln|S| term must leave the detection with the confident track that sits on it."""
    track_positions = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0]])
    track_covs = np.stack([0.01**2 * np.eye(3), 0.5**2 * np.eye(3)])
    det_positions = np.array([[0.02, 0.0, 0.0]])
    det_covs = 0.01**2 * np.eye(3)[None]
    # The wide track has the smaller Mahalanobis distance (0.3 vs 2.0) ...
    track_idx, det_idx = associate(track_positions, track_covs, det_positions, det_covs, GATE)
    # ... but the confident track keeps its detection.
    assert as_pairs(track_idx, det_idx) == [(0, 0)]


def test_assignment_keeps_the_largest_number_of_gated_pairs():
    """Track 0 could take either detection, track 1 only detection 0: both get matched."""
    track_positions = np.array([[0.0, 0.0, 0.0], [-0.05, 0.0, 0.0]])
    track_covs = np.stack([0.02**2 * np.eye(3)] * 2)
    det_positions = np.array([[-0.02, 0.0, 0.0], [0.04, 0.0, 0.0]])
    det_covs = np.stack([0.01**2 * np.eye(3)] * 2)
    result = as_pairs(*associate(track_positions, track_covs, det_positions, det_covs, GATE))
    assert result == [(0, 1), (1, 0)]
    assert as_pairs(*associate_dense(track_positions, track_covs, det_positions, det_covs,
                                     GATE)) == result


def test_nothing_inside_the_gate_and_empty_inputs_give_no_matches():
    """Far-apart points, no tracks or no detections: empty index arrays, not errors."""
    cov = 0.01**2 * np.eye(3)[None]
    far = associate(np.zeros((1, 3)), cov, np.ones((1, 3)), cov, GATE)
    no_dets = associate(np.zeros((1, 3)), cov, np.empty((0, 3)), np.empty((0, 3, 3)), GATE)
    no_tracks = associate(np.empty((0, 3)), np.empty((0, 3, 3)), np.zeros((1, 3)), cov, GATE)
    for track_idx, det_idx in (far, no_dets, no_tracks):
        assert track_idx.size == 0 and det_idx.size == 0


@pytest.mark.parametrize("seed", range(3))
def test_sparse_association_equals_dense_reference_at_scale(seed):
    """At swarm scale (the grid radius search, hundreds of components) the result is still
    exactly the dense optimum."""
    rng = np.random.default_rng(100 + seed)
    scene = clustered_scene(rng, num_tracks=700, num_dets=650, num_clusters=200)
    expected = as_pairs(*associate_dense(*scene, GATE))
    assert len(expected) > 300
    assert as_pairs(*associate(*scene, GATE)) == expected


def test_a_stars_tie_goes_to_the_lowest_index_as_the_assignment_solver_breaks_it():
    """One track between two detections at the same cost (and one detection between two tracks)
    matches the lower index, as linear_sum_assignment does for a component's matrix."""
    cov = np.stack([0.01**2 * np.eye(3)] * 2)
    one, two = np.array([[0.0, 0.0, 0.0]]), np.array([[-0.02, 0.0, 0.0], [0.02, 0.0, 0.0]])
    for options in (GateOptions(), GateOptions(max_cardinality=False)):
        assert as_pairs(*associate(one, cov[:1], two, cov, GATE, options)) == [(0, 0)]
        assert as_pairs(*associate(two, cov, one, cov[:1], GATE, options)) == [(0, 0)]
        assert as_pairs(*associate_dense(one, cov[:1], two, cov, GATE, options)) == [(0, 0)]
