"""Scores one recorded run: our tracks from the bus, the peers on the same points, the noise floor.

Pure functions over recorded messages (no I/O): ``score_run`` takes what the Recorder collected
and returns a ``RunScore``. Every tracker is scored on the same frames (those our tracker
published, after ``warmup_frames``) against the drones in view of both cameras, with one gate:

- the paper's metric: mean and std of the 3D distance between each true drone and the track
  matched to it (Hungarian, pairs beyond the gate unmatched), and the detection rate (the
  share of true drones with a matched track);
- MOT metrics in 3D (see mot.py): MOTA, MOTP (m), IDF1, ID switches, fragmentations, HOTA.
"""

from __future__ import annotations

import collections
import dataclasses
import time
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from swarmtrack_shared import schemas
from swarmtrack_shared.rig import StereoRig

from .metrics import match_positions
from .mot import MotAccumulator, MotSummary
from .peers import FrameTracker, PointsFrame, TrackedFrame

DEFAULT_GATE_M = 0.3  # one drone size: a track farther than this from a drone is not that drone
DEFAULT_WARMUP_FRAMES = 10


def truth_in_view(msg: schemas.TruthMsg) -> tuple[np.ndarray, np.ndarray]:
    """Drones whose silhouette falls in both images -> ids (N,), positions (N, 3)."""
    drones = [d for d in msg.drones if d.box_left is not None and d.box_right is not None]
    ids = np.array([d.id for d in drones], dtype=np.int64)
    return ids, np.array([d.position for d in drones], float).reshape(len(drones), 3)


def tracks_frame(msg: schemas.TracksMsg, statuses: tuple[str, ...] = ("confirmed", "lost")) -> TrackedFrame:
    """A published TracksMsg -> the tracks with one of ``statuses``."""
    chosen = [t for t in msg.tracks if t.status in statuses]
    return TrackedFrame(np.array([t.id for t in chosen], dtype=np.int64),
                        np.array([t.position for t in chosen], float).reshape(len(chosen), 3))


def box_stats(values: np.ndarray) -> dict:
    """Tukey box-plot statistics (matplotlib ``bxp`` keys) of a 1-D sample."""
    values = np.asarray(values, float)
    if len(values) == 0:
        return {"med": float("nan"), "q1": float("nan"), "q3": float("nan"), "whislo": float("nan"),
                "whishi": float("nan"), "mean": float("nan"), "n": 0}
    q1, med, q3 = np.percentile(values, [25, 50, 75])
    reach = 1.5 * (q3 - q1)
    inside = values[(values >= q1 - reach) & (values <= q3 + reach)]
    return {"med": float(med), "q1": float(q1), "q3": float(q3), "whislo": float(inside.min()),
            "whishi": float(inside.max()), "mean": float(values.mean()), "n": int(len(values))}


@dataclass(frozen=True)
class TrackerScore:
    name: str
    frames: int
    mean_error_m: float  # the paper's metric
    std_error_m: float
    detection_rate: float
    false_tracks_per_frame: float
    mot: MotSummary
    per_frame: dict  # {"seq": [...], "mean_error_m": [...], "std_error_m": [...], "detection_rate": [...]}
    error_box: dict  # box-plot statistics of every matched error
    ms_per_frame: float | None = None  # in-process update cost; None for the bus-published tracks
    ms_per_frame_p95: float | None = None

    def as_dict(self) -> dict:
        out = asdict(self)
        out["mot"] = self.mot.as_dict()
        return out


