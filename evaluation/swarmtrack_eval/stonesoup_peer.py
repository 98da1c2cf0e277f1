"""Stone Soup (``stonesoup``, the Dstl multi-target tracking framework) as a peer tracker.

Built from Stone Soup's own components the way its tutorials put them together, fed the same
recorded points as every other peer:

- state (x, vx, y, vy, z, vz): ``CombinedLinearGaussianTransitionModel`` of three
  ``ConstantVelocity`` models (white-noise acceleration of spectral density ``process_noise``,
  m^2/s^3), ``KalmanPredictor`` and ``KalmanUpdater``;
- every point is a ``Detection`` carrying its OWN ``LinearGaussian`` measurement model on
  (x, y, z) whose noise is that point's triangulated covariance (elongated along the rig's line of
  sight), so the filter weighs each point as the triangulator says it should;
- association, chosen by name: ``gnn`` (``GNNWith2DAssignment`` over a ``DistanceHypothesiser``
  with the Mahalanobis distance, gated at ``gate`` standard deviations) in Stone Soup's
  ``MultiTargetTracker``, or ``jpda`` (``JPDAwithEHM2``, the exact JPDA marginals computed per
  cluster of tracks that share points: plain ``JPDA`` enumerates the joint hypotheses of all
  tracks at once, at least 2^N of them for N tracks with a point in their gates; over a
  ``PDAHypothesiser`` with the same gate) in its ``MultiTargetMixtureTracker``, which reports
  the updated (mixture-reduced) mean;
- both behind ``BoundGater``, an exact pre-gate that only saves work (below);
- initiation: ``MultiMeasurementInitiator``, a held track per unassociated point, associated by
  GNN and confirmed after ``min_points`` updates (dropped after ``held_misses`` frames without
  one, ``UpdateTimeStepsDeleter``); deletion: ``UpdateTimeDeleter`` (no update for
  ``max_coast_s``) or, whichever comes first, ``CovarianceBasedDeleter`` (position std beyond
  ``max_position_std_m``).

Reported each frame: every track the tracker maintains (confirmed by the initiator and not yet
deleted, coasting ones at their prediction), with a stable int id per Stone Soup track. Points
scored below ``score_threshold`` (our tracker's ``low_score``, 0.1) are not fed.

Several rigs (``update_rigs``): the points of one capture time from every rig, already in one
world frame, are fed as one scan per rig at that time, in turn (Stone Soup's multi-sensor
pattern: each scan predicts the tracks to its time, associates and updates them; a scan at the
same time predicts over zero seconds). So a drone two rigs see gets two Kalman updates a frame
(the same as one update with the information-weighted fused point, for linear Gaussian
models), a point one rig misses is still associated from the other's, and a drone seen first by
two rigs at once is one held track confirmed by both scans. Deletion is by time since the last
update, not by a count of scans, so it means the same with any number of rigs.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta

import numpy as np
from scipy.stats import chi2
from stonesoup.base import Property
from stonesoup.dataassociator.neighbour import GNNWith2DAssignment
from stonesoup.dataassociator.probability import JPDAwithEHM2
from stonesoup.deleter.error import CovarianceBasedDeleter
from stonesoup.deleter.multi import CompositeDeleter
from stonesoup.deleter.time import UpdateTimeDeleter, UpdateTimeStepsDeleter
from stonesoup.gater.base import Gater
from stonesoup.hypothesiser.distance import DistanceHypothesiser
from stonesoup.hypothesiser.probability import PDAHypothesiser
from stonesoup.initiator.simple import MultiMeasurementInitiator
from stonesoup.measures import Mahalanobis
from stonesoup.models.measurement.linear import LinearGaussian
from stonesoup.models.transition.linear import CombinedLinearGaussianTransitionModel, ConstantVelocity
from stonesoup.predictor import Predictor
from stonesoup.predictor.kalman import KalmanPredictor
from stonesoup.tracker.simple import MultiTargetMixtureTracker, MultiTargetTracker
from stonesoup.types.detection import Detection
from stonesoup.types.state import GaussianState
from stonesoup.updater.kalman import KalmanUpdater

from .peers import PointsFrame, TrackedFrame

EPOCH = datetime(2000, 1, 1)  # Stone Soup's timestamps are datetimes; capture times are seconds
POSITION = (0, 2, 4)  # x, y, z in the state (x, vx, y, vy, z, vz)
ASSOCIATORS = ("gnn", "jpda")


@dataclass(frozen=True)
class StoneSoupConfig:
    associator: str = "gnn"  # see ASSOCIATORS
    gate: float = 4.0  # Mahalanobis distance (standard deviations, 3D) beyond which a point is not a track's
    process_noise: float = 0.5  # ConstantVelocity noise_diff_coeff, m^2/s^3, per axis
    initial_speed_std_mps: float = 2.0  # a new track's velocity prior
    min_points: int = 2  # updates before the initiator hands a track over
    held_misses: int = 1  # frames a held (not yet confirmed) track may go without an update
    max_coast_s: float = 0.4  # deleted after this long without an update
    max_position_std_m: float = 0.3  # ... or once its position std (sqrt of the trace / 3) exceeds this
    prob_detect: float = 0.9  # jpda
    clutter_density: float | None = None  # jpda, false points per m^3; None: Stone Soup's estimate
    score_threshold: float = 0.1

    def __post_init__(self) -> None:
        if self.associator not in ASSOCIATORS:
            raise ValueError(f"associator must be one of {ASSOCIATORS}, got {self.associator!r}")
        if self.gate <= 0 or self.process_noise <= 0 or self.max_coast_s <= 0 or self.min_points < 1:
            raise ValueError("gate, process_noise and max_coast_s must be positive, min_points at least 1")


# The second named peer, "stonesoup-jpda": JPDA at its own best setting.
JPDA_CONFIG = StoneSoupConfig(associator="jpda")


class BoundGater(Gater):
    """A hypothesiser behind a pre-gate that passes it only the points that can lie within
    ``gate`` Mahalanobis distances of the track. Stone Soup's KD-tree associators need one
    measurement model for every detection, and without a pre-gate every track-point pair costs
    a measurement prediction and a matrix inversion (0.4 s a frame at 30 drones).

    The bound is exact, not a heuristic: d^2 = r' S^-1 r >= |r|^2 / lambda_max(S), and
    lambda_max(S) <= trace(P_xyz) + trace(R) (S = P_xyz + R, both positive semi-definite), so a
    point with |r|^2 > gate^2 (trace(P_xyz) + trace(R)) is outside the gate; the associations
    come out the same as without the pre-gate."""

    predictor: Predictor = Property(doc="the wrapped hypothesiser's predictor (its predictions are cached)")
    gate: float = Property(doc="Mahalanobis distance")

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._arrays = None  # (detections, as a list, positions (D, 3), noise traces (D,)) of the last set

    def _detection_arrays(self, detections):
        # An associator hands every track the same set: its arrays are built once.
        if self._arrays is None or self._arrays[0] is not detections:
            listed = list(detections)
            positions = np.array([np.asarray(d.state_vector, float).ravel() for d in listed]).reshape(-1, 3)
            traces = np.array([np.trace(d.measurement_model.noise_covar) for d in listed])
            self._arrays = (detections, listed, positions, traces)
        return self._arrays[1:]

    def hypothesise(self, track, detections, timestamp, **kwargs):
        listed, positions, traces = self._detection_arrays(detections)
        prediction = self.predictor.predict(track, timestamp=timestamp)
        mean = np.asarray(prediction.state_vector, float)[list(POSITION), 0]
        spread = np.trace(np.asarray(prediction.covar, float)[np.ix_(POSITION, POSITION)])
        near = np.sum((positions - mean) ** 2, axis=1) <= self.gate**2 * (spread + traces) * (1 + 1e-9)
        return self.hypothesiser.hypothesise(track, {listed[i] for i in np.flatnonzero(near)}, timestamp, **kwargs)


class StoneSoupTracker:
    """A Stone Soup multi-target tracker behind peers.FrameTracker (``update``) and ``update_rigs``."""

    def __init__(self, fps: float, config: StoneSoupConfig | None = None, name: str = "stonesoup") -> None:
        cfg = config or StoneSoupConfig()
        self.name, self.config = name, cfg
        transition = CombinedLinearGaussianTransitionModel([ConstantVelocity(cfg.process_noise)] * 3)
        predictor = KalmanPredictor(transition)
        # The updater's own model is never used: every Detection brings its point's model.
        updater = KalmanUpdater(LinearGaussian(ndim_state=6, mapping=POSITION, noise_covar=np.eye(3) * 1e-4))

        def gnn():
            hypothesiser = DistanceHypothesiser(predictor, updater, Mahalanobis(), missed_distance=cfg.gate)
            return GNNWith2DAssignment(BoundGater(hypothesiser=hypothesiser, predictor=predictor, gate=cfg.gate))

        if cfg.associator == "gnn":
            associator, tracker_class = gnn(), MultiTargetTracker
        else:
            prob_gate = float(chi2.cdf(cfg.gate**2, df=3))  # the same gate as a probability
            hypothesiser = PDAHypothesiser(predictor, updater, clutter_spatial_density=cfg.clutter_density,
                                           prob_detect=cfg.prob_detect, prob_gate=prob_gate)
            associator = JPDAwithEHM2(BoundGater(hypothesiser=hypothesiser, predictor=predictor, gate=cfg.gate))
            tracker_class = MultiTargetMixtureTracker
        speed_var = cfg.initial_speed_std_mps**2
        initiator = MultiMeasurementInitiator(
            prior_state=GaussianState(np.zeros(6), np.diag([0.0, speed_var] * 3)),
            # counts distinct times, not scans: the same with any number of rigs
            deleter=UpdateTimeStepsDeleter(cfg.held_misses + 1),
            data_associator=gnn(), updater=updater, min_points=cfg.min_points,
        )
        deleter = CompositeDeleter([
            UpdateTimeDeleter(timedelta(seconds=cfg.max_coast_s)),
            CovarianceBasedDeleter(covar_trace_thresh=3 * cfg.max_position_std_m**2, mapping=list(POSITION)),
        ], intersect=False)  # either one deletes
        self._tracker = tracker_class(initiator=initiator, deleter=deleter, detector=None,
                                      data_associator=associator, updater=updater)
        self._ids: dict[str, int] = {}  # Stone Soup's track uuids -> small ints

    def _scan(self, frame: PointsFrame) -> None:
        """One sensor scan: the frame's points (score >= threshold) as Detections at its time."""
        when = EPOCH + timedelta(seconds=float(frame.t))
        keep = frame.scores >= self.config.score_threshold
        detections = {
            Detection(position.reshape(3, 1), timestamp=when, measurement_model=LinearGaussian(
                ndim_state=6, mapping=POSITION, noise_covar=covariance))
            for position, covariance in zip(frame.positions[keep], frame.covariances[keep])
        }
        self._tracker.update_tracker(when, detections)

    def _report(self) -> TrackedFrame:
        for track in self._tracker.tracks:
            self._ids.setdefault(track.id, len(self._ids) + 1)
        tracks = sorted(self._tracker.tracks, key=lambda track: self._ids[track.id])
        ids = np.array([self._ids[track.id] for track in tracks], dtype=np.int64)
        positions = np.array([np.asarray(track.state_vector, float)[list(POSITION), 0] for track in tracks])
        return TrackedFrame(ids, positions.reshape(len(ids), 3))

    def update(self, frame: PointsFrame) -> TrackedFrame:
        self._scan(frame)
        return self._report()

    def update_rigs(self, frames: list[PointsFrame]) -> TrackedFrame:
        """Every rig's frame of one capture time (world frame), one scan each, earliest first."""
        for frame in sorted(frames, key=lambda f: f.t):
            self._scan(frame)
        return self._report()

