"""Multi-target 3D tracker: batched Kalman filter plus ByteTrack-style two-stage association.

Per frame (``Tracker3D.update``):
1. every track is predicted to the frame time t;
2. high-score detections (>= high_score) are matched to confirmed and lost tracks;
3. low-score detections (low_score <= s < high_score) to the still-unmatched confirmed tracks,
   so a weak detection keeps a confident track alive but never revives or starts one;
4. the remaining high-score detections to tentative tracks; unmatched tentative tracks die;
5. the remaining high-score detections with score >= new_track_score start tentative tracks,
   the surest first, none within min_birth_separation_m of a track measured in this frame or of
   another newborn (a second box on a drone);
6. unmatched confirmed tracks become lost and are coasted; a lost track matched again is
   confirmed with its old id; a track lost for more than max_lost_frames frames is deleted,
   unless its prediction is still plausible (lost_keep_max_std_m, up to lost_keep_max_frames).
The gate and cost see the detections' covariances scaled by gate_cov_scale (the pipeline's
are over-confident); the filter update uses them as given.
Coasting is bounded: a lost track's velocity decays (coast_velocity_half_life_s), and a lost
track ends early when its prediction strays more than max_coast_distance_m from its last
measurement or leaves coast_volume. A lost track is published (TrackSnapshot.reported) only while
its prediction is plausible (report_lost_frames, report_lost_max_std_m, calibrated by how far
the swarm's lost tracks were found from their predictions); it is kept for re-association
either way.
Detections below low_score are ignored.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.spatial import cKDTree

from . import kalman
from .association import GateOptions, associate
from .state import TrackerState


# Adaptive process noise: the innovations' weight in their running mean, and how strongly its
# ratio to the expected 3 moves a track's scale each frame.
NIS_SMOOTHING, NIS_GAIN = 0.3, 0.25
# Confirmed and lost tracks needed before the swarm's floor on process noise (swarm_accel_quantile) is
# taken from them; with fewer, the floor is 1 (accel_std).
SWARM_MIN_TRACKS = 3
# The swarm's coasting calibration (TrackerConfig.report_calibration_weight) comes from a few
# gated re-finds: it may loosen the report bound on the variance by at most this factor.
COAST_CALIBRATION_MIN = 0.5


def _quantile(values: np.ndarray, q: float) -> float:
    """np.quantile(values, q) (linear interpolation) of a non-empty (K,) array, by a partial
    sort: np.quantile's own overhead (about 60 us) was a tenth of a 30-track update."""
    position = q * (values.size - 1)
    below = int(position)
    above = min(below + 1, values.size - 1)
    ordered = np.partition(values, (below, above))
    return float(ordered[below] + (position - below) * (ordered[above] - ordered[below]))


class TrackStatus(enum.IntEnum):
    TENTATIVE = 0
    CONFIRMED = 1
    LOST = 2


