"""Fusion core: every rig's 3D points of one capture time -> one point set -> one world tracker.

Measurement fusion, not track fusion. Each rig's triangulator already maps its points into the
shared world frame with a covariance that is long along that rig's line of sight (depth) and thin
across it. Two rigs that see a drone from different sides therefore disagree mostly along
directions where each one is unsure, and their information-weighted mean is better than either
(at 90 degrees, about the lateral error of each in every axis). Fusing the points before one
Tracker3D keeps that gain in every update and leaves one identity per drone by construction;
fusing tracks instead would inherit each rig's identity switches where drones cross along its
line of sight (the case a second viewpoint exists to separate) and would then have to undo them.

Per capture time (``WorldTracker.update``):
1. ``merge_points``: the rigs' point sets are clustered rig by rig, each next rig's points matched
   to the clusters so far by an optimal assignment on the Mahalanobis distance of their
   difference (gated, the covariances scaled by ``cov_scale`` as in the tracker's gate); a match is
   fused in information form, an unmatched point opens a cluster (a drone only that rig sees);
2. the merged points go into Tracker3D like one rig's (score: the best of the cluster's, so the
   tracker's 0.6 / 0.1 / 0.7 keep their meaning; class: the best-scored point's);
3. ``ClockOffsets``: where a drone's cluster holds a point of the reference rig and one of another
   rig, their difference against the track's velocity estimates that rig's clock offset
   (a rig whose stamps run late by dt reports where the drone was dt earlier: d = -v dt).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from swarmtrack_tracker.core import Tracker3D, TrackerConfig, TrackSnapshot


@dataclass(frozen=True)
class RigPoints:
    """One rig's triangulated points of one capture time, in the world frame. M = points."""

    rig_id: str
    t: float  # capture time, s
    positions: np.ndarray  # (M, 3)
    covariances: np.ndarray  # (M, 3, 3)
    scores: np.ndarray  # (M,)
    classes: np.ndarray  # (M,) int64 schemas.OBJECT_CLASSES ids

    def __post_init__(self) -> None:
        m = self.scores.shape[0]
        if self.positions.shape != (m, 3) or self.covariances.shape != (m, 3, 3) or self.classes.shape != (m,):
            raise ValueError(f"rig {self.rig_id}: positions (M, 3), covariances (M, 3, 3), scores and classes (M,) "
                             f"must agree, got {self.positions.shape} {self.covariances.shape} "
                             f"{self.scores.shape} {self.classes.shape}")

    @classmethod
    def empty(cls, rig_id: str, t: float) -> RigPoints:
        return cls(rig_id, t, np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), np.zeros(0, np.int64))


@dataclass(frozen=True)
class MergedPoints:
    """The clusters of one capture time. C = clusters, R = rigs merged."""

    positions: np.ndarray  # (C, 3) information-weighted means
    covariances: np.ndarray  # (C, 3, 3) fused covariances
    scores: np.ndarray  # (C,) the best member's score
    classes: np.ndarray  # (C,) the best member's class
    members: np.ndarray  # (C, R) int: each rig's point row in the cluster, -1 where it has none
    rig_ids: tuple[str, ...]  # (R,) the rigs in members' column order

    def __len__(self) -> int:
        return int(self.scores.shape[0])


def merge_points(point_sets: list[RigPoints], gate: float = 16.27, cov_scale: float = 4.0,
                 min_score: float = 0.1) -> MergedPoints:
    """One point per drone from several rigs' points of the same instant (see the module docstring).

    Points under ``min_score`` are left out (the tracker would ignore them). ``gate``: chi-square
    bound on d^T (cov_scale (P_a + P_b))^-1 d, 3 dof (16.27 = 99.9 %). A rig's own points never
    merge with each other: each is a different object to that rig.
    """
    rig_ids = tuple(p.rig_id for p in point_sets)
    if len(set(rig_ids)) != len(rig_ids):
        raise ValueError(f"one point set per rig, got {list(rig_ids)}")
    info = np.zeros((0, 3, 3))  # (C, 3, 3) the clusters' information matrices
    info_mean = np.zeros((0, 3))  # (C, 3) information-weighted sums
    scores, classes = np.zeros(0), np.zeros(0, np.int64)
    members = np.zeros((0, len(point_sets)), np.intp)
    for column, rig in enumerate(point_sets):
        keep = np.flatnonzero(rig.scores >= min_score)
        if not keep.size:
            continue
        rig_info = np.linalg.inv(rig.covariances[keep])  # (K, 3, 3)
        matched_cluster, matched_point = np.zeros(0, np.intp), np.zeros(0, np.intp)
        if info.shape[0]:
            covs = np.linalg.inv(info)
            means = np.einsum("cij,cj->ci", covs, info_mean)
            matched_cluster, matched_point = _assign(means, covs, rig.positions[keep], rig.covariances[keep],
                                                     gate, cov_scale)
        # Matches fuse into their clusters; the rest open new ones.
        info[matched_cluster] += rig_info[matched_point]
        info_mean[matched_cluster] += np.einsum("kij,kj->ki", rig_info[matched_point],
                                                rig.positions[keep][matched_point])
        members[matched_cluster, column] = keep[matched_point]
        better = rig.scores[keep][matched_point] > scores[matched_cluster]
        scores[matched_cluster[better]] = rig.scores[keep][matched_point[better]]
        classes[matched_cluster[better]] = rig.classes[keep][matched_point[better]]
        new = np.setdiff1d(np.arange(keep.size), matched_point)
        info = np.concatenate([info, rig_info[new]])
        info_mean = np.concatenate([info_mean, np.einsum("kij,kj->ki", rig_info[new], rig.positions[keep][new])])
        scores = np.concatenate([scores, rig.scores[keep][new]])
        classes = np.concatenate([classes, rig.classes[keep][new]])
        opened = np.full((new.size, len(point_sets)), -1, np.intp)
        opened[:, column] = keep[new]
        members = np.concatenate([members, opened])
    covariances = np.linalg.inv(info) if info.shape[0] else np.zeros((0, 3, 3))
    # Symmetric to the last bit: the tracker checks it.
    covariances = (covariances + covariances.transpose(0, 2, 1)) / 2
    positions = np.einsum("cij,cj->ci", covariances, info_mean)
    return MergedPoints(positions, covariances, scores, classes, members, rig_ids)


