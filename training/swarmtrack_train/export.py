"""Export a checkpoint to ONNX (YOLOv6 output layout) and write the manifest beside it.

Steps: fold the RepVGG blocks (checked against the unfolded model), export with a dynamic batch
and dynamic height/width (the network is fully convolutional; H and W must be multiples of 16),
check the graph, compare onnxruntime with torch, then optionally evaluate the ONNX file through
onnxruntime on YOLO folders, pick the shipped score threshold there, time it, and write
``<name>.json``: input contract, output layout, classes, threshold, metrics, sha256, and the
commands that reproduce the file.

CLI:
``python -m swarmtrack_train.export --weights /tmp/swarmtrack_runs/drone/best.pt --out services/detector/swarmtrack_detector/models/drone_yolo6s.onnx
  --eval real_val=/tmp/halmstad_yolo/val real_birds=/tmp/halmstad_yolo/val_birds synthetic_val=/tmp/synth_val
  --pick-on real_val real_birds``
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import time
from pathlib import Path

import numpy as np
import torch

from .checkpoint import load_checkpoint
from .datasets import PAD_VALUE, YoloFolder
from .evaluate import MATCH_IOU, SERVICE_SCORE_FLOOR, OnnxPredictor, ServiceDetector, evaluate_model
from .model import INPUT_MULTIPLE, STRIDE, DroneYolo, ExportModel, count_parameters

OPSET = 13
SCORE_SEMANTICS = {
    "iou": (
        "IoU-aware (varifocal loss, IoU targets): a score estimates the box's IoU with the object, so true "
        "positives score lower on loosely labelled boxes; use score_threshold, not a generic 0.5/0.6"
    ),
    "aligned": (
        "confidence (varifocal loss, task-aligned targets whose best cell per object is 1): a score says how "
        "sure the model is that a drone is there, comparable across videos however loose their labels; "
        "score_threshold is the highest-recall threshold at the stated precision (score_threshold_rule)"
    ),
}
SCORE_THRESHOLD_USE = (
    "the operating point that the published precision / recall are quoted at. The detector service does not filter "
    "at it: it publishes every box scoring >= its config's score_threshold floor (0.1), because the tracker's "
    "ByteTrack second stage feeds on low-score boxes; a consumer that wants the quoted precision keeps boxes "
    "scoring >= this value"
)
INPUT_NAME, OUTPUT_NAME = "images", "outputs"


def export_onnx(model: DroneYolo, path: Path, opset: int = OPSET, check_size: tuple[int, int] = (256, 320)) -> float:
    """Fold, export and verify; -> max |onnxruntime - torch| on a random input (also checked)."""
    import onnx
    import onnxruntime as ort

    model = model.eval()
    folded = copy.deepcopy(model).reparameterize().eval()
    probe = torch.rand(2, 3, *check_size)
    with torch.no_grad():
        reference = ExportModel(model)(probe)
        fused_out = ExportModel(folded)(probe)
    if not torch.allclose(reference, fused_out, atol=1e-3, rtol=1e-3):
        raise RuntimeError(f"re-parameterisation changed the output by {float((reference - fused_out).abs().max()):.2e}")
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(
        ExportModel(folded), torch.zeros(1, 3, 800, 800), str(path), opset_version=opset,
        input_names=[INPUT_NAME], output_names=[OUTPUT_NAME],
        dynamic_axes={INPUT_NAME: {0: "batch", 2: "height", 3: "width"}, OUTPUT_NAME: {0: "batch", 1: "cells"}},
        do_constant_folding=True, dynamo=False,
    )
    onnx.checker.check_model(onnx.load(str(path)))
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    onnx_out = session.run(None, {INPUT_NAME: probe.numpy()})[0]
    error = float(np.abs(onnx_out - fused_out.numpy()).max())
    if error > 1e-2:
        raise RuntimeError(f"onnxruntime differs from torch by {error:.2e}")
    return error


def time_onnx(path: Path, batch: int = 2, size: tuple[int, int] = (800, 800), threads: int = 2, repeats: int = 20) -> dict:
    """Median / best wall time of one ``batch`` x 3 x H x W run on ``threads`` CPU threads."""
    predictor = OnnxPredictor(path, threads)
    x = np.random.default_rng(0).random((batch, 3, *size), dtype=np.float32)
    for _ in range(3):
        predictor.session.run(None, {INPUT_NAME: x})
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        predictor.session.run(None, {INPUT_NAME: x})
        times.append(time.perf_counter() - start)
    return {"batch": batch, "height": size[0], "width": size[1], "threads": threads,
            "median_ms": round(1000 * float(np.median(times)), 2), "best_ms": round(1000 * float(np.min(times)), 2)}


def json_safe(value):
    """NaN/inf (e.g. AP of a folder without targets) -> None, so the manifest is strict JSON."""
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def sha256_of(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def detector_fields(class_names: list[str]) -> dict:
    """The keys swarmtrack_detector's ModelManifest reads (services/detector/.../yolo.py): the
    nominal size (the paper's 800 x 800; the graph takes any multiple of 16 and the detector runs
    frames at their native size), RGB / 255 normalisation, the YOLOv6 layout, class names and
    YOLO's grey padding."""
    return {
        "input_width": 800,
        "input_height": 800,
        "normalisation": {"scale": 1.0 / 255.0, "mean": [0.0, 0.0, 0.0], "std": [1.0, 1.0, 1.0], "channel_order": "RGB"},
        "layout": "yolov6",
        "class_names": list(class_names),
        "pad_value": PAD_VALUE,
        # Fully convolutional and trained on native-scale crops: the detector runs frames unscaled.
        "resize": "native",
        "size_multiple": INPUT_MULTIPLE,
    }


