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
from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np

from . import kalman
from .association import gated_pairs, solve_pairs
from .config import TrackerConfig
from .imm import InteractingMultipleModel
from .motion import ConstantVelocity, MotionModel
from .neighbours import pairs_within
from .state import TRACK_COLUMNS, TrackerState, TrackTable
from .validation import validate_classes, validate_detections


# Adaptive process noise: the innovations' weight in their running mean, and how strongly its
# ratio to the expected 3 moves a track's scale each frame.
NIS_SMOOTHING, NIS_GAIN = 0.3, 0.25
# Confirmed and lost tracks needed before the swarm's floor on process noise (swarm_accel_quantile) is
# taken from them; with fewer, the floor is 1 (accel_std).
SWARM_MIN_TRACKS = 3
# TrackerConfig.motion_model -> the motion model it names.
MOTION_MODELS = {"constant_velocity": ConstantVelocity, "imm": InteractingMultipleModel}
# The swarm's coasting calibration (TrackerConfig.report_calibration_weight) comes from a few
# gated re-finds: it may loosen the report bound on the variance by at most this factor.
COAST_CALIBRATION_MIN = 0.5


def _fused(measured: list[tuple[np.ndarray, np.ndarray, np.ndarray]]):
    """Each set's (rows, points, covariances) as one measurement per row (``kalman.fuse_measurements``)."""
    if len(measured) == 1:
        return measured[0]
    return kalman.fuse_measurements(*(np.concatenate(m) for m in zip(*measured)))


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


# The statuses as plain ints for the update's own reads: an IntEnum member's lookup
# (EnumType.__getattr__) at the dozen places an update reads one cost about 0.2 ms a frame.
_TENTATIVE, _CONFIRMED, _LOST = int(TrackStatus.TENTATIVE), int(TrackStatus.CONFIRMED), int(TrackStatus.LOST)


def spaced_births(candidates: np.ndarray, scores: np.ndarray, occupied: np.ndarray,
                  min_separation: float) -> np.ndarray:
    """(B,) bool: which candidate positions (B, 3) start tracks, taken by descending score
    (B,), so that none is within min_separation of an ``occupied`` position (K, 3) or of a
    candidate taken before it."""
    keep = np.ones(candidates.shape[0], dtype=bool)
    near, by = pairs_within(candidates, np.full(candidates.shape[0], min_separation), occupied)
    gaps = occupied[by] - candidates[near]
    keep[near[np.einsum("ki,ki->k", gaps, gaps) < min_separation**2]] = False  # one exactly at it does not block
    _drop_worse_neighbours(candidates, np.argsort(-scores, kind="stable"), keep, float(min_separation))
    return keep


@numba.njit(cache=True, nogil=True)
def _drop_worse_neighbours(candidates, order, keep, min_separation):  # pragma: no cover (compiled)
    """In ``order`` (best first), each candidate still kept drops every later one within
    min_separation (a dropped one drops none); pair by pair: the births of a frame are few."""
    for rank in range(order.size):
        better = order[rank]
        if not keep[better]:
            continue
        for worse in order[rank + 1:]:
            gap_x = candidates[worse, 0] - candidates[better, 0]
            gap_y = candidates[worse, 1] - candidates[better, 1]
            gap_z = candidates[worse, 2] - candidates[better, 2]
            if gap_x * gap_x + gap_y * gap_y + gap_z * gap_z <= min_separation * min_separation:
                keep[worse] = False


