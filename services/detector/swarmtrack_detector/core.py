"""The detector's pure core around the backends: one frame's rows -> its DetectionsMsg (no I/O)."""

from __future__ import annotations

import numpy as np
from swarmtrack_shared import schemas


def to_detections(rows: np.ndarray, disparities: np.ndarray | None = None) -> list[schemas.Detection]:
    """(K, 6) x1, y1, x2, y2, score, class_id [+ (K,) disparity, NaN = none] -> message detections."""
    return [
        schemas.Detection(box=(float(r[0]), float(r[1]), float(r[2]), float(r[3])),
                          score=min(max(float(r[4]), 0.0), 1.0), class_id=int(r[5]),
                          disparity_px=None if disparities is None or not np.isfinite(disparities[i])
                          else float(disparities[i]))
        for i, r in enumerate(rows)
    ]


def detections_message(header: schemas.FrameHeader, left_rows: np.ndarray, right_rows: np.ndarray,
                       disparities: np.ndarray | None, producer: str, detect_ms: float) -> schemas.DetectionsMsg:
    """One stereo frame's detections: left (K, 6) with its measured disparities (K,) or None, right (J, 6)."""
    return schemas.DetectionsMsg(
        **schemas.carried_header(header, producer), width=header.width, height=header.height,
        left=to_detections(left_rows, disparities), right=to_detections(right_rows), detect_ms=detect_ms,
    )
