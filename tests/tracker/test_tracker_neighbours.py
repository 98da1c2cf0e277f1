"""The grid radius search (neighbours.pairs_within) versus brute force (pure logic, no I/O).

Guards: every pair within its query's radius is found and no other, whatever the scale, the
spread of the radii (a few coasted tracks with wide balls), points far outside every ball, a
sparse grid (points 1 km and 1e9 m apart), balls wider than the point set (every point a
candidate) and a spread too large for a grid's keys (the KD-tree fallback).
"""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from swarmtrack_tracker.core.neighbours import pairs_within


def brute_force(queries, radii, points):
    distances = np.linalg.norm(queries[:, None] - points[None], axis=-1)  # (N, M)
    return set(zip(*(index.tolist() for index in np.nonzero(distances <= radii[:, None]))))


def found(queries, radii, points):
    query_idx, point_idx = pairs_within(queries, radii, points)
    pairs = list(zip(query_idx.tolist(), point_idx.tolist()))
    assert len(pairs) == len(set(pairs))  # no pair twice
    return set(pairs)


@pytest.mark.parametrize("num_queries", [40, 600])
@pytest.mark.parametrize("scale", [0.01, 1.0, 300.0])
@pytest.mark.parametrize("seed", range(3))
def test_finds_exactly_the_pairs_within_each_radius(seed, scale, num_queries):
    rng = np.random.default_rng(seed)
    side = 3.0 * (num_queries / 150) ** (1 / 3)
    queries = rng.uniform(-side, side, (num_queries, 3)) * scale
    # Points near the queries (as detections near their tracks) and scattered ones.
    near = num_queries * 2 // 3
    points = np.concatenate([queries[:near] + rng.normal(0.0, 0.1 * scale, (near, 3)),
                             rng.uniform(-side, side, (num_queries // 2, 3)) * scale])
    radii = rng.uniform(0.1, 0.4, num_queries) * scale
    radii[::10] *= rng.uniform(3.0, 20.0, radii[::10].size)  # coasted tracks' wide balls
    expected = brute_force(queries, radii, points)
    assert len(expected) > num_queries  # the scene has neighbours, several per wide ball
    assert found(queries, radii, points) == expected


def test_far_points_sparse_grids_and_wide_balls():
    rng = np.random.default_rng(5)
    cluster = rng.uniform(0.0, 2.0, (300, 3))
    # Two clusters 1 km apart: the grid over the boxes is sparse (binary search).
    queries = np.concatenate([cluster, cluster + 1000.0])
    points = np.concatenate([queries + rng.normal(0.0, 0.05, queries.shape), [[1e9, 0.0, 0.0]]])
    radii = np.full(600, 0.1)
    assert found(queries, radii, points) == brute_force(queries, radii, points)
    # A ball over more cells than there are points: tested against every point.
    radii[0] = 2000.0
    assert found(queries, radii, points) == brute_force(queries, radii, points)
    # Balls spread beyond what a grid's keys can number: the KD-tree answers.
    spread = np.concatenate([cluster, cluster + 1e17])
    near = spread + rng.normal(0.0, 0.05, spread.shape)
    assert found(spread, np.full(600, 0.1), near) == brute_force(spread, np.full(600, 0.1), near)


def test_ten_thousand_queries_match_the_kd_tree():
    """Ten thousand queries (more pairs than the first guess at their number) find what scipy's
    KD-tree finds."""
    rng = np.random.default_rng(6)
    queries = rng.uniform(-7.0, 7.0, (10_000, 3))
    points = np.concatenate([queries[:9000] + rng.normal(0.0, 0.03, (9000, 3)), rng.uniform(-7.0, 7.0, (500, 3))])
    radii = np.where(rng.random(10_000) < 0.05, 1.0, 0.28)
    neighbours = cKDTree(points).query_ball_point(queries, radii)
    expected = {(query, point) for query, found_points in enumerate(neighbours) for point in found_points}
    assert len(expected) > 10_000
    assert found(queries, radii, points) == expected


def test_no_queries_or_no_points_give_no_pairs():
    some = np.zeros((2, 3))
    for queries, points in ((np.empty((0, 3)), some), (some, np.empty((0, 3)))):
        query_idx, point_idx = pairs_within(queries, np.ones(queries.shape[0]), points)
        assert query_idx.size == 0 and point_idx.size == 0
