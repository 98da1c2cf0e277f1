"""Swarm motion models and the attitude that goes with them. Pure numpy, deterministic per Generator.

Every model keeps drone centres inside ``bound_half_m`` of the volume centre on every axis (the
cube shrunk by the largest drone radius, so whole drones stay inside the volume) and exposes
``positions``, ``velocities``, ``accelerations`` (all (N, 3), world metres) after each ``step(dt)``.
"""

from __future__ import annotations

import numpy as np

from .drone_model import attitude_rotations
from .scenario import (
    CrisscrossMotionConfig,
    FlockingMotionConfig,
    RandomWaypointsMotionConfig,
    Scenario,
    StaticMotionConfig,
)

GRAVITY_MPS2 = 9.81


def place_apart(rng: np.random.Generator, n: int, centre: np.ndarray, half: float, min_separation: float,
                max_tries: int = 20000) -> np.ndarray:
    """(n, 3) points uniform in the cube ``centre +- half`` with pairwise distance >= min_separation."""
    points = np.empty((n, 3))
    placed = 0
    for _ in range(max_tries):
        candidate = centre + rng.uniform(-half, half, size=3)
        if placed == 0 or np.min(np.linalg.norm(points[:placed] - candidate, axis=1)) >= min_separation:
            points[placed] = candidate
            placed += 1
            if placed == n:
                return points
    raise ValueError(f"could not place {n} drones {min_separation} m apart in a {2 * half:.2f} m cube; "
                     "lower n_drones or motion.min_start_separation_m")


def _clip_norm(vectors: np.ndarray, max_norm: float) -> np.ndarray:
    norms = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return vectors * np.minimum(1.0, max_norm / np.maximum(norms, 1e-12))


def _separation_accel(positions: np.ndarray, radius: float, strength: float) -> np.ndarray:
    """(N, 3) push away from every neighbour closer than ``radius``.

    Per neighbour the push is ``strength * (radius / d - 1)``: zero at ``radius``, ``strength``
    at half of it and steeply more below, so contact is avoided even in dense swarms.
    """
    offsets = positions[:, None, :] - positions[None, :, :]  # (N, N, 3), i minus j
    dist = np.linalg.norm(offsets, axis=2)
    np.fill_diagonal(dist, np.inf)
    safe = np.maximum(dist, 1e-3)
    weight = np.clip(radius / safe - 1.0, 0.0, None) / safe  # (N, N), over d for unit directions
    return strength * np.einsum("ij,ijk->ik", weight, offsets)


def _prioritised(urgent: np.ndarray, rest: np.ndarray, max_norm: float) -> np.ndarray:
    """Spend the acceleration budget on ``urgent`` (avoidance, walls) first, then on ``rest``."""
    urgent = _clip_norm(urgent, max_norm)
    room = max_norm - np.linalg.norm(urgent, axis=1, keepdims=True)  # (N, 1)
    rest_norm = np.linalg.norm(rest, axis=1, keepdims=True)
    return urgent + rest / np.maximum(rest_norm, 1e-12) * np.minimum(rest_norm, room)


def _contain(positions: np.ndarray, velocities: np.ndarray, centre: np.ndarray, bound: float) -> None:
    """Hard walls (in place): clamp to the bound and turn the outward velocity component inward."""
    rel = positions - centre
    outside = np.abs(rel) > bound
    if outside.any():
        positions[outside] = (centre + np.clip(rel, -bound, bound))[outside]
        velocities[outside] = -np.sign(rel[outside]) * np.abs(velocities[outside])


def _random_directions(rng: np.random.Generator, n: int) -> np.ndarray:
    vectors = rng.standard_normal((n, 3))
    return vectors / np.linalg.norm(vectors, axis=1, keepdims=True)


