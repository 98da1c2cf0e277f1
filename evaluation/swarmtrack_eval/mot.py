"""Standard multi-object tracking metrics in 3D (pure functions and accumulators, no I/O).

CLEAR MOT (MOTA, MOTP), identity (IDF1, ID switches, fragmentations) come from py-motmetrics
1.4.0; HOTA (with DetA and AssA) from TrackEval 1.3.0, fed similarity matrices directly.

In 3D a true drone and a track can be matched when their Euclidean distance is at most
``gate_m``. motmetrics gets the distances themselves (the square root of
``norm2squared_matrix``), so its MOTP is the mean matched distance in metres (lower is better);
HOTA gets the similarity ``max(0, 1 - d / gate_m)``, so its localisation term scales with the
gate too. The same accumulator also takes ready-made distance and similarity matrices, which is
how the MOTChallenge image-box check in the tests feeds it IoU.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import motmetrics as mm
import numpy as np
from trackeval.metrics import HOTA

MOTMETRICS_FIELDS = ("mota", "motp", "idf1", "num_switches", "num_fragmentations", "precision", "recall",
                     "num_false_positives", "num_misses", "num_objects", "mostly_tracked", "mostly_lost",
                     "num_unique_objects")


@dataclass(frozen=True)
class MotSummary:
    """Metrics of one sequence. MOTP is in the accumulator's distance unit (metres in 3D)."""

    frames: int
    gate_m: float
    mota: float
    motp: float
    idf1: float
    id_switches: int
    fragmentations: int
    precision: float
    recall: float
    false_positives: int
    misses: int
    objects: int  # true (drone, frame) pairs
    unique_objects: int
    mostly_tracked: int
    mostly_lost: int
    hota: float  # mean over TrackEval's 19 localisation thresholds
    deta: float
    assa: float

    def as_dict(self) -> dict:
        return asdict(self)


def distance_matrix_3d(truth_positions: np.ndarray, hyp_positions: np.ndarray, gate_m: float) -> np.ndarray:
    """(N, 3), (K, 3) -> (N, K) Euclidean distances in metres, NaN beyond the gate (no match)."""
    truth_positions = np.asarray(truth_positions, float).reshape(-1, 3)
    hyp_positions = np.asarray(hyp_positions, float).reshape(-1, 3)
    squared = mm.distances.norm2squared_matrix(truth_positions, hyp_positions, max_d2=gate_m**2)  # (N, K)
    return np.sqrt(squared)  # NaN stays NaN: motmetrics' "cannot match"


def similarity_from_distance(distances: np.ndarray, gate_m: float) -> np.ndarray:
    """(N, K) distances (NaN: beyond the gate) -> HOTA similarity in [0, 1]."""
    similarity = 1.0 - np.asarray(distances, float) / gate_m
    return np.clip(np.nan_to_num(similarity, nan=0.0), 0.0, 1.0)


class MotAccumulator:
    """Collects one sequence frame by frame; ``summary()`` computes every metric once."""

    def __init__(self, gate_m: float = 0.3) -> None:
        if not gate_m > 0:
            raise ValueError(f"gate_m must be > 0, got {gate_m}")
        self.gate_m = float(gate_m)
        self._acc = mm.MOTAccumulator(auto_id=True)
        self._truth_ids: list[np.ndarray] = []
        self._hyp_ids: list[np.ndarray] = []
        self._similarities: list[np.ndarray] = []

    @property
    def frames(self) -> int:
        return len(self._truth_ids)

    def add_frame(self, truth_ids, truth_positions, hyp_ids, hyp_positions) -> None:
        """One frame in 3D: true ids (N,), positions (N, 3); track ids (K,), positions (K, 3)."""
        distances = distance_matrix_3d(truth_positions, hyp_positions, self.gate_m)  # (N, K)
        self.add_frame_distances(truth_ids, hyp_ids, distances, similarity_from_distance(distances, self.gate_m))

    def add_frame_distances(self, truth_ids, hyp_ids, distances, similarity) -> None:
        """One frame from matrices: distances (N, K) with NaN where no match is allowed, similarity (N, K)."""
        truth_ids = np.asarray(truth_ids, dtype=np.int64).reshape(-1)
        hyp_ids = np.asarray(hyp_ids, dtype=np.int64).reshape(-1)
        shape = (len(truth_ids), len(hyp_ids))
        distances = np.asarray(distances, float).reshape(shape)
        similarity = np.asarray(similarity, float).reshape(shape)
        if len(set(truth_ids.tolist())) != len(truth_ids) or len(set(hyp_ids.tolist())) != len(hyp_ids):
            raise ValueError("ids must be unique within a frame")
        self._acc.update(truth_ids, hyp_ids, distances)
        self._truth_ids.append(truth_ids)
        self._hyp_ids.append(hyp_ids)
        self._similarities.append(similarity)

    def summary(self) -> MotSummary:
        if self.frames == 0:
            raise ValueError("no frames were added")
        values = mm.metrics.create().compute(self._acc, metrics=list(MOTMETRICS_FIELDS), return_dataframe=False)
        hota = self._hota()
        return MotSummary(
            frames=self.frames, gate_m=self.gate_m,
            mota=float(values["mota"]), motp=float(values["motp"]), idf1=float(values["idf1"]),
            id_switches=int(values["num_switches"]), fragmentations=int(values["num_fragmentations"]),
            precision=float(values["precision"]), recall=float(values["recall"]),
            false_positives=int(values["num_false_positives"]), misses=int(values["num_misses"]),
            objects=int(values["num_objects"]), unique_objects=int(values["num_unique_objects"]),
            mostly_tracked=int(values["mostly_tracked"]), mostly_lost=int(values["mostly_lost"]),
            hota=float(np.mean(hota["HOTA"])), deta=float(np.mean(hota["DetA"])), assa=float(np.mean(hota["AssA"])),
        )

    def _hota(self) -> dict:
        """TrackEval's HOTA on this sequence; ids are remapped to 0..n-1 as TrackEval requires."""
        truth_index = {v: i for i, v in enumerate(np.unique(np.concatenate(self._truth_ids)).tolist())}
        hyp_index = {v: i for i, v in enumerate(np.unique(np.concatenate(self._hyp_ids)).tolist())}
        data = {
            "num_gt_dets": int(sum(len(ids) for ids in self._truth_ids)),
            "num_tracker_dets": int(sum(len(ids) for ids in self._hyp_ids)),
            "num_gt_ids": len(truth_index),
            "num_tracker_ids": len(hyp_index),
            "gt_ids": [np.array([truth_index[v] for v in ids.tolist()], dtype=int) for ids in self._truth_ids],
            "tracker_ids": [np.array([hyp_index[v] for v in ids.tolist()], dtype=int) for ids in self._hyp_ids],
            "similarity_scores": self._similarities,
        }
        return HOTA().eval_sequence(data)
