"""Evaluation on YOLO folders: COCO AP (pycocotools) at chosen IoUs, precision/recall at a score
threshold, and detections per frame on frames without targets (hard negatives such as birds).

An ONNX model is scored through the detector service's own backend (:class:`ServiceDetector`:
``swarmtrack_detector.backends.create_backend(OnnxConfig(...))`` and its ``detect``), so its
preprocessing, decode, NMS (the manifest's ``nms_iou``) and score floor (the service's 0.1) are the
ones the service runs; a torch model (validation during training) goes through the same decode and
selection functions at the same NMS. Frames run at their native resolution, padded to a multiple
of 16, unless ``--resize letterbox`` asks for the service's letterbox mode.

CLI:
``python -m swarmtrack_train.evaluate --model services/detector/swarmtrack_detector/models/drone_yolo6s.onnx --data /tmp/halmstad_yolo/val
  --negatives /tmp/halmstad_yolo/val_birds --threshold 0.3``
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from swarmtrack_detector.backends import DEFAULT_NMS_IOU, OnnxConfig, create_backend
from swarmtrack_detector.nms import box_iou
from tqdm import tqdm

from .checkpoint import load_checkpoint
from .datasets import YoloFolder, to_model_input
from .model import INPUT_MULTIPLE, DroneYolo, ExportModel
from .postprocess import Detections, postprocess

MATCH_IOU = 0.3  # the paper's mAP threshold; also the IoU at which precision/recall are quoted
# The detector service's score floor (OnnxConfig's default): nothing below it leaves the service,
# so AP is integrated over what it publishes; the ByteTrack low-score stage feeds on 0.1-0.5.
SERVICE_SCORE_FLOOR = OnnxConfig().score_threshold


def rows_to_detections(rows: np.ndarray) -> Detections:
    """The service's (K, 6) rows ``x1, y1, x2, y2, score, class`` -> :class:`Detections`."""
    return Detections(rows[:, :4].astype(np.float32, copy=True), rows[:, 4].astype(np.float32, copy=True),
                      np.rint(rows[:, 5]).astype(np.int64))


class ServiceDetector:
    """An ONNX model exactly as the detector service runs it: its backend, built from an
    ``OnnxConfig`` (CPU), with the service's score floor and the NMS overlap of the model's
    manifest unless ``nms_iou`` is given. ``detect(image_bgr) -> Detections``."""

    def __init__(self, path: str | Path, threads: int = 2, nms_iou: float | None = None,
                 resize: str = "auto", manifest_path: str | Path | None = None,
                 score_floor: float = SERVICE_SCORE_FLOOR):
        self.backend = create_backend(OnnxConfig(
            model_path=Path(path), manifest_path=Path(manifest_path) if manifest_path else None,
            execution_provider="cpu", intra_op_threads=threads, iou_threshold=nms_iou, resize=resize,
            score_threshold=score_floor,
        ))
        self.nms_iou = self.backend.nms_iou
        self.score_floor = score_floor
        self.manifest = self.backend.manifest

    def detect(self, image_bgr: np.ndarray) -> Detections:
        return rows_to_detections(self.backend.detect(image_bgr))

    def close(self) -> None:
        self.backend.close()


class OnnxPredictor:
    """BGR frames -> raw (B, N, 5 + C) through onnxruntime on the CPU, no post-processing (speed
    checks and the torch-vs-onnx comparison; scoring goes through :class:`ServiceDetector`)."""

    def __init__(self, path: str | Path, threads: int = 2):
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        self.input_name = self.session.get_inputs()[0].name

    def __call__(self, images_bgr: list[np.ndarray]) -> np.ndarray:
        return self.session.run(None, {self.input_name: to_model_input(images_bgr, INPUT_MULTIPLE)})[0]


