"""Per-video audit of a detector on a YOLO folder of video frames, and of the folder's labels.

Frames of one video are named ``<video>_<frame number>`` (the Halmstad converter's names). For each
video: AP@0.3 and AP@0.5, precision and recall at the score threshold (IoU 0.3), the median ratio
of a matched detection's width and height to its label's, and two checks of the labels that need
no model:

- label size jumps: the share of consecutive labelled frames whose boxes, centre-aligned, overlap
  by IoU < 0.7 (a drone does not change size that fast 0.1 s apart; labels drawn by hand do);
- object share: how much of its label box the object fills. On plain backgrounds only (the rim
  around the box is nearly uniform), the object is the pixels that differ from the rim's median
  grey level by more than ``contrast``; the share is their bounding box's area over the label's.
  Crude (faint propeller tips do not count), but it tells a tight label (0.3-0.5) from a loose one.

``--montage`` writes crops of chosen videos with labels (green) and detections (red).

CLI: ``python -m swarmtrack_train.audit --model services/detector/swarmtrack_detector/models/drone_yolo6s.onnx
--data /tmp/halmstad_yolo/val --montage /tmp/audit.jpg --montage-videos V_DRONE_011 V_DRONE_012``
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import cv2
import numpy as np
from swarmtrack_detector.nms import box_iou

from .datasets import YoloFolder
from .evaluate import (
    MATCH_IOU,
    ServiceDetector,
    coco_average_precision,
    match_detections,
    precision_recall_at,
    predict_folder,
)
from .postprocess import Detections

VIDEO_FRAME = re.compile(r"^(?P<video>.+)_(?P<frame>\d+)$")
SIZE_JUMP_IOU = 0.7


def video_of(path: str | Path) -> tuple[str, int]:
    """'V_DRONE_011_00042.jpg' -> ('V_DRONE_011', 42); a name without a frame number is its own video."""
    stem = Path(path).stem
    match = VIDEO_FRAME.match(stem)
    return (match["video"], int(match["frame"])) if match else (stem, 0)


def centre_aligned_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two xyxy boxes moved onto one centre: how alike their sizes are, whatever their places."""
    wa, ha, wb, hb = a[2] - a[0], a[3] - a[1], b[2] - b[0], b[3] - b[1]
    inter = min(wa, wb) * min(ha, hb)
    return float(inter / (wa * ha + wb * hb - inter))


def label_size_jumps(boxes: list[np.ndarray]) -> float:
    """Share of consecutive single-box frames (in frame order) whose label sizes jump; NaN if none."""
    pairs = [(a, b) for a, b in zip(boxes, boxes[1:]) if len(a) == 1 and len(b) == 1]
    if not pairs:
        return float("nan")
    return float(np.mean([centre_aligned_iou(a[0], b[0]) < SIZE_JUMP_IOU for a, b in pairs]))


def object_share(gray: np.ndarray, box: np.ndarray, contrast: float = 30.0, max_rim_std: float = 12.0) -> float | None:
    """Area of the object's bounding box over the label box's; None on a cluttered background or
    when no object stands out. ``gray``: (H, W) image; ``box``: xyxy label in its pixels."""
    x0, y0, x1, y1 = (float(v) for v in box)
    w, h = x1 - x0, y1 - y0
    if w <= 0 or h <= 0:
        return None
    # The rim: a quarter of the box size around it (clipped to the image), background if all is well.
    rx0, ry0 = int(max(x0 - w / 4, 0)), int(max(y0 - h / 4, 0))
    rx1, ry1 = int(min(x1 + w / 4, gray.shape[1])), int(min(y1 + h / 4, gray.shape[0]))
    crop = gray[ry0:ry1, rx0:rx1].astype(np.float32)
    if crop.shape[0] < 3 or crop.shape[1] < 3:
        return None
    rim = np.concatenate([crop[0], crop[-1], crop[:, 0], crop[:, -1]])
    if rim.std() > max_rim_std:
        return None
    ys, xs = np.nonzero(np.abs(crop - np.median(rim)) > contrast)
    if len(xs) < 4:
        return None
    return float((xs.max() - xs.min() + 1) * (ys.max() - ys.min() + 1) / (w * h))


def size_ratios(dets: Detections, truth: np.ndarray, threshold: float) -> list[tuple[float, float]]:
    """(width, height) of the best-overlapping detection >= threshold over its label's, per label
    matched at IoU >= MATCH_IOU."""
    boxes = dets.boxes_xyxy[dets.scores >= threshold]
    if not len(boxes) or not len(truth):
        return []
    ious = box_iou(boxes, truth)  # (D, M)
    out = []
    for j, label in enumerate(truth):
        best = int(ious[:, j].argmax())
        if ious[best, j] >= MATCH_IOU:
            found = boxes[best]
            out.append(((found[2] - found[0]) / (label[2] - label[0]), (found[3] - found[1]) / (label[3] - label[1])))
    return out


