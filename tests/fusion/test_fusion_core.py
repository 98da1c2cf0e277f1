"""The fusion core on synthetic rigs: merging of simultaneous points, world identities, clock offsets."""

import numpy as np
import pytest

from swarmtrack_fusion.core import RigPoints, WorldTracker, WorldTrackerConfig
from swarmtrack_tracker.core import Tracker3D, TrackerConfig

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


def test_two_rigs_at_90_degrees_track_a_drone_better_than_either():
    """Each rig alone is ~4 cm off along its line of sight; both rigs' points in one filter give
    about the lateral error in every axis."""
    rng = np.random.default_rng(0)
    errors = {}
    for rigs in (("rig0",), ("rig1",), ("rig0", "rig1")):
        world, err = WorldTracker(), []
        for k in range(150):
            t = k / 25
            truth = np.array([[0.5 * np.cos(t), 0.5 * np.sin(t), 0.1]])
            sets = [observe(r, 1 if r == "rig0" else 0, truth, t, rng) for r in rigs]
            snap = world.update(t, sets)
            if k >= 25:
                err.append(np.linalg.norm(snap.positions[0] - truth[0]))
        assert len(snap.ids) == 1
        errors[rigs] = float(np.mean(err))
    both, alone = errors[("rig0", "rig1")], min(errors[("rig0",)], errors[("rig1",)])
    assert both < 0.5 * alone, errors


def test_a_new_drone_both_rigs_see_starts_one_track_and_each_rigs_row_is_kept():
    rng = np.random.default_rng(1)
    truth = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 0.3]])  # the second only rig1 sees
    world = WorldTracker()
    for k in range(3):
        t = k / 25
        a, b = observe("rig0", 1, truth[:1], t, rng), observe("rig1", 0, truth[::-1], t, rng)
        snap = world.update(t, [b, a])  # any order: sets are taken in rig id order
    assert len(snap.ids) == 2 and np.all(snap.status == 1)
    shared = int(np.argmin(np.linalg.norm(snap.positions - truth[0], axis=1)))
    # set_det_index rows: rig0's set first, then rig1's; the drone both see has a row in each.
    assert snap.set_det_index[:, shared].tolist() == [0, 1]
    assert snap.set_det_index[:, 1 - shared].tolist() == [-1, 0]


def test_low_scores_start_nothing_and_a_rig_given_twice_is_refused():
    faint = RigPoints("rig1", 0.0, np.zeros((1, 3)), rig_covariance(0)[None], np.array([0.05]), np.zeros(1, np.int64))
    world = WorldTracker()
    assert len(world.update(0.0, [faint])) == 0
    assert len(world.update(0.02, [])) == 0  # an instant no rig saw anything of
    with pytest.raises(ValueError, match="one point set per rig"):
        world.update(0.04, [faint, faint])
    with pytest.raises(ValueError, match="must agree"):
        RigPoints("rig0", 0.0, np.zeros((2, 3)), np.zeros((1, 3, 3)), np.zeros(2), np.zeros(2, np.int64))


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


def test_low_score_points_do_not_read_as_a_clock_offset():
    """Two rigs on one clock; on every other frame rig1 has only low-score points of the drones,
    each 2 cm behind its drone (a box on part of it). The tracks take them (the low-score stage),
    but the offset is measured on sure points only: near zero, where with them it reads about
    10 ms later."""
    estimates = {}
    for name, config in (("sure points", WorldTrackerConfig()), ("every point", WorldTrackerConfig(clock_fit_min_score=0.0))):
        rng = np.random.default_rng(5)
        world = WorldTracker(config, reference_rig="rig0")
        for k in range(300):
            t = k / 25
            rig1 = (observe("rig1", 0, swarm(t), t, rng) if k % 2 else
                    observe("rig1", 0, swarm(t - 0.02), t, rng, score=0.3))
            snap = world.update(t, [observe("rig0", 1, swarm(t), t, rng), rig1])
        assert len(snap.ids) == 5 and np.all(snap.status == 1), name
        estimates[name] = world.clocks.offsets_s(min_motion=50.0)["rig1"]  # half the frames: half the motion
    assert world.clocks.min_score == 0.0 and WorldTracker().clocks.min_score == 0.6
    # The same noise in both runs (one seed): their difference is what the low-score points add.
    assert abs(estimates["sure points"]) < 0.005, estimates
    assert estimates["every point"] - estimates["sure points"] > 0.008, estimates


def straight_flyers(t: float) -> tuple[np.ndarray, np.ndarray]:
    """Six drones at 1 m/s, 0.6 m apart: three along x (rig1's line of sight), three along z
    (across both rigs' lines of sight). Returns positions and velocities (6, 3)."""
    velocities = np.array([[1.0, 0, 0]] * 3 + [[0, 0, 1.0]] * 3)
    starts = np.array([[0.0, 0.6 * k, 0.0] for k in range(3)] + [[2.0, 0.6 * k, 0.0] for k in range(3)])
    return starts + velocities * t, velocities


