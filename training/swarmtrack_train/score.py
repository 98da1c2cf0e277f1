"""Score the shipped detector as the service runs it, on the corrected Halmstad labels, and write
the published numbers: ``results/detector.json``, ``results/detector.md`` and (``--update-manifest``)
the manifest's ``metrics``, ``score_threshold`` and ``score_threshold_rule``.

- Path: :class:`~swarmtrack_train.evaluate.ServiceDetector`, i.e. the detector service's own
  ``create_backend(OnnxConfig(...)).detect`` at native resolution, with the manifest's NMS IoU and
  the service's score floor (0.1). Frames are decoded from the mp4 files as the camera would hand
  them over (no JPEG round trip); labels come from ``swarmtrack_eval.halmstad.load_halmstad_labels``.
- Videos: only the manifest's own validation videos (``training.data.real.val_videos`` and
  ``val_bird_videos``, plus the val-side videos it lists as ``excluded``, i.e. V_DRONE_108), so
  no training video is scored.
- Splits: those videos, by video, drone and bird videos apart, a seeded shuffle into a calibration
  half and a test half (:func:`split_calibration_test`). The score threshold is picked on the
  calibration half only (highest recall with precision >= ``--min-precision`` at IoU 0.3, bird
  frames counted as negatives) and reported on the test half, per video as well.

CLI (with the training venv): ``python -m swarmtrack_train.score --frame-step 3 --update-manifest
--synthetic synthetic_val=/tmp/synth/val``; ``benchmarks/score_detector.py`` is the same command.
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import json
import os
import platform
import sys
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from swarmtrack_eval.halmstad import load_halmstad_labels
from swarmtrack_eval.mono_video import VideoSource

from .datasets import YoloFolder
from .evaluate import (
    MATCH_IOU,
    GroundTruth,
    ServiceDetector,
    coco_average_precision,
    match_detections,
    pick_threshold,
    precision_recall_at,
    predict_folder,
    summarise,
)
from .postprocess import Detections

REPO_ROOT = Path(__file__).resolve().parents[2]
SHIPPED_MODEL = REPO_ROOT / "services" / "detector" / "swarmtrack_detector" / "models" / "drone_yolo6s.onnx"
HALMSTAD = REPO_ROOT.parent / "shared" / "data" / "halmstad-drone"
RULE = "lowest threshold (highest recall) whose precision is still >= min_precision"


@dataclass
class VideoScore:
    """One video's frames as scored: detections and truths in frame order."""

    name: str
    kind: str  # "drone" | "bird"
    frames: list[int] = field(default_factory=list)  # decoded frame indices, from 0
    detections: list[Detections] = field(default_factory=list)
    truths: list[GroundTruth] = field(default_factory=list)
    birds: int = 0  # bird boxes on the scored frames (bird videos)


def split_calibration_test(drones: list[str], birds: list[str], seed: int) -> dict[str, list[str]]:
    """Seeded shuffle of whole videos into two halves, drone and bird videos apart so both halves
    hold both kinds; an odd count gives the extra video to calibration."""
    rng = np.random.default_rng(seed)
    halves: dict[str, list[str]] = {"calibration": [], "test": []}
    for group in (sorted(drones), sorted(birds)):
        order = [group[i] for i in rng.permutation(len(group))]
        n_cal = (len(order) + 1) // 2
        halves["calibration"] += order[:n_cal]
        halves["test"] += order[n_cal:]
    return {k: sorted(v) for k, v in halves.items()}


def manifest_val_videos(manifest: dict) -> tuple[list[str], list[str]]:
    """(drone videos, bird videos) the manifest records on the validation side of its split."""
    real = manifest["training"]["data"]["real"]
    drones = list(real["val_videos"]) + [n for n, e in (real.get("excluded") or {}).items() if e.get("split") == "val"]
    return sorted(drones), sorted(real["val_bird_videos"])


def score_video(detector: ServiceDetector, video: Path, frame_step: int) -> VideoScore:
    """Every ``frame_step``-th decoded frame (0, step, 2 step, ...) through the detector."""
    labels = load_halmstad_labels(video.with_suffix(".csv"))  # labels[k]: (K, 4) xyxy of frame k
    kind = "drone" if "_DRONE_" in video.stem else "bird"
    out = VideoScore(video.stem, kind)
    index = -1
    with VideoSource(video) as source:  # the evaluation's one-video reader: frame k is label row k
        for frame in source:
            index = frame.index
            if index % frame_step:
                continue
            if index >= len(labels):
                raise ValueError(f"{video} has more frames than its csv labels ({len(labels)})")
            boxes = np.asarray(labels[index], np.float32).reshape(-1, 4)
            out.frames.append(index)
            out.detections.append(detector.detect(frame.image))
            if kind == "drone":
                out.truths.append(GroundTruth(boxes, np.zeros(len(boxes), np.int64)))
            else:
                out.truths.append(GroundTruth(np.zeros((0, 4), np.float32), np.zeros(0, np.int64)))
                out.birds += len(boxes)
    if index + 1 != len(labels):
        raise ValueError(f"{video} has {index + 1} frames, its csv labels {len(labels)}")
    return out


