"""Non-maximum suppression and the final selection of detections.

All boxes are xyxy in pixels. The detection row format used by every backend is
``(x1, y1, x2, y2, score, class_id)`` as float32, shape (K, 6).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

DETECTION_COLUMNS = 6


def empty_detections() -> np.ndarray:
    return np.zeros((0, DETECTION_COLUMNS), dtype=np.float32)


def box_area(boxes: np.ndarray) -> np.ndarray:
    """(N, 4) xyxy -> (N,) areas; degenerate (inverted) boxes count as zero."""
    # np.maximum, not np.clip: the same numbers at a fraction of the call overhead.
    widths = np.maximum(boxes[:, 2] - boxes[:, 0], 0.0)
    heights = np.maximum(boxes[:, 3] - boxes[:, 1], 0.0)
    return widths * heights


def box_intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise intersection areas: boxes (N, 4) and (M, 4) xyxy -> (N, M) float64."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)  # (N, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)  # (M, 4)
    inter_w = np.maximum(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0.0)
    inter_h = np.maximum(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0.0)
    return inter_w * inter_h


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU: boxes (N, 4) and (M, 4) xyxy -> (N, M) float64.

    The project's one box IoU (detector NMS, evaluation, training metrics all use it). Degenerate
    boxes have zero area; a zero union (two empty boxes) gives IoU 0, so they never match.
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)  # (N, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)  # (M, 4)
    intersection = box_intersection(a, b)  # (N, M)
    union = box_area(a)[:, None] + box_area(b)[None, :] - intersection
    return np.divide(intersection, union, out=np.zeros_like(intersection), where=union > 0)


def iou_one_to_many(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one box (4,) against (N, 4) boxes -> (N,)."""
    return box_iou(box, boxes)[0]


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float = 0.5) -> np.ndarray:
    """Greedy NMS: keep the best box, drop the rest that overlap it by IoU > threshold, repeat.

    boxes (N, 4) xyxy, scores (N,) -> kept indices (K,) int64, sorted by score descending.
    Class-agnostic; see :func:`batched_nms` for per-class suppression.
    """
    if not 0.0 <= iou_threshold <= 1.0:
        raise ValueError(f"iou_threshold must be in [0, 1], got {iou_threshold}")
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)  # (N, 4)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)  # (N,)
    if boxes.shape[0] != scores.shape[0]:
        raise ValueError(f"{boxes.shape[0]} boxes but {scores.shape[0]} scores")
    if boxes.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    if np.any(scores < 0):
        raise ValueError("scores must be >= 0")
    # OpenCV's C++ greedy NMS: the same rule (suppress IoU > threshold; equal scores keep their
    # input order, a stable sort) and the same kept boxes as a NumPy loop, which took 10+ ms for
    # the few hundred candidates of a 30-drone frame against well under 1 ms here. It keeps only
    # scores above its threshold (>= 0), so a zero score becomes the smallest positive float32.
    ranked = np.maximum(scores, np.finfo(np.float32).smallest_subnormal)
    xywh = np.concatenate([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]], axis=1)  # (N, 4)
    keep = cv2.dnn.NMSBoxes(xywh.tolist(), ranked.tolist(), 0.0, float(iou_threshold))
    return np.asarray(keep, dtype=np.int64).reshape(-1)


