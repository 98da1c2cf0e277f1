"""Decoding of the YOLOv6 output layout and NMS, in numpy (what any onnxruntime user does)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Detections:
    boxes_xyxy: np.ndarray  # (K, 4) float32 input pixels
    scores: np.ndarray  # (K,) float32
    classes: np.ndarray  # (K,) int64


def nms(boxes_xyxy: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Greedy NMS -> indices kept, by descending score."""
    order = np.argsort(-scores, kind="stable")
    x1, y1, x2, y2 = boxes_xyxy.T
    areas = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    keep = []
    while order.size:
        best, rest = order[0], order[1:]
        keep.append(best)
        inter = np.clip(np.minimum(x2[best], x2[rest]) - np.maximum(x1[best], x1[rest]), 0, None) * np.clip(
            np.minimum(y2[best], y2[rest]) - np.maximum(y1[best], y1[rest]), 0, None
        )
        iou = inter / (areas[best] + areas[rest] - inter + 1e-9)
        order = rest[iou <= iou_threshold]
    return np.asarray(keep, dtype=np.int64)


def postprocess(
    output: np.ndarray,  # (N, 5 + C) one image: cx, cy, w, h, obj, class scores
    score_threshold: float,
    iou_threshold: float = 0.45,
    max_candidates: int = 1000,
    max_detections: int = 300,
    image_size: tuple[int, int] | None = None,  # (height, width): clip boxes to the real image
) -> Detections:
    """YOLOv6 layout -> class-aware NMS'ed detections with score = obj * class score."""
    class_scores = output[:, 5:] * output[:, 4:5]
    classes = class_scores.argmax(1)
    scores = class_scores[np.arange(len(output)), classes]
    candidates = np.flatnonzero(scores >= score_threshold)
    if candidates.size > max_candidates:
        candidates = candidates[np.argsort(-scores[candidates])[:max_candidates]]
    cx, cy, w, h = output[candidates, :4].T
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    if image_size is not None:
        boxes[:, [0, 2]] = boxes[:, [0, 2]].clip(0, image_size[1])
        boxes[:, [1, 3]] = boxes[:, [1, 3]].clip(0, image_size[0])
    scores, classes = scores[candidates], classes[candidates]
    # Offsetting boxes by class keeps NMS from suppressing across classes in one pass.
    offset = classes[:, None] * (float(boxes.max(initial=0)) + 1.0)
    keep = nms(boxes + offset, scores, iou_threshold)[:max_detections]
    return Detections(boxes[keep].astype(np.float32), scores[keep].astype(np.float32), classes[keep].astype(np.int64))
