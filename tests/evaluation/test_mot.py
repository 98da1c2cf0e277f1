"""The MOT adapters: motmetrics and TrackEval fed by our accumulator, in 2D (MOTChallenge) and 3D."""

import math
from pathlib import Path

import motmetrics as mm
import numpy as np
import pytest

from swarmtrack_eval.mot import MotAccumulator, distance_matrix_3d, similarity_from_distance

MOTCHALLENGE = Path(mm.__file__).parent / "data"  # shipped inside the motmetrics 1.4.0 wheel


def load_motchallenge(path: Path) -> np.ndarray:
    """(R, 6) rows frame, id, x, y, w, h of a MOTChallenge text file."""
    return np.loadtxt(path, delimiter=",", usecols=range(6), ndmin=2)


def iou_xywh(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = a[:, None], b[None]
    w = np.clip(np.minimum(a[..., 0] + a[..., 2], b[..., 0] + b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    h = np.clip(np.minimum(a[..., 1] + a[..., 3], b[..., 1] + b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = w * h
    return inter / (a[..., 2] * a[..., 3] + b[..., 2] * b[..., 3] - inter)


@pytest.mark.parametrize("sequence, idf1, mota, motp, switches", [
    ("TUD-Campus", 0.557659, 0.526462, 0.277201, 7),  # motmetrics' own test_motchallenge_files
    ("TUD-Stadtmitte", 0.644619, 0.564014, 0.345904, 7),
])
def test_motchallenge_sequences_match_motmetrics_reference(sequence, idf1, mota, motp, switches):
    """Our accumulator, fed IoU distances (match at IoU >= 0.5), reproduces motmetrics' published values."""
    gt = load_motchallenge(MOTCHALLENGE / sequence / "gt.txt")
    hyp = load_motchallenge(MOTCHALLENGE / sequence / "test.txt")
    acc = MotAccumulator(gate_m=0.5)
    for frame in np.union1d(gt[:, 0], hyp[:, 0]):
        g, h = gt[gt[:, 0] == frame], hyp[hyp[:, 0] == frame]
        iou = iou_xywh(g[:, 2:6], h[:, 2:6])
        acc.add_frame_distances(g[:, 1], h[:, 1], np.where(iou >= 0.5, 1.0 - iou, np.nan), iou)
    summary = acc.summary()
    assert summary.idf1 == pytest.approx(idf1, abs=1e-6)
    assert summary.mota == pytest.approx(mota, abs=1e-6)
    assert summary.motp == pytest.approx(motp, abs=1e-6)
    assert summary.id_switches == switches
    assert 0.0 < summary.hota < 1.0


def straight_lines(frames: int = 20, n: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """ids (n,), positions (frames, n, 3): drones 1 m apart moving along x."""
    base = np.stack([np.zeros(n), np.arange(n, dtype=float), np.zeros(n)], 1)
    steps = np.arange(frames)[:, None, None] * np.array([0.04, 0.0, 0.0])
    return np.arange(1, n + 1), base[None] + steps


def test_perfect_tracks_score_one():
    """Tracks on the truth with their own ids: MOTA = IDF1 = HOTA = 1, MOTP = 0 m."""
    ids, positions = straight_lines()
    acc = MotAccumulator(0.3)
    for frame in positions:
        acc.add_frame(ids, frame, ids + 100, frame)
    s = acc.summary()
    assert (s.mota, s.idf1, s.id_switches, s.fragmentations, s.misses, s.false_positives) == (1.0, 1.0, 0, 0, 0, 0)
    assert s.motp == pytest.approx(0.0, abs=1e-12)
    assert s.hota == pytest.approx(1.0)


def test_motp_is_a_distance_in_metres_and_hota_follows_the_gate():
    """A constant 10 cm offset: MOTP 0.10 m (not squared); similarity 1 - 0.1/0.3 = 2/3 is matched at
    TrackEval's 13 thresholds 0.05..0.65 of 19, each with DetA = AssA = 1, so HOTA = 13/19."""
    ids, positions = straight_lines()
    acc = MotAccumulator(0.3)
    for frame in positions:
        acc.add_frame(ids, frame, ids, frame + np.array([0.0, 0.0, 0.1]))
    s = acc.summary()
    assert s.motp == pytest.approx(0.1, rel=1e-9)
    assert s.mota == 1.0
    assert s.hota == pytest.approx(13 / 19)


def test_beyond_the_gate_is_a_miss_and_a_false_positive():
    """A track 0.31 m from its drone (gate 0.3) is no match: MOTA = 1 - (FN + FP) / GT = -1."""
    ids, positions = straight_lines(n=1)
    acc = MotAccumulator(0.3)
    for frame in positions:
        acc.add_frame(ids, frame, ids, frame + np.array([0.31, 0.0, 0.0]))
    s = acc.summary()
    assert (s.misses, s.false_positives) == (20, 20)
    assert s.mota == pytest.approx(-1.0)
    assert s.hota == 0.0


def test_identity_switch_halves_idf1_and_association():
    """One drone whose track id changes half way: 1 switch, IDF1 = 0.5, AssA = 0.5, HOTA = sqrt(0.5)."""
    ids, positions = straight_lines(n=1)
    acc = MotAccumulator(0.3)
    for k, frame in enumerate(positions):
        acc.add_frame(ids, frame, [7 if k < 10 else 8], frame)
    s = acc.summary()
    assert s.id_switches == 1
    assert s.idf1 == pytest.approx(0.5)
    assert s.assa == pytest.approx(0.5)
    assert s.hota == pytest.approx(math.sqrt(0.5))
    assert s.mota == pytest.approx(1 - 1 / 20)


def test_gap_in_a_track_is_a_fragmentation_not_a_switch():
    ids, positions = straight_lines(n=1)
    acc = MotAccumulator(0.3)
    for k, frame in enumerate(positions):
        acc.add_frame(ids, frame, [] if k in (8, 9) else [5], frame[:0] if k in (8, 9) else frame)
    s = acc.summary()
    assert (s.fragmentations, s.id_switches, s.misses) == (1, 0, 2)


def test_distance_and_similarity_helpers():
    """Distances are Euclidean in metres with NaN past the gate; similarity is 1 - d / gate, 0 past it."""
    d = distance_matrix_3d(np.array([[0.0, 0, 0]]), np.array([[0.3, 0.4, 0.0], [0.1, 0.0, 0.0]]), gate_m=0.3)
    assert np.isnan(d[0, 0]) and d[0, 1] == pytest.approx(0.1)
    assert similarity_from_distance(d, 0.3)[0].tolist() == pytest.approx([0.0, 2 / 3])


def test_rejects_bad_input():
    with pytest.raises(ValueError, match="gate_m"):
        MotAccumulator(0.0)
    acc = MotAccumulator(0.3)
    with pytest.raises(ValueError, match="unique"):
        acc.add_frame([1, 1], np.zeros((2, 3)), [], np.zeros((0, 3)))
    with pytest.raises(ValueError, match="no frames"):
        acc.summary()