def _pool(videos: list[VideoScore]) -> tuple[list[Detections], list[GroundTruth]]:
    return [d for v in videos for d in v.detections], [t for v in videos for t in v.truths]


def _r(value, digits: int = 4):
    if isinstance(value, float):
        return None if not np.isfinite(value) else round(value, digits)
    return value


def split_metrics(videos: list[VideoScore], threshold: float, min_precision: float = 0.9) -> dict:
    """Pooled numbers of one split at one threshold: drone videos (AP, P/R at IoU 0.3 and 0.5),
    precision with the bird frames as negatives (what the threshold rule uses) and false drones
    per bird frame. Also the split's own best: the highest recall at precision >= min_precision
    (IoU 0.3, bird frames as negatives) at a threshold picked on that split itself, the figure the
    issue's "recall at precision >= 0.9" target names; on the test half it is an oracle, not the
    operating point."""
    drones = [v for v in videos if v.kind == "drone"]
    birds = [v for v in videos if v.kind == "bird"]
    dets, truths = _pool(drones)
    metrics = summarise(dets, truths, threshold)
    bird_dets, bird_truths = _pool(birds)
    scores, tp, n_truth = match_detections(dets + bird_dets, truths + bird_truths, MATCH_IOU)
    precision_with_birds, _ = precision_recall_at(scores, tp, n_truth, threshold)
    per_bird_frame = [int((d.scores >= threshold).sum()) for d in bird_dets]
    own_threshold = pick_threshold(scores, tp, n_truth, min_precision)
    own_precision, own_recall = precision_recall_at(scores, tp, n_truth, own_threshold)
    return {
        "drone_videos": len(drones),
        "bird_videos": len(birds),
        **{k: _r(v) for k, v in metrics.items()},
        "precision_iou30_with_birds": _r(precision_with_birds),
        "bird_frames": len(bird_dets),
        "bird_boxes": sum(v.birds for v in birds),
        "false_drones_per_bird_frame": _r(float(np.mean(per_bird_frame))) if per_bird_frame else None,
        "bird_frames_with_a_false_drone": int(sum(n > 0 for n in per_bird_frame)),
        "own_threshold_at_min_precision": _r(own_threshold),
        "own_precision_iou30_with_birds": _r(own_precision),
        "own_recall_iou30": _r(own_recall),
    }


def video_row(video: VideoScore, split: str, threshold: float) -> dict:
    row: dict = {"video": video.name, "kind": video.kind, "split": split, "frames": len(video.frames)}
    if video.kind == "drone":
        ap = coco_average_precision(video.detections, video.truths, (MATCH_IOU, 0.5))
        scores, tp, n_truth = match_detections(video.detections, video.truths, MATCH_IOU)
        precision, recall = precision_recall_at(scores, tp, n_truth, threshold)
        scores50, tp50, _ = match_detections(video.detections, video.truths, 0.5)
        _, recall50 = precision_recall_at(scores50, tp50, n_truth, threshold)
        row.update({"objects": n_truth, "ap30": _r(ap[MATCH_IOU]), "ap50": _r(ap[0.5]),
                    "precision_iou30": _r(precision), "recall_iou30": _r(recall), "recall_iou50": _r(recall50)})
    else:
        per_frame = [int((d.scores >= threshold).sum()) for d in video.detections]
        row.update({"bird_boxes": video.birds, "false_drones_per_frame": _r(float(np.mean(per_frame))),
                    "frames_with_a_false_drone": int(sum(n > 0 for n in per_frame))})
    return row


def environment(model: Path) -> dict:
    import onnxruntime

    return {
        "date": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores ({platform.processor() or 'unknown'}), {platform.system()} {platform.release()}",
        "python": sys.version.split()[0],
        "onnxruntime": onnxruntime.__version__,
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "model": str(model.relative_to(REPO_ROOT)) if model.is_relative_to(REPO_ROOT) else str(model),
        "model_sha256": hashlib.sha256(model.read_bytes()).hexdigest(),
    }


