"""Swarm motion models and attitude."""

import numpy as np
import pytest
from swarmtrack_camera.sim import Scenario
from swarmtrack_camera.sim.motion import AttitudeFilter, make_motion

DT = 1.0 / 25.0


def _motion(kind: str, n: int = 30, seed: int = 3, **fields):
    scenario = Scenario.model_validate({"n_drones": n, "seed": seed, "motion": {"type": kind, **fields}})
    bound = scenario.volume.half_m - scenario.max_drone_radius_m
    return scenario, bound, make_motion(scenario, bound, np.random.default_rng(seed))


def _min_pair_distance(positions: np.ndarray) -> float:
    dist = np.linalg.norm(positions[:, None] - positions[None], axis=2)
    np.fill_diagonal(dist, np.inf)
    return float(dist.min())


@pytest.mark.parametrize("kind", ["flocking", "crisscross", "random_waypoints", "static"])
def test_drones_start_apart_and_stay_inside_the_volume(kind):
    """Drones start >= 0.35 m apart and their whole bodies stay in the cube over 500 steps."""
    scenario, bound, motion = _motion(kind)
    assert _min_pair_distance(motion.positions) >= scenario.motion.min_start_separation_m
    assert bound == pytest.approx(1.0 - 0.15)
    travelled = np.zeros(scenario.n_drones)
    for _ in range(500):
        before = motion.positions.copy()
        motion.step(DT)
        travelled += np.linalg.norm(motion.positions - before, axis=1)
        assert np.abs(motion.positions).max() <= bound + 1e-9
    if kind != "static":
        assert travelled.min() > 1.0  # every drone really flies (20 s at >= 0.3 m/s on average)


def test_flocking_respects_speed_limits_and_moves_coherently():
    """Boids keep speeds within [min, max] and neighbours align (velocities correlate)."""
    scenario, _, motion = _motion("flocking", n=10)
    config = scenario.motion
    for _ in range(300):
        motion.step(DT)
        speed = np.linalg.norm(motion.velocities, axis=1)
        assert speed.min() >= config.min_speed_mps - 1e-9 and speed.max() <= config.max_speed_mps + 1e-9
    unit = motion.velocities / np.linalg.norm(motion.velocities, axis=1, keepdims=True)
    mean_cosine = (unit @ unit.T)[np.triu_indices(10, 1)].mean()
    assert mean_cosine > 0.2  # random headings would average 0


def test_flocking_separation_prevents_pile_ups():
    """Separation keeps the 30-drone flock from collapsing: closest pairs stay well apart on average."""
    _, _, motion = _motion("flocking", n=30)
    closest = []
    for _ in range(300):
        motion.step(DT)
        closest.append(_min_pair_distance(motion.positions))
    assert np.median(closest) > 0.25 and min(closest) > 0.15


def test_crisscross_paths_are_straight_lines_through_the_centre():
    """Each drone moves on a fixed line that passes within crossing_radius_m of the centre."""
    scenario, _, motion = _motion("crisscross", n=10)
    track = []
    for _ in range(250):
        track.append(motion.positions.copy())
        motion.step(DT)
    track = np.array(track)  # (T, N, 3)
    for i in range(scenario.n_drones):
        points = track[:, i]
        centred = points - points.mean(axis=0)
        singular = np.linalg.svd(centred, compute_uv=False)
        assert singular[1] < 1e-9 * singular[0] + 1e-9  # rank one: a straight segment
        direction = np.linalg.svd(centred)[2][0]
        nearest = points[0] - (points[0] @ direction) * direction  # line's closest point to the origin
        assert np.linalg.norm(nearest) <= scenario.motion.crossing_radius_m + 1e-9
    assert np.linalg.norm(track, axis=2).min() < 0.3  # drones really cross the centre region


def test_random_waypoints_reach_their_waypoints():
    """Drones arrive at waypoints and pick new ones (waypoints change over time)."""
    _, _, motion = _motion("random_waypoints", n=5)
    first = motion.waypoints.copy()
    for _ in range(500):
        motion.step(DT)
    assert (np.linalg.norm(motion.waypoints - first, axis=1) > 0).all()


@pytest.mark.parametrize("kind", ["flocking", "crisscross", "random_waypoints"])
def test_motion_is_deterministic_by_seed(kind):
    """Same seed: identical trajectories; another seed: different ones."""
    runs = []
    for seed in (5, 5, 6):
        _, _, motion = _motion(kind, n=10, seed=seed)
        for _ in range(100):
            motion.step(DT)
        runs.append(motion.positions.copy())
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.allclose(runs[0], runs[2])


def test_attitude_tilts_toward_acceleration_and_yaws_to_heading():
    """A constant +x acceleration tilts body z toward +x by atan(a/g); yaw turns to the heading."""
    config = Scenario.model_validate({"motion": {"type": "flocking"}}).motion
    velocities = np.array([[0.0, 0.5, 0.0]])  # heading +y
    attitude = AttitudeFilter(config, velocities, np.array([0.0]))
    accel = np.array([[2.0, 0.0, 0.0]])
    for _ in range(100):
        attitude.update(velocities, accel, DT)
    rotation = attitude.rotations()[0]
    body_z = rotation[:, 2]
    assert np.degrees(np.arctan2(body_z[0], body_z[2])) == pytest.approx(np.degrees(np.arctan(2.0 / 9.81)), abs=0.1)
    assert body_z[1] == pytest.approx(0.0, abs=1e-9)
    assert attitude.yaw_rad[0] == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
