"""Fusion core: every rig's 3D points of one capture time into one world tracker.

Measurement fusion, not track fusion. Each rig's triangulator already maps its points into the
shared world frame with a covariance that is long along that rig's line of sight (depth) and thin
across it. Two rigs that see a drone from different sides disagree mostly along directions where
each one is unsure; a filter that takes both measurements, each with its own covariance, ends up
better than either (at 90 degrees, about each rig's lateral error in every axis). Feeding every
rig's points into one Tracker3D keeps that gain in every update and gives one identity per drone
by construction; fusing tracks instead would inherit each rig's identity switches where drones
cross along its line of sight (the case a second viewpoint exists to separate) and would have to
undo them afterwards.

Per capture time (``WorldTracker.update``): one prediction, then each rig's points are
associated with the predicted tracks and every matched track is corrected once with all its
points (``Tracker3D.update_sets``, the multi-sensor update). Merging the rigs' points into
one point per drone first was measured too and lost identities where drones cross (a point one
rig merged from two drones pairs with the wrong point of the other): docs/fusion.md.

``ClockOffsets``: where one track took a sure point (``clock_fit_min_score``) of the reference rig
and one of another rig, their difference against the track's velocity estimates that rig's clock
offset (a rig whose stamps run late by dt reports where the drone was dt earlier: d = -v dt).
Once a rig's offset is known (``WorldTrackerConfig.clock_correction_min_s``), its points are
moved onto the reference's clock before they are fused: they are taken as measurements of where
the drones were dt before the instant (``Tracker3D.update_sets``' lags: the update with
H = [I, -dt I]). Moving each point forward by dt times its track's velocity instead was tried
first and is unstable: the velocity then feeds its own measurement. The offset goes on being
measured on the points as the rig sent them, so the correction does not feed its own estimate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydantic import Field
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
    # The rig's frame of this instant was lost (its camera announced it dropped): no observation at
    # all, unlike a frame that saw nothing. It tells the aligner not to wait for the rig.
    dropped: bool = False

    def __post_init__(self) -> None:
        m = self.scores.shape[0]
        if self.positions.shape != (m, 3) or self.covariances.shape != (m, 3, 3) or self.classes.shape != (m,):
            raise ValueError(f"rig {self.rig_id}: positions (M, 3), covariances (M, 3, 3), scores and classes (M,) "
                             f"must agree, got {self.positions.shape} {self.covariances.shape} "
                             f"{self.scores.shape} {self.classes.shape}")

    @classmethod
    def empty(cls, rig_id: str, t: float, dropped: bool = False) -> RigPoints:
        """No points: a frame that saw nothing, or (``dropped``) one that was lost."""
        return cls(rig_id, t, np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), np.zeros(0, np.int64), dropped)


@dataclass
class ClockOffsets:
    """Each rig's clock offset against the reference rig, from drones both see (module docstring).

    A running weighted least-squares fit of d = -v dt, where d is the rig's point minus the
    reference's, v the drone's velocity and each pair's weight 1 / the variance of d along v (from
    the two points' covariances), its sums decayed by ``decay`` a frame (about 1 / (1 - decay)
    frames remembered). Positive: the rig's stamps are late (it says t for what happened at
    t - dt). Unweighted, the rigs' depth errors (persistent over frames) read as offsets: 10-15 ms
    on rigs 6 m out sharing one clock (``four_rigs_30``, docs/fusion.md).
    v is the track's velocity before the instant's update: the updated one has taken the same
    points' noise in (a late rig's point, fused as one of the past, pulls the velocity against its
    own error), which biased the fit (0.087 s for 0.08, tests/fusion/test_fusion_core.py).
    """

    reference: str | None  # None: not known yet (nothing is measured until it is set)
    decay: float = 0.98
    min_hits: int = 10  # measurements before a track's velocity is trusted
    min_score: float = 0.0  # only points both rigs scored at least this are compared
    # Per rig, the decayed sums of w v . d, w v . v (w: observe's weight) and v . v (how much the
    # shared drones moved).
    _sums: dict[str, np.ndarray] = field(default_factory=dict)
    _before: TrackSnapshot | None = None  # the last instant's tracks: their velocities are the priors

    def observe(self, point_sets: list[RigPoints], snapshot: TrackSnapshot) -> None:
        """One instant: ``point_sets`` as given to ``Tracker3D.update_sets``, and its snapshot."""
        before, self._before = self._before, snapshot
        rigs = [p.rig_id for p in point_sets]
        if self.reference is None or self.reference not in rigs or before is None or not len(before):
            return
        ref = rigs.index(self.reference)
        for sums in self._sums.values():
            sums *= self.decay
        # Each track's velocity before this instant (ids ascend in both snapshots); a track born
        # since has none. Young tracks' velocities are still settling: they would read as offsets.
        at = np.minimum(np.searchsorted(before.ids, snapshot.ids), len(before) - 1)
        known = before.ids[at] == snapshot.ids
        settled = known & (snapshot.hits >= self.min_hits)
        ref_rows = snapshot.set_det_index[ref]
        for k, rig in enumerate(point_sets):
            rows = snapshot.set_det_index[k]
            both = settled & (rows >= 0) & (ref_rows >= 0)
            if k == ref or not both.any():
                continue
            both[both] = ((rig.scores[rows[both]] >= self.min_score)
                          & (point_sets[ref].scores[ref_rows[both]] >= self.min_score))
            if not both.any():
                continue
            d = rig.positions[rows[both]] - point_sets[ref].positions[ref_rows[both]]
            v = before.velocities[at[both]]
            # Each pair weighted by 1 / the variance of d along v: a drone flying along either rig's
            # line of sight is measured where that rig is least sure, and its errors there persist
            # over many frames. (The full information matrix instead weighs axes the drone does
            # not move along, where v is mostly noise, and shrank the fit: 62 ms for 80.)
            covs = rig.covariances[rows[both]] + point_sets[ref].covariances[ref_rows[both]]
            speed_sq = np.einsum("ki,ki->k", v, v)
            spread = np.einsum("ki,kij,kj->k", v, covs, v)  # |v|^2 times the variance of d along v
            # w = |v|^2 / spread = 1 / that variance; a drone at rest tells nothing (w = 0).
            w = np.divide(speed_sq, spread, out=np.zeros_like(spread), where=spread > 0)
            added = [np.sum(w * np.einsum("ki,ki->k", v, d)), np.sum(w * speed_sq), np.sum(speed_sq)]
            self._sums[rig.rig_id] = self._sums.get(rig.rig_id, np.zeros(3)) + added

    def offsets_s(self, min_motion: float = 100.0) -> dict[str, float]:
        """Rig -> estimated offset (s) against the reference, for rigs whose shared drones have
        moved enough to tell: sum of |v|^2 over the pairs >= min_motion ((m/s)^2; 100: a hundred
        pairs at 1 m/s, where centimetre points give an offset to a few ms)."""
        return {rig: -wvd / wvv for rig, (wvd, wvv, vv) in sorted(self._sums.items()) if vv >= min_motion}


class WorldTrackerConfig(TrackerConfig):
    """The world tracker's parameters: a rig's tracker's (TrackerConfig), but a smooth flyer's
    process noise never goes below accel_std.

    Two rigs' points of one drone pin it down in every axis, and at a few metres their covariances
    are larger than their errors (the triangulator's 2 cm floor): the innovations of every track
    then look calm, the adaptation reads that as smooth flight and lowers the process noise, and
    the filter follows its prediction instead of points better than it thinks. Chosen on five
    crisscross pairs (seeds 0 and 6-9, never reported): against the rig default (0.5) the floor 1.0
    raised HOTA on all five (by 0.01-0.07) with IDF1 as high or higher, and lowered the mean 3D
    error by 0.15-0.4 cm (docs/fusion.md).

    And a point far off for its own covariance moves its track little (``robust_update_nis``): the
    gate, widened for the rigs' over-confident covariances, lets in boxes on part of a drone and
    stereo mismatches, which dragged the tracks (a plain Kalman filter that gates them out estimates
    the positions better, and leaves the points to start false tracks). So the world tracker's gate
    can be wider than a rig's: a far point continues its track instead of starting a new one."""

    adaptive_accel_min_scale: float = Field(
        1.0, gt=0.0, le=1.0, description="smallest factor on accel_std a track's process noise "
        "adapts to (with adaptive_accel_max_scale set); 1.0 in the world tracker, see WorldTrackerConfig")
    # Chosen on eleven crossing pairs no table reports (seeds 0, 6-9, and 18, 20, 21, 26, 31, 34,
    # where one rig alone gives IDF1 0.54-0.79) among 16.27 / 20 / 25 / 30 / 35 / 50: the best mean
    # HOTA with the classical detector (tied with 25), within 0.001 of the best (35) with the shipped
    # one. A point off its track beyond 16.27 had started a new track beside it; with the robust
    # update it now continues the track and moves it little (docs/fusion.md).
    gate: float = Field(30.0, gt=0.0, description="chi-square gate on d^2, 3 dof, with the covariances "
                        "times gate_cov_scale (30 in the world tracker, see WorldTrackerConfig; 16.27 = 99.9%)")
    # Chosen on the tuning pairs (seeds 0, 6-9) of 3 / 4 / 5 / 6.25 / 7.81 / 11.34 / 16.27 / none:
    # the best mean HOTA with either detector (tied with 5 and 6.25 on the classical one), the
    # lowest mean error with either (tied with 6.25, and with 5 on the shipped one);
    # 3 kept a few more identities and cost HOTA and error (docs/fusion.md).
    robust_update_nis: float | None = Field(
        7.81, gt=0.0, description="a matched point whose normalised innovation squared is above this "
        "(7.81: chi-square's 95 % point, 3 dof) updates its track with its covariance times NIS / this; "
        "None: every point as given (see TrackerConfig)")
    # The shipped detector's low-score boxes (a part of a drone) sit off it in a way that read, on
    # rigs sharing one clock, as 10-23 ms late to the unweighted fit, which was then "corrected"
    # (docs/fusion.md).
    clock_fit_min_score: float = Field(
        0.6, ge=0.0, le=1.0, description="the clock offset is fitted on the drones both rigs measured with "
        "points scored at least this (0.6: high_score's default, the sure detections); 0: every point")
    # The fusion service's report threshold: on recordings with no offset the estimate strayed to
    # 7.5 ms (results/fusion/clock/), and at the swarms' 1-3 m/s 10 ms moves a point 1-3 cm.
    clock_correction_min_s: float | None = Field(
        0.01, gt=0.0, description="a rig whose measured clock offset is at least this (s) has its points "
        "moved onto the reference rig's clock before they are fused; None: offsets are only measured")
    clock_correction_max_s: float = Field(
        0.5, gt=0.0, description="an offset larger than this (s) is reported, never corrected: a clock that "
        "far off, or a rig that far behind, is a fault to fix, not a lag to predict across")


class WorldTracker:
    """Several rigs' points, one capture time at a time, into one Tracker3D of world tracks."""

    def __init__(self, config: WorldTrackerConfig | None = None, reference_rig: str | None = None) -> None:
        self.tracker = Tracker3D(config or WorldTrackerConfig())
        self.clocks = ClockOffsets(reference_rig, min_score=self.tracker.config.clock_fit_min_score)

    def corrections_s(self) -> dict[str, float]:
        """Rig -> the offset (s) its points are moved by now: the measured offsets that are at
        least clock_correction_min_s and at most clock_correction_max_s."""
        low, high = self.tracker.config.clock_correction_min_s, self.tracker.config.clock_correction_max_s
        if low is None:
            return {}
        return {rig: dt for rig, dt in self.clocks.offsets_s().items() if low <= abs(dt) <= high}

    def update(self, t: float, point_sets: list[RigPoints]) -> TrackSnapshot:
        """Advance to capture time ``t`` with each rig's points of that instant, in rig id order
        (rigs that saw nothing, or whose frame was lost, simply contribute none); a rig whose
        clock offset is corrected (``corrections_s``) is fused on the reference's clock."""
        point_sets = sorted(point_sets, key=lambda p: p.rig_id)
        if len({p.rig_id for p in point_sets}) != len(point_sets):
            raise ValueError(f"one point set per rig, got {[p.rig_id for p in point_sets]}")
        corrections = self.corrections_s()
        snapshot = self.tracker.update_sets(t, [(p.positions, p.covariances, p.scores, p.classes) for p in point_sets],
                                            [corrections.get(p.rig_id, 0.0) for p in point_sets] if point_sets else None)
        # Measured on the points as sent: the correction must not feed its own estimate.
        self.clocks.observe(point_sets, snapshot)
        return snapshot