def _assign(means, covs, points, point_covs, gate: float, cov_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """The optimal gated assignment of points (K, 3) to clusters (C, 3) on the Mahalanobis distance
    of their difference; returns (cluster rows, point rows) of the pairs kept."""
    diff = points[None, :, :] - means[:, None, :]  # (C, K, 3)
    combined = cov_scale * (covs[:, None] + point_covs[None, :])  # (C, K, 3, 3)
    d2 = np.einsum("cki,cki->ck", diff, np.linalg.solve(combined, diff[..., None])[..., 0])
    admissible = d2 <= gate
    if not admissible.any():
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    # Gated-out pairs cost more than any admissible set of pairs could save.
    cost = np.where(admissible, d2, gate * (1 + min(d2.shape)) + 1.0)
    rows, cols = linear_sum_assignment(cost)
    ok = admissible[rows, cols]
    return rows[ok].astype(np.intp), cols[ok].astype(np.intp)


@dataclass
class ClockOffsets:
    """Each rig's clock offset against the reference rig, from drones both see (module docstring).

    A running least-squares fit of d = -v dt, where d is the rig's point minus the reference's and v
    the drone's velocity, its sums decayed by ``decay`` a frame (about 1 / (1 - decay) frames
    remembered). Positive: the rig's stamps are late (it says t for what happened at t - dt).
    """

    reference: str | None  # None: not known yet (nothing is measured until it is set)
    decay: float = 0.98
    min_hits: int = 10  # measurements before a track's velocity is trusted
    _vd: dict[str, float] = field(default_factory=dict)  # sum of v . d
    _vv: dict[str, float] = field(default_factory=dict)  # sum of v . v
    _pairs: dict[str, float] = field(default_factory=dict)  # decayed count of pairs

    def observe(self, merged: MergedPoints, point_sets: list[RigPoints], snapshot: TrackSnapshot) -> None:
        if self.reference is None or self.reference not in merged.rig_ids:
            return
        ref_col = merged.rig_ids.index(self.reference)
        for rig in self._vv:
            self._vv[rig] *= self.decay
            self._vd[rig] *= self.decay
            self._pairs[rig] *= self.decay
        # Young tracks' velocities are still settling: they would read as clock offsets.
        tracked = (snapshot.det_index >= 0) & (snapshot.hits >= self.min_hits)
        clusters, velocities = snapshot.det_index[tracked], snapshot.velocities[tracked]  # (K,), (K, 3)
        ref_rows = merged.members[clusters, ref_col]
        for column, rig in enumerate(point_sets):
            if column == ref_col:
                continue
            rows = merged.members[clusters, column]
            both = (rows >= 0) & (ref_rows >= 0)
            if not both.any():
                continue
            d = rig.positions[rows[both]] - point_sets[ref_col].positions[ref_rows[both]]
            v = velocities[both]
            self._vd[rig.rig_id] = self._vd.get(rig.rig_id, 0.0) + float(np.einsum("ki,ki->", v, d))
            self._vv[rig.rig_id] = self._vv.get(rig.rig_id, 0.0) + float(np.einsum("ki,ki->", v, v))
            self._pairs[rig.rig_id] = self._pairs.get(rig.rig_id, 0.0) + float(both.sum())

    def offsets_s(self, min_motion: float = 100.0) -> dict[str, float]:
        """Rig -> estimated offset (s) against the reference, for rigs whose shared drones have
        moved enough to tell: sum of |v|^2 over the pairs >= min_motion ((m/s)^2; 100: a hundred
        pairs at 1 m/s, where centimetre points give an offset to a few ms)."""
        return {rig: -self._vd[rig] / vv for rig, vv in sorted(self._vv.items()) if vv >= min_motion}


class WorldTracker:
    """Several rigs' points, one capture time at a time, into one Tracker3D of world tracks."""

    def __init__(self, config: TrackerConfig | None = None, reference_rig: str | None = None,
                 merge_gate: float = 16.27, merge_cov_scale: float = 4.0) -> None:
        self.tracker = Tracker3D(config or TrackerConfig())
        self.merge_gate, self.merge_cov_scale = merge_gate, merge_cov_scale
        self.clocks = ClockOffsets(reference_rig)
        self.last_merged: MergedPoints | None = None

    def update(self, t: float, point_sets: list[RigPoints]) -> TrackSnapshot:
        """Advance to capture time ``t`` with each rig's points of that instant (rigs that saw
        nothing, or whose frame was lost, simply contribute none)."""
        merged = merge_points(point_sets, self.merge_gate, self.merge_cov_scale, self.tracker.config.low_score)
        snapshot = self.tracker.update(t, merged.positions, merged.covariances, merged.scores, merged.classes)
        self.clocks.observe(merged, point_sets, snapshot)
        self.last_merged = merged
        return snapshot