def test_errors_along_a_rigs_line_of_sight_do_not_read_as_a_clock_offset():
    """rig1's points of the drones flying along its line of sight lag 3 cm behind them (an error
    where it is least sure, the same frame after frame); the drones flying across both lines of
    sight it measures well. The fit weighs each drone by how precisely the two rigs' difference is
    known along its motion, so the offset stays near zero; an offset that moves every point
    (rig1 30 ms late) is still measured."""
    estimates = {}
    for name in ("lagging depth", "30 ms late"):
        rng = np.random.default_rng(6)
        world = WorldTracker(reference_rig="rig0")
        for k in range(300):
            t = k / 25
            truth, velocities = straight_flyers(t)
            if name == "lagging depth":
                seen_by_rig1 = truth - 0.03 * velocities * (velocities[:, :1] > 0)  # the x-flyers only
            else:
                seen_by_rig1 = straight_flyers(t - 0.03)[0]
            world.update(t, [observe("rig0", 1, truth, t, rng), observe("rig1", 0, seen_by_rig1, t, rng)])
        estimates[name] = world.clocks.offsets_s()["rig1"]
    # Unweighted (the fit before), the lag alone read 16.8 ms: half the drones, 3 cm at 1 m/s.
    assert abs(estimates["lagging depth"]) < 0.004, estimates
    assert abs(estimates["30 ms late"] - 0.03) < 0.006, estimates


def test_a_late_rig_is_fused_on_the_reference_clock_once_its_offset_is_measured():
    """rig1 shows each instant what happened 80 ms before (8 cm at the swarm's 1 m/s, along
    rig0's precise axes): fused as sent, the tracks are pulled back along the drones' paths;
    fused as points of 80 ms before, they are not. They stay about twice as far off as with no
    offset (0.6 cm here): rig1 is the precise one along rig0's line of sight, and its point of
    80 ms ago says where the drone is now only through the velocity. The offset is still
    measured on the points as sent."""
    late_s = 0.08
    errors, offsets = {}, {}
    for name, lag, config in (("no offset", 0.0, WorldTrackerConfig()),
                              ("late, corrected", late_s, WorldTrackerConfig()),
                              ("late, as sent", late_s, WorldTrackerConfig(clock_correction_min_s=None))):
        rng = np.random.default_rng(4)
        world, err = WorldTracker(config, reference_rig="rig0"), []
        for k in range(250):
            t = k / 25
            snap = world.update(t, [observe("rig0", 1, swarm(t), t, rng), observe("rig1", 0, swarm(t - lag), t, rng)])
            if k >= 150:  # the offset is measured (and corrected) from about frame 60
                order = np.argsort(snap.ids)
                err.append(np.linalg.norm(snap.positions[order] - swarm(t), axis=1).mean())
        assert len(snap.ids) == 5 and np.all(snap.status == 1), name
        errors[name], offsets[name] = float(np.mean(err)), world.clocks.offsets_s()["rig1"]
    assert world.corrections_s() == {}  # as sent: measured, never corrected
    assert abs(offsets["late, corrected"] - late_s) < 0.008 and abs(offsets["late, as sent"] - late_s) < 0.008, offsets
    assert errors["late, corrected"] < 2.5 * errors["no offset"], errors
    assert errors["late, as sent"] > 3.0 * errors["late, corrected"], errors


def test_the_world_gate_keeps_a_far_point_on_its_track_where_a_rigs_gate_starts_another():
    """A point 11 cm off a 1 cm-confident track: outside a rig's gate (16.27), so it starts a
    second track beside the first, which coasts; inside the world tracker's (30), so the one track
    takes it, and the robust update moves it less than halfway there."""
    cov = (np.eye(3) * 1e-4)[None]

    def after_far_point(config):
        tracker, rng = Tracker3D(config), np.random.default_rng(11)
        for k in range(30):
            t = k / 25
            tracker.update(t, np.array([[t, 0.0, 3.0]]) + rng.normal(0, 0.01, (1, 3)), cov, np.array([0.9]))
        t = 30 / 25
        return tracker.update_sets(t, [(np.array([[t, 0.11, 3.0]]), cov, np.array([0.9]), None)])

    narrow = after_far_point(WorldTrackerConfig(gate=TrackerConfig().gate))
    assert narrow.ids.tolist() == [1, 2] and narrow.det_index.tolist() == [-1, 0]
    wide = after_far_point(WorldTrackerConfig())
    assert wide.ids.tolist() == [1] and wide.det_index.tolist() == [0]
    assert abs(wide.positions[0, 1]) < 0.05, wide.positions[0]
