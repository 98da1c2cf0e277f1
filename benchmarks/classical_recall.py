"""How many drones the classical detector finds, per background type, for detector settings.

Renders members of the scenario family (swarmtrack_eval.family), runs the classical detector on
the left view of every n-th frame with each setting given (JSON overrides of ClassicalConfig)
and prints, per background type and setting:

- found: the share of wholly visible drones (>= 80 %) matched one-to-one at IoU >= 0.5 by a box
  scored >= 0.6 (the tracker's first stage);
- false boxes: boxes >= 0.6 overlapping no drone on screen (IoU < 0.3 with every one);
- ms / image: the detector's median time per image (one OpenCV thread), this machine.

    .venv/bin/python benchmarks/classical_recall.py --members 2:0-7 3:0-7 4:0-7 \\
        --settings '{"split_rounds": 1, "min_region_fraction": 0.2, "split_min_area_ratio": 0}' '{}'

Tune on family seeds 2-4, report on others (seed 1 is the evaluation's reporting split).
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict

import numpy as np
from scipy.optimize import linear_sum_assignment

from family_frames import member_frames, parse_members  # benchmarks/family_frames.py

FOUND_IOU, FALSE_IOU, FIRST_STAGE_SCORE, WHOLE = 0.5, 0.3, 0.6, 0.8


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 4) and (M, 4) xyxy boxes -> (N, M) IoU."""
    x0, y0 = np.maximum(a[:, None, 0], b[None, :, 0]), np.maximum(a[:, None, 1], b[None, :, 1])
    x1, y1 = np.minimum(a[:, None, 2], b[None, :, 2]), np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / (area_a[:, None] + area_b[None, :] - inter)


def measure(members: list[tuple[int, int]], settings: list[dict], frames: int, step: int) -> dict:
    """{(background, setting index): {"found", "whole", "false", "ms": [...]}}"""
    import cv2

    from swarmtrack_detector.backends import create_backend

    cv2.setNumThreads(1)
    detectors = [create_backend({"type": "classical", **s}) for s in settings]
    totals: dict = defaultdict(lambda: {"found": 0, "whole": 0, "false": 0, "ms": []})
    for doc, frame in member_frames(members, frames, step):
        on_screen = np.all(np.isfinite(frame.boxes_left), axis=1)
        truth = frame.boxes_left[on_screen]  # (N, 4)
        whole = frame.visible_left[on_screen] >= WHOLE  # (N,)
        for k, detector in enumerate(detectors):
            started = time.perf_counter()
            dets = detector.detect_image(frame.left)
            elapsed_ms = (time.perf_counter() - started) * 1e3
            boxes = dets[dets[:, 4] >= FIRST_STAGE_SCORE, :4]  # (M, 4)
            found, false = np.zeros(len(truth), bool), len(boxes)
            if len(truth) and len(boxes):
                overlap = iou_matrix(truth, boxes)  # (N, M)
                rows, cols = linear_sum_assignment(-overlap)
                found[rows[overlap[rows, cols] >= FOUND_IOU]] = True
                false = int((overlap.max(axis=0) < FALSE_IOU).sum())
            cell = totals[(doc["background"]["type"], k)]
            cell["found"] += int(found[whole].sum())
            cell["whole"] += int(whole.sum())
            cell["false"] += false
            cell["ms"].append(elapsed_ms)
    return totals


def table(totals: dict, settings: list[dict]) -> str:
    lines = ["| background | settings | drones | found | false boxes | ms / image |", "|---|---|---|---|---|---|"]
    backgrounds = sorted({background for background, _ in totals})
    for background in [*backgrounds, "all"]:
        for k, setting in enumerate(settings):
            cells = [totals[(b, k)] for b in backgrounds] if background == "all" else [totals[(background, k)]]
            whole = sum(c["whole"] for c in cells)
            found = sum(c["found"] for c in cells)
            false = sum(c["false"] for c in cells)
            ms = float(np.median(np.concatenate([c["ms"] for c in cells])))
            lines.append(f"| {background} | `{json.dumps(setting)}` | {whole} | {found / max(whole, 1):.3f} "
                         f"| {false} | {ms:.1f} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--members", nargs="+", required=True, help="FAMILY_SEED:INDEX or FAMILY_SEED:FIRST-LAST")
    parser.add_argument("--settings", nargs="+", default=["{}"], help="JSON ClassicalConfig overrides")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--step", type=int, default=10, help="every n-th frame")
    args = parser.parse_args(argv)
    settings = [json.loads(s) for s in args.settings]
    print(table(measure(parse_members(args.members), settings, args.frames, args.step), settings))


if __name__ == "__main__":
    main()