class TorchPredictor:
    """A torch model (validation during training) with the service's decode and selection
    (``postprocess``) at the service's NMS overlap and score floor: ``detect(image) -> Detections``."""

    def __init__(self, model: DroneYolo, nms_iou: float = DEFAULT_NMS_IOU, score_floor: float = SERVICE_SCORE_FLOOR):
        self.model = ExportModel(model).eval()
        self.nms_iou = nms_iou
        self.score_floor = score_floor

    @torch.no_grad()
    def __call__(self, images_bgr: list[np.ndarray]) -> np.ndarray:
        return self.model(torch.from_numpy(to_model_input(images_bgr, INPUT_MULTIPLE))).numpy()

    def detect(self, image_bgr: np.ndarray) -> Detections:
        return postprocess(self([image_bgr])[0], self.score_floor, self.nms_iou, image_size=image_bgr.shape[:2])


@dataclass(frozen=True)
class GroundTruth:
    boxes_xyxy: np.ndarray  # (M, 4)
    classes: np.ndarray  # (M,)


def predict_folder(
    predictor,
    folder: YoloFolder,
    indices: list[int] | None = None,
    progress: bool = True,
) -> tuple[list[Detections], list[GroundTruth]]:
    """Run ``predictor.detect`` on every (or the chosen) image, one at a time."""
    detections, truths = [], []
    indices = range(len(folder)) if indices is None else indices
    for index in tqdm(indices, desc="eval", unit="img", disable=not progress, mininterval=5):
        detections.append(predictor.detect(folder.load(index)))
        item = folder.items[index]
        truths.append(GroundTruth(item.boxes_xyxy, item.classes))
    return detections, truths


def coco_average_precision(
    detections: list[Detections], truths: list[GroundTruth], iou_thresholds: tuple[float, ...]
) -> dict[float, float]:
    """COCO-style AP (101-point, all areas, up to 100 detections per image), averaged over
    classes, for each IoU threshold; pycocotools does the matching and integration."""
    return coco_ap(detections, truths, iou_thresholds)[0]


def coco_ap_by_class(
    detections: list[Detections], truths: list[GroundTruth], iou_thresholds: tuple[float, ...]
) -> dict[int, dict[float, float]]:
    """The same AP per class id that has ground truth: {class: {iou: AP}}."""
    return coco_ap(detections, truths, iou_thresholds)[1]


def coco_ap(
    detections: list[Detections], truths: list[GroundTruth], iou_thresholds: tuple[float, ...]
) -> tuple[dict[float, float], dict[int, dict[float, float]]]:
    """Both from one pycocotools run: ({iou: AP averaged over classes}, {class: {iou: AP}})."""
    present = sorted({int(c) for t in truths for c in t.classes})
    precision = _coco_precision(detections, truths, iou_thresholds)
    if not isinstance(precision, np.ndarray):  # nan (no ground truth) or 0.0 (no detection)
        return ({t: precision for t in iou_thresholds}, {c: {t: precision for t in iou_thresholds} for c in present})

    def ap(values: np.ndarray) -> float:  # -1 marks a class without ground truth
        return float(values[values > -1].mean()) if (values > -1).any() else float("nan")

    columns = sorted(set(present) | {0})
    averaged = {t: ap(precision[i, :, :, 0, -1]) for i, t in enumerate(iou_thresholds)}
    by_class = {c: {t: ap(precision[i, :, columns.index(c), 0, -1]) for i, t in enumerate(iou_thresholds)}
                for c in present}
    return averaged, by_class