@numba.njit(cache=True, nogil=True)
def _lifecycle_step(status, hits, misses, last_seen, last_measured, states, state_covs, matched, t, min_hits,
                    max_lost_frames, keep_frames, keep_variance, variance_factor, max_coast_sq, low, high):  # pragma: no cover
    """Tracker3D._advance_lifecycle, track by track, in place; ``keep_variance`` the bound on the
    calibrated variance (trace of the position covariance times ``variance_factor``) that keeps a
    lost track up to ``keep_frames`` (-inf: none), ``max_coast_sq`` the squared coasting reach,
    low and high (3,) the coast volume's corners (inf: unbounded)."""
    keep = np.empty(status.size, dtype=np.bool_)
    for k in range(status.size):
        if matched[k]:
            hits[k] += 1
            misses[k] = 0
            last_seen[k] = t
            for axis in range(3):
                last_measured[k, axis] = states[k, axis]
            if status[k] == _LOST or (status[k] == _TENTATIVE and hits[k] >= min_hits):
                status[k] = _CONFIRMED
            keep[k] = True
            continue
        misses[k] += 1
        if status[k] == _CONFIRMED:
            status[k] = _LOST
        if status[k] != _LOST:  # an unmatched tentative track
            keep[k] = False
            continue
        variance = (state_covs[k, 0, 0] + state_covs[k, 1, 1] + state_covs[k, 2, 2]) * variance_factor
        recent = misses[k] <= max_lost_frames or (misses[k] <= keep_frames and variance <= keep_variance)
        strayed_sq, inside = 0.0, True
        for axis in range(3):
            strayed_sq += (states[k, axis] - last_measured[k, axis]) ** 2
            inside = inside and low[axis] <= states[k, axis] <= high[axis]
        keep[k] = recent and strayed_sq <= max_coast_sq and inside
    return keep


def _load_compiled_steps(motion_models: set[str]) -> None:
    """Run a few updates of a scratch tracker through the compiled paths of an update (the
    checks, the filter's steps, the coasting, the grid search and the pair-by-pair one, the pair
    costs, the stars), so that numba loads them from its cache, or compiles them, now."""
    rng = np.random.default_rng(0)
    drones = rng.uniform(-2.0, 2.0, (64, 3))  # enough points for the grid
    for name in sorted(motion_models):  # each motion model's own steps (constant velocity: the tracker's too)
        scratch = Tracker3D(TrackerConfig(motion_model=name))
        for frame in range(4):
            seen = drones[5:] if frame >= 2 else drones  # five tracks lost, then coasted
            points = np.concatenate([seen, rng.uniform(-2.0, 2.0, (2, 3))])  # a few births
            scratch.update(0.04 * frame, points, np.tile(np.eye(3) * 1e-4, (points.shape[0], 1, 1)),
                           np.full(points.shape[0], 0.9))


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
    class_ids: np.ndarray  # (K,) int64 the winner of the track's class vote (schemas.OBJECT_CLASSES)
    class_scores: np.ndarray  # (K,) the winner's share of the vote
    # (K,) bool: published; False for a lost track the report policy holds back (still live,
    # still re-associated: see TrackerConfig.report_lost_frames / report_lost_max_std_m)
    reported: np.ndarray
    # (S, K) the row each of update_sets' S sets matched to the track this frame, -1 if none
    set_det_index: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.ids.shape[0])


