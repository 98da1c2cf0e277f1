"""Post-processing of the YOLOv6 output layout ``(N, 5 + C)``, in numpy (what any onnxruntime user
does): the detector service's own decode (``swarmtrack_detector.yolo.decode_dense``) and selection
(``swarmtrack_detector.nms.select_detections``: threshold, class-aware NMS, cap), so training
scores a model exactly as the detector will run it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from swarmtrack_detector.backends import DEFAULT_NMS_IOU
from swarmtrack_detector.nms import select_detections
from swarmtrack_detector.yolo import decode_dense


@dataclass(frozen=True)
class Detections:
    boxes_xyxy: np.ndarray  # (K, 4) float32 input pixels
    scores: np.ndarray  # (K,) float32
    classes: np.ndarray  # (K,) int64


def postprocess(
    output: np.ndarray,  # (N, 5 + C) one image: cx, cy, w, h, obj, class scores
    score_threshold: float,
    iou_threshold: float = DEFAULT_NMS_IOU,
    max_candidates: int | None = None,  # the service has no such cap; a speed-up for huge floors
    max_detections: int = 300,
    image_size: tuple[int, int] | None = None,  # (height, width): clip boxes to the real image
) -> Detections:
    """YOLOv6 layout -> class-aware NMS'ed detections with score = obj * class score, best first.
    With ``max_candidates`` only that many best-scored boxes go into NMS."""
    candidates = decode_dense(output, "yolov6", score_threshold)
    boxes, scores, classes = candidates.boxes, candidates.scores, candidates.class_ids
    if max_candidates is not None and scores.size > max_candidates:
        best = np.argsort(-scores, kind="stable")[:max_candidates]
        boxes, scores, classes = boxes[best], scores[best], classes[best]
    if image_size is not None:
        boxes[:, [0, 2]] = boxes[:, [0, 2]].clip(0, image_size[1])
        boxes[:, [1, 3]] = boxes[:, [1, 3]].clip(0, image_size[0])
    rows = select_detections(
        boxes, scores, classes, score_threshold=score_threshold, iou_threshold=iou_threshold,
        max_detections=max_detections,
    )  # (K, 6): x1, y1, x2, y2, score, class
    return Detections(rows[:, :4].copy(), rows[:, 4].copy(), np.rint(rows[:, 5]).astype(np.int64))