def score_outputs(name: str, truth: dict[int, schemas.TruthMsg], outputs: dict[int, TrackedFrame],
                  seqs: list[int], gate_m: float = DEFAULT_GATE_M) -> TrackerScore:
    """Score one tracker's outputs (by seq) against truth on ``seqs``; a seq without output is empty."""
    acc = MotAccumulator(gate_m)
    errors, per_frame = [], {"seq": [], "mean_error_m": [], "std_error_m": [], "detection_rate": []}
    in_view = matched = false = 0
    for seq in seqs:
        truth_ids, truth_pos = truth_in_view(truth[seq])
        out = outputs.get(seq, TrackedFrame.empty())
        pairs, dist = match_positions(truth_pos, out.positions, gate_m)
        acc.add_frame(truth_ids, truth_pos, out.ids, out.positions)
        errors.append(dist)
        in_view += len(truth_ids)
        matched += len(pairs)
        false += len(out.ids) - len(pairs)
        per_frame["seq"].append(seq)
        per_frame["mean_error_m"].append(float(dist.mean()) if len(dist) else float("nan"))
        per_frame["std_error_m"].append(float(dist.std()) if len(dist) else float("nan"))
        per_frame["detection_rate"].append(len(pairs) / len(truth_ids) if len(truth_ids) else float("nan"))
    all_errors = np.concatenate(errors) if errors else np.zeros(0)
    return TrackerScore(
        name=name, frames=len(seqs),
        mean_error_m=float(all_errors.mean()) if len(all_errors) else float("nan"),
        std_error_m=float(all_errors.std()) if len(all_errors) else float("nan"),
        detection_rate=matched / in_view if in_view else float("nan"),
        false_tracks_per_frame=false / len(seqs) if seqs else float("nan"),
        mot=acc.summary(), per_frame=per_frame, error_box=box_stats(all_errors),
    )


def run_tracker(tracker: FrameTracker, frames: list[PointsFrame]) -> tuple[dict[int, TrackedFrame], np.ndarray]:
    """Feed every frame in order; (outputs by seq, per-frame update time in ms (F,))."""
    outputs, times = {}, np.zeros(len(frames))
    for i, frame in enumerate(frames):
        start = time.perf_counter()
        outputs[frame.seq] = tracker.update(frame)
        times[i] = (time.perf_counter() - start) * 1e3
    return outputs, times


# ---- the stereo noise floor -------------------------------------------------------------------
def _box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 4), (M, 4) xyxy -> (N, M) IoU."""
    a, b = a[:, None, :], b[None, :, :]
    w = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    h = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = w * h
    area = lambda box: (box[..., 2] - box[..., 0]) * (box[..., 3] - box[..., 1])  # noqa: E731
    return inter / np.maximum(area(a) + area(b) - inter, 1e-9)


def disparity_errors(truth: dict[int, schemas.TruthMsg], points: dict[int, schemas.PointsMsg], rig: StereoRig,
                     min_iou: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """Measured minus true disparity (px) of every point paired with a drone, and that drone's depth (m).

    Points are paired with drones by their left boxes (Hungarian on IoU >= ``min_iou``), not in
    3D, so that large depth errors are measured rather than gated away.
    """
    diffs, depths = [], []
    for seq in sorted(set(truth) & set(points)):
        drones = [d for d in truth[seq].drones if d.box_left is not None and d.box_right is not None]
        pts = points[seq].points
        if not drones or not pts:
            continue
        iou = _box_iou(np.array([d.box_left for d in drones]), np.array([p.left_box for p in pts]))  # (N, M)
        rows, cols = linear_sum_assignment(-iou)
        keep = iou[rows, cols] >= min_iou
        rows, cols = rows[keep], cols[keep]
        _, _, depth = rig.project(np.array([drones[r].position for r in rows]).reshape(-1, 3))  # (P,)
        true_disparity = rig.fx * rig.baseline_m / depth
        diffs.append(np.array([pts[c].disparity_px for c in cols]) - true_disparity)
        depths.append(depth)
    if not diffs:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(diffs), np.concatenate(depths)


@dataclass(frozen=True)
class NoiseFloor:
    """sigma_Z = Z^2 / (f B) * sigma_d at the drones' depths (RMS over the paired points)."""

    pairs: int
    disparity_bias_px: float  # median of measured - true
    disparity_sigma_px: float  # robust (1.4826 MAD): wrong stereo pairings are not noise
    nominal_disparity_sigma_px: float  # the rig's sqrt(2) * centre_sigma_px
    rms_depth_m: float
    depth_sigma_m: float  # with the measured sigma_d
    nominal_depth_sigma_m: float  # with the rig's nominal sigma_d


def noise_floor(truth: dict[int, schemas.TruthMsg], points: dict[int, schemas.PointsMsg],
                rig: StereoRig) -> NoiseFloor:
    diffs, depths = disparity_errors(truth, points, rig)
    nominal = float(np.sqrt(2.0) * rig.centre_sigma_px)
    if len(diffs) == 0:
        nan = float("nan")
        return NoiseFloor(0, nan, nan, nominal, nan, nan, nan)
    bias = float(np.median(diffs))
    sigma_d = float(1.4826 * np.median(np.abs(diffs - bias)))
    return NoiseFloor(
        pairs=int(len(diffs)), disparity_bias_px=bias, disparity_sigma_px=sigma_d, nominal_disparity_sigma_px=nominal,
        rms_depth_m=_rms(depths), depth_sigma_m=_rms(rig.depth_sigma(depths, sigma_d)),
        nominal_depth_sigma_m=_rms(rig.depth_sigma(depths)),
    )


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