class _IntegratedMotion:
    """Point masses driven by a steering acceleration; semi-implicit Euler with hard walls."""

    def __init__(self, positions: np.ndarray, velocities: np.ndarray, centre: np.ndarray, bound_half_m: float):
        self.centre = centre
        self.bound_half_m = bound_half_m
        self.positions = positions
        self.velocities = velocities
        self.accelerations = np.zeros_like(positions)

    def _steering(self, dt: float) -> np.ndarray:  # (N, 3)
        raise NotImplementedError

    def _soft_walls(self, margin_m: float, stiffness_per_s2: float) -> np.ndarray:
        """(N, 3) spring on the depth into the band ``margin_m`` inside the hard bound, plus damping
        of the outward velocity there, so drones turn before the hard wall instead of bouncing."""
        rel = self.positions - self.centre
        depth = np.abs(rel) - (self.bound_half_m - margin_m)
        outward_speed = np.clip(self.velocities * np.sign(rel), 0.0, None)
        push = np.sign(rel) * (stiffness_per_s2 * depth + 2.0 * outward_speed)
        return -np.where(depth > 0, push, 0.0)

    def _limit_speed(self, velocities: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def step(self, dt: float) -> None:
        previous = self.velocities.copy()
        velocities = self._limit_speed(self.velocities + self._steering(dt) * dt)
        self.positions = self.positions + velocities * dt
        _contain(self.positions, velocities, self.centre, self.bound_half_m)
        self.velocities = velocities
        self.accelerations = (velocities - previous) / dt


class FlockingMotion(_IntegratedMotion):
    """Boids with soft walls (a spring inside ``wall_margin_m`` of the bound) and OU wander."""

    def __init__(self, config: FlockingMotionConfig, n: int, centre: np.ndarray, bound_half_m: float,
                 rng: np.random.Generator):
        self.config = config
        self._rng = rng
        start_half = bound_half_m - config.wall_margin_m / 2.0
        positions = place_apart(rng, n, centre, start_half, config.min_start_separation_m)
        velocities = _random_directions(rng, n) * config.speed_mps
        super().__init__(positions, velocities, centre, bound_half_m)
        self._wander = rng.standard_normal((n, 3)) * config.wander_accel_mps2 / np.sqrt(3.0)

    def _steering(self, dt: float) -> np.ndarray:
        c = self.config
        p, v = self.positions, self.velocities
        dist = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)  # (N, N)
        np.fill_diagonal(dist, np.inf)
        neighbours = (dist < c.neighbour_radius_m).astype(float)  # (N, N)
        count = neighbours.sum(axis=1, keepdims=True)  # (N, 1)
        has = count > 0
        mean_v = np.where(has, neighbours @ v / np.maximum(count, 1), v)
        mean_p = np.where(has, neighbours @ p / np.maximum(count, 1), p)
        urgent = _separation_accel(p, c.separation_radius_m, c.separation_accel_mps2)
        urgent += self._soft_walls(c.wall_margin_m, c.wall_stiffness_per_s2)
        rest = c.alignment_gain_per_s * (mean_v - v) + c.cohesion_gain_per_s2 * (mean_p - p)
        # Ornstein-Uhlenbeck wander keeps the flock from settling into a rigid formation.
        decay = np.exp(-dt / c.wander_time_s)
        per_axis_sigma = c.wander_accel_mps2 / np.sqrt(3.0)
        kick = self._rng.standard_normal(p.shape) * per_axis_sigma * np.sqrt(1 - decay**2)
        self._wander = self._wander * decay + kick
        rest += self._wander
        return _prioritised(urgent, rest, c.max_accel_mps2)

    def _limit_speed(self, velocities: np.ndarray) -> np.ndarray:
        speed = np.linalg.norm(velocities, axis=1, keepdims=True)
        target = np.clip(speed, self.config.min_speed_mps, self.config.max_speed_mps)
        return velocities * target / np.maximum(speed, 1e-9)


class RandomWaypointsMotion(_IntegratedMotion):
    """Each drone steers toward its own random waypoint, slowing on approach, then draws the next."""

    def __init__(self, config: RandomWaypointsMotionConfig, n: int, centre: np.ndarray, bound_half_m: float,
                 rng: np.random.Generator):
        self.config = config
        self._rng = rng
        self._waypoint_half = max(0.0, bound_half_m - config.wall_margin_m)
        positions = place_apart(rng, n, centre, self._waypoint_half, config.min_start_separation_m)
        super().__init__(positions, np.zeros((n, 3)), centre, bound_half_m)
        self.cruise_speed = config.speed_mps * rng.uniform(1 - config.speed_jitter, 1 + config.speed_jitter, n)
        self.waypoints = self._draw_waypoints(n)

    def _draw_waypoints(self, count: int) -> np.ndarray:
        return self.centre + self._rng.uniform(-self._waypoint_half, self._waypoint_half, size=(count, 3))

    def _steering(self, dt: float) -> np.ndarray:
        c = self.config
        to_target = self.waypoints - self.positions  # (N, 3)
        dist = np.linalg.norm(to_target, axis=1)
        arrived = dist < c.arrival_radius_m
        if arrived.any():
            self.waypoints[arrived] = self._draw_waypoints(int(arrived.sum()))
            to_target = self.waypoints - self.positions
            dist = np.linalg.norm(to_target, axis=1)
        # The desired speed falls linearly to zero over the last half second of the approach, so
        # drones arrive instead of orbiting their waypoint.
        desired_speed = np.minimum(self.cruise_speed, 2.0 * dist)
        desired = to_target / np.maximum(dist, 1e-9)[:, None] * desired_speed[:, None]
        urgent = _separation_accel(self.positions, c.separation_radius_m, c.separation_accel_mps2)
        urgent += self._soft_walls(c.wall_margin_m, c.wall_stiffness_per_s2)
        return _prioritised(urgent, c.steer_gain_per_s * (desired - self.velocities), c.max_accel_mps2)

    def _limit_speed(self, velocities: np.ndarray) -> np.ndarray:
        return _clip_norm(velocities, self.config.max_speed_mps)


