"""Accuracy of tracks against ground truth (pure functions, no I/O).

The paper's metric is the mean Euclidean distance between true and tracked 3D positions. Each
frame, tracks are matched one-to-one to true drones by minimum total distance (Hungarian), with
pairs farther than ``gate_m`` left unmatched (they count as a missed drone and a false track,
not as a huge error).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from swarmtrack_shared import schemas


def match_positions(truth: np.ndarray, tracked: np.ndarray, gate_m: float) -> tuple[np.ndarray, np.ndarray]:
    """truth (N, 3), tracked (K, 3) -> (pairs (P, 2) rows into truth/tracked, distances (P,))."""
    if len(truth) == 0 or len(tracked) == 0:
        return np.zeros((0, 2), int), np.zeros(0)
    dist = np.linalg.norm(truth[:, None, :] - tracked[None, :, :], axis=2)  # (N, K)
    rows, cols = linear_sum_assignment(np.where(dist <= gate_m, dist, 1e6))
    keep = dist[rows, cols] <= gate_m
    return np.stack([rows[keep], cols[keep]], axis=1), dist[rows[keep], cols[keep]]


@dataclass(frozen=True)
class TrackingScore:
    frames: int  # frames scored (with truth and tracks)
    mean_error_m: float  # the paper's metric, over matched (drone, track) pairs
    std_error_m: float
    detection_rate: float  # matched drones / true drones in view
    false_tracks_per_frame: float
    distinct_ids: int  # confirmed track ids seen over the scored frames
    errors: np.ndarray  # (P,) every matched distance, for plots


def score_tracking(truth: dict[int, schemas.TruthMsg], tracks: dict[int, schemas.TracksMsg],
                   warmup_frames: int = 10, gate_m: float = 0.5,
                   statuses: tuple[str, ...] = ("confirmed", "lost")) -> TrackingScore:
    """Score tracks (by seq) against truth (by seq), skipping the first ``warmup_frames``."""
    errors: list[np.ndarray] = []
    in_view = matched = false = frames = 0
    ids: set[int] = set()
    first = min(tracks, default=0) + warmup_frames
    for seq in sorted(s for s in tracks if s >= first and s in truth):
        drones = [d for d in truth[seq].drones if d.box_left is not None and d.box_right is not None]
        chosen = [t for t in tracks[seq].tracks if t.status in statuses]
        truth_pos = np.array([d.position for d in drones], float).reshape(-1, 3)
        track_pos = np.array([t.position for t in chosen], float).reshape(-1, 3)
        pairs, dist = match_positions(truth_pos, track_pos, gate_m)
        errors.append(dist)
        in_view += len(drones)
        matched += len(pairs)
        false += len(chosen) - len(pairs)
        frames += 1
        ids.update(t.id for t in chosen if t.status == "confirmed")
    all_errors = np.concatenate(errors) if errors else np.zeros(0)
    return TrackingScore(
        frames=frames,
        mean_error_m=float(all_errors.mean()) if len(all_errors) else float("nan"),
        std_error_m=float(all_errors.std()) if len(all_errors) else float("nan"),
        detection_rate=matched / in_view if in_view else float("nan"),
        false_tracks_per_frame=false / frames if frames else float("nan"),
        distinct_ids=len(ids),
        errors=all_errors,
    )