class Tracker3D:
    """Tracks 3D points over frames; call ``update`` once per frame, also with no detections.

    The tracks are the rows of one table (state.TrackTable), ordered by id (births are appended
    with increasing ids, deletions compact), so every step is a batched numpy operation over
    tracks. Every filter step is the motion model's: ``motion_model(config)`` (motion.py),
    by default the one ``config.motion_model`` names (constant velocity, or imm.py's IMM).

    The filter, gating and neighbour search run compiled (numba); the first Tracker3D of a
    process loads them (compiles them, the first time on a machine: seconds), so no update does.
    """

    # The motion models whose compiled steps this process has loaded (numba's functions are per
    # process); constant velocity's with the first tracker, since the tracker's own come with it.
    _models_loaded: set[str] = set()

    def __init__(self, config: TrackerConfig | None = None, first_id: int = 1,
                 motion_model: Callable[[TrackerConfig], MotionModel] | None = None):
        if first_id < 1:
            raise ValueError("first_id must be >= 1")
        self.config = TrackerConfig() if config is None else config
        self.motion = (motion_model or MOTION_MODELS[self.config.motion_model])(self.config)
        if taken := TRACK_COLUMNS.keys() & self.motion.columns.keys():
            raise ValueError(f"the motion model's columns {sorted(taken)} are the tracker's own")
        self._columns = {**TRACK_COLUMNS, **self.motion.columns}
        self._tracks = TrackTable.empty(self._columns)
        self._next_id = first_id
        self._last_t: float | None = None
        self._resuming = False  # restored from a state: the next update may follow a long gap
        # The swarm's running ratio of coasted tracks' squared innovations to their predicted
        # innovation variance (report_calibration_weight); a property of the swarm, not of a
        # track, so it outlives the tracks (it is not part of TrackerState).
        self._coast_calibration = 1.0
        if missing := {"constant_velocity", self.config.motion_model} - Tracker3D._models_loaded:
            Tracker3D._models_loaded |= missing
            _load_compiled_steps(missing)

    @property
    def next_id(self) -> int:
        """The id the next new track will get (ids are never reused by this tracker)."""
        return self._next_id

    def export_state(self) -> TrackerState:
        """Every live track's state (copies), for a restarted tracker to ``restore_state``."""
        return TrackerState(last_t=self._last_t, next_id=self._next_id, tracks=self._tracks.saved())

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
        saved = state.tracks
        self._tracks = TrackTable.empty(self._columns).extend(
            len(state), **{name: getattr(saved, name) for name in saved.columns})
        status = self._tracks.status
        status[status == _CONFIRMED] = _LOST
        self._last_t = state.last_t
        self._next_id = max(self._next_id, state.next_id)
        self._resuming = True

    def update(self, t: float, positions, covariances, scores, classes=None) -> TrackSnapshot:
        """Advance to capture time t (s) with detections positions (M, 3), covariances
        (M, 3, 3), scores (M,) and classes (M,) (schemas.OBJECT_CLASSES ids; None: all drones);
        returns the live tracks. Association ignores the class: a class is voted on, over the
        track's measurements, so one frame's misreading neither breaks a track nor starts one."""
        return self.update_sets(t, [(positions, covariances, scores, classes)])

    def update_sets(self, t: float, sets, lags_s=None) -> TrackSnapshot:
        """``update`` with several sensors' detections of one instant: ``sets`` of (positions,
        covariances, scores, classes), e.g. one per stereo rig, in one world frame.

        One prediction to t; then each set goes through the three association stages against
        the predicted tracks, and every track some set matched is corrected once with all its
        matched points, each weighted by its own covariance (the multi-sensor Kalman update: a
        drone two rigs see takes both measurements). Associating each set against the tracks as
        the sets before it had corrected them was tried and measured: no better identities
        (crossing drones seen by two rigs, docs/fusion.md) for one correction per set. A track
        measured by any set counts as measured. The detections no set matched start tracks as in
        ``update`` (births spaced, the surest first, so two rigs' points of one new drone start one
        track). With ``robust_update_nis`` set, each point far off its track for its own
        covariance is weighted down before the points are fused. The snapshot's ``det_index`` is
        the first row matched in the sets' concatenation; ``set_det_index`` has each set's row.

        ``lags_s`` (S,), optional: set k shows where things were lags_s[k] seconds before t (a rig
        whose clock runs late). The sets of one lag are associated and corrected together against
        the tracks moved back by it (``MotionModel.shift``, no process noise over the lag: the
        update with H = [I, -lag I]; adding accel_std's over the lag to the points' covariances
        was tried, docs/fusion.md), then moved forward again; the lags in increasing order, the
        unlagged sets first (as above), each later group against the tracks the earlier ones
        corrected. Each group's correction counts as a measurement for the process noise's
        adaptation. A birth from a lagged set starts where its point is.
        """
        cfg = self.config
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"timestamp must be finite, got {t}")
        if self._last_t is not None and not t > self._last_t:
            raise ValueError(f"timestamps must increase: got t={t!r} after t={self._last_t!r}")
        n_classes = self._tracks.class_votes.shape[1]
        checked = []
        for positions, covariances, scores, classes in sets or [(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), None)]:
            positions, covariances, scores = validate_detections(positions, covariances, scores)
            checked.append((positions, covariances, scores, validate_classes(classes, scores.shape[0], n_classes)))

        if self._last_t is not None:
            dt = t - self._last_t
            if dt > cfg.max_dt and not self._resuming:
                self._tracks = TrackTable.empty(self._columns)
            else:
                self._predict(dt)
        self._last_t = t
        self._resuming = False
        self._tracks.ages += 1

        lags = np.zeros(len(checked)) if lags_s is None else np.asarray(lags_s, dtype=float)
        if lags.shape != (len(checked),) or not np.all(np.isfinite(lags)):
            raise ValueError(f"lags_s must be one finite lag per set ({len(checked)}), got {lags_s!r}")
        per_set: list = [None] * len(checked)
        matched = np.zeros(len(self._tracks), dtype=bool)
        every_track = np.arange(len(self._tracks))
        for lag in sorted(set(lags.tolist()), key=lambda lag: (lag != 0.0, lag)):  # the unlagged sets first
            group = np.flatnonzero(lags == lag).tolist()
            if lag:
                self.motion.shift(self._tracks, every_track, -float(lag))
            for k in group:
                per_set[k] = self._associate(*checked[k][:3])
            matched |= self._measure([checked[k] for k in group], [per_set[k] for k in group])
            if lag:
                self.motion.shift(self._tracks, every_track, float(lag))
        keep = self._advance_lifecycle(matched, t)

        positions, covariances, scores, classes = checked[0] if len(checked) == 1 else (
            np.concatenate([c[i] for c in checked]) for i in range(4))
        offsets = np.cumsum([0] + [c[2].shape[0] for c in checked])  # first row of each set
        used = np.zeros(scores.shape[0], dtype=bool)
        for first, det_of_track in zip(offsets, per_set):
            used[first + det_of_track[det_of_track >= 0]] = True
        newborn = np.flatnonzero(~used & (scores >= cfg.new_track_score))
        if cfg.min_birth_separation_m is not None and newborn.size:
            measured_now = self._tracks.states[matched, :3]  # (K, 3)
            newborn = newborn[spaced_births(positions[newborn], scores[newborn], measured_now,
                                            cfg.min_birth_separation_m)]
        # The deletions and the births in one new table (one copy of it).
        self._tracks = self._tracks.select_extend(keep, newborn.size, **self._new_tracks(
            positions[newborn], covariances[newborn], t, classes[newborn], scores[newborn]))
        # (S, K) each set's row per track (a newborn's own row in the set it came from).
        set_rows = np.full((len(checked), int(keep.sum()) + newborn.size), -1, dtype=np.intp)
        for k, (first, det_of_track) in enumerate(zip(offsets, per_set)):
            kept = det_of_track[keep]
            set_rows[k, :kept.size] = np.where(kept >= 0, kept, -1)
            born_here = (newborn >= first) & (newborn < offsets[k + 1])
            set_rows[k, kept.size:][born_here] = newborn[born_here] - first
        det_index = np.full(set_rows.shape[1], -1, dtype=np.intp)
        for k in reversed(range(len(checked))):  # the first set's row where several matched
            det_index = np.where(set_rows[k] >= 0, set_rows[k] + offsets[k], det_index)
        return self._snapshot(t, det_index, set_rows)

    def _measure(self, checked, per_set) -> np.ndarray:
        """Correct every track some set matched (``per_set``: each set's detection row per track,
        -1 if none) and count its classes; returns (N,) whether each track was measured. A track
        several sets matched takes their information-weighted mean in one update
        (``kalman.fuse_measurements``), the same as one update per set in turn."""
        robust = self.config.robust_update_nis is not None
        matched = np.zeros(len(self._tracks), dtype=bool)
        measured, weighted = [], []
        for (positions, covariances, scores, classes), det_of_track in zip(checked, per_set):
            rows = np.flatnonzero(det_of_track >= 0)
            fed = det_of_track[rows]  # (K,) the detection each measured track takes
            matched[rows] = True
            self._vote(rows, classes[fed], scores[fed])
            measured.append((rows, positions[fed], covariances[fed]))
            if robust:  # each set's point weighted on its own, before they are fused
                weighted.append((rows, positions[fed], self._robust_covariances(rows, positions[fed], covariances[fed])))
        rows, points, point_covs = _fused(measured)
        if rows.size:
            # The adaptive rules read the innovations of the points as given; the update takes them weighted.
            self._correct(rows, points, point_covs, _fused(weighted)[1:] if robust else None)
        return matched

    def _robust_covariances(self, rows: np.ndarray, positions: np.ndarray, covariances: np.ndarray) -> np.ndarray:
        """The points' covariances (K, 3, 3) for the update: each times max(1, NIS / robust_update_nis),
        its NIS against its track ``rows`` (K,) as predicted."""
        nis = kalman.innovation_statistics(self._tracks.states, self._tracks.state_covs, rows, positions, covariances)[0]
        return covariances * np.maximum(1.0, nis / self.config.robust_update_nis)[:, None, None]

    def _predict(self, dt: float) -> None:
        """Every track to dt seconds later: lost tracks' velocities damped (they halve every
        coast_velocity_half_life_s), then the motion model's prediction with each track's
        process noise."""
        half_life = self.config.coast_velocity_half_life_s
        lost = np.flatnonzero(self._tracks.status == _LOST)
        if half_life is not None and lost.size:
            self.motion.damp_velocities(self._tracks, lost, 0.5 ** (dt / half_life))
        self.motion.predict(self._tracks, dt, self._process_noise_scales())

    def _correct(self, rows: np.ndarray, measured: np.ndarray, measured_covs: np.ndarray, update_with=None) -> None:
        """Update the tracks ``rows`` (K,) with their matched points (K, 3), covariances (K, 3, 3);
        ``update_with``: other (points, covariances) for the update itself (the robust weighting's)."""
        tracks = self._tracks
        # The innovations before the update, which both adaptive rules read.
        nis, residuals_sq, innovation_traces = kalman.innovation_statistics(
            tracks.states, tracks.state_covs, rows, measured, measured_covs)
        self._calibrate_coasting(rows, residuals_sq, innovation_traces)
        self._adapt_process_noise(rows, nis)
        if update_with is not None:
            measured, measured_covs = update_with
        self.motion.update(tracks, rows, measured, measured_covs)

    def _process_noise_scales(self) -> np.ndarray:
        """(N,) factor on accel_std for this prediction: each track's adapted factor, at least
        the swarm's floor (swarm_accel_quantile of the confirmed and lost tracks' factors, at
        most 1; a lost track's is the one it had when last measured)."""
        quantile, scales = self.config.swarm_accel_quantile, self._tracks.accel_scale
        if quantile is None:
            return scales
        swarm = scales[self._tracks.status != _TENTATIVE]
        floor = min(_quantile(swarm, quantile), 1.0) if swarm.size >= SWARM_MIN_TRACKS else 1.0
        return np.maximum(scales, floor)

    def _adapt_process_noise(self, rows: np.ndarray, nis: np.ndarray) -> None:
        """Scale matched tracks' process noise by how their innovations compare with the
        covariance: the normalised innovation squared (``nis`` (K,) of the ``rows``, 3 dof, mean
        3) smoothed over a few frames, its ratio to 3 nudging the scale (in
        [adaptive_accel_min_scale, adaptive_accel_max_scale])."""
        limit = self.config.adaptive_accel_max_scale
        if limit is None or limit == 1.0:
            return
        tracks = self._tracks
        tracks.nis[rows] = (1.0 - NIS_SMOOTHING) * tracks.nis[rows] + NIS_SMOOTHING * nis
        factor = (tracks.nis[rows] / 3.0) ** NIS_GAIN
        tracks.accel_scale[rows] = np.clip(tracks.accel_scale[rows] * factor,
                                           self.config.adaptive_accel_min_scale, limit)

    def _calibrate_coasting(self, rows: np.ndarray, residuals_sq: np.ndarray, innovation_traces: np.ndarray) -> None:
        """Fold the lost tracks among the matched ``rows`` (K,) that coasted long enough into the
        swarm's ratio of squared innovation to predicted innovation variance; ``residuals_sq``
        (K,) and ``innovation_traces`` (K,) are the rows' |y|^2 and trace(S) before the update."""
        weight = self.config.report_calibration_weight
        if weight is None:
            return
        back = ((self._tracks.status[rows] == _LOST)
                & (self._tracks.misses[rows] >= self.config.report_calibration_min_misses))
        if not back.any():
            return
        for ratio in residuals_sq[back] / innovation_traces[back]:
            self._coast_calibration += weight * (float(ratio) - self._coast_calibration)

    def _associate(self, positions, covariances, scores) -> np.ndarray:
        """The three association stages; returns the detection row per track (N,), -1 if none."""
        cfg = self.config
        status = self._tracks.status
        det_of_track = np.full(len(self._tracks), -1, dtype=np.intp)  # (N,)
        # One gated search for all three stages: a stage's admissible pairs and their costs are
        # those of all tracks with every detection it could see, restricted to its own.
        seen = np.flatnonzero(scores >= cfg.low_score)
        # The gate and cost see the detections' covariances times gate_cov_scale.
        track_idx, det_idx, costs = gated_pairs(
            self._tracks.states[:, :3], self._tracks.state_covs[:, :3, :3], positions[seen],
            covariances[seen] * cfg.gate_cov_scale, cfg.gate, cfg.gate_options)
        det_idx = seen[det_idx]

        def match(stage: np.ndarray) -> np.ndarray:
            """Match the pairs of the (K,) mask; returns the matched detections."""
            hit_tracks, hit_dets = solve_pairs(track_idx[stage], det_idx[stage], costs[stage], cfg.max_cardinality)
            det_of_track[hit_tracks] = hit_dets
            return hit_dets

        high = scores >= cfg.high_score
        pair_high = high[det_idx]  # (K,) every other detection paired is a low-score one
        high[match((status != _TENTATIVE)[track_idx] & pair_high)] = False
        # The low-score stage (the still unmatched confirmed tracks with low-score detections) and
        # the tentative stage (tentative tracks with the high-score detections left) share no
        # track and no detection, so no component mixes them: one solve does both.
        low_stage = ((status == _CONFIRMED) & (det_of_track < 0))[track_idx] & ~pair_high
        match(low_stage | ((status == _TENTATIVE)[track_idx] & high[det_idx]))
        return det_of_track

    def _advance_lifecycle(self, matched: np.ndarray, t: float) -> np.ndarray:
        """Count each track's hits and misses (``matched`` (N,): measured this frame at time t),
        confirm and lose tracks; returns (N,) bool: the tracks to keep. Unmatched tentative
        tracks are deleted, and lost tracks coasted too long (beyond max_lost_frames, or
        lost_keep_max_frames while their calibrated spread is within lost_keep_max_std_m), too
        far from their last measurement (max_coast_distance_m) or out of coast_volume."""
        cfg, tracks = self.config, self._tracks
        no_bound = math.inf
        low, high = ((np.full(3, -no_bound), np.full(3, no_bound)) if cfg.coast_volume is None
                     else (np.asarray(cfg.coast_volume[0], dtype=float), np.asarray(cfg.coast_volume[1], dtype=float)))
        return _lifecycle_step(
            tracks.status, tracks.hits, tracks.misses, tracks.last_seen, tracks.last_measured, tracks.states,
            tracks.state_covs, matched, float(t), cfg.min_hits, cfg.max_lost_frames, cfg.lost_keep_max_frames,
            -no_bound if cfg.lost_keep_max_std_m is None else cfg.lost_keep_max_std_m**2,
            self._variance_calibration(),
            no_bound if cfg.max_coast_distance_m is None else cfg.max_coast_distance_m**2, low, high)

    def _vote(self, rows: np.ndarray, classes: np.ndarray, scores: np.ndarray) -> None:
        """The measured tracks' class votes: the old ones decayed (class_vote_decay), then each
        measurement's score added to its class."""
        votes = self._tracks.class_votes
        votes[rows] *= self.config.class_vote_decay
        votes[rows, classes] += scores

    def _new_tracks(self, positions: np.ndarray, covariances: np.ndarray, t: float,
                    classes: np.ndarray, scores: np.ndarray) -> dict:
        """The columns (TrackTable.extend's values) of new tracks at the points (B, 3),
        covariances (B, 3, 3), with the next ids (taken), each voting for its point's class (B,)
        with its score (B,)."""
        count = positions.shape[0]
        if not count:
            return {}
        status = _CONFIRMED if self.config.min_hits <= 1 else _TENTATIVE
        votes = np.zeros((count, self._tracks.class_votes.shape[1]))
        votes[np.arange(count), classes] = scores
        ids = np.arange(self._next_id, self._next_id + count)
        self._next_id += count
        return {**self.motion.initiate(positions, covariances), "ids": ids, "status": status, "last_seen": t,
                "last_measured": positions, "class_votes": votes}

    def _reported(self) -> np.ndarray:
        """(N,) bool: the tracks to publish (every track but a lost one the policy holds back)."""
        cfg, tracks = self.config, self._tracks
        plausible = np.ones(len(tracks), dtype=bool)
        if cfg.report_lost_frames is not None:
            plausible &= tracks.misses <= cfg.report_lost_frames
        if cfg.report_lost_max_std_m is not None:
            plausible &= self._calibrated_variance() <= cfg.report_lost_max_std_m**2
        return plausible | (tracks.status != _LOST)

    def _calibrated_variance(self) -> np.ndarray:
        """(N,) trace of each track's position covariance times the swarm's coasting calibration:
        the squared 1-sigma radius the report and keep bounds test."""
        covs = self._tracks.state_covs
        variance = covs[:, 0, 0] + covs[:, 1, 1] + covs[:, 2, 2]  # (N,)
        return variance * self._variance_calibration()

    def _variance_calibration(self) -> float:
        """The factor on a track's position variance from the swarm's coasting calibration."""
        return max(self._coast_calibration, COAST_CALIBRATION_MIN)

    def _snapshot(self, t: float, det_of_track: np.ndarray, set_rows: np.ndarray) -> TrackSnapshot:
        tracks = self._tracks
        return TrackSnapshot(
            t=t,
            ids=tracks.ids.copy(),
            status=tracks.status.copy(),
            positions=tracks.states[:, :3].copy(),
            velocities=tracks.states[:, 3:].copy(),
            covariances=tracks.state_covs[:, :3, :3].copy(),
            ages=tracks.ages.copy(),
            hits=tracks.hits.copy(),
            last_seen=tracks.last_seen.copy(),
            predicted=det_of_track < 0,
            det_index=det_of_track.astype(np.int64),
            class_ids=tracks.class_votes.argmax(axis=1),
            class_scores=tracks.class_votes.max(axis=1) / np.maximum(tracks.class_votes.sum(axis=1), 1e-12),
            reported=self._reported(),
            set_det_index=set_rows,
        )