def _coco_precision(
    detections: list[Detections], truths: list[GroundTruth], iou_thresholds: tuple[float, ...]
) -> np.ndarray | float:
    """pycocotools' precision array (T, recall points, classes, areas, max dets), the classes
    being sorted(ids with ground truth | {0}); nan without ground truth, 0.0 without detections."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    images, annotations, results = [], [], []
    classes = sorted({int(c) for t in truths for c in t.classes} | {0})
    for image_id, (dets, gt) in enumerate(zip(detections, truths)):
        images.append({"id": image_id})
        for box, cls in zip(gt.boxes_xyxy, gt.classes):
            w, h = float(box[2] - box[0]), float(box[3] - box[1])
            annotations.append(
                {"id": len(annotations) + 1, "image_id": image_id, "category_id": int(cls),
                 "bbox": [float(box[0]), float(box[1]), w, h], "area": w * h, "iscrowd": 0}
            )
        for box, score, cls in zip(dets.boxes_xyxy, dets.scores, dets.classes):
            results.append(
                {"image_id": image_id, "category_id": int(cls), "score": float(score),
                 "bbox": [float(box[0]), float(box[1]), float(box[2] - box[0]), float(box[3] - box[1])]}
            )
    if not annotations:
        return float("nan")
    if not results:
        return 0.0
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints progress
        coco = COCO()
        coco.dataset = {"images": images, "annotations": annotations, "categories": [{"id": c} for c in classes]}
        coco.createIndex()
        evaluator = COCOeval(coco, coco.loadRes(results), "bbox")
        evaluator.params.iouThrs = np.asarray(iou_thresholds, dtype=np.float64)
        evaluator.evaluate()
        evaluator.accumulate()
    return evaluator.eval["precision"]


def false_drones_per_frame(detections: list[Detections], truths: list[GroundTruth], threshold: float,
                           drone_class: int = 0) -> float:
    """Drone-class boxes scoring >= threshold per frame, over the frames without a drone in
    their ground truth (frames of bird, airplane and helicopter videos; empty frames): what a
    counter-drone user would see as a drone where there is none. nan without such frames."""
    counts = [int(((d.classes == drone_class) & (d.scores >= threshold)).sum())
              for d, t in zip(detections, truths) if not (t.classes == drone_class).any()]
    return float(np.mean(counts)) if counts else float("nan")


def match_detections(
    detections: list[Detections], truths: list[GroundTruth], iou_threshold: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Greedy by descending score per image (as COCO). -> (scores (D,), true positive (D,), #gt).
    Because higher scores match first, the flags hold for every score threshold."""
    all_scores, all_tp, n_truth = [], [], 0
    for dets, gt in zip(detections, truths):
        n_truth += len(gt.boxes_xyxy)
        order = np.argsort(-dets.scores, kind="stable")
        tp = np.zeros(len(order), dtype=bool)
        if len(gt.boxes_xyxy) and len(order):
            ious = box_iou(dets.boxes_xyxy[order], gt.boxes_xyxy)  # (D, M)
            same_class = dets.classes[order][:, None] == gt.classes[None, :]
            ious = np.where(same_class, ious, 0.0)
            taken = np.zeros(len(gt.boxes_xyxy), dtype=bool)
            for d in range(len(order)):
                candidates = np.where(taken, -1.0, ious[d])
                best = int(candidates.argmax())
                if candidates[best] >= iou_threshold:
                    taken[best] = True
                    tp[d] = True
        all_scores.append(dets.scores[order])
        all_tp.append(tp)
    return np.concatenate(all_scores) if all_scores else np.zeros(0), np.concatenate(all_tp) if all_tp else np.zeros(0, bool), n_truth


def precision_recall_at(scores: np.ndarray, tp: np.ndarray, n_truth: int, threshold: float) -> tuple[float, float]:
    kept = scores >= threshold
    n_tp = int(tp[kept].sum())
    precision = n_tp / int(kept.sum()) if kept.any() else 1.0
    recall = n_tp / n_truth if n_truth else float("nan")
    return precision, recall


def pick_threshold(scores: np.ndarray, tp: np.ndarray, n_truth: int, min_precision: float) -> float:
    """Lowest score threshold (= highest recall) whose precision is still >= min_precision; the
    F1-best threshold when no threshold reaches it."""
    order = np.argsort(-scores, kind="stable")
    sorted_scores, cum_tp = scores[order], np.cumsum(tp[order])
    precision = cum_tp / np.arange(1, len(order) + 1)
    recall = cum_tp / max(n_truth, 1)
    ok = np.flatnonzero(precision >= min_precision)
    if ok.size:
        return float(sorted_scores[ok[-1]])
    f1 = 2 * precision * recall / np.maximum(precision + recall, 1e-9)
    return float(sorted_scores[int(f1.argmax())]) if len(order) else 0.5


