"""Straightforward reference tracker: one filterpy KalmanFilter per track, dense association.

Same semantics as ``Tracker3D`` written the obvious way (a list of track objects, loops,
dense N x M cost matrices). It exists to test the batched tracker against and as the
baseline in benchmarks/bench_tracker.py; it is far too slow for 1,000 targets.
"""

from __future__ import annotations

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from . import kalman
from .association import associate_dense
from .config import TrackerConfig
from .tracker import COAST_CALIBRATION_MIN, NIS_GAIN, NIS_SMOOTHING, SWARM_MIN_TRACKS, TrackSnapshot, TrackStatus
from .validation import validate_detections


class _Track:
    def __init__(self, track_id: int, position, covariance, t: float, config: TrackerConfig):
        self.id = track_id
        self.filter = KalmanFilter(dim_x=kalman.STATE_DIM, dim_z=kalman.MEAS_DIM)
        self.filter.x = np.concatenate([position, np.zeros(3)])
        self.filter.P = np.zeros((kalman.STATE_DIM, kalman.STATE_DIM))
        self.filter.P[:3, :3] = covariance
        self.filter.P[3:, 3:] = config.init_velocity_std**2 * np.eye(3)
        self.filter.H = kalman.MEASUREMENT_MATRIX.copy()
        self.status = TrackStatus.CONFIRMED if config.min_hits <= 1 else TrackStatus.TENTATIVE
        self.age = 0
        self.hits = 1
        self.misses = 0
        self.last_seen = t
        self.last_measured = np.array(position, dtype=float)
        self.det_index = -1
        self.nis = 3.0  # smoothed normalised innovation squared
        self.accel_scale = 1.0  # factor on accel_std (adaptive process noise)


