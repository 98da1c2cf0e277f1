"""Monocular mode on real footage: our detector and a 2D view of our tracker on one video.

    python -m swarmtrack_eval.monocular VIDEO.mp4 [--labels V.csv] [--backend classical|onnx \\
        --model PATH] [--class drone|all|bird,airplane] [--max-frames N] [--out annotated.mp4] [--json report.json]

Runs a detector backend of swarmtrack_detector on every frame (``DetectorBackend.detect``, one
image) and feeds the boxes to swarmtrack_tracker's ``Tracker3D`` in pixels. With labels (the
Halmstad drone-dataset CSV beside the video by default, see :mod:`swarmtrack_eval.halmstad`) it
reports detection precision and recall at IoU 0.3 and 0.5 and how well the tracks cover the
labelled target; without, detections and tracks per frame (the bird videos: every detection of
a drone detector there is a false alarm).

Classes count as the API counts them: the tracker votes each track's class from its boxes', and
only the targets' classes (``--class``, drones by default) are scored: a detection of another
class is neither a hit nor a false drone, a track voted another class neither covers a label nor
is a false track (an airliner tracked as an airplane is what a counter-drone user wants). Those
tracks are counted apart (``other_class_tracks_per_frame``) and drawn in grey.

2D adaptation of the tracker: each box centre becomes the point (cx, cy, 0) in pixels with an
isotropic covariance sigma^2 I, sigma = max(min_centre_sigma_px, centre_sigma_frac * sqrt(w h)),
so the z axis carries nothing but that same noise; the tracker's motion parameters are set in
pixels (``PixelTrackingConfig``), its thresholds (ByteTrack stages, 25 lost frames) are the paper's.
A track's box is its filtered centre with the size of the last detection it was matched to.

It lives in the evaluation package, which uses the detector and the tracker as libraries; the
services themselves never import each other.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from swarmtrack_camera.sources import SourceError
from swarmtrack_detector.backends import ClassicalConfig, OnnxConfig, create_backend
from swarmtrack_detector.nms import box_iou
from swarmtrack_shared.schemas import DRONE_CLASS, class_ids, class_name
from swarmtrack_tracker.core import Tracker3D, TrackerConfig, TrackStatus

from .halmstad import load_halmstad_labels
from .mono_video import VideoSource

IOU_THRESHOLDS = (0.3, 0.5)


# ---- numerical core -------------------------------------------------------------------------
def greedy_match(iou: np.ndarray, threshold: float) -> list[tuple[int, int]]:
    """Pairs (row, col) taken in falling IoU order, each row and column once, IoU >= threshold."""
    pairs: list[tuple[int, int]] = []
    if iou.size == 0:
        return pairs
    rows_used, cols_used = set(), set()
    order = np.argsort(-iou, axis=None, kind="stable")
    for flat in order:
        row, col = divmod(int(flat), iou.shape[1])
        if iou[row, col] < threshold:
            break
        if row in rows_used or col in cols_used:
            continue
        rows_used.add(row)
        cols_used.add(col)
        pairs.append((row, col))
    return pairs


@dataclass
class DetectionCounts:
    true_positives: int = 0
    false_positives: int = 0
    false_negatives: int = 0

    @property
    def precision(self) -> float:
        found = self.true_positives + self.false_positives
        return self.true_positives / found if found else float("nan")

    @property
    def recall(self) -> float:
        labelled = self.true_positives + self.false_negatives
        return self.true_positives / labelled if labelled else float("nan")


class DetectionEvaluator:
    """Precision and recall of detections against labelled boxes, per IoU threshold.

    Each label is matched to at most one detection (greedy by IoU): a second detection on the
    same target is a false positive, as in the VOC/COCO protocols.
    """

    def __init__(self, iou_thresholds=IOU_THRESHOLDS) -> None:
        self.counts = {float(t): DetectionCounts() for t in iou_thresholds}

    def add(self, boxes: np.ndarray, labels: np.ndarray) -> None:
        """Detections (K, 4) and labelled boxes (L, 4) of one frame."""
        iou = box_iou(boxes, labels)  # (K, L)
        for threshold, counts in self.counts.items():
            matched = len(greedy_match(iou, threshold))
            counts.true_positives += matched
            counts.false_positives += len(boxes) - matched
            counts.false_negatives += len(labels) - matched


class PixelTrackingConfig(BaseModel):
    """The tracker's motion model in pixels, and the measurement noise of a box centre."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    accel_std_px: float = Field(400.0, gt=0, description="white acceleration std, px/s^2 (camera pans too)")
    init_velocity_std_px: float = Field(150.0, gt=0, description="velocity prior of a new track, px/s")
    centre_sigma_frac: float = Field(0.1, gt=0, description="centre sigma as a fraction of sqrt(w h)")
    min_centre_sigma_px: float = Field(1.0, gt=0)
    # Score thresholds (high, low, new track); None: the paper's 0.6 / 0.1 / 0.7. On real footage
    # the shipped model's true drones mostly score 0.45-0.7, so a new-track threshold of 0.7
    # rarely starts a track there: (0.46, 0.25, 0.55) with a detector threshold of 0.25 tracks the
    # held-out Halmstad videos (docs/cameras.md).
    score_thresholds: tuple[float, float, float] | None = None