class CrisscrossMotion:
    """Analytic shuttling on straight lines: p = centre + offset + dir * L sin(w t + phase).

    All drones share ``w`` (a line of typical amplitude peaks at ``speed_mps``), so the motion
    repeats every 2 pi / w and a candidate line can be checked against the already placed drones
    over one whole period. Each drone takes the first of up to 400 random candidates (direction,
    offset, amplitude, phase) that never comes closer than ``min_start_separation_m`` to them;
    failing that, the one with the largest closest approach among those starting that far apart
    (dense swarms then pass close to each other, as in the paper's hard case).
    """

    CANDIDATES = 400
    PERIOD_SAMPLES = 180

    def __init__(self, config: CrisscrossMotionConfig, n: int, centre: np.ndarray, bound_half_m: float,
                 rng: np.random.Generator):
        self.config = config
        self.centre = centre
        self.bound_half_m = bound_half_m
        reach = bound_half_m - config.end_margin_m
        if reach <= config.crossing_radius_m:
            raise ValueError("motion.crossing_radius_m leaves no room for paths inside the volume")
        # A common angular rate: a typical line of amplitude ~reach * 0.9 peaks at speed_mps.
        self.omega = config.speed_mps / (0.9 * reach)
        phases_grid = np.linspace(0.0, 2.0 * np.pi, self.PERIOD_SAMPLES, endpoint=False)  # (T,)
        self.offsets = np.zeros((n, 3))
        self.directions = np.zeros((n, 3))
        self.amplitudes = np.zeros(n)
        self.phases = np.zeros(n)
        tracks = np.zeros((0, self.PERIOD_SAMPLES, 3))  # placed drones over one period
        for i in range(n):
            offset, direction, amplitude, phase = self._candidates(rng, reach, config)
            # (C, T, 3) candidate positions over the period, relative to the centre.
            paths = offset[:, None, :] + direction[:, None, :] * (
                amplitude[:, None, None] * np.sin(phases_grid[None, :, None] + phase[:, None, None]))
            pick = self._pick(paths, tracks, config.min_start_separation_m)
            self.offsets[i], self.directions[i] = offset[pick], direction[pick]
            self.amplitudes[i], self.phases[i] = amplitude[pick], phase[pick]
            tracks = np.concatenate([tracks, paths[pick][None]], axis=0)
        self.time_s = 0.0
        self._evaluate()

    @staticmethod
    def _pick(paths: np.ndarray, tracks: np.ndarray, min_gap: float, chunk: int = 50) -> int:
        """Index of the first candidate path keeping ``min_gap`` to all tracks over the period.

        Failing that, the candidate with the largest closest approach among those that at least
        start ``min_gap`` clear (sample 0 is t = 0), else the largest closest approach overall.
        """
        if len(tracks) == 0:
            return 0
        best, best_key = 0, (False, -1.0)
        for start in range(0, len(paths), chunk):  # chunks: most picks succeed in the first one
            block = paths[start:start + chunk]
            gaps = np.linalg.norm(block[:, None, :, :] - tracks[None, :, :, :], axis=3)  # (C, I, T)
            closest = gaps.min(axis=(1, 2))  # (C,)
            ok = np.flatnonzero(closest >= min_gap)
            if len(ok):
                return start + int(ok[0])
            clear_start = gaps[:, :, 0].min(axis=1) >= min_gap
            for index in np.flatnonzero(clear_start) if clear_start.any() else range(len(block)):
                key = (bool(clear_start[index]), float(closest[index]))
                if key > best_key:
                    best, best_key = start + int(index), key
        return best

    def _candidates(self, rng: np.random.Generator, reach: float, config: CrisscrossMotionConfig):
        count = self.CANDIDATES
        azimuth = rng.uniform(0.0, 2.0 * np.pi, count)
        elevation = np.radians(rng.uniform(-config.max_elevation_deg, config.max_elevation_deg, count))
        direction = np.stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                              np.sin(elevation)], axis=1)  # (C, 3)
        # Offset: uniform in the disc of crossing_radius_m perpendicular to the line.
        random = rng.standard_normal((count, 3))
        perpendicular = random - (random * direction).sum(axis=1, keepdims=True) * direction
        perpendicular /= np.linalg.norm(perpendicular, axis=1, keepdims=True)
        offset = perpendicular * (config.crossing_radius_m * np.sqrt(rng.uniform(0.0, 1.0, count)))[:, None]
        # Largest amplitude keeping both turn-around points inside reach on every axis.
        with np.errstate(divide="ignore"):
            per_axis = (reach - np.abs(offset)) / np.abs(direction)
        amplitude = per_axis.min(axis=1)
        # Peak speeds spread by speed_jitter via the amplitude, the rate being common.
        amplitude *= rng.uniform(1.0 - config.speed_jitter, 1.0, count)
        phase = rng.uniform(0.0, 2.0 * np.pi, count)
        return offset, direction, amplitude, phase

    def _evaluate(self) -> None:
        angle = self.omega * self.time_s + self.phases  # (N,)
        a = self.amplitudes
        self.positions = self.centre + self.offsets + self.directions * (a * np.sin(angle))[:, None]
        self.velocities = self.directions * (a * self.omega * np.cos(angle))[:, None]
        self.accelerations = self.directions * (-a * self.omega**2 * np.sin(angle))[:, None]

    def step(self, dt: float) -> None:
        self.time_s += dt
        self._evaluate()