class FilterpyTracker3D:
    """Reference implementation of ``Tracker3D.update`` (same arguments, same snapshot)."""

    def __init__(self, config: TrackerConfig | None = None):
        self.config = TrackerConfig() if config is None else config
        self._tracks: list[_Track] = []
        self._next_id = 1
        self._last_t: float | None = None
        self._coast_calibration = 1.0  # Tracker3D._coast_calibration

    def _match(self, tracks: list[_Track], det_rows: list[int], positions, covariances):
        """Dense association of tracks with the given detection rows; returns unmatched rows."""
        if not tracks or not det_rows:
            return det_rows
        track_positions = np.array([track.filter.x[:3] for track in tracks])
        track_covs = np.array([track.filter.P[:3, :3] for track in tracks])
        hit_tracks, hit_dets = associate_dense(track_positions, track_covs, positions[det_rows],
                                               self.config.gate_cov_scale * covariances[det_rows],
                                               self.config.gate, self.config.gate_options)
        for track_pos, det_pos in zip(hit_tracks, hit_dets):
            tracks[track_pos].det_index = det_rows[det_pos]
        matched_rows = {det_rows[det_pos] for det_pos in hit_dets}
        return [row for row in det_rows if row not in matched_rows]

    def update(self, t: float, positions, covariances, scores, classes=None) -> TrackSnapshot:
        """Tracker3D.update's call; ``classes`` is accepted and ignored (one class, as the paper's)."""
        cfg = self.config
        positions, covariances, scores = validate_detections(positions, covariances, scores)
        if self._last_t is not None and t - self._last_t > cfg.max_dt:
            self._tracks = []
        floor = self._swarm_floor()
        for track in self._tracks:
            dt = t - self._last_t
            if track.status == TrackStatus.LOST and cfg.coast_velocity_half_life_s is not None:
                decay = np.diag([1.0, 1.0, 1.0] + [0.5 ** (dt / cfg.coast_velocity_half_life_s)] * 3)
                track.filter.x = decay @ track.filter.x
                track.filter.P = decay @ track.filter.P @ decay
            track.filter.F = kalman.constant_velocity_transition(dt)
            track.filter.Q = Q_discrete_white_noise(dim=2, dt=dt, var=(cfg.accel_std * max(track.accel_scale, floor))**2,
                                                    block_size=3, order_by_dim=False)
            track.filter.predict()
            track.age += 1
            track.det_index = -1
        self._last_t = t

        high = [row for row in range(len(scores)) if scores[row] >= cfg.high_score]
        low = [row for row in range(len(scores)) if cfg.low_score <= scores[row] < cfg.high_score]
        high = self._match([tr for tr in self._tracks if tr.status != TrackStatus.TENTATIVE],
                           high, positions, covariances)
        self._match([tr for tr in self._tracks
                     if tr.status == TrackStatus.CONFIRMED and tr.det_index < 0],
                    low, positions, covariances)
        high = self._match([tr for tr in self._tracks if tr.status == TrackStatus.TENTATIVE],
                           high, positions, covariances)

        survivors = []
        for track in self._tracks:
            if track.det_index >= 0:
                self._calibrate_coasting(track, positions[track.det_index], covariances[track.det_index])
                self._adapt_process_noise(track, positions[track.det_index], covariances[track.det_index])
                track.filter.update(positions[track.det_index], R=self._update_covariance(
                    track, positions[track.det_index], covariances[track.det_index]))
                track.hits += 1
                track.misses = 0
                track.last_seen = t
                track.last_measured = track.filter.x[:3].copy()
                if track.status == TrackStatus.LOST or track.hits >= cfg.min_hits:
                    track.status = TrackStatus.CONFIRMED
                survivors.append(track)
                continue
            track.misses += 1
            if track.status == TrackStatus.CONFIRMED:
                track.status = TrackStatus.LOST
            if track.status == TrackStatus.LOST and self._in_bounds(track):
                survivors.append(track)
        # Decided once every re-found track has been folded into the coasting calibration.
        self._tracks = [tr for tr in survivors if tr.det_index >= 0 or self._kept(tr)]

        taken = [tr.filter.x[:3] for tr in self._tracks if tr.det_index >= 0]
        births = []
        for row in sorted(high, key=lambda r: -scores[r]):  # the surest first, then by index
            if scores[row] < cfg.new_track_score:
                continue
            if cfg.min_birth_separation_m is not None and any(
                    np.linalg.norm(positions[row] - p) < cfg.min_birth_separation_m for p in taken):
                continue
            taken.append(positions[row])
            births.append(row)
        for row in sorted(births):
            track = _Track(self._next_id, positions[row], covariances[row], t, cfg)
            track.det_index = row
            self._next_id += 1
            self._tracks.append(track)
        return self._snapshot(t)

    def _update_covariance(self, track: _Track, position, covariance) -> np.ndarray:
        """The point's covariance for the update: times NIS / robust_update_nis beyond it."""
        limit = self.config.robust_update_nis
        if limit is None:
            return covariance
        return covariance * max(1.0, _nis(track, position, covariance) / limit)

    def _calibrate_coasting(self, track: _Track, position, covariance) -> None:
        cfg = self.config
        if (cfg.report_calibration_weight is None or track.status != TrackStatus.LOST
                or track.misses < cfg.report_calibration_min_misses):
            return
        residual = position - track.filter.x[:3]
        ratio = float(residual @ residual) / float(np.trace(track.filter.P[:3, :3] + covariance))
        self._coast_calibration += cfg.report_calibration_weight * (ratio - self._coast_calibration)

    def _adapt_process_noise(self, track: _Track, position, covariance) -> None:
        limit = self.config.adaptive_accel_max_scale
        if limit is None or limit == 1.0:
            return
        track.nis = (1.0 - NIS_SMOOTHING) * track.nis + NIS_SMOOTHING * _nis(track, position, covariance)
        track.accel_scale = float(np.clip(track.accel_scale * (track.nis / 3.0) ** NIS_GAIN,
                                          self.config.adaptive_accel_min_scale, limit))

    def _swarm_floor(self) -> float:
        """The floor on every track's accel_std factor (Tracker3D._process_noise_scales); 0: none."""
        if self.config.swarm_accel_quantile is None:
            return 0.0
        scales = [tr.accel_scale for tr in self._tracks if tr.status != TrackStatus.TENTATIVE]
        if len(scales) < SWARM_MIN_TRACKS:
            return 1.0
        return min(float(np.quantile(scales, self.config.swarm_accel_quantile)), 1.0)

    def _radius(self, track: _Track) -> float:
        """The calibrated 1-sigma radius of the track's position (Tracker3D._calibrated_variance)."""
        return float(np.sqrt(np.trace(track.filter.P[:3, :3]) * max(self._coast_calibration, COAST_CALIBRATION_MIN)))

    def _kept(self, track: _Track) -> bool:
        """An unmatched lost track survives this frame (the coasting bounds aside)."""
        cfg = self.config
        if track.misses <= cfg.max_lost_frames:
            return True
        return (cfg.lost_keep_max_std_m is not None and track.misses <= cfg.lost_keep_max_frames
                and self._radius(track) <= cfg.lost_keep_max_std_m)

    def _in_bounds(self, track: _Track) -> bool:
        cfg, position = self.config, track.filter.x[:3]
        if (cfg.max_coast_distance_m is not None
                and np.linalg.norm(position - track.last_measured) > cfg.max_coast_distance_m):
            return False
        if cfg.coast_volume is not None:
            low, high = cfg.coast_volume
            return bool(np.all(position >= low) and np.all(position <= high))
        return True

    def _snapshot(self, t: float) -> TrackSnapshot:
        tracks = self._tracks
        return TrackSnapshot(
            t=t,
            ids=np.array([tr.id for tr in tracks], dtype=np.int64),
            status=np.array([tr.status for tr in tracks], dtype=np.int8),
            positions=np.array([tr.filter.x[:3] for tr in tracks]).reshape(-1, 3),
            velocities=np.array([tr.filter.x[3:] for tr in tracks]).reshape(-1, 3),
            covariances=np.array([tr.filter.P[:3, :3] for tr in tracks]).reshape(-1, 3, 3),
            ages=np.array([tr.age for tr in tracks], dtype=np.int64),
            hits=np.array([tr.hits for tr in tracks], dtype=np.int64),
            last_seen=np.array([tr.last_seen for tr in tracks], dtype=float),
            predicted=np.array([tr.det_index < 0 for tr in tracks], dtype=bool),
            det_index=np.array([tr.det_index for tr in tracks], dtype=np.int64),
            # The reference follows the paper's tracker, which knows one class.
            class_ids=np.zeros(len(tracks), dtype=np.int64),
            class_scores=np.ones(len(tracks)),
            reported=np.array([self._reported(tr) for tr in tracks], dtype=bool),
        )

    def _reported(self, track: _Track) -> bool:
        cfg = self.config
        if track.status != TrackStatus.LOST:
            return True
        if cfg.report_lost_frames is not None and track.misses > cfg.report_lost_frames:
            return False
        return cfg.report_lost_max_std_m is None or self._radius(track) <= cfg.report_lost_max_std_m


def _nis(track: _Track, position, covariance) -> float:
    """The point's normalised innovation squared against the track's prediction."""
    residual = position - track.filter.x[:3]
    return float(residual @ np.linalg.solve(track.filter.P[:3, :3] + covariance, residual))
