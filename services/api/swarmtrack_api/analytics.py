"""Swarm analytics of one frame's tracks: a pure numpy core (no I/O, no framework).

Input is the positions (N, 3) in metres and velocities (N, 3) in m/s of the tracks of one rig
at one capture time. Pairwise work is done in row blocks so memory stays O(block * N), not
O(N^2), for swarms of a thousand drones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from swarmtrack_shared import schemas

from .classes import keeps

_BLOCK_ROWS = 256
_EPS = 1e-12


@dataclass(frozen=True)
class SwarmStats:
    count: int
    centroid: np.ndarray | None          # (3,) mean position; None without tracks
    extent: np.ndarray | None            # (3,) max - min per axis (axis-aligned bounding box)
    bbox_volume_m3: float | None
    density_per_m3: float | None         # count / bbox volume; None when the box is flat
    mean_nearest_neighbour_m: float | None  # None with fewer than two tracks
    polarisation: float | None           # |mean unit velocity| in [0, 1]; None when nothing moves


@dataclass(frozen=True)
class CloseApproach:
    """Two tracks (indices into the input, i < j) whose constant-velocity paths come closer
    than the separation within the horizon."""

    i: int
    j: int
    time_to_closest_s: float
    closest_distance_m: float
    distance_now_m: float


def _as_points(array: np.ndarray, name: str) -> np.ndarray:
    points = np.asarray(array, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError(f"{name} holds non-finite values")
    return points


def _pairwise_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(B, 3), (N, 3) -> (B, N) dot products, through one matrix product (no (B, N, 3) array)."""
    return a @ b.T