def spaced_births(candidates: np.ndarray, scores: np.ndarray, occupied: np.ndarray,
                  min_separation: float) -> np.ndarray:
    """(B,) bool: which candidate positions (B, 3) start tracks, taken by descending score
    (B,), so that none is within min_separation of an ``occupied`` position (K, 3) or of a
    candidate taken before it."""
    keep = np.ones(candidates.shape[0], dtype=bool)
    if occupied.shape[0]:
        distance, _ = cKDTree(occupied).query(candidates, distance_upper_bound=min_separation)
        keep &= ~np.isfinite(distance)  # inf: nothing within the bound
    pairs = cKDTree(candidates).query_pairs(min_separation, output_type="ndarray")  # (P, 2)
    if pairs.size:
        order = np.argsort(-scores, kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        pairs = np.where((rank[pairs[:, 0]] < rank[pairs[:, 1]])[:, None], pairs, pairs[:, ::-1])  # (better, worse)
        for i in order[np.isin(order, pairs[:, 0])]:  # the few candidates near a worse one
            if keep[i]:
                keep[pairs[pairs[:, 0] == i, 1]] = False
    return keep


class TrackerConfig(BaseModel):
    """Tracker parameters; defaults follow the paper (ByteTrack thresholds, 25 lost frames)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    high_score: float = Field(0.6, gt=0.0, le=1.0, description="first-stage detection score")
    low_score: float = Field(0.1, ge=0.0, lt=1.0, description="below this a detection is ignored")
    new_track_score: float = Field(0.7, gt=0.0, le=1.0, description="score to start a track")
    max_lost_frames: int = Field(25, ge=0, description="frames a lost track is kept")
    min_hits: int = Field(2, ge=1, description="measurements before a track is confirmed")
    gate: float = Field(16.27, gt=0.0,
                        description="chi-square gate on d^2, 3 dof (16.27 = 99.9%)")
    # Acceleration is modelled as white noise, so sustained turns need a margin over the
    # simulated drones' manoeuvres (up to 1.5-2 m/s^2); 2.0 let coasting tracks drift out of
    # the gate in benchmarks/bench_tracker.py, 3.0 keeps the innovations chi-square consistent.
    accel_std: float = Field(3.0, gt=0.0, description="white acceleration std, m/s^2")
    # Drones that manoeuvre harder than accel_std leave the gate (the filter, confident from
    # centimetre measurements, lags a sustained turn); each track scales its own process noise
    # up while its innovations stay above what its covariance predicts (the normalised
    # innovation squared above its mean of 3), and back down to accel_std when they calm.
    adaptive_accel_max_scale: float | None = Field(
        3.0, ge=1.0, description="largest factor on accel_std a track's process noise adapts to; "
        "None: a fixed accel_std")
    # ... and below accel_std for a drone that flies smoothly, whose covariance would otherwise
    # overstate the drift of its prediction: its gate stays tight where swarms cross, and a lost
    # track's prediction stays plausible (report_lost_max_std_m) for as long as it really is.
    # Alone, a low floor hurt fast swarms whose drones fly straight for a while and then turn
    # (often while lost); hence the swarm's floor: no track's factor goes below this quantile
    # of the confirmed and lost tracks' own (capped at 1), so a swarm where a quarter of the drones
    # manoeuvre keeps accel_std for all (a lost track counts with the factor it had when last
    # measured). On the tuning recordings (benchmarks/identity_study.py:
    # crisscross_20, tracking_30, dense_crisscross_30, dense_waypoints_15 with seeds 60-62, and
    # the family seeds 2 and 3, both detectors) 0.5 and 0.75 raised mean MOTA / IDF1 / HOTA of
    # the fixed scenarios 0.958 / 0.930 / 0.833 -> 0.972 / 0.948 / 0.848 (int8 ONNX) and
    # 0.941 / 0.917 / 0.818 -> 0.950 / 0.934 / 0.831 (classical); on the families int8 fell by
    # up to 0.005 and classical IDF1 rose 0.011. A floor of 0.25, or the quantile 0.9, did less
    # overall; 0.5 for each track on its own (no swarm floor) cost the int8 families about 0.02.
    adaptive_accel_min_scale: float = Field(
        0.5, gt=0.0, le=1.0, description="smallest factor on accel_std a track's process noise "
        "adapts to (with adaptive_accel_max_scale set)")
    swarm_accel_quantile: float | None = Field(
        0.75, gt=0.0, le=1.0, description="no track's factor on accel_std is below this quantile "
        "of the confirmed and lost tracks' own factors (at most 1); None: every track adapts on its own")
    # The simulated drones fly at up to 1 m/s; a wider prior only widens the gate of a new
    # track, letting it grab a neighbour's detection on its second frame in dense swarms.
    init_velocity_std: float = Field(1.0, gt=0.0, description="velocity prior std of a new "
                                     "track, m/s per axis")
    max_dt: float = Field(1.0, gt=0.0, description="a longer gap between frames (s) ends all "
                          "tracks: the prediction would be meaningless")
    # Bounded coasting (issue 12): a lost track's constant-velocity prediction otherwise flies
    # on at its last speed for max_lost_frames (8.7 m away from the swarm at 2.9 m/s was seen).
    coast_velocity_half_life_s: float | None = Field(
        0.5, gt=0.0, description="a lost track's velocity (and its covariance) halves every this "
        "many seconds; None: coast at constant velocity")
    # In the tracker's length unit: metres (the evaluation's PixelTracker, which runs this core
    # in pixels, turns it off). With the damping above it cut ID switches in dense crisscross
    # swarms from 28 to 19.5 (benchmarks/identity_study.py, "bounded" variant).
    max_coast_distance_m: float | None = Field(
        1.0, gt=0.0, description="a lost track whose prediction is farther than this from its "
        "last measurement ends; None: no limit")
    coast_volume: tuple[tuple[float, float, float], tuple[float, float, float]] | None = Field(
        None, description="world box ((xmin, ymin, zmin), (xmax, ymax, zmax)), m: a lost track "
        "whose prediction leaves it ends; None: no box")
    # Report policy (issue 12): a lost track is kept for re-association for max_lost_frames,
    # but published (TrackSnapshot.reported, the TracksMsg) only while its prediction is likely
    # still on its drone. A coasted prediction that has drifted off its drone scores as a false
    # track (and its drone as missed anyway), and in fast dense swarms coasting tracks made most
    # of the false tracks. The covariance is the better test: on the tuning families (seeds 2
    # and 3, benchmarks/identity_study.py) the share of lost-track reports within 0.3 m of a
    # drone fell from 0.92 below 5 cm to 0.53 at 10-15 cm and 0.2 at 20-30 cm, and a bound of
    # 0.13-0.16 m raised mean MOTA 0.727 -> 0.825 (int8 ONNX detector) and 0.582 -> 0.692
    # (classical) with IDF1 and HOTA up too; a bound on missed frames alone did a little worse.
    # With gate_cov_scale 4, 0.15 and 0.2 score the same on the families, but in the slow fixed
    # scenarios (paper_30, crisscross_20, ...) coasting stays on its drone longer and 0.15 cost
    # 0.01 MOTA there; 0.2 does not.
    # How far a coasted prediction really is from its drone depends on the swarm: replayed with
    # truth, lost tracks whose predicted 1-sigma radius was 0.1-0.15 m were a median 0.09 m
    # from their drone in the crisscross_20 recordings and 0.25 m in the fast families (classical
    # detector). The tracker measures it (report_calibration_weight): each lost track found again
    # after report_calibration_min_misses frames or more adds its squared innovation over the
    # trace of its predicted innovation covariance (1 when the covariance is right) to a running
    # mean for the swarm, and the bound applies to the variance times that ratio. It settled
    # near 0.7-0.9 in crisscross_20, 1.0 in tracking_30 and 1.5-2.7 in the families. With it, a
    # bound of 0.25 moved mean MOTA / IDF1 / HOTA by -0.001 to +0.003 against 0.2 without it
    # on the tuning sets (the fixed scenarios and the families of seeds 2 and 3, both detectors,
    # and dense_flocking_40 with seeds 60-62, classical) and cut the misses of crisscross_20
    # (classical) from 37 to 29; 0.25 without it cost the families 0.008-0.011 MOTA.
    report_lost_frames: int | None = Field(
        None, ge=0, description="a lost track is published only for its first this many missed "
        "frames (it is still kept, and re-associated, up to max_lost_frames); None: always")
    report_lost_max_std_m: float | None = Field(
        0.25, gt=0.0, description="a lost track is published only while its predicted position's "
        "1-sigma radius, sqrt(trace) of its position covariance (times the swarm's calibration, "
        "report_calibration_weight), is at most this (tracker length unit, m); None: no limit")
    report_calibration_weight: float | None = Field(
        0.05, gt=0.0, le=1.0, description="weight of each lost track found again in the swarm's "
        "running ratio of squared innovation to predicted innovation variance, which scales the "
        "variance report_lost_max_std_m bounds; None: ratio 1")
    report_calibration_min_misses: int = Field(
        3, ge=1, description="a lost track found again after at least this many missed frames "
        "counts in that ratio (after fewer, the innovation is mostly measurement noise)")
    # Kept while still plausible (issue 12). In slow swarms a drone hidden behind others for
    # longer than max_lost_frames often came back within reach of its old track's prediction,
    # but the track had ended, so the drone got a new id; in fast swarms the prediction of a
    # track lost that long is off its drone, and keeping it only lets it take a neighbour's
    # point. The same calibrated 1-sigma radius as the report bound tells the two apart: at
    # max_lost_frames it was small in the fixed scenarios' recordings and two to three times
    # larger in the fast families. On the tuning recordings (benchmarks/identity_study.py: int8
    # ONNX crisscross_20, tracking_10, tracking_30 with seeds 60-65; both detectors on the
    # families of seeds 2 and 3; classical dense_crisscross_30, dense_flocking_40,
    # dense_waypoints_15 with seeds 60-62) 0.35 m moved crisscross_20 from MOTA / IDF1 / HOTA /
    # ID switches 0.987 / 0.968 / 0.889 / 2.0 to 0.990 / 0.986 / 0.900 / 0.7 and tracking_30
    # from 0.979 / 0.963 / 0.865 / 3.8 to 0.980 / 0.976 / 0.871 / 2.3 (classical, the three
    # fixed scenarios with seeds 60-62: 0.992 / 0.983 / 0.908 / 1.6 to 0.993 / 0.989 / 0.911 /
    # 1.0), and moved none of the
    # families or dense swarms by more than 0.003 (0.25 m did half as much; 0.4 and 0.5 m cost
    # the int8 family of seed 3 0.005-0.007 IDF1). Keeping every lost track 35-75 frames instead
    # lifted the fixed scenarios as much but added 3-8 switches in the classical families. The
    # cap (lost_keep_max_frames 50, 75 or 125) made no difference there.
    lost_keep_max_std_m: float | None = Field(
        0.35, gt=0.0, description="a lost track past max_lost_frames is still kept (up to "
        "lost_keep_max_frames) while its predicted position's 1-sigma radius, calibrated as for "
        "report_lost_max_std_m, is at most this (tracker length unit, m); None: it ends at "
        "max_lost_frames")
    lost_keep_max_frames: int = Field(
        50, ge=0, description="no lost track is kept longer than this many missed frames "
        "(with lost_keep_max_std_m set)")
    # Two drones' centres are never closer than about their size, so a second point that close
    # to a drone measured in the same frame is another box on that drone: against the ground
    # the classical detector sees a drone's body and motors apart (its rotor discs are the
    # ground's grey), and a stereo mismatch can land beside its drone. Such a point starting a
    # track made a false track and, when the two swapped, an ID switch. Replayed on the tuning
    # recordings (benchmarks/identity_study.py, classical detector with its Weber-contrast
    # score): 0.2 raised MOTA / IDF1 / HOTA from 0.861 / 0.839 / 0.714 to 0.904 / 0.879 / 0.747
    # in dense_crisscross_30 (seeds 60-62, ground), from 0.767 / 0.819 / 0.696 to 0.915 / 0.912
    # / 0.776 in dense_flocking_40 (buildings), and by 0.01-0.03 on the families of seeds 2 and
    # 3; with the int8 ONNX detector (the fixed scenarios, seeds 60-62) HOTA fell 0.001, the
    # rest did not move.
    min_birth_separation_m: float | None = Field(
        0.2, gt=0.0, description="a detection closer than this to a track measured in the same "
        "frame, or to a higher-scored detection that starts a track, starts none (tracker length "
        "unit, m); None: no limit")
    # The triangulated points' covariances are over-confident for the real pipeline's errors
    # (the int8 and classical detectors' boxes, occlusions, stereo mismatches): with them as
    # given, the chi-square gate rejected true pairs, tracks were lost and doubled by new ones.
    # Scaling them in the gate and cost only (the filter update still weighs a point by its own
    # covariance) keeps the gate anisotropic, unlike a metric floor: on the tuning families
    # (benchmarks/identity_study.py) 4 raised MOTA 0.847 -> 0.858 and cut ID switches 12 %
    # (int8 ONNX), 0.688 -> 0.729 and 20 % (classical), where a 0.25 m min_gate_m floor did
    # less and, in benchmarks/bench_tracker.py, let tracks grab clutter (ID switches 4 -> 22
    # at 30 targets; with this scale 3).
    gate_cov_scale: float = Field(4.0, ge=1.0, description="factor on the detections' "
                                  "covariances in the association gate and cost (not in the "
                                  "filter update); 1: as given")
    # Association cost and gate (see association.GateOptions).
    log_det_cost: bool = Field(True, description="add ln|S| to the Mahalanobis cost")
    min_gate_m: float = Field(0.0, ge=0.0, description="pairs this close (m) pass the gate "
                              "whatever their Mahalanobis distance")
    max_gate_m: float | None = Field(None, gt=0.0, description="pairs farther than this (m) "
                                     "never pass the gate; None: no limit")
    max_cardinality: bool = Field(True, description="assignment: the most pairs first, then the "
                                  "least cost; False: the least total of d2 - gate")

    @model_validator(mode="after")
    def _thresholds_ordered(self) -> TrackerConfig:
        if not self.low_score < self.high_score <= self.new_track_score:
            raise ValueError(
                "scores must satisfy low_score < high_score <= new_track_score, got "
                f"low_score={self.low_score}, high_score={self.high_score}, "
                f"new_track_score={self.new_track_score}"
            )
        if self.coast_volume is not None and not all(
                low < high for low, high in zip(*self.coast_volume)):
            raise ValueError(f"coast_volume must be (min corner, max corner), got {self.coast_volume}")
        if self.lost_keep_max_frames < self.max_lost_frames:
            raise ValueError(f"lost_keep_max_frames must be >= max_lost_frames, got "
                             f"{self.lost_keep_max_frames} < {self.max_lost_frames}")
        return self

    @property
    def gate_options(self) -> GateOptions:
        return GateOptions(log_det=self.log_det_cost, min_gate_m=self.min_gate_m,
                           max_gate_m=math.inf if self.max_gate_m is None else self.max_gate_m,
                           max_cardinality=self.max_cardinality)


@dataclass(frozen=True)
class TrackSnapshot:
    """Every live track after one update, ordered by id. K = number of live tracks."""

    t: float
    ids: np.ndarray  # (K,) int64
    status: np.ndarray  # (K,) int8 TrackStatus
    positions: np.ndarray  # (K, 3)
    velocities: np.ndarray  # (K, 3)
    covariances: np.ndarray  # (K, 3, 3) position block of P
    ages: np.ndarray  # (K,) frames since birth
    hits: np.ndarray  # (K,) measurements so far
    last_seen: np.ndarray  # (K,) time of the last measurement, s
    predicted: np.ndarray  # (K,) bool, no measurement this frame
    det_index: np.ndarray  # (K,) input row matched this frame, -1 if none
    # (K,) bool: published; False for a lost track the report policy holds back (still live,
    # still re-associated: see TrackerConfig.report_lost_frames / report_lost_max_std_m)
    reported: np.ndarray

    def __len__(self) -> int:
        return int(self.ids.shape[0])


def validate_detections(positions, covariances, scores):
    """Detections as float arrays (M, 3), (M, 3, 3), (M,); ValueError naming what is wrong."""
    positions = np.asarray(positions, dtype=float)
    covariances = np.asarray(covariances, dtype=float)
    scores = np.asarray(scores, dtype=float)
    if positions.size == 0 and covariances.size == 0 and scores.size == 0:
        return np.empty((0, 3)), np.empty((0, 3, 3)), np.empty(0)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise ValueError(f"positions must have shape (M, 3), got {positions.shape}")
    count = positions.shape[0]
    if covariances.shape != (count, 3, 3):
        raise ValueError(f"covariances must have shape ({count}, 3, 3), got {covariances.shape}")
    if scores.shape != (count,):
        raise ValueError(f"scores must have shape ({count},), got {scores.shape}")
    for name, values in (("positions", positions), ("covariances", covariances),
                         ("scores", scores)):
        if not np.all(np.isfinite(values)):
            raise ValueError(f"{name} must be finite")
    if not np.allclose(covariances, covariances.transpose(0, 2, 1), rtol=1e-9, atol=1e-15):
        raise ValueError("covariances must be symmetric")
    try:
        np.linalg.cholesky(covariances)
    except np.linalg.LinAlgError:
        bad = int(np.argmin(np.linalg.eigvalsh(covariances)[:, 0]))
        raise ValueError(f"covariances must be positive definite (row {bad} is not)") from None
    return positions, covariances, scores


class Tracker3D:
    """Tracks 3D points over frames; call ``update`` once per frame, also with no detections.

    Track state lives in parallel arrays ordered by id (births are appended with increasing
    ids, deletions compact), so every step is a batched numpy operation over tracks.
    """

    def __init__(self, config: TrackerConfig | None = None, first_id: int = 1):
        if first_id < 1:
            raise ValueError("first_id must be >= 1")
        self.config = TrackerConfig() if config is None else config
        self._next_id = first_id
        self._last_t: float | None = None
        self._resuming = False  # restored from a state: the next update may follow a long gap
        # The swarm's running ratio of coasted tracks' squared innovations to their predicted
        # innovation variance (report_calibration_weight); a property of the swarm, not of a
        # track, so it outlives the tracks (it is not part of TrackerState).
        self._coast_calibration = 1.0
        self._drop_all_tracks()

    @property
    def next_id(self) -> int:
        """The id the next new track will get (ids are never reused by this tracker)."""
        return self._next_id

    def export_state(self) -> TrackerState:
        """Every live track's state (copies), for a restarted tracker to ``restore_state``."""
        return TrackerState(
            last_t=self._last_t, next_id=self._next_id, ids=self._ids.copy(), status=self._status.copy(),
            states=self._states.copy(), state_covs=self._state_covs.copy(), ages=self._ages.copy(),
            hits=self._hits.copy(), misses=self._misses.copy(), last_seen=self._last_seen.copy(),
            last_measured=self._last_measured.copy())

    def restore_state(self, state: TrackerState) -> None:
        """Go on with the tracks of ``state`` (an earlier run's), keeping their ids.

        Nothing was measured while the old tracker was gone, so every confirmed track becomes
        lost: it coasts (velocity damped as for any lost track) and is confirmed again, with its
        id, by the first detection it matches. The first update after a restore is allowed a
        gap longer than ``max_dt`` (the restart's), since the lost tracks' damped prediction
        stays near their last measurement instead of flying off. New ids continue above both
        this tracker's ``next_id`` and the state's.
        """
        state.validate()
        self._states, self._state_covs = state.states.copy(), state.state_covs.copy()
        self._ids, self._status = state.ids.copy(), state.status.copy()
        self._status[self._status == TrackStatus.CONFIRMED] = TrackStatus.LOST
        self._ages, self._hits = state.ages.copy(), state.hits.copy()
        self._misses, self._last_seen = state.misses.copy(), state.last_seen.copy()
        self._last_measured = state.last_measured.copy()
        # Not in the state: a restored track starts from the configured process noise.
        self._nis, self._accel_scale = np.full(self._ids.shape[0], 3.0), np.ones(self._ids.shape[0])
        self._last_t = state.last_t
        self._next_id = max(self._next_id, state.next_id)
        self._resuming = True

    def _drop_all_tracks(self) -> None:
        self._states = np.empty((0, kalman.STATE_DIM))  # (N, 6)
        self._state_covs = np.empty((0, kalman.STATE_DIM, kalman.STATE_DIM))  # (N, 6, 6)
        self._ids = np.empty(0, dtype=np.int64)
        self._status = np.empty(0, dtype=np.int8)
        self._ages = np.empty(0, dtype=np.int64)
        self._hits = np.empty(0, dtype=np.int64)
        self._misses = np.empty(0, dtype=np.int64)  # consecutive frames without a measurement
        self._last_seen = np.empty(0)
        self._last_measured = np.empty((0, 3))  # (N, 3) filtered position at the last measurement
        self._nis = np.empty(0)  # (N,) smoothed normalised innovation squared
        self._accel_scale = np.empty(0)  # (N,) factor on accel_std (adaptive process noise)

    def update(self, t: float, positions, covariances, scores) -> TrackSnapshot:
        """Advance to capture time t (s) with detections positions (M, 3), covariances
        (M, 3, 3), scores (M,); returns the live tracks."""
        cfg = self.config
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"timestamp must be finite, got {t}")
        if self._last_t is not None and not t > self._last_t:
            raise ValueError(f"timestamps must increase: got t={t!r} after t={self._last_t!r}")
        positions, covariances, scores = validate_detections(positions, covariances, scores)

        if self._last_t is not None:
            dt = t - self._last_t
            if dt > cfg.max_dt and not self._resuming:
                self._drop_all_tracks()
            else:
                self._predict(dt)
        self._last_t = t
        self._resuming = False
        self._ages += 1

        det_of_track = self._associate(positions, covariances, scores)  # (N,)
        matched = det_of_track >= 0
        rows = np.flatnonzero(matched)
        if rows.size:
            self._correct(rows, positions[det_of_track[rows]], covariances[det_of_track[rows]])
        self._advance_lifecycle(matched, t)
        det_of_track = det_of_track[self._keep_live_tracks(matched)]

        used = np.zeros(scores.shape[0], dtype=bool)
        used[det_of_track[det_of_track >= 0]] = True
        newborn = np.flatnonzero(~used & (scores >= cfg.new_track_score))
        if cfg.min_birth_separation_m is not None and newborn.size:
            measured_now = self._states[det_of_track >= 0, :3]  # (K, 3)
            newborn = newborn[spaced_births(positions[newborn], scores[newborn], measured_now,
                                            cfg.min_birth_separation_m)]
        self._start_tracks(positions[newborn], covariances[newborn], t)
        det_of_track = np.concatenate([det_of_track, newborn])
        return self._snapshot(t, det_of_track)

    def _predict(self, dt: float) -> None:
        """Every track to dt seconds later: lost tracks' velocities damped, then the
        constant-velocity prediction with each track's process noise."""
        self._damp_lost_velocities(dt)
        noise = kalman.white_acceleration_noise(dt, self.config.accel_std)  # (6, 6)
        self._states, self._state_covs = kalman.predict(
            self._states, self._state_covs, kalman.constant_velocity_transition(dt),
            noise[None] * (self._process_noise_scales()**2)[:, None, None])

    def _correct(self, rows: np.ndarray, measured: np.ndarray, measured_covs: np.ndarray) -> None:
        """Update the tracks ``rows`` (K,) with their matched points (K, 3), covariances (K, 3, 3)."""
        # The innovations before the update, which both adaptive rules read.
        residuals = measured - self._states[rows, :3]  # (K, 3)
        innovation_covs = self._state_covs[rows, :3, :3] + measured_covs  # (K, 3, 3)
        self._calibrate_coasting(rows, residuals, innovation_covs)
        self._adapt_process_noise(rows, residuals, innovation_covs)
        self._states[rows], self._state_covs[rows] = kalman.update(
            self._states[rows], self._state_covs[rows], measured, measured_covs)

    def _process_noise_scales(self) -> np.ndarray:
        """(N,) factor on accel_std for this prediction: each track's adapted factor, at least
        the swarm's floor (swarm_accel_quantile of the confirmed and lost tracks' factors, at
        most 1; a lost track's is the one it had when last measured)."""
        quantile = self.config.swarm_accel_quantile
        if quantile is None:
            return self._accel_scale
        swarm = self._accel_scale[self._status != TrackStatus.TENTATIVE]
        floor = min(_quantile(swarm, quantile), 1.0) if swarm.size >= SWARM_MIN_TRACKS else 1.0
        return np.maximum(self._accel_scale, floor)

    def _adapt_process_noise(self, rows: np.ndarray, residuals: np.ndarray, innovation_covs: np.ndarray) -> None:
        """Scale matched tracks' process noise by how their innovations compare with the
        covariance: the normalised innovation squared (3 dof, mean 3) smoothed over a few
        frames, its ratio to 3 nudging the scale (in [adaptive_accel_min_scale,
        adaptive_accel_max_scale])."""
        limit = self.config.adaptive_accel_max_scale
        if limit is None or limit == 1.0:
            return
        nis, _ = kalman.mahalanobis_sq(residuals, innovation_covs)  # (K,)
        self._nis[rows] = (1.0 - NIS_SMOOTHING) * self._nis[rows] + NIS_SMOOTHING * nis
        factor = (self._nis[rows] / 3.0) ** NIS_GAIN
        self._accel_scale[rows] = np.clip(self._accel_scale[rows] * factor,
                                          self.config.adaptive_accel_min_scale, limit)

    def _calibrate_coasting(self, rows: np.ndarray, residuals: np.ndarray, innovation_covs: np.ndarray) -> None:
        """Fold the lost tracks among the matched ``rows`` (K,) that coasted long enough into the
        swarm's ratio of squared innovation to predicted innovation variance; ``residuals``
        (K, 3) and ``innovation_covs`` (K, 3, 3) are the rows' innovations before the update."""
        weight = self.config.report_calibration_weight
        if weight is None:
            return
        back = (self._status[rows] == TrackStatus.LOST) & (self._misses[rows] >= self.config.report_calibration_min_misses)
        if not back.any():
            return
        predicted = np.trace(innovation_covs[back], axis1=1, axis2=2)  # (B,)
        for ratio in np.einsum("bi,bi->b", residuals[back], residuals[back]) / predicted:
            self._coast_calibration += weight * (float(ratio) - self._coast_calibration)

    def _lost_velocity_decay(self, dt: float) -> tuple[np.ndarray, float] | None:
        """The lost tracks' rows and the factor their velocities decay by over dt seconds
        (coast_velocity_half_life_s); None: nothing to damp."""
        half_life = self.config.coast_velocity_half_life_s
        lost = np.flatnonzero(self._status == TrackStatus.LOST)
        if half_life is None or lost.size == 0:
            return None
        return lost, 0.5 ** (dt / half_life)

    def _damp_lost_velocities(self, dt: float) -> None:
        """Scale lost tracks' velocities, and their covariance rows and columns, by the decay."""
        damping = self._lost_velocity_decay(dt)
        if damping is None:
            return
        lost, decay = damping
        self._states[lost, 3:] *= decay
        self._state_covs[lost, 3:, :] *= decay
        self._state_covs[lost, :, 3:] *= decay

    def _associate(self, positions, covariances, scores) -> np.ndarray:
        """The three association stages; returns the detection row per track (N,), -1 if none."""
        cfg = self.config
        track_positions = self._states[:, :3]  # (N, 3)
        track_covs = self._state_covs[:, :3, :3]  # (N, 3, 3)
        det_of_track = np.full(self._ids.shape[0], -1, dtype=np.intp)  # (N,)
        gate_options = cfg.gate_options

        # (M, 3, 3) the detections' covariances as the gate and cost see them (gate_cov_scale)
        gate_covs = covariances * cfg.gate_cov_scale

        def match(track_rows: np.ndarray, det_rows: np.ndarray) -> np.ndarray:
            """Match the given tracks and detections; returns the unmatched detection rows."""
            hit_tracks, hit_dets = associate(
                track_positions[track_rows], track_covs[track_rows],
                positions[det_rows], gate_covs[det_rows], cfg.gate, gate_options)
            det_of_track[track_rows[hit_tracks]] = det_rows[hit_dets]
            return np.delete(det_rows, hit_dets)

        high = np.flatnonzero(scores >= cfg.high_score)
        low = np.flatnonzero((scores >= cfg.low_score) & (scores < cfg.high_score))
        status = self._status
        high = match(np.flatnonzero(status != TrackStatus.TENTATIVE), high)
        match(np.flatnonzero((status == TrackStatus.CONFIRMED) & (det_of_track < 0)), low)
        match(np.flatnonzero(status == TrackStatus.TENTATIVE), high)
        return det_of_track

    def _advance_lifecycle(self, matched: np.ndarray, t: float) -> None:
        status = self._status
        self._hits[matched] += 1
        self._misses[matched] = 0
        self._misses[~matched] += 1
        self._last_seen[matched] = t
        self._last_measured[matched] = self._states[matched, :3]
        confirm = matched & (
            (status == TrackStatus.LOST)
            | ((status == TrackStatus.TENTATIVE) & (self._hits >= self.config.min_hits)))
        status[confirm] = TrackStatus.CONFIRMED
        status[~matched & (status == TrackStatus.CONFIRMED)] = TrackStatus.LOST

    def _coast_in_bounds(self) -> np.ndarray:
        """(N,) bool: the prediction is within reach of the last measurement and in the volume."""
        cfg = self.config
        positions = self._states[:, :3]
        ok = np.ones(positions.shape[0], dtype=bool)
        if cfg.max_coast_distance_m is not None:
            strayed = np.einsum("ki,ki->k", positions - self._last_measured,
                                positions - self._last_measured)
            ok &= strayed <= cfg.max_coast_distance_m**2
        if cfg.coast_volume is not None:
            low, high = np.asarray(cfg.coast_volume[0]), np.asarray(cfg.coast_volume[1])
            ok &= np.all((positions >= low) & (positions <= high), axis=1)
        return ok

    def _keep_live_tracks(self, matched: np.ndarray) -> np.ndarray:
        """Delete unmatched tentative tracks and lost tracks coasted too long or too far;
        returns the kept mask."""
        cfg = self.config
        recent = self._misses <= cfg.max_lost_frames
        if cfg.lost_keep_max_std_m is not None:
            recent |= ((self._misses <= cfg.lost_keep_max_frames)
                       & (self._calibrated_variance() <= cfg.lost_keep_max_std_m**2))
        keep = matched | ((self._status == TrackStatus.LOST) & recent & self._coast_in_bounds())
        self._states, self._state_covs = self._states[keep], self._state_covs[keep]
        self._ids, self._status = self._ids[keep], self._status[keep]
        self._ages, self._hits = self._ages[keep], self._hits[keep]
        self._misses, self._last_seen = self._misses[keep], self._last_seen[keep]
        self._last_measured = self._last_measured[keep]
        self._nis, self._accel_scale = self._nis[keep], self._accel_scale[keep]
        return keep

    def _start_tracks(self, positions: np.ndarray, covariances: np.ndarray, t: float) -> None:
        count = positions.shape[0]
        states, state_covs = kalman.initiate(positions, covariances, self.config.init_velocity_std)
        status = TrackStatus.CONFIRMED if self.config.min_hits <= 1 else TrackStatus.TENTATIVE
        self._states = np.concatenate([self._states, states])
        self._state_covs = np.concatenate([self._state_covs, state_covs])
        self._ids = np.concatenate([self._ids, np.arange(self._next_id, self._next_id + count)])
        self._next_id += count
        self._status = np.concatenate([self._status, np.full(count, status, dtype=np.int8)])
        self._ages = np.concatenate([self._ages, np.zeros(count, dtype=np.int64)])
        self._hits = np.concatenate([self._hits, np.ones(count, dtype=np.int64)])
        self._misses = np.concatenate([self._misses, np.zeros(count, dtype=np.int64)])
        self._last_seen = np.concatenate([self._last_seen, np.full(count, t)])
        self._last_measured = np.concatenate([self._last_measured, positions])
        self._nis = np.concatenate([self._nis, np.full(count, 3.0)])
        self._accel_scale = np.concatenate([self._accel_scale, np.ones(count)])

    def _reported(self) -> np.ndarray:
        """(N,) bool: the tracks to publish (every track but a lost one the policy holds back)."""
        cfg = self.config
        plausible = np.ones(self._ids.shape[0], dtype=bool)
        if cfg.report_lost_frames is not None:
            plausible &= self._misses <= cfg.report_lost_frames
        if cfg.report_lost_max_std_m is not None:
            plausible &= self._calibrated_variance() <= cfg.report_lost_max_std_m**2
        return plausible | (self._status != TrackStatus.LOST)

    def _calibrated_variance(self) -> np.ndarray:
        """(N,) trace of each track's position covariance times the swarm's coasting calibration:
        the squared 1-sigma radius the report and keep bounds test."""
        variance = np.trace(self._state_covs[:, :3, :3], axis1=1, axis2=2)  # (N,)
        return variance * max(self._coast_calibration, COAST_CALIBRATION_MIN)

    def _snapshot(self, t: float, det_of_track: np.ndarray) -> TrackSnapshot:
        return TrackSnapshot(
            t=t,
            ids=self._ids.copy(),
            status=self._status.copy(),
            positions=self._states[:, :3].copy(),
            velocities=self._states[:, 3:].copy(),
            covariances=self._state_covs[:, :3, :3].copy(),
            ages=self._ages.copy(),
            hits=self._hits.copy(),
            last_seen=self._last_seen.copy(),
            predicted=det_of_track < 0,
            det_index=det_of_track.astype(np.int64),
            reported=self._reported(),
        )