def _f(value, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def markdown(report: dict) -> str:
    env, cfg = report["environment"], report["config"]
    lines = [
        "# Detector scores (written by `python -m swarmtrack_train.score`; do not edit by hand)",
        "",
        f"- model: `{env['model']}`, sha256 `{env['model_sha256']}`",
        f"- path: {cfg['path']}; NMS IoU {cfg['nms_iou']}, service score floor {cfg['score_floor']}",
        f"- threshold: {report['threshold']:.4f} = {cfg['threshold_rule']['rule']} "
        f"(min precision {cfg['threshold_rule']['min_precision']}, IoU {cfg['threshold_rule']['match_iou']}), "
        "picked on the calibration half (drone and bird frames together), reported on the test half",
        f"- frames: every {cfg['frame_step']}rd decoded frame (0, {cfg['frame_step']}, ...) of each video, labels from "
        "the corrected csv files (`swarmtrack_eval.halmstad.load_halmstad_labels`)"
        if cfg["frame_step"] == 3 else
        f"- frames: every {cfg['frame_step']}-th decoded frame of each video, labels from the corrected csv files",
        f"- splits (by video, seed {cfg['split_seed']}, of the manifest's val videos + val-side excluded ones):",
        f"  calibration {', '.join(report['splits']['calibration'])};",
        f"  test {', '.join(report['splits']['test'])}",
        f"- {env['date']}, {env['machine']}, python {env['python']}, onnxruntime {env['onnxruntime']}, "
        f"numpy {env['numpy']}, opencv {env['opencv']}",
        "",
        "| set | drone videos / frames / drones | AP@0.3 | AP@0.5 | precision / recall, IoU 0.3 | "
        "precision incl. bird frames | recall, IoU 0.5 | bird videos / frames | false drones per bird frame |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name in ("test", "calibration", "all"):
        if name not in report["splits_metrics"]:
            continue
        m = report["splits_metrics"][name]
        lines.append(
            f"| real, {'both halves' if name == 'all' else name + ' half'} | {m['drone_videos']} / {m['images']} / {m['objects']} | {_f(m['ap30'])} | "
            f"{_f(m['ap50'])} | {_f(m['precision_iou30'])} / {_f(m['recall_iou30'])} | "
            f"{_f(m['precision_iou30_with_birds'])} | {_f(m['recall_iou50'])} | {m['bird_videos']} / "
            f"{m['bird_frames']} | {_f(m['false_drones_per_bird_frame'], 3)} |"
        )
    for name, m in report.get("synthetic", {}).items():
        lines.append(
            f"| {name} ({m['images']} images) | - / {m['images']} / {m['objects']} | {_f(m['ap30'])} | {_f(m['ap50'])} | "
            f"{_f(m['precision_iou30'])} / {_f(m['recall_iou30'])} | - | {_f(m['recall_iou50'])} | - | - |"
        )
    own = [(name, report["splits_metrics"][name]) for name in ("test", "calibration")]
    if all("own_recall_iou30" in m for _, m in own):
        lines += ["", "Each half at its own threshold (highest recall with precision >= "
                  f"{cfg['threshold_rule']['min_precision']}, IoU 0.3, bird frames as negatives; an oracle on the test half): "
                  + "; ".join(f"{name} recall {_f(m['own_recall_iou30'])} at {_f(m['own_threshold_at_min_precision'], 4)}"
                              for name, m in own)]
    lines += ["", "Per video (same threshold):", "",
              "| video | split | frames | drones | AP@0.3 | AP@0.5 | precision | recall | false drones / frame |",
              "|---|---|---|---|---|---|---|---|---|"]
    for row in sorted(report["videos"], key=lambda r: (r["split"] != "test", r["kind"], r["video"])):
        if row["kind"] == "drone":
            lines.append(f"| {row['video']} | {row['split']} | {row['frames']} | {row['objects']} | {_f(row['ap30'])} | "
                         f"{_f(row['ap50'])} | {_f(row['precision_iou30'])} | {_f(row['recall_iou30'])} | - |")
        else:
            lines.append(f"| {row['video']} | {row['split']} | {row['frames']} | - | - | - | - | - | "
                         f"{_f(row['false_drones_per_frame'], 3)} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=SHIPPED_MODEL)
    parser.add_argument("--src", type=Path, default=HALMSTAD, help="folder of V_*.mp4 + corrected V_*.csv")
    parser.add_argument("--frame-step", type=int, default=3, help="score every n-th frame of each video")
    parser.add_argument("--seed", type=int, default=0, help="seed of the calibration / test split")
    parser.add_argument("--min-precision", type=float, default=0.9)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--synthetic", nargs="*", default=[], metavar="NAME=FOLDER", help="YOLO folders scored at the same threshold")
    parser.add_argument("--json", type=Path, default=REPO_ROOT / "results" / "detector.json")
    parser.add_argument("--md", type=Path, default=REPO_ROOT / "results" / "detector.md")
    parser.add_argument("--update-manifest", action="store_true", help="write metrics, score_threshold and its rule into the model's manifest")
    args = parser.parse_args(argv)

    manifest_path = args.model.with_suffix(".json")
    manifest = json.loads(manifest_path.read_text())
    detector = ServiceDetector(args.model, args.threads)
    drones, birds = manifest_val_videos(manifest)
    splits = split_calibration_test(drones, birds, args.seed)
    scored: dict[str, list[VideoScore]] = {}
    for split, names in splits.items():
        scored[split] = []
        for name in names:
            scored[split].append(score_video(detector, args.src / f"{name}.mp4", args.frame_step))
            print(f"{split}: {name} ({len(scored[split][-1].frames)} frames)", flush=True)

    dets, truths = _pool(scored["calibration"])
    scores, tp, n_truth = match_detections(dets, truths, MATCH_IOU)
    threshold = round(pick_threshold(scores, tp, n_truth, args.min_precision), 4)
    rule = {"picked_on": "calibration half (drone + bird videos)", "min_precision": args.min_precision,
            "match_iou": MATCH_IOU, "rule": RULE}
    report: dict = {
        "environment": environment(args.model),
        "config": {
            "path": "swarmtrack_detector.backends.create_backend(OnnxConfig(execution_provider='cpu')).detect, native resolution",
            "nms_iou": detector.nms_iou, "score_floor": detector.score_floor, "frame_step": args.frame_step,
            "split_seed": args.seed, "threshold_rule": rule, "source": str(args.src),
            "command": "python -m swarmtrack_train.score " + " ".join(argv if argv is not None else sys.argv[1:]),
        },
        "threshold": threshold,
        "splits": splits,
        "splits_metrics": {split: split_metrics(videos, threshold, args.min_precision) for split, videos in scored.items()}
        # The whole validation set too: AP needs no threshold, so both halves may be pooled for it
        # (the threshold-bound figures of this row include the half the threshold was picked on).
        | {"all": split_metrics([v for videos in scored.values() for v in videos], threshold, args.min_precision)},
        "videos": [video_row(v, split, threshold) for split, videos in scored.items() for v in videos],
    }
    synthetic = {}
    for item in args.synthetic:
        name, folder = item.split("=", 1)
        d, t = predict_folder(detector, YoloFolder(Path(folder)))
        synthetic[name] = {k: _r(v) for k, v in summarise(d, t, threshold).items()} | {"folder": folder}
    report["synthetic"] = synthetic

    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    args.md.write_text(markdown(report))
    print(markdown(report))
    if args.update_manifest:
        if report["environment"]["model_sha256"] != manifest["sha256"]:
            raise ValueError("the model's sha256 differs from its manifest's: re-export instead")
        manifest["score_threshold"] = threshold
        manifest["score_threshold_rule"] = rule | {
            "videos": splits["calibration"], "split_seed": args.seed, "frame_step": args.frame_step,
            "scored_with": {"path": report["config"]["path"], "nms_iou": detector.nms_iou, "score_floor": detector.score_floor},
            "reproduce": report["config"]["command"],
        }
        metrics = {f"real_{split}": {**{k: v for k, v in m.items()}, "threshold": threshold,
                                     "videos": splits.get(split) or [n for names in splits.values() for n in names]}
                   for split, m in report["splits_metrics"].items()}
        metrics.update({name: m | {"threshold": threshold} for name, m in synthetic.items()})
        for name, old in (manifest.get("metrics") or {}).items():
            if name.startswith("synthetic") and name not in synthetic:  # not re-scored this time: say so
                metrics[name] = old | {"stale": old.get("stale") or "not re-scored: computed at export with NMS 0.45 on the "
                                       "old path (raw onnxruntime + postprocess, score floor 0.001)"}
        manifest["metrics"] = metrics
        def shown(path: Path) -> str:
            path = path.resolve()
            return str(path.relative_to(REPO_ROOT)) if path.is_relative_to(REPO_ROOT) else str(path)

        manifest["metrics_source"] = (f"{shown(args.json)} and {shown(args.md)}, written by the same run of "
                                      "python -m swarmtrack_train.score, " + report["environment"]["date"])
        manifest_path.write_text(json.dumps(manifest, indent=1, allow_nan=False) + "\n")
        print(f"updated {manifest_path}")


if __name__ == "__main__":
    main()