def nearest_neighbour_distances(positions: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N,) distance from each point to its nearest other point (N >= 2)."""
    positions = _as_points(positions, "positions")
    n = len(positions)
    if n < 2:
        raise ValueError("nearest neighbours need at least two points")
    # Centring first keeps |a|^2 + |b|^2 - 2 a.b accurate: the swarm may sit far from the origin.
    centred = positions - positions.mean(axis=0)
    sq_norm = np.einsum("nk,nk->n", centred, centred)                   # (N,)
    nearest = np.empty(n)
    for start in range(0, n, _BLOCK_ROWS):
        stop = min(start + _BLOCK_ROWS, n)
        block = centred[start:stop]                                        # (B, 3)
        dist2 = sq_norm[start:stop, None] + sq_norm[None, :] - 2.0 * _pairwise_dot(block, centred)  # (B, N)
        dist2[np.arange(stop - start), np.arange(start, stop)] = np.inf  # not its own neighbour
        nearest[start:stop] = np.sqrt(np.maximum(dist2.min(axis=1), 0.0))
    return nearest


def polarisation(velocities: np.ndarray, min_speed_m_s: float = 1e-3) -> float | None:
    """|mean of unit velocity vectors| over tracks moving faster than ``min_speed_m_s``: 1 when
    all fly the same way, near 0 when headings cancel. ``None`` when no track moves (a hovering
    track has no heading, and counting it would bias the order parameter)."""
    velocities = _as_points(velocities, "velocities")
    speeds = np.linalg.norm(velocities, axis=1)                          # (N,)
    moving = speeds > min_speed_m_s
    if not moving.any():
        return None
    headings = velocities[moving] / speeds[moving, None]                 # (M, 3)
    return float(np.linalg.norm(headings.mean(axis=0)))


def swarm_stats(positions: np.ndarray, velocities: np.ndarray, min_speed_m_s: float = 1e-3) -> SwarmStats:
    positions = _as_points(positions, "positions")
    velocities = _as_points(velocities, "velocities")
    if positions.shape != velocities.shape:
        raise ValueError(f"positions {positions.shape} and velocities {velocities.shape} differ")
    n = len(positions)
    if n == 0:
        return SwarmStats(0, None, None, None, None, None, None)
    extent = positions.max(axis=0) - positions.min(axis=0)               # (3,)
    volume = float(np.prod(extent))
    return SwarmStats(
        count=n,
        centroid=positions.mean(axis=0),
        extent=extent,
        bbox_volume_m3=volume,
        density_per_m3=n / volume if volume > _EPS else None,
        mean_nearest_neighbour_m=float(nearest_neighbour_distances(positions).mean()) if n >= 2 else None,
        polarisation=polarisation(velocities, min_speed_m_s),
    )


def close_approaches(positions: np.ndarray, velocities: np.ndarray, separation_m: float,
                     horizon_s: float) -> list[CloseApproach]:
    """Pairs whose distance under constant velocity falls below ``separation_m`` at some time in
    [0, horizon_s], with the time and distance of their closest approach in that window.

    For relative position p and velocity v, |p + v t| is smallest at t* = -p.v / |v|^2, clamped
    to the window (pairs already moving apart have t* = 0, their distance now). Sorted by time
    to closest approach, then by distance.
    """
    if separation_m <= 0 or horizon_s < 0:
        raise ValueError(f"separation_m must be > 0 and horizon_s >= 0, got {separation_m}, {horizon_s}")
    positions = _as_points(positions, "positions")
    velocities = _as_points(velocities, "velocities")
    if positions.shape != velocities.shape:
        raise ValueError(f"positions {positions.shape} and velocities {velocities.shape} differ")
    n = len(positions)
    if n < 2:  # no pair (and no mean to centre on)
        return []
    # Relative terms from dot products: for p = pj - pi, v = vj - vi,
    # |p|^2, p.v and |v|^2 expand into (B, N) matrix products, with no (B, N, 3) arrays.
    pos = positions - positions.mean(axis=0)                            # (N, 3) centred for accuracy
    vel = velocities
    pp_diag = np.einsum("nk,nk->n", pos, pos)                            # (N,) |p_i|^2
    vv_diag = np.einsum("nk,nk->n", vel, vel)                            # (N,) |v_i|^2
    pv_diag = np.einsum("nk,nk->n", pos, vel)                            # (N,) p_i.v_i
    found = []
    for start in range(0, n, _BLOCK_ROWS):
        stop = min(start + _BLOCK_ROWS, n)
        rows = slice(start, stop)
        pp = pp_diag[rows, None] + pp_diag[None, :] - 2.0 * _pairwise_dot(pos[rows], pos)           # (B, N)
        vv = vv_diag[rows, None] + vv_diag[None, :] - 2.0 * _pairwise_dot(vel[rows], vel)           # (B, N)
        pv = (pv_diag[None, :] + pv_diag[rows, None]
              - _pairwise_dot(vel[rows], pos) - _pairwise_dot(pos[rows], vel))                       # (B, N)
        # + 0.0: a pair moving apart gets t* = 0.0, not -0.0
        t_star = np.clip(np.divide(-pv, vv, out=np.zeros_like(vv), where=vv > _EPS), 0.0, horizon_s) + 0.0
        closest2 = np.maximum(pp + 2.0 * t_star * pv + t_star**2 * vv, 0.0)                        # (B, N)
        r, c = np.nonzero(closest2 < separation_m**2)
        upper = c > r + start                                                  # each pair once, never i == j
        r, c = r[upper], c[upper]
        closest = np.sqrt(closest2[r, c])
        now = np.sqrt(np.maximum(pp[r, c], 0.0))
        found.extend(CloseApproach(int(start + a), int(b), float(t), float(d), float(d0))
                     for a, b, t, d, d0 in zip(r, c, t_star[r, c], closest, now))
    found.sort(key=lambda a: (a.time_to_closest_s, a.closest_distance_m, a.i, a.j))
    return found


def analyse_frame(message, statuses: set[str], classes: tuple[int, ...] | None, separation_m: float,
                  horizon_s: float, max_alerts: int, producer: str = "") -> tuple[schemas.SwarmAnalyticsMsg, int]:
    """One rig's TracksMsg -> (its SwarmAnalyticsMsg, the number of close approaches before the cap),
    over its tracks of ``statuses`` and of class ids ``classes`` (``None``: every class).

    Shared by GET /api/v1/analytics and the analytics topic, so both say the same.
    """
    tracks = sorted((t for t in message.tracks if t.status in statuses and keeps(classes, t.class_id)),
                    key=lambda t: t.id)
    positions = np.array([t.position for t in tracks], dtype=float).reshape(-1, 3)  # (N, 3)
    velocities = np.array([t.velocity for t in tracks], dtype=float).reshape(-1, 3)  # (N, 3)
    stats = swarm_stats(positions, velocities)
    alerts = close_approaches(positions, velocities, separation_m, horizon_s)

    def vec(array):
        return None if array is None else tuple(float(v) for v in array)

    msg = schemas.SwarmAnalyticsMsg(
        rig_id=message.rig_id, seq=message.seq, capture_time_s=message.capture_time_s, producer=producer,
        count=stats.count, centroid=vec(stats.centroid), extent=vec(stats.extent),
        density_per_m3=stats.density_per_m3, mean_nearest_neighbour_m=stats.mean_nearest_neighbour_m,
        polarisation=stats.polarisation, separation_m=separation_m, horizon_s=horizon_s,
        close_approaches=[schemas.CloseApproach(
            track_a=tracks[a.i].id, track_b=tracks[a.j].id, time_to_closest_s=a.time_to_closest_s,
            closest_distance_m=a.closest_distance_m, distance_now_m=a.distance_now_m) for a in alerts[:max_alerts]],
    )
    return msg, len(alerts)