def box_measurements(detections: np.ndarray, config: PixelTrackingConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Detections (K, 6) -> tracker points (K, 3) = (cx, cy, 0), covariances (K, 3, 3), scores (K,)."""
    detections = np.asarray(detections, dtype=np.float64).reshape(-1, 6)
    centres = np.stack([(detections[:, 0] + detections[:, 2]) / 2, (detections[:, 1] + detections[:, 3]) / 2,
                        np.zeros(len(detections))], axis=1)  # (K, 3)
    sizes = np.sqrt(np.clip(detections[:, 2] - detections[:, 0], 0, None) * np.clip(detections[:, 3] - detections[:, 1], 0, None))
    sigma = np.maximum(config.min_centre_sigma_px, config.centre_sigma_frac * sizes)  # (K,)
    covariances = (sigma**2)[:, None, None] * np.eye(3)[None]  # (K, 3, 3)
    return centres, covariances, np.clip(detections[:, 4], 0.0, 1.0)


@dataclass(frozen=True)
class TrackBoxes:
    """Live tracks of one frame in pixels. T = number of live tracks."""

    ids: np.ndarray  # (T,) int64
    confirmed: np.ndarray  # (T,) bool: status CONFIRMED (measured this frame or within min_hits)
    predicted: np.ndarray  # (T,) bool: no detection this frame
    boxes: np.ndarray  # (T, 4) filtered centre with the last matched detection's size
    class_ids: np.ndarray  # (T,) int64: the track's class vote (schemas.OBJECT_CLASSES)

    def of_classes(self, classes: tuple[int, ...] | None) -> "TrackBoxes":
        """The tracks voted one of ``classes`` (None: all)."""
        if classes is None:
            return self
        keep = np.isin(self.class_ids, classes)
        return TrackBoxes(self.ids[keep], self.confirmed[keep], self.predicted[keep], self.boxes[keep],
                          self.class_ids[keep])


class PixelTracker:
    """``Tracker3D`` on box centres in pixels (see the module docstring)."""

    def __init__(self, config: PixelTrackingConfig | None = None, tracker_config=None) -> None:
        self.config = config or PixelTrackingConfig()
        base = tracker_config or TrackerConfig()
        # The core's length unit becomes the pixel: its metric bounds (coasting, the report
        # policy's) do not apply, and the gate's scaling of the triangulated points'
        # covariances and the swarm's floor on process noise were tuned in 3D, not for box
        # centres (results/monocular.json was measured without them).
        update = {"accel_std": self.config.accel_std_px, "init_velocity_std": self.config.init_velocity_std_px,
                  "max_coast_distance_m": None, "report_lost_max_std_m": None, "lost_keep_max_std_m": None,
                  "gate_cov_scale": 1.0,
                  "adaptive_accel_min_scale": 1.0, "swarm_accel_quantile": None}
        if self.config.score_thresholds is not None:
            high, low, new = self.config.score_thresholds
            update.update(high_score=high, low_score=low, new_track_score=new)
        self._tracker = Tracker3D(TrackerConfig.model_validate({**base.model_dump(), **update}))
        self._confirmed = TrackStatus.CONFIRMED
        self._size: dict[int, tuple[float, float]] = {}  # id -> (w, h) of its last detection

    def update(self, t: float, detections: np.ndarray) -> TrackBoxes:
        """Advance to time t (s) with one frame's detections (K, 6)."""
        detections = np.asarray(detections, dtype=np.float64).reshape(-1, 6)
        positions, covariances, scores = box_measurements(detections, self.config)
        snapshot = self._tracker.update(t, positions, covariances, scores, detections[:, 5].astype(np.int64))
        boxes = np.zeros((len(snapshot), 4))
        for row, track_id in enumerate(snapshot.ids.tolist()):
            det = int(snapshot.det_index[row])
            if det >= 0:
                self._size[track_id] = (detections[det, 2] - detections[det, 0], detections[det, 3] - detections[det, 1])
            width, height = self._size[track_id]
            cx, cy = snapshot.positions[row, :2]
            boxes[row] = (cx - width / 2, cy - height / 2, cx + width / 2, cy + height / 2)
        live = set(snapshot.ids.tolist())
        self._size = {k: v for k, v in self._size.items() if k in live}
        return TrackBoxes(snapshot.ids.copy(), snapshot.status == self._confirmed, snapshot.predicted.copy(), boxes,
                          snapshot.class_ids.copy())


class TrackEvaluator:
    """How confirmed tracks cover the labelled objects, and how stable their ids are.

    A labelled box is covered when a confirmed track's box overlaps it by IoU >= ``iou``. The
    labels carry no identity, so each label is linked to the previous frame's label it overlaps
    most (IoU >= ``link_iou``; the objects move little in 1/30 s), which follows each object
    through the video; an id switch is a covered frame whose covering id differs from the one
    that last covered the same object. A confirmed track covering no label is a false track.
    """

    def __init__(self, iou: float = 0.3, link_iou: float = 0.1) -> None:
        self.iou, self.link_iou = iou, link_iou
        self.frames = self.labelled = self.covered = self.id_switches = 0
        self.confirmed_tracks = self.false_tracks = 0
        self.ids: set[int] = set()
        self._objects = itertools.count()
        self._previous: tuple[np.ndarray, list[int]] = (np.zeros((0, 4)), [])  # last labels, their objects
        self._last_cover_id: dict[int, int] = {}  # object -> id of the track that last covered it

    def _link(self, labels: np.ndarray) -> list[int]:
        """The object each label of this frame shows (new objects get new numbers)."""
        previous_boxes, previous_objects = self._previous
        objects = [-1] * len(labels)
        for row, col in greedy_match(box_iou(labels, previous_boxes), self.link_iou):
            objects[row] = previous_objects[col]
        objects = [next(self._objects) if o < 0 else o for o in objects]
        self._previous = (labels, objects)
        return objects

    def add(self, tracks: TrackBoxes, labels: np.ndarray | None) -> None:
        """One frame's tracks and its labelled boxes (L, 4), or None for an unlabelled video."""
        ids, boxes = tracks.ids[tracks.confirmed], tracks.boxes[tracks.confirmed]
        self.frames += 1
        self.confirmed_tracks += len(ids)
        self.ids.update(ids.tolist())
        if labels is None:
            return
        objects = self._link(labels)
        pairs = greedy_match(box_iou(boxes, labels), self.iou)
        self.false_tracks += len(ids) - len(pairs)
        self.labelled += len(labels)
        self.covered += len(pairs)
        for track_row, label_row in pairs:
            cover_id, obj = int(ids[track_row]), objects[label_row]
            if self._last_cover_id.get(obj, cover_id) != cover_id:
                self.id_switches += 1
            self._last_cover_id[obj] = cover_id


# ---- running on a video ---------------------------------------------------------------------
@dataclass
class MonocularReport:
    video: str
    backend: str
    frames: int
    labelled_frames: int  # frames whose label has a box
    detections: int
    target_detections: int  # of the scored classes (the detection figures' boxes)
    detect_ms_mean: float
    detection: dict[str, dict[str, float]] = field(default_factory=dict)  # "iou=0.3" -> counts, precision, recall
    tracks: dict[str, float] = field(default_factory=dict)

    @property
    def detections_per_frame(self) -> float:
        return self.detections / self.frames if self.frames else float("nan")

    def to_dict(self) -> dict:
        return {**asdict(self), "detections_per_frame": self.detections_per_frame}

    def table(self) -> str:
        lines = [f"{self.video}: {self.frames} frames ({self.labelled_frames} with a labelled target), "
                 f"backend {self.backend}, {self.detections_per_frame:.2f} detections/frame, "
                 f"{self.detect_ms_mean:.1f} ms/frame"]
        if self.detection:
            lines.append(f"  {'IoU':>5} {'TP':>6} {'FP':>6} {'FN':>6} {'precision':>10} {'recall':>8}")
            for name, row in self.detection.items():
                lines.append(f"  {name[4:]:>5} {row['true_positives']:6.0f} {row['false_positives']:6.0f} "
                             f"{row['false_negatives']:6.0f} {row['precision']:10.3f} {row['recall']:8.3f}")
        t = self.tracks
        line = (f"  tracks ({t['classes']}): {t['distinct_confirmed_ids']:.0f} confirmed id(s), "
                f"{t['confirmed_per_frame']:.2f} confirmed/frame, "
                f"{t['other_class_tracks_per_frame']:.2f} confirmed/frame of other classes")
        if "coverage" in t:
            line += (f", target covered in {t['coverage']:.3f} of labelled frames (IoU >= {t['iou']}), "
                     f"{t['id_switches']:.0f} id switch(es), {t['false_tracks_per_frame']:.2f} false tracks/frame")
        lines.append(line)
        return "\n".join(lines)


def _draw(image: np.ndarray, detections: np.ndarray, tracks: TrackBoxes, labels: np.ndarray,
          classes: tuple[int, ...] | None) -> np.ndarray:
    out = image.copy()

    def rect(box, colour, thickness):
        x1, y1, x2, y2 = (int(round(v)) for v in box)
        cv2.rectangle(out, (x1, y1), (x2, y2), colour, thickness)

    for label in labels:
        rect(label, (0, 200, 0), 1)  # green: labels
    for det in detections:
        rect(det[:4], (0, 220, 255), 1)  # yellow: detections
    for track_id, box, confirmed, class_id in zip(tracks.ids, tracks.boxes, tracks.confirmed, tracks.class_ids):
        if confirmed:
            target = classes is None or class_id in classes
            colour = (0, 0, 255) if target else (160, 160, 160)  # red: targets' tracks; grey: other classes
            text = str(track_id) if target else f"{track_id} {class_name(int(class_id))}"
            rect(box, colour, 2)
            cv2.putText(out, text, (int(box[0]), max(10, int(box[1]) - 3)), cv2.FONT_HERSHEY_SIMPLEX,
                        0.45, colour, 1, cv2.LINE_AA)
    return out


def run_monocular(video: str | Path, backend, labels: list[np.ndarray] | None = None,
                  max_frames: int = 0, annotated_out: str | Path | None = None,
                  tracking: PixelTrackingConfig | None = None, backend_name: str = "",
                  classes: tuple[int, ...] | None = (DRONE_CLASS,)) -> MonocularReport:
    """Detect and track every frame of ``video`` (up to ``max_frames``, 0: all) with ``backend``
    (a swarmtrack_detector DetectorBackend); score against ``labels`` when given (per frame from 0,
    boxes (L, 4), as :func:`swarmtrack_eval.halmstad.load_halmstad_labels` reads them), counting
    the detections and tracks of ``classes`` only (schemas.OBJECT_CLASSES ids; None: every class)."""
    other_tracks = target_detections = 0
    detection_eval = DetectionEvaluator()
    track_eval = TrackEvaluator()
    tracker = PixelTracker(tracking)
    frames = labelled = total_detections = 0
    detect_s = 0.0
    writer = None
    with VideoSource(video) as source:
        fps = source.fps if source.fps > 0 else 30.0
        if annotated_out is not None:
            writer = cv2.VideoWriter(str(annotated_out), cv2.VideoWriter_fourcc(*"mp4v"), fps, source.size)
            if not writer.isOpened():
                raise SourceError(f"cannot write annotated video {annotated_out}")
        try:
            for frame in source:
                if max_frames and frames >= max_frames:
                    break
                started = time.perf_counter()
                detections = np.asarray(backend.detect(frame.image)).reshape(-1, 6)  # (K, 6)
                detect_s += time.perf_counter() - started
                # Frame index / fps, not the container's timestamp: the tracker needs strictly
                # increasing times and some files repeat or omit them.
                tracks = tracker.update(frame.index / fps, detections)
                targets = tracks.of_classes(classes)
                scored = detections if classes is None else detections[np.isin(detections[:, 5], classes)]
                target_detections += len(scored)
                other_tracks += int(tracks.confirmed.sum() - targets.confirmed.sum())
                label_boxes = None  # (L, 4) with labels, L = 0 on a frame without a target
                if labels is not None:
                    label_boxes = labels[frame.index] if frame.index < len(labels) else np.zeros((0, 4))
                    detection_eval.add(scored[:, :4], label_boxes)
                    labelled += bool(len(label_boxes))
                track_eval.add(targets, label_boxes)
                total_detections += len(detections)
                frames += 1
                if writer is not None:
                    writer.write(_draw(frame.image, detections, tracks,
                                       label_boxes if label_boxes is not None else np.zeros((0, 4)), classes))
        finally:
            if writer is not None:
                writer.release()
    track_summary = {"distinct_confirmed_ids": float(len(track_eval.ids)),
                     "confirmed_per_frame": track_eval.confirmed_tracks / frames if frames else float("nan"),
                     "classes": "all" if classes is None else ",".join(class_name(c) for c in classes),
                     "other_class_tracks_per_frame": other_tracks / frames if frames else float("nan")}
    if labels is not None:
        track_summary.update({
            "iou": track_eval.iou,
            "coverage": track_eval.covered / track_eval.labelled if track_eval.labelled else float("nan"),
            "id_switches": float(track_eval.id_switches),
            "false_tracks_per_frame": track_eval.false_tracks / frames if frames else float("nan"),
        })
    detection = {}
    if labels is not None:
        detection = {f"iou={t}": {**asdict(c), "precision": c.precision, "recall": c.recall}
                     for t, c in detection_eval.counts.items()}
    return MonocularReport(video=Path(video).name, backend=backend_name or type(backend).__name__, frames=frames,
                           labelled_frames=labelled, detections=total_detections, target_detections=target_detections,
                           detect_ms_mean=1000 * detect_s / frames if frames else float("nan"),
                           detection=detection, tracks=track_summary)


def parse_classes(text: str) -> tuple[int, ...] | None:
    """``--class``: ``all`` or a comma list of class names -> their ids, sorted (None: every
    class), read as the API reads ``?class=``."""
    return class_ids([text.strip()])


def make_backend(kind: str, model: Path | None = None, score_threshold: float | None = None):
    """A swarmtrack_detector backend: the classical one, the shipped model, or another ONNX model."""
    extra = {} if score_threshold is None else {"score_threshold": score_threshold}
    if kind == "classical":
        return create_backend(ClassicalConfig(**extra))
    if model is None:  # the model shipped with the detector package
        return create_backend(OnnxConfig(**extra))
    return create_backend(OnnxConfig(model_path=model, **extra))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m swarmtrack_eval.monocular", description=__doc__.split("\n\n")[0])
    parser.add_argument("video", type=Path)
    parser.add_argument("--labels", type=Path, help="Halmstad CSV (default: the video's .csv if present)")
    parser.add_argument("--no-labels", action="store_true", help="ignore any label file")
    parser.add_argument("--backend", choices=("classical", "onnx"), default="onnx",
                        help="the shipped ONNX model (default) or the classical OpenCV detector")
    parser.add_argument("--model", type=Path, help="another ONNX model (with --backend onnx)")
    parser.add_argument("--score-threshold", type=float, help="detector score threshold (default: the backend's)")
    parser.add_argument("--track-scores", type=float, nargs=3, metavar=("HIGH", "LOW", "NEW"),
                        help="tracker score thresholds (default: the paper's 0.6 0.1 0.7; on real footage the "
                             "shipped model wants 0.46 0.25 0.55 with --score-threshold 0.25)")
    parser.add_argument("--class", dest="classes", default="drone",
                        help="the classes scored as targets: a name, a comma list or all (default: drone; "
                             "tracks voted another class are counted apart)")
    parser.add_argument("--max-frames", type=int, default=0, help="stop after N frames (0: all)")
    parser.add_argument("--out", type=Path, help="write an annotated MP4 here")
    parser.add_argument("--json", type=Path, help="write the report as JSON here")
    args = parser.parse_args(argv)
    try:
        labels_path = args.labels or (args.video.with_suffix(".csv") if args.video.with_suffix(".csv").is_file() else None)
        labels = None if args.no_labels or labels_path is None else load_halmstad_labels(labels_path)
        backend = make_backend(args.backend, args.model, args.score_threshold)
        try:
            tracking = PixelTrackingConfig(score_thresholds=tuple(args.track_scores) if args.track_scores else None)
            report = run_monocular(args.video, backend, labels, args.max_frames, args.out, tracking=tracking,
                                   backend_name=args.backend, classes=parse_classes(args.classes))
        finally:
            backend.close()
    except (SourceError, ValueError, OSError) as exc:
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return 2
    print(report.table())
    if args.json is not None:
        args.json.write_text(json.dumps(report.to_dict(), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