# ---- one run ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Recording:
    """What one pipeline run published, by seq (from the Recorder)."""

    scenario: str
    rig: StereoRig
    fps: float
    frames_sent: int
    truth: dict[int, schemas.TruthMsg]
    points: dict[int, schemas.PointsMsg]
    tracks: dict[int, schemas.TracksMsg]
    detected_seqs: frozenset[int]  # frames that reached a detector (the others found every detector busy)
    truth_arrivals: dict[int, float]  # wall clock, s: the camera's real pace
    dropped: dict[int, str] = field(default_factory=dict)  # seq -> reason, of frames announced dropped
    detect_ms: dict[int, float] = field(default_factory=dict)  # seq -> the detector's time on the pair (its message's)


@dataclass(frozen=True)
class RunScore:
    scenario: str
    frames_sent: int
    frames_detected: int
    # Frames the camera rendered that no detector answered (seqs), and the frames announced
    # dropped, counted by reason: together they say where a lost frame went.
    frames_undetected: list[int]
    dropped_by_reason: dict[str, int]
    frames_tracked: int
    frames_scored: int
    realtime_factor: float  # simulated seconds per wall second while the camera ran (1.0: real time)
    floor: NoiseFloor
    bus: TrackerScore  # our tracks as published over the bus
    trackers: dict[str, TrackerScore] = field(default_factory=dict)  # in-process on the recorded points
    skipped_peers: dict[str, str] = field(default_factory=dict)

    def as_dict(self) -> dict:
        out = {k: v for k, v in self.__dict__.items() if k not in ("floor", "bus", "trackers")}
        return {**out, "floor": asdict(self.floor), "bus": self.bus.as_dict(),
                "trackers": {k: v.as_dict() for k, v in self.trackers.items()}}


def camera_pace(rec: Recording) -> float:
    """Simulated seconds per wall-clock second between the first and last truth message."""
    seqs = sorted(rec.truth_arrivals)
    if len(seqs) < 2:
        return float("nan")
    wall = rec.truth_arrivals[seqs[-1]] - rec.truth_arrivals[seqs[0]]
    return (seqs[-1] - seqs[0]) / rec.fps / wall if wall > 0 else float("nan")


def score_run(rec: Recording, trackers: dict[str, FrameTracker] | None = None,
              skipped_peers: dict[str, str] | None = None, gate_m: float = DEFAULT_GATE_M,
              warmup_frames: int = DEFAULT_WARMUP_FRAMES) -> RunScore:
    """Score our published tracks and every tracker in ``trackers`` (fresh instances) on one run."""
    first = min(rec.tracks, default=0) + warmup_frames
    seqs = sorted(s for s in rec.tracks if s >= first and s in rec.truth)
    if not seqs:
        raise ValueError(f"{rec.scenario}: no frame with both tracks and truth after the warm-up")
    bus = score_outputs("ours (bus)", rec.truth, {s: tracks_frame(m) for s, m in rec.tracks.items()}, seqs, gate_m)
    frames = [PointsFrame.from_message(rec.points[s]) for s in sorted(rec.points)]
    scores = {}
    for name, tracker in (trackers or {}).items():
        outputs, times = run_tracker(tracker, frames)
        score = score_outputs(name, rec.truth, outputs, seqs, gate_m)
        scores[name] = dataclasses.replace(score, ms_per_frame=float(times.mean()),
                                           ms_per_frame_p95=float(np.percentile(times, 95)))
    return RunScore(
        scenario=rec.scenario, frames_sent=rec.frames_sent, frames_detected=len(rec.detected_seqs),
        frames_undetected=sorted(set(rec.truth) - rec.detected_seqs),
        dropped_by_reason=dict(collections.Counter(rec.dropped.values())),
        frames_tracked=len(rec.tracks), frames_scored=len(seqs), realtime_factor=camera_pace(rec),
        floor=noise_floor(rec.truth, rec.points, rec.rig),
        bus=bus, trackers=scores, skipped_peers=dict(skipped_peers or {}),
    )