def audit_videos(folder: YoloFolder, detections: list[Detections], truths: list, threshold: float,
                 sample_every: int = 3) -> list[dict]:
    """One row per video (detections and truths in the folder's order); object share on every
    ``sample_every``-th frame (it reads the image)."""
    by_video: dict[str, list[tuple[int, int]]] = {}
    for index, item in enumerate(folder.items):
        video, frame = video_of(item.path)
        by_video.setdefault(video, []).append((frame, index))
    rows = []
    for video, frames in sorted(by_video.items()):
        indices = [index for _, index in sorted(frames)]
        dets, gts = [detections[i] for i in indices], [truths[i] for i in indices]
        ap = coco_average_precision(dets, gts, (MATCH_IOU, 0.5))
        scores, tp, n_truth = match_detections(dets, gts, MATCH_IOU)
        precision, recall = precision_recall_at(scores, tp, n_truth, threshold)
        ratios = np.array([r for d, t in zip(dets, gts) for r in size_ratios(d, t.boxes_xyxy, threshold)]).reshape(-1, 2)
        shares = []
        for i in indices[::sample_every]:
            if len(truths[i].boxes_xyxy) == 1:
                gray = cv2.cvtColor(folder.load(i), cv2.COLOR_BGR2GRAY)
                share = object_share(gray, truths[i].boxes_xyxy[0])
                if share is not None:
                    shares.append(share)
        rows.append({
            "video": video, "frames": len(indices), "objects": n_truth, "ap30": ap[MATCH_IOU], "ap50": ap[0.5],
            "precision": precision, "recall": recall,
            "width_ratio": float(np.median(ratios[:, 0])) if len(ratios) else float("nan"),
            "height_ratio": float(np.median(ratios[:, 1])) if len(ratios) else float("nan"),
            "label_size_jumps": label_size_jumps([t.boxes_xyxy for t in gts]),
            "object_share": float(np.median(shares)) if shares else float("nan"),
            "object_share_frames": len(shares),
        })
    return rows


def markdown_table(rows: list[dict]) -> str:
    header = ("video", "AP@0.3", "AP@0.5", "precision", "recall", "detection/label width", "height",
              "label size jumps", "object share of label box")
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for r in rows:
        values = (r["ap30"], r["ap50"], r["precision"], r["recall"], r["width_ratio"], r["height_ratio"],
                  r["label_size_jumps"], r["object_share"])
        lines.append(f"| {r['video']} | " + " | ".join(f"{v:.2f}" for v in values) + " |")
    return "\n".join(lines)


def montage(folder: YoloFolder, detections: list[Detections], videos: list[str], threshold: float,
            per_video: int = 6, tile: int = 200) -> np.ndarray:
    """(len(videos) * tile, per_video * tile, 3) BGR: crops 2.5 label sizes wide around the first
    label of evenly spaced frames, nearest-neighbour enlarged; label green, detections red."""
    rows = []
    for video in videos:
        indices = sorted((frame, i) for i, item in enumerate(folder.items)
                         for name, frame in [video_of(item.path)] if name == video and len(item.boxes_xyxy))
        if not indices:
            raise ValueError(f"no labelled frame of video {video!r} in {folder.source}")
        picks = [indices[k][1] for k in np.linspace(0, len(indices) - 1, per_video).round().astype(int)]
        crops = []
        for i in picks:
            image, label = folder.load(i), folder.items[i].boxes_xyxy[0]
            cv2.rectangle(image, tuple(int(v) for v in label[:2]), tuple(int(v) for v in label[2:]), (0, 255, 0), 1)
            dets = detections[i]
            for box in dets.boxes_xyxy[dets.scores >= threshold]:
                cv2.rectangle(image, tuple(int(v) for v in box[:2]), tuple(int(v) for v in box[2:]), (0, 0, 255), 1)
            cx, cy = (label[0] + label[2]) / 2, (label[1] + label[3]) / 2
            half = max(label[2] - label[0], label[3] - label[1]) * 1.25
            x0, y0 = int(max(cx - half, 0)), int(max(cy - half, 0))
            x1, y1 = int(min(cx + half, image.shape[1])), int(min(cy + half, image.shape[0]))
            crops.append(cv2.resize(image[y0:y1, x0:x1], (tile, tile), interpolation=cv2.INTER_NEAREST))
        rows.append(np.hstack(crops))
    return np.vstack(rows)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Per-video audit of a detector and of a folder's labels.")
    parser.add_argument("--model", type=Path, required=True, help="an ONNX model (its manifest gives the threshold)")
    parser.add_argument("--data", type=Path, required=True, help="YOLO folder of <video>_<frame> images")
    parser.add_argument("--threshold", type=float, default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--montage", type=Path, default=None, help="write label/detection crops here (.jpg/.png)")
    parser.add_argument("--montage-videos", nargs="+", default=[])
    args = parser.parse_args(argv)
    if args.montage and not args.montage_videos:
        parser.error("--montage needs --montage-videos")
    detector = ServiceDetector(args.model, args.threads)  # the service's backend, NMS and score floor
    if args.threshold is None:
        if detector.manifest.score_threshold is None:
            parser.error("--threshold is needed: the model has no manifest with a score_threshold beside it")
        args.threshold = detector.manifest.score_threshold
    folder = YoloFolder(args.data)
    detections, truths = predict_folder(detector, folder)
    rows = audit_videos(folder, detections, truths, args.threshold)
    print(f"{args.model.name} at score threshold {args.threshold}, IoU {MATCH_IOU}, NMS {detector.nms_iou}, {args.data}")
    print(markdown_table(rows))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    if args.montage:
        if not cv2.imwrite(str(args.montage), montage(folder, detections, args.montage_videos, args.threshold)):
            raise OSError(f"cannot write {args.montage}")
        print(f"montage: {args.montage} (label green, detections red)")


if __name__ == "__main__":
    main()