class StaticMotion:
    """Hovering drones at scripted or random (separated) positions."""

    def __init__(self, config: StaticMotionConfig, n: int, centre: np.ndarray, bound_half_m: float,
                 rng: np.random.Generator):
        self.config = config
        if config.positions_m is not None:
            positions = np.asarray(config.positions_m, dtype=float)
        else:
            positions = place_apart(rng, n, centre, bound_half_m, config.min_start_separation_m)
        self.positions = positions
        self.velocities = np.zeros((n, 3))
        self.accelerations = np.zeros((n, 3))

    def step(self, dt: float) -> None:
        """Nothing moves."""


class AttitudeFilter:
    """Yaw that turns toward the horizontal heading at a limited rate, and tilt along the thrust.

    A multirotor tilts its thrust vector (body z) along a + g; the acceleration is low-passed with
    ``tilt_time_constant_s`` because real attitude loops cannot follow steps, which also hides the
    kinks the hard walls put into the point-mass motion.
    """

    def __init__(self, config, velocities: np.ndarray, initial_yaw_rad: np.ndarray):
        self.config = config
        self.yaw_rad = initial_yaw_rad.astype(float).copy()  # (N,)
        self._smoothed_accel = np.zeros_like(velocities)  # (N, 3)
        self._max_tilt = np.radians(config.max_tilt_deg)

    def update(self, velocities: np.ndarray, accelerations: np.ndarray, dt: float) -> None:
        blend = 1.0 - np.exp(-dt / self.config.tilt_time_constant_s)
        self._smoothed_accel += (accelerations - self._smoothed_accel) * blend
        horizontal_speed = np.hypot(velocities[:, 0], velocities[:, 1])
        heading = np.arctan2(velocities[:, 1], velocities[:, 0])
        error = (heading - self.yaw_rad + np.pi) % (2.0 * np.pi) - np.pi
        max_turn = np.radians(self.config.yaw_rate_dps) * dt
        turning = horizontal_speed > 0.05  # hovering drones keep their yaw
        self.yaw_rad = np.where(turning, self.yaw_rad + np.clip(error, -max_turn, max_turn), self.yaw_rad)

    def rotations(self) -> np.ndarray:  # (N, 3, 3) world from body
        thrust = self._smoothed_accel + np.array([0.0, 0.0, GRAVITY_MPS2])
        thrust /= np.linalg.norm(thrust, axis=1, keepdims=True)
        tilt = np.arccos(np.clip(thrust[:, 2], -1.0, 1.0))
        too_steep = tilt > self._max_tilt
        if too_steep.any():
            horizontal = thrust[too_steep, :2] / np.linalg.norm(thrust[too_steep, :2], axis=1, keepdims=True)
            thrust[too_steep, :2] = horizontal * np.sin(self._max_tilt)
            thrust[too_steep, 2] = np.cos(self._max_tilt)
        return attitude_rotations(self.yaw_rad, thrust)


def make_motion(scenario: Scenario, bound_half_m: float, rng: np.random.Generator):
    """The motion model the scenario asks for, initialised from ``rng``."""
    kinds = {
        "flocking": FlockingMotion,
        "crisscross": CrisscrossMotion,
        "random_waypoints": RandomWaypointsMotion,
        "static": StaticMotion,
    }
    centre = np.asarray(scenario.volume.centre, dtype=float)
    return kinds[scenario.motion.type](scenario.motion, scenario.n_drones, centre, bound_half_m, rng)


def initial_yaw(scenario: Scenario, velocities: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(N,) yaw at t=0: scripted, else the heading when moving, else random."""
    motion = scenario.motion
    if isinstance(motion, StaticMotionConfig) and motion.yaw_deg is not None:
        return np.radians(np.asarray(motion.yaw_deg, dtype=float))
    random_yaw = rng.uniform(-np.pi, np.pi, len(velocities))
    moving = np.hypot(velocities[:, 0], velocities[:, 1]) > 0.05
    return np.where(moving, np.arctan2(velocities[:, 1], velocities[:, 0]), random_yaw)