def summarise(
    detections: list[Detections], truths: list[GroundTruth], threshold: float
) -> dict[str, float]:
    """Metrics of one folder at one shipped score threshold."""
    ap, ap_by_class = coco_ap(detections, truths, (0.3, 0.5))
    scores30, tp30, n_truth = match_detections(detections, truths, 0.3)
    scores50, tp50, _ = match_detections(detections, truths, 0.5)
    p30, r30 = precision_recall_at(scores30, tp30, n_truth, threshold)
    p50, r50 = precision_recall_at(scores50, tp50, n_truth, threshold)
    empty = [d for d, t in zip(detections, truths) if len(t.boxes_xyxy) == 0]
    per_frame = [int((d.scores >= threshold).sum()) for d in detections]
    return {
        "images": len(truths),
        "objects": n_truth,
        "ap30": ap[0.3],
        "ap50": ap[0.5],
        "threshold": threshold,
        "precision_iou30": p30,
        "recall_iou30": r30,
        "precision_iou50": p50,
        "recall_iou50": r50,
        "detections_per_frame": float(np.mean(per_frame)) if per_frame else 0.0,
        "empty_frames": len(empty),
        "detections_per_empty_frame": float(np.mean([(d.scores >= threshold).sum() for d in empty])) if empty else float("nan"),
        "false_drones_per_frame": false_drones_per_frame(detections, truths, threshold),
        "ap50_by_class": {c: v[0.5] for c, v in ap_by_class.items()},
    }


def evaluate_model(
    predictor,
    folders: dict[str, YoloFolder],
    threshold: float | None,
    min_precision: float = 0.9,
    pick_on: list[str] | None = None,
    max_images: int | None = None,
    seed: int = 0,
) -> dict[str, dict[str, float]]:
    """Evaluate several named folders. With ``threshold=None`` the threshold is picked on the
    folders ``pick_on`` taken together (highest recall at precision >= ``min_precision``, IoU 0.3;
    include target-free folders there so that their false positives count) and used for all."""
    raw = {}
    rng = np.random.default_rng(seed)
    for name, folder in folders.items():
        indices = None
        if max_images is not None and len(folder) > max_images:
            indices = sorted(rng.choice(len(folder), max_images, replace=False).tolist())
        raw[name] = predict_folder(predictor, folder, indices=indices)
    if threshold is None:
        if not pick_on or any(name not in raw for name in pick_on):
            raise ValueError("give a threshold or the folders to pick it on")
        detections = [d for name in pick_on for d in raw[name][0]]
        truths = [t for name in pick_on for t in raw[name][1]]
        scores, tp, n_truth = match_detections(detections, truths, MATCH_IOU)
        threshold = pick_threshold(scores, tp, n_truth, min_precision)
    return {name: summarise(dets, truths, threshold) for name, (dets, truths) in raw.items()}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Evaluate a detector on YOLO folders.")
    parser.add_argument("--model", type=Path, required=True, help=".onnx, or a training checkpoint .pt")
    parser.add_argument("--data", type=Path, nargs="+", required=True, help="folders with targets")
    parser.add_argument("--negatives", type=Path, nargs="*", default=[], help="folders of target-free frames")
    parser.add_argument("--threshold", type=float, default=None, help="score threshold; default: read from the model's manifest, else picked on all folders together")
    parser.add_argument("--min-precision", type=float, default=0.9)
    parser.add_argument("--nms-iou", type=float, default=None, help="NMS overlap; default: the manifest's nms_iou, else 0.5 (the service's rule)")
    parser.add_argument("--max-images", type=int, default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--resize", choices=["auto", "native", "letterbox"], default="auto",
                        help="the service's resize mode (ONNX only); letterbox fits frames into the manifest's 800 x 800")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.model.suffix == ".onnx":
        predictor = ServiceDetector(args.model, args.threads, args.nms_iou, args.resize)
        if args.threshold is None:
            args.threshold = predictor.manifest.score_threshold
    else:
        predictor = TorchPredictor(load_checkpoint(args.model)[0], DEFAULT_NMS_IOU if args.nms_iou is None else args.nms_iou)
    folders = {str(p): YoloFolder(p) for p in [*args.data, *args.negatives]}
    results = evaluate_model(
        predictor, folders, args.threshold, args.min_precision, pick_on=list(folders), max_images=args.max_images
    )
    for metrics in results.values():
        metrics["nms_iou"] = predictor.nms_iou
    text = json.dumps(results, indent=1)
    print(text)
    if args.json:
        args.json.write_text(text)


if __name__ == "__main__":
    main()
