"""The tracker's parameters (``TrackerConfig``), each default with the reason for it.

The evidence behind the defaults (the replays, their per-seed results, the values that were
tried instead) is in docs/tuning-tracker.md, by field.
"""

from __future__ import annotations

import math

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .association import GateOptions


class TrackerConfig(BaseModel):
    """Tracker parameters; defaults follow the paper (ByteTrack thresholds, 25 lost frames)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    high_score: float = Field(0.6, gt=0.0, le=1.0, description="first-stage detection score")
    low_score: float = Field(0.1, ge=0.0, lt=1.0, description="below this a detection is ignored")
    new_track_score: float = Field(0.7, gt=0.0, le=1.0, description="score to start a track")
    max_lost_frames: int = Field(25, ge=0, description="frames a lost track is kept")
    min_hits: int = Field(2, ge=1, description="measurements before a track is confirmed")
    # A class read once is not a class: a track's votes outlive a run of misreadings (about 14
    # measurements' half-life), yet a track born on the wrong class turns within a second.
    class_vote_decay: float = Field(0.95, gt=0.0, le=1.0, description="factor on a track's class "
                                    "votes at each of its measurements, before that one's score is added")
    gate: float = Field(16.27, gt=0.0,
                        description="chi-square gate on d^2, 3 dof (16.27 = 99.9%)")
    # White-noise acceleration needs a margin over the simulated drones' turns (1.5-2 m/s^2).
    accel_std: float = Field(3.0, gt=0.0, description="white acceleration std, m/s^2")
    # A filter confident from centimetre measurements lags a sustained turn out of its gate.
    adaptive_accel_max_scale: float | None = Field(
        3.0, ge=1.0, description="largest factor on accel_std a track's process noise adapts to; "
        "None: a fixed accel_std")
    # A smooth flyer's gate stays tight where swarms cross, and its coasting plausible as long as it is.
    adaptive_accel_min_scale: float = Field(
        0.5, gt=0.0, le=1.0, description="smallest factor on accel_std a track's process noise "
        "adapts to (with adaptive_accel_max_scale set)")
    # Drones that fly straight, then turn (often while lost), keep accel_std where a quarter of the swarm manoeuvres.
    swarm_accel_quantile: float | None = Field(
        0.75, gt=0.0, le=1.0, description="no track's factor on accel_std is below this quantile "
        "of the confirmed and lost tracks' own factors (at most 1); None: every track adapts on its own")
    motion_model: Literal["constant_velocity", "imm"] = Field(
        "constant_velocity", description="constant_velocity: one filter (accel_std, adapted per track); "
        "imm: an interacting multiple model of a calm and a manoeuvring constant-velocity mode (imm_accel_stds)")
    imm_accel_stds: tuple[float, float] = Field(
        (1.0, 6.0), description="white acceleration std of the IMM's calm and manoeuvring modes, m/s^2 (each "
        "times the track's adapted factor, as accel_std is)")
    imm_mode_dwell_s: float = Field(1.0, gt=0.0, description="mean time an IMM mode lasts before the track "
                                    "switches to the other, s")
    # The simulated drones fly at up to 1 m/s; a wider prior lets a new track grab a neighbour's point.
    init_velocity_std: float = Field(1.0, gt=0.0, description="velocity prior std of a new "
                                     "track, m/s per axis")
    max_dt: float = Field(1.0, gt=0.0, description="a longer gap between frames (s) ends all "
                          "tracks: the prediction would be meaningless")
    # Bounded coasting (issue 12): a lost track would otherwise fly on at its last speed for max_lost_frames.
    coast_velocity_half_life_s: float | None = Field(
        0.5, gt=0.0, description="a lost track's velocity (and its covariance) halves every this "
        "many seconds; None: coast at constant velocity")
    # With the damping it cut dense crisscross swarms' ID switches; metres (PixelTracker, in pixels, turns it off).
    max_coast_distance_m: float | None = Field(
        1.0, gt=0.0, description="a lost track whose prediction is farther than this from its "
        "last measurement ends; None: no limit")
    coast_volume: tuple[tuple[float, float, float], tuple[float, float, float]] | None = Field(
        None, description="world box ((xmin, ymin, zmin), (xmax, ymax, zmax)), m: a lost track "
        "whose prediction leaves it ends; None: no box")
    # A lost track is kept for max_lost_frames but published only while it is likely still on its drone.
    report_lost_frames: int | None = Field(
        None, ge=0, description="a lost track is published only for its first this many missed "
        "frames (it is still kept, and re-associated, up to max_lost_frames); None: always")
    # A coasted prediction off its drone scores as a false track; its covariance tells when, better than its misses.
    report_lost_max_std_m: float | None = Field(
        0.25, gt=0.0, description="a lost track is published only while its predicted position's "
        "1-sigma radius, sqrt(trace) of its position covariance (times the swarm's calibration, "
        "report_calibration_weight), is at most this (tracker length unit, m); None: no limit")
    # How far a coasted prediction strays from its drone depends on the swarm: measured on lost tracks found again.
    report_calibration_weight: float | None = Field(
        0.05, gt=0.0, le=1.0, description="weight of each lost track found again in the swarm's "
        "running ratio of squared innovation to predicted innovation variance, which scales the "
        "variance report_lost_max_std_m bounds; None: ratio 1")
    report_calibration_min_misses: int = Field(
        3, ge=1, description="a lost track found again after at least this many missed frames "
        "counts in that ratio (after fewer, the innovation is mostly measurement noise)")
    # A slow swarm's drone hidden past max_lost_frames comes back near its track's prediction; a fast one's does not.
    lost_keep_max_std_m: float | None = Field(
        0.35, gt=0.0, description="a lost track past max_lost_frames is still kept (up to "
        "lost_keep_max_frames) while its predicted position's 1-sigma radius, calibrated as for "
        "report_lost_max_std_m, is at most this (tracker length unit, m); None: it ends at "
        "max_lost_frames")
    # The cap made no difference on the tuning recordings; 50 is the cautious choice.
    lost_keep_max_frames: int = Field(50, ge=0, description="no lost track is kept longer than this many missed "
                                      "frames (with lost_keep_max_std_m set)")
    # Two drones' centres are never closer than about their size: such a point is another box on a measured drone.
    min_birth_separation_m: float | None = Field(
        0.2, gt=0.0, description="a detection closer than this to a track measured in the same "
        "frame, or to a higher-scored detection that starts a track, starts none (tracker length "
        "unit, m); None: no limit")
    # The points' covariances are over-confident for the pipeline's errors; scaled, the gate stays anisotropic.
    gate_cov_scale: float = Field(4.0, ge=1.0, description="factor on the detections' "
                                  "covariances in the association gate and cost (not in the "
                                  "filter update); 1: as given")
    # A point the gate lets in (its covariance times gate_cov_scale) may still be far off for its
    # own covariance: a box on part of a drone, a stereo mismatch. Taken as given it drags the track.
    robust_update_nis: float | None = Field(
        None, gt=0.0, description="a matched point whose normalised innovation squared (NIS: y^T S^-1 y "
        "with its own covariance, 3 dof) is above this updates its track with its covariance times "
        "NIS / this, so an outlier keeps the track but barely moves it; None: every point as given")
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
        if not 0.0 < self.imm_accel_stds[0] <= self.imm_accel_stds[1]:
            raise ValueError(f"imm_accel_stds must be (calm, manoeuvring) with 0 < calm <= manoeuvring, "
                             f"got {self.imm_accel_stds}")
        if self.lost_keep_max_frames < self.max_lost_frames:
            raise ValueError(f"lost_keep_max_frames must be >= max_lost_frames, got "
                             f"{self.lost_keep_max_frames} < {self.max_lost_frames}")
        return self

    @property
    def gate_options(self) -> GateOptions:
        return GateOptions(log_det=self.log_det_cost, min_gate_m=self.min_gate_m,
                           max_gate_m=math.inf if self.max_gate_m is None else self.max_gate_m,
                           max_cardinality=self.max_cardinality)