def batched_nms(boxes: np.ndarray, scores: np.ndarray, class_ids: np.ndarray, iou_threshold: float = 0.5) -> np.ndarray:
    """Per-class NMS in one pass: boxes of different classes never suppress each other.

    Shifts each class's boxes by a class-dependent offset larger than any coordinate, so
    boxes of different classes cannot overlap, then runs plain :func:`nms`.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)  # (N, 4)
    if boxes.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    span = float(np.max(np.abs(boxes))) * 2.0 + 1.0
    offsets = np.asarray(class_ids, dtype=np.float64).reshape(-1, 1) * span  # (N, 1)
    return nms(boxes + offsets, scores, iou_threshold)


# A loose box drawn around an object is about twice the tight one's area (the Halmstad labels:
# 1.5-2.5); a part of a larger object (a close drone's rotor, a helicopter's skid) is smaller
# than that, and folding a part into its object's box shrinks the box (close-range scenes).
NESTED_MAX_AREA_RATIO = 2.5


def merge_nested(rows: np.ndarray, min_overlap: float, class_agnostic: bool = False,
                 max_area_ratio: float = NESTED_MAX_AREA_RATIO) -> np.ndarray:
    """Fold boxes nested in a better-scoring one into it: (K, 6) score-sorted rows -> fewer rows.

    A model trained on loosely drawn boxes answers one object with a tight box and a looser one
    around it, whose IoU (often 0.4-0.5) survives NMS: one object, two detections. Here a box
    whose intersection with a better-scoring box of its class covers ``min_overlap`` of the
    smaller of the two, the larger at most ``max_area_ratio`` times the smaller's area, is folded
    into that box: the kept box takes the score-weighted mean of their corners and keeps its own
    score and class. Two drones one behind the other rarely nest that deeply at so alike a size,
    and the tracker's 3D gate, not this, keeps them apart.
    """
    if not 0.0 < min_overlap <= 1.0:
        raise ValueError(f"min_overlap must be in (0, 1], got {min_overlap}")
    if rows.shape[0] < 2:
        return rows
    boxes = rows[:, :4].astype(np.float64)
    intersection = box_intersection(boxes, boxes)
    area = box_area(boxes)
    smaller, larger = np.minimum(area[:, None], area[None, :]), np.maximum(area[:, None], area[None, :])
    nested = (intersection > 0) & (intersection >= min_overlap * smaller) & (larger <= max_area_ratio * smaller)
    if not class_agnostic:
        nested &= rows[:, None, 5] == rows[None, :, 5]
    nested = np.triu(nested, 1)  # row i before row j: i scores at least as high
    if not nested.any():
        return rows
    merged, keep = rows.copy(), np.ones(rows.shape[0], dtype=bool)
    for head in np.flatnonzero(nested.any(axis=1)):
        if not keep[head]:
            continue  # folded into a better box already; what nests in it stays for that box's peers
        members = np.flatnonzero(nested[head] & keep)
        if members.size == 0:
            continue
        keep[members] = False
        group = np.concatenate([[head], members])
        weights = rows[group, 4].astype(np.float64)
        merged[head, :4] = (boxes[group] * weights[:, None]).sum(axis=0) / max(weights.sum(), 1e-12)
    return merged[keep]


def select_detections(
    boxes: np.ndarray,
    scores: np.ndarray,
    class_ids: np.ndarray,
    *,
    score_threshold: float,
    iou_threshold: float,
    class_filter: Sequence[int] | None = None,
    max_detections: int | None = None,
    class_agnostic: bool = False,
    apply_nms: bool = True,
    nested_overlap: float | None = None,
) -> np.ndarray:
    """Threshold, filter by class, suppress and cap candidates -> (K, 6) float32, score desc.

    boxes (N, 4) xyxy, scores (N,), class_ids (N,). ``apply_nms=False`` is for models that
    already ran NMS inside the graph (end-to-end exports): the rest of the selection still runs.
    ``nested_overlap``: after NMS, :func:`merge_nested` at that overlap (None: not).
    """
    boxes = np.asarray(boxes, dtype=np.float32).reshape(-1, 4)
    scores = np.asarray(scores, dtype=np.float32).reshape(-1)
    class_ids = np.asarray(class_ids).reshape(-1)
    mask = scores >= score_threshold
    if class_filter is not None:
        mask &= np.isin(class_ids, np.asarray(list(class_filter)))
    boxes, scores, class_ids = boxes[mask], scores[mask], class_ids[mask]
    if boxes.shape[0] == 0:
        return empty_detections()
    if not apply_nms:
        keep = np.argsort(-scores, kind="stable")
    elif class_agnostic:
        keep = nms(boxes, scores, iou_threshold)
    else:
        keep = batched_nms(boxes, scores, class_ids, iou_threshold)
    if max_detections is not None:  # before the merge, which then costs at most max_detections^2
        keep = keep[:max_detections]
    detections = np.empty((keep.size, DETECTION_COLUMNS), dtype=np.float32)
    detections[:, 0:4] = boxes[keep]
    detections[:, 4] = scores[keep]
    detections[:, 5] = class_ids[keep]
    return detections if nested_overlap is None else merge_nested(detections, nested_overlap, class_agnostic)