def build_manifest(
    onnx_path: Path, model: DroneYolo, checkpoint: dict, threshold: float, nms_iou: float,
    metrics: dict, speed: dict | None, reproduce: list[str], class_names: list[str], training_data: dict,
    threshold_rule: dict | None = None,
) -> dict:
    # Checkpoints from before --score-target trained with IoU targets.
    score_target = (checkpoint.get("args") or {}).get("score_target", "iou")
    return {
        **detector_fields(class_names),
        "name": onnx_path.stem,
        "file": onnx_path.name,
        "sha256": sha256_of(onnx_path),
        "format": f"onnx (opset {OPSET})",
        "input": {
            "name": INPUT_NAME,
            "shape": ["batch", 3, "height", "width"],
            "dtype": "float32",
            "channel_order": "RGB",
            "scale": "pixel / 255 (0..1), no mean/std normalisation",
            "nominal_size": [800, 800],
            "size_multiple": INPUT_MULTIPLE,
            "resize": "none: run frames at native resolution (small drones need the pixels); pad bottom/right to a multiple of 16",
            "pad_value": PAD_VALUE / 255.0,
        },
        "output": {
            "name": OUTPUT_NAME,
            "shape": ["batch", "cells", 5 + len(class_names)],
            "layout": "YOLOv6: cx, cy, w, h (input pixels), objectness (always 1: anchor-free), one sigmoid score per class",
            "columns": ["cx", "cy", "w", "h", "objectness", *[f"score_{n}" for n in class_names]],
            "cells": f"(height/{STRIDE}) * (width/{STRIDE}), row-major (10000 at 800x800)",
            "stride": STRIDE,
            "nms": "not in the graph: score = objectness * class score, then NMS (the detector's is class-agnostic "
                   "by default: one box per object, of its best class)",
        },
        "score_threshold": round(threshold, 4),
        "score_threshold_use": SCORE_THRESHOLD_USE,
        "score_threshold_rule": threshold_rule,
        "score_target": score_target,
        "score_semantics": SCORE_SEMANTICS[score_target],
        "nms_iou": nms_iou,
        "architecture": {
            "family": "YOLOv6-style: RepVGG backbone (folded), SimSPPF, stride-16 -> stride-8 fusion, anchor-free decoupled head",
            "parameters": count_parameters(model.reparameterize()),
            "config": model.config.model_dump(),
        },
        "training": {
            "data": training_data,
            "epochs_run": checkpoint.get("epoch"),
            "args": checkpoint.get("args"),
            "last_record": checkpoint.get("record"),
        },
        "metrics": metrics,
        "speed_onnxruntime_cpu": speed,
        "reproduce": reproduce,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Export a checkpoint to ONNX and write its manifest.")
    parser.add_argument("--weights", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=Path("services/detector/swarmtrack_detector/models/drone_yolo6s.onnx"))
    parser.add_argument("--eval", nargs="*", default=[], metavar="NAME=FOLDER", help="folders to evaluate the ONNX file on")
    parser.add_argument("--pick-on", nargs="*", default=[], metavar="NAME", help="--eval names whose union picks the threshold")
    parser.add_argument("--threshold", type=float, default=None, help="fixed score threshold instead of picking")
    parser.add_argument("--min-precision", type=float, default=0.9)
    parser.add_argument("--nms-iou", type=float, default=0.5,
                        help="NMS overlap: scores the --eval folders through the detector's backend at it and goes into the manifest, which the detector then runs")
    parser.add_argument("--class-names", nargs="+", default=["drone"])
    parser.add_argument("--training-data", type=Path, default=None, help="json describing the training data, stored in the manifest")
    parser.add_argument("--reproduce", nargs="*", default=[], help="shell commands that rebuild this file, stored in the manifest")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    model, checkpoint = load_checkpoint(args.weights)
    if model.config.num_classes != len(args.class_names):
        raise ValueError(f"the model has {model.config.num_classes} classes, --class-names gives {len(args.class_names)}")
    error = export_onnx(model, args.out)
    print(json.dumps({"exported": str(args.out), "max_abs_error_vs_torch": error}), flush=True)

    manifest_path = args.out.with_suffix(".json")
    training_data = json.loads(args.training_data.read_text()) if args.training_data else {}
    metrics: dict = {}
    threshold = args.threshold
    if args.eval:
        # The service's own backend reads the manifest beside the model: write its input contract
        # first (no metrics yet), so the folders are scored exactly as the detector will run the file.
        provisional = build_manifest(args.out, model, checkpoint, threshold or 0.0, args.nms_iou, {}, None,
                                     args.reproduce, args.class_names, training_data)
        manifest_path.write_text(json.dumps(json_safe(provisional), indent=1, allow_nan=False) + "\n")
        folders = {name: YoloFolder(folder) for name, folder in (item.split("=", 1) for item in args.eval)}
        detector = ServiceDetector(args.out, args.threads, nms_iou=args.nms_iou, manifest_path=manifest_path)
        metrics = evaluate_model(
            detector, folders, threshold, args.min_precision, pick_on=args.pick_on or list(folders),
        )
        threshold = next(iter(metrics.values()))["threshold"]
        metrics = {name: {k: (round(v, 4) if isinstance(v, float) else v) for k, v in m.items()} for name, m in metrics.items()}
        for name, folder in folders.items():
            metrics[name]["folder"] = str(folder.source)
    if threshold is None:
        raise ValueError("give --threshold or --eval folders to pick it on")
    speed = {"stereo_pair_800": time_onnx(args.out, 2, (800, 800), args.threads),
             "single_800": time_onnx(args.out, 1, (800, 800), args.threads)}
    rule = (
        {"fixed": threshold} if args.threshold is not None
        else {"picked_on": args.pick_on or list(metrics), "min_precision": args.min_precision, "match_iou": MATCH_IOU,
              "rule": "lowest threshold (highest recall) whose precision is still >= min_precision"}
    )
    rule["scored_with"] = {"path": "swarmtrack_detector backend (OnnxBackend.detect), native resolution",
                           "nms_iou": args.nms_iou, "score_floor": SERVICE_SCORE_FLOOR}
    manifest = build_manifest(
        args.out, model, checkpoint, threshold, args.nms_iou, metrics, speed, args.reproduce, args.class_names,
        training_data, rule,
    )
    manifest_path.write_text(json.dumps(json_safe(manifest), indent=1, allow_nan=False) + "\n")
    print(json.dumps({"manifest": str(manifest_path), "threshold": threshold, "speed": speed, "metrics": metrics}, indent=1))


if __name__ == "__main__":
    main()
