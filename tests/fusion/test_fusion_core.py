"""The fusion core on synthetic rigs: merging of simultaneous points, world identities, clock offsets."""

import numpy as np
import pytest

from swarmtrack_fusion.core import RigPoints, WorldTracker, merge_points

DEPTH_SIGMA, LATERAL_SIGMA = 0.05, 0.005  # m: a rig at ~3 m is 10x less sure along its line of sight


def rig_covariance(axis: int) -> np.ndarray:
    """A point's covariance for a rig looking along world ``axis``."""
    sigmas = np.full(3, LATERAL_SIGMA)
    sigmas[axis] = DEPTH_SIGMA
    return np.diag(sigmas**2)


def observe(rig_id: str, axis: int, truth: np.ndarray, t: float, rng, score: float = 0.9) -> RigPoints:
    """The points (one per row of ``truth``) a rig looking along ``axis`` measures."""
    cov = rig_covariance(axis)
    noise = rng.multivariate_normal(np.zeros(3), cov, size=len(truth)).reshape(len(truth), 3)
    return RigPoints(rig_id, t, truth + noise, np.repeat(cov[None], len(truth), 0), np.full(len(truth), score),
                     np.zeros(len(truth), np.int64))


def test_two_rigs_at_90_degrees_fuse_one_drone_better_than_either():
    rng = np.random.default_rng(0)
    truth = np.array([[0.3, -0.2, 0.1]])
    errors = {"rig0": [], "rig1": [], "fused": []}
    for _ in range(200):
        a, b = observe("rig0", 1, truth, 0.0, rng), observe("rig1", 0, truth, 0.0, rng)
        merged = merge_points([a, b])
        assert len(merged) == 1 and merged.members.tolist() == [[0, 0]]
        errors["rig0"].append(np.linalg.norm(a.positions[0] - truth[0]))
        errors["rig1"].append(np.linalg.norm(b.positions[0] - truth[0]))
        errors["fused"].append(np.linalg.norm(merged.positions[0] - truth[0]))
    mean = {k: float(np.mean(v)) for k, v in errors.items()}
    # Each rig's error is its depth error (~4 cm); fused, every axis has one rig's lateral sigma.
    assert mean["fused"] < 0.25 * min(mean["rig0"], mean["rig1"]), mean
    assert np.all(np.linalg.eigvalsh(merged.covariances[0]) < 1.01 * LATERAL_SIGMA**2)


def test_close_drones_pair_with_their_own_points_and_a_drone_one_rig_misses_stays():
    rng = np.random.default_rng(1)
    # Two drones 12 cm apart along rig0's line of sight (y), a third only rig1 sees.
    truth = np.array([[0.0, 0.0, 0.0], [0.0, 0.12, 0.0], [1.0, 0.5, 0.3]])
    a = observe("rig0", 1, truth[:2], 0.0, rng)
    b = observe("rig1", 0, truth[[2, 1, 0]], 0.0, rng)
    merged = merge_points([a, b])
    assert len(merged) == 3
    by_rig0 = {int(r0): int(r1) for r0, r1 in merged.members if r0 >= 0}
    assert by_rig0 == {0: 2, 1: 1}
    only_rig1 = merged.members[merged.members[:, 0] < 0]
    assert only_rig1.tolist() == [[-1, 0]]
    nearest = np.linalg.norm(merged.positions[:, None] - truth[None], axis=2).min(axis=1)
    assert np.all(nearest < 0.03)


def test_low_scores_are_left_out_and_a_rig_never_merges_its_own_points():
    twins = RigPoints("rig0", 0.0, np.zeros((2, 3)), np.repeat(rig_covariance(1)[None], 2, 0), np.array([0.9, 0.8]),
                      np.array([0, 2]))
    faint = RigPoints("rig1", 0.0, np.zeros((1, 3)), rig_covariance(0)[None], np.array([0.05]), np.zeros(1, np.int64))
    merged = merge_points([twins, faint])
    assert len(merged) == 2 and merged.members[:, 1].tolist() == [-1, -1]
    assert merged.classes.tolist() == [0, 2]
    with pytest.raises(ValueError, match="one point set per rig"):
        merge_points([twins, twins])
    with pytest.raises(ValueError, match="must agree"):
        RigPoints("rig0", 0.0, np.zeros((2, 3)), np.zeros((1, 3, 3)), np.zeros(2), np.zeros(2, np.int64))


def test_the_fused_score_and_class_are_the_best_points():
    a = RigPoints("rig0", 0.0, np.zeros((1, 3)), rig_covariance(1)[None], np.array([0.65]), np.array([1]))
    b = RigPoints("rig1", 0.0, np.zeros((1, 3)), rig_covariance(0)[None], np.array([0.8]), np.array([0]))
    merged = merge_points([a, b])
    assert merged.scores.tolist() == [0.8] and merged.classes.tolist() == [0]


def swarm(t: float) -> np.ndarray:
    """Five drones on circles, 1 m/s."""
    phase = np.arange(5) * 2 * np.pi / 5
    return np.stack([np.cos(t + phase), np.sin(t + phase), 0.2 * np.arange(5) - 0.4], axis=1)


def test_world_ids_hold_when_a_rig_leaves_and_no_duplicate_when_it_returns():
    rng = np.random.default_rng(2)
    world = WorldTracker()
    ids_seen = []
    for k in range(150):
        t = k / 25
        sets = [observe("rig0", 1, swarm(t), t, rng)]
        if not 50 <= k < 100:  # rig1 is gone for two seconds
            sets.append(observe("rig1", 0, swarm(t), t, rng))
        snap = world.update(t, sets)
        if k >= 10:
            confirmed = snap.status == 1
            ids_seen.append(frozenset(snap.ids[confirmed].tolist()))
            assert confirmed.sum() == 5, (k, snap.ids, snap.status)
    assert len(set(ids_seen)) == 1 and len(ids_seen[0]) == 5


def test_a_rig_whose_clock_runs_late_is_measured_against_the_reference():
    rng = np.random.default_rng(3)
    estimates = {}
    for late_s in (0.0, 0.04):
        world = WorldTracker(reference_rig="rig0")
        for k in range(200):
            t = k / 25
            # rig1 stamps t for what happened at t - late_s.
            sets = [observe("rig0", 1, swarm(t), t, rng), observe("rig1", 0, swarm(t - late_s), t, rng)]
            world.update(t, sets)
        estimates[late_s] = world.clocks.offsets_s()["rig1"]
    assert abs(estimates[0.0]) < 0.005, estimates
    assert abs(estimates[0.04] - 0.04) < 0.008, estimates
