"""Score a detector as the service runs it, on the corrected Halmstad labels, per class and per
video, and write the published numbers: ``results/detector.json``, ``results/detector.md`` and
(``--update-manifest``) the manifest's ``metrics``, ``score_threshold`` and ``score_threshold_rule``.

- Path: :class:`~swarmtrack_train.evaluate.ServiceDetector`, i.e. the detector service's own
  ``create_backend(OnnxConfig(...)).detect`` at native resolution, with the manifest's NMS IoU and
  the service's score floor (0.1). Frames are decoded from the mp4 files as the camera would hand
  them over (no JPEG round trip); labels come from ``swarmtrack_eval.halmstad.load_halmstad_labels``.
- Videos: the validation side of the training split (:func:`validation_videos`: the converter's
  own ``halmstad.split_videos`` on the source folder, seed 0, 20 %, flocks on both sides), so no
  training video is scored and every model, the drone-only one included, is scored on the same
  frames. Every kind: drones (as drones), birds, airplanes and helicopters (as themselves for
  AP, and as where a false drone would be).
- Splits: those videos, by video, each kind apart, a seeded shuffle into a calibration half and a
  test half (:func:`split_calibration_test`). The drone score threshold is picked on the
  calibration half only (highest recall with precision >= ``--min-precision`` at IoU 0.3, every
  non-drone frame counted as negatives) and reported on the test half, per video as well.

CLI (with the training venv): ``python -m swarmtrack_train.score --frame-step 3 --update-manifest
--synthetic synthetic_val=/tmp/synth/val``; ``benchmarks/score_detector.py`` is the same command.
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import json
import math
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
    coco_ap_by_class,
    coco_average_precision,
    match_detections,
    pick_threshold,
    precision_recall_at,
    predict_folder,
    summarise,
)
from .halmstad import CLASS_NAMES, KINDS, is_flock, split_videos, video_kind
from .postprocess import Detections

REPO_ROOT = Path(__file__).resolve().parents[2]
SHIPPED_MODEL = REPO_ROOT / "services" / "detector" / "swarmtrack_detector" / "models" / "drone_yolo6s.onnx"
HALMSTAD = REPO_ROOT.parent / "shared" / "data" / "halmstad-drone"
RULE = "lowest threshold (highest recall) whose precision is still >= min_precision"
CAP_RULE = " and at which no other kind's video has more than max_false_drones_per_frame false drones a frame"
DRONE = 0
OTHER_KINDS = [name for name in CLASS_NAMES if name != "drone"]  # bird, airplane, helicopter


@dataclass
class VideoScore:
    """One video's frames as scored: detections and truths (its boxes as its kind's class) in
    frame order."""

    name: str
    kind: str  # "drone" | "bird" | "airplane" | "helicopter"
    frames: list[int] = field(default_factory=list)  # decoded frame indices, from 0
    detections: list[Detections] = field(default_factory=list)
    truths: list[GroundTruth] = field(default_factory=list)

    @property
    def objects(self) -> int:
        return sum(len(t.boxes_xyxy) for t in self.truths)


def validation_videos(source: Path, val_fraction: float = 0.2, seed: int = 0) -> dict[str, list[str]]:
    """kind -> the val-side videos of the converter's split of ``source`` (what
    ``halmstad.convert_halmstad`` writes to the val folders with the same arguments)."""
    names = sorted(p.stem for p in source.glob("V_*.mp4") if p.with_suffix(".csv").is_file())
    flocks = {n for n in names if video_kind(n) == "BIRD" and is_flock(source / f"{n}.csv")}
    _, val = split_videos(names, val_fraction, seed, flocks)
    return {name: sorted(v for v in val if KINDS[video_kind(v)] == class_id) for name, class_id in
            zip(CLASS_NAMES, range(len(CLASS_NAMES)))}


def split_calibration_test(videos: dict[str, list[str]], seed: int) -> dict[str, list[str]]:
    """Seeded shuffle of whole videos into two halves, each kind apart (in ``videos``' order) so
    both halves hold every kind; an odd count gives the extra video to calibration."""
    rng = np.random.default_rng(seed)
    halves: dict[str, list[str]] = {"calibration": [], "test": []}
    for group in videos.values():
        order = [sorted(group)[i] for i in rng.permutation(len(group))]
        n_cal = (len(order) + 1) // 2
        halves["calibration"] += order[:n_cal]
        halves["test"] += order[n_cal:]
    return {k: sorted(v) for k, v in halves.items()}


def score_video(detector: ServiceDetector, video: Path, frame_step: int) -> VideoScore:
    """Every ``frame_step``-th decoded frame (0, step, 2 step, ...) through the detector."""
    labels = load_halmstad_labels(video.with_suffix(".csv"))  # labels[k]: (K, 4) xyxy of frame k
    class_id = KINDS[video_kind(video.stem)]
    out = VideoScore(video.stem, CLASS_NAMES[class_id])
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
            out.truths.append(GroundTruth(boxes, np.full(len(boxes), class_id, np.int64)))
    if index + 1 != len(labels):
        raise ValueError(f"{video} has {index + 1} frames, its csv labels {len(labels)}")
    return out


def _pool(videos: list[VideoScore]) -> tuple[list[Detections], list[GroundTruth]]:
    return [d for v in videos for d in v.detections], [t for v in videos for t in v.truths]


def _as_drone_task(videos: list[VideoScore]) -> tuple[list[Detections], list[GroundTruth]]:
    """The drone question alone: drone-class detections; drone videos' boxes as truths, every
    other video's frames as target-free (their drone detections are false drones)."""
    dets, truths = [], []
    for v in videos:
        for d, t in zip(v.detections, v.truths):
            keep = d.classes == DRONE
            dets.append(Detections(d.boxes_xyxy[keep], d.scores[keep], d.classes[keep]))
            truths.append(t if v.kind == "drone" else GroundTruth(np.zeros((0, 4), np.float32), np.zeros(0, np.int64)))
    return dets, truths


def pick_drone_threshold(videos: list[VideoScore], min_precision: float) -> float:
    """The drone score threshold the rule (RULE) picks on these videos: drone-class boxes, the
    drone videos' drones as truths, every other video's frames as negatives."""
    dets, truths = _as_drone_task(videos)
    scores, tp, n_truth = match_detections(dets, truths, MATCH_IOU)
    return round(pick_threshold(scores, tp, n_truth, min_precision), 4)


def false_drone_cap(videos: list[VideoScore], max_per_frame: float) -> float:
    """The lowest threshold (4 decimals) at which every non-drone video of ``videos`` has at most
    ``max_per_frame`` false drones a frame (drone-class boxes scoring >= it); 0 when every video
    already has."""
    cap = 0.0
    for video in videos:
        if video.kind == "drone" or not video.detections:
            continue
        scores = np.sort(np.concatenate([d.scores[d.classes == DRONE] for d in video.detections]))[::-1]
        allowed = int(np.floor(max_per_frame * len(video.detections) + 1e-9))
        if scores.size <= allowed:
            continue
        above = scores[allowed]  # the first box too many: the threshold must lie above it
        threshold = math.ceil(float(above) * 1e4) / 1e4
        # compared as the scores are (float32: numpy compares a float32 array with a float in float32)
        while np.float32(threshold) <= above:
            threshold = round(threshold + 1e-4, 4)
        cap = max(cap, threshold)
    return round(cap, 4)


def ruled_threshold(videos: list[VideoScore], min_precision: float, max_false_drones_per_frame: float | None) -> float:
    """The threshold RULE picks on these videos, raised to the per-video cap (CAP_RULE) unless
    ``max_false_drones_per_frame`` is None."""
    threshold = pick_drone_threshold(videos, min_precision)
    if max_false_drones_per_frame is not None:
        # The per-video target is a bound of its own: a pooled precision can hide one airliner
        # video's false drones among many clean frames.
        threshold = max(threshold, false_drone_cap(videos, max_false_drones_per_frame))
    return threshold


def _false_drones(video: VideoScore, threshold: float) -> list[int]:
    return [int(((d.classes == DRONE) & (d.scores >= threshold)).sum()) for d in video.detections]


def _r(value, digits: int = 4):
    if isinstance(value, float):
        return None if not np.isfinite(value) else round(value, digits)
    return value


def split_metrics(videos: list[VideoScore], threshold: float, min_precision: float = 0.9) -> dict:
    """Pooled numbers of one split at one threshold. Drones: AP, P/R at IoU 0.3 and 0.5 on the
    drone videos, and precision with every other video's frames as negatives (what the threshold
    rule uses). Each other kind: its false drones per frame (pooled and its worst video), and its
    AP as itself (nan for a model without that class). Also the split's own best: the highest
    recall at precision >= min_precision (IoU 0.3, the non-drone frames as negatives) at a
    threshold picked on that split itself, the figure the issue's "recall at precision >= 0.9"
    target names; on the test half it is an oracle, not the operating point."""
    drones = [v for v in videos if v.kind == "drone"]
    dets, truths = _as_drone_task(drones)
    metrics = summarise(dets, truths, threshold)
    metrics.pop("ap50_by_class", None)
    all_dets, all_truths = _as_drone_task(videos)
    scores, tp, n_truth = match_detections(all_dets, all_truths, MATCH_IOU)
    precision_with_negatives, _ = precision_recall_at(scores, tp, n_truth, threshold)
    own_threshold = pick_threshold(scores, tp, n_truth, min_precision)
    own_precision, own_recall = precision_recall_at(scores, tp, n_truth, own_threshold)
    out = {
        "drone_videos": len(drones),
        **{k: _r(v) for k, v in metrics.items()},
        "precision_iou30_with_negatives": _r(precision_with_negatives),
        "own_threshold_at_min_precision": _r(own_threshold),
        "own_precision_iou30_with_negatives": _r(own_precision),
        "own_recall_iou30": _r(own_recall),
        "classes": {},
    }
    for kind in OTHER_KINDS:
        group = [v for v in videos if v.kind == kind]
        if not group:
            continue
        per_frame = [n for v in group for n in _false_drones(v, threshold)]
        kind_dets, kind_truths = _pool(group)
        ap = coco_ap_by_class(kind_dets, kind_truths, (MATCH_IOU, 0.5)).get(KINDS[kind.upper()], {})
        out["classes"][kind] = {
            "videos": len(group), "frames": len(per_frame), "objects": sum(v.objects for v in group),
            "false_drones_per_frame": _r(float(np.mean(per_frame))),
            "frames_with_a_false_drone": int(sum(n > 0 for n in per_frame)),
            "worst_video_false_drones_per_frame": _r(max(float(np.mean(_false_drones(v, threshold))) for v in group)),
            "ap30": _r(ap.get(MATCH_IOU, float("nan"))), "ap50": _r(ap.get(0.5, float("nan"))),
        }
    # The drone-only detector's fields, kept so older readers of this file still find them.
    birds = out["classes"].get("bird")
    out.update({"bird_videos": birds["videos"] if birds else 0, "bird_frames": birds["frames"] if birds else 0,
                "false_drones_per_bird_frame": birds["false_drones_per_frame"] if birds else None,
                "precision_iou30_with_birds": out["precision_iou30_with_negatives"]})
    return out


def video_row(video: VideoScore, split: str, threshold: float) -> dict:
    """One video: drones' AP and P/R as drones; another kind's AP as itself and its false drones."""
    row: dict = {"video": video.name, "kind": video.kind, "split": split, "frames": len(video.frames),
                 "objects": video.objects}
    if video.kind == "drone":
        dets, truths = _as_drone_task([video])
        ap = coco_average_precision(dets, truths, (MATCH_IOU, 0.5))
        scores, tp, n_truth = match_detections(dets, truths, MATCH_IOU)
        precision, recall = precision_recall_at(scores, tp, n_truth, threshold)
        scores50, tp50, _ = match_detections(dets, truths, 0.5)
        _, recall50 = precision_recall_at(scores50, tp50, n_truth, threshold)
        row.update({"ap30": _r(ap[MATCH_IOU]), "ap50": _r(ap[0.5]),
                    "precision_iou30": _r(precision), "recall_iou30": _r(recall), "recall_iou50": _r(recall50)})
    else:
        per_frame = _false_drones(video, threshold)
        ap = coco_ap_by_class(video.detections, video.truths, (0.5,)).get(KINDS[video.kind.upper()], {})
        row.update({"ap50_as_itself": _r(ap.get(0.5, float("nan"))),
                    "false_drones_per_frame": _r(float(np.mean(per_frame))),
                    "frames_with_a_false_drone": int(sum(n > 0 for n in per_frame))})
    return row


def _no_ap_for_unknown_classes(report: dict) -> None:
    """A class the model does not have gets no AP (None, shown '-'), not a 0 it never competed for."""
    known = set(report["model_classes"])
    for metrics in report["splits_metrics"].values():
        for kind, c in metrics["classes"].items():
            if kind not in known:
                c["ap30"] = c["ap50"] = None
    for row in report["videos"]:
        if row["kind"] not in known:
            row["ap50_as_itself"] = None


def published_classes(detector: ServiceDetector) -> list[str]:
    """The classes the detector publishes: its verifier's where it has one, else its model's."""
    verifier = getattr(detector.backend, "verifier", None)
    if verifier is None:
        return list(detector.backend.class_names)
    return [name for name in verifier.manifest.class_names if name != "background"]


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
    } | verifier_environment(model)


def verifier_environment(model: Path) -> dict:
    """The verifier the model's manifest names, if any: its file and sha256."""
    manifest_path = model.with_suffix(".json")
    entry = json.loads(manifest_path.read_text()).get("verifier") if manifest_path.is_file() else None
    if not entry:
        return {}
    path = model.parent / entry["file"]
    return {"verifier": entry["file"], "verifier_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
            "verifier_score_power": entry.get("score_power")}


def _f(value, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def markdown(report: dict) -> str:
    env, cfg = report["environment"], report["config"]
    lines = [
        "# Detector scores (written by `python -m swarmtrack_train.score`; do not edit by hand)",
        "",
        f"- model: `{env['model']}`, sha256 `{env['model_sha256']}`, classes {', '.join(report['model_classes'])}"
        + (f"; verifier `{env['verifier']}`, sha256 `{env['verifier_sha256']}`, score = proposal x p(class)"
           f"^{env['verifier_score_power']}" if env.get("verifier") else ""),
        f"- path: {cfg['path']}; NMS IoU {cfg['nms_iou']}, service score floor {cfg['score_floor']}",
        f"- threshold: {report['threshold']:.4f} = {cfg['threshold_rule']['rule']} "
        f"(min precision {cfg['threshold_rule']['min_precision']}, IoU {cfg['threshold_rule']['match_iou']}"
        + (f", max false drones a frame {cfg['threshold_rule']['max_false_drones_per_frame']}"
           if "max_false_drones_per_frame" in cfg["threshold_rule"] else "") + "), "
        f"{cfg['threshold_rule']['picked_on']}; reported on the test half",
        f"- frames: every {cfg['frame_step']}-th decoded frame (0, {cfg['frame_step']}, ...) of each video, labels from "
        "the corrected csv files (`swarmtrack_eval.halmstad.load_halmstad_labels`)",
        f"- splits (by video, seed {cfg['split_seed']}, of the training split's val videos, each kind apart):",
        f"  calibration {', '.join(report['splits']['calibration'])};",
        f"  test {', '.join(report['splits']['test'])}",
        f"- {env['date']}, {env['machine']}, python {env['python']}, onnxruntime {env['onnxruntime']}, "
        f"numpy {env['numpy']}, opencv {env['opencv']}",
        "",
        "Drones:",
        "",
        "| set | drone videos / frames / drones | AP@0.3 | AP@0.5 | precision / recall, IoU 0.3 | "
        "precision incl. non-drone frames | recall, IoU 0.5 |",
        "|---|---|---|---|---|---|---|",
    ]
    halves = [name for name in ("test", "calibration", "all") if name in report["splits_metrics"]]
    title = {"all": "real, both halves"} | {name: f"real, {name} half" for name in ("test", "calibration")}
    for name in halves:
        m = report["splits_metrics"][name]
        lines.append(
            f"| {title[name]} | {m['drone_videos']} / {m['images']} / {m['objects']} | {_f(m['ap30'])} | "
            f"{_f(m['ap50'])} | {_f(m['precision_iou30'])} / {_f(m['recall_iou30'])} | "
            f"{_f(m['precision_iou30_with_negatives'])} | {_f(m['recall_iou50'])} |"
        )
    for name, m in report.get("synthetic", {}).items():
        lines.append(
            f"| {name} ({m['images']} images) | - / {m['images']} / {m['objects']} | {_f(m['ap30'])} | {_f(m['ap50'])} | "
            f"{_f(m['precision_iou30'])} / {_f(m['recall_iou30'])} | - | {_f(m['recall_iou50'])} |"
        )
    own = [(name, report["splits_metrics"][name]) for name in ("test", "calibration")]
    lines += ["", "Each half at its own threshold (highest recall with precision >= "
              f"{cfg['threshold_rule']['min_precision']}, IoU 0.3, non-drone frames as negatives; an oracle on the test half): "
              + "; ".join(f"{name} recall {_f(m['own_recall_iou30'])} at {_f(m['own_threshold_at_min_precision'], 4)}"
                          for name, m in own)]
    lines += ["", "Birds, airplanes and helicopters (false drones at the drone threshold; AP as the class itself, "
              "- for a model without that class):", "",
              "| set | class | videos / frames / objects | false drones per frame | frames with a false drone | "
              "worst video's false drones per frame | AP@0.3 | AP@0.5 |",
              "|---|---|---|---|---|---|---|---|"]
    for name in halves:
        for kind, c in report["splits_metrics"][name]["classes"].items():
            lines.append(f"| {title[name]} | {kind} | {c['videos']} / {c['frames']} / {c['objects']} | "
                         f"{_f(c['false_drones_per_frame'], 3)} | {c['frames_with_a_false_drone']} | "
                         f"{_f(c['worst_video_false_drones_per_frame'], 3)} | {_f(c['ap30'])} | {_f(c['ap50'])} |")
    lines += ["", "Per video (same threshold):", "",
              "| video | split | frames | objects | AP@0.3 | AP@0.5 (as itself) | precision | recall | false drones / frame |",
              "|---|---|---|---|---|---|---|---|---|"]
    order = {name: i for i, name in enumerate(CLASS_NAMES)}
    for row in sorted(report["videos"], key=lambda r: (r["split"] != "test", order.get(r["kind"], 9), r["video"])):
        if row["kind"] == "drone":
            lines.append(f"| {row['video']} | {row['split']} | {row['frames']} | {row['objects']} | {_f(row['ap30'])} | "
                         f"{_f(row['ap50'])} | {_f(row['precision_iou30'])} | {_f(row['recall_iou30'])} | - |")
        else:
            lines.append(f"| {row['video']} | {row['split']} | {row['frames']} | {row['objects']} | - | "
                         f"{_f(row.get('ap50_as_itself'))} | - | - | {_f(row['false_drones_per_frame'], 3)} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=SHIPPED_MODEL)
    parser.add_argument("--src", type=Path, default=HALMSTAD, help="folder of V_*.mp4 + corrected V_*.csv")
    parser.add_argument("--frame-step", type=int, default=3, help="score every n-th frame of each video")
    parser.add_argument("--seed", type=int, default=0, help="seed of the calibration / test split")
    parser.add_argument("--min-precision", type=float, default=0.9)
    parser.add_argument("--threshold", type=float, default=None,
                        help="score at this drone threshold instead of picking one (another model's operating point)")
    parser.add_argument("--max-false-drones-per-frame", type=float, default=0.05, metavar="F",
                        help="the threshold is also at least the lowest at which every calibration video of another "
                             "kind has at most F false drones a frame (issue 27's target); a negative value: no such bound")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--synthetic", nargs="*", default=[], metavar="NAME=FOLDER", help="YOLO folders scored at the same threshold")
    parser.add_argument("--json", type=Path, default=REPO_ROOT / "results" / "detector.json")
    parser.add_argument("--md", type=Path, default=REPO_ROOT / "results" / "detector.md")
    parser.add_argument("--update-manifest", action="store_true", help="write metrics, score_threshold and its rule into the model's manifest")
    args = parser.parse_args(argv)
    if args.max_false_drones_per_frame < 0:
        args.max_false_drones_per_frame = None

    manifest_path = args.model.with_suffix(".json")
    manifest = json.loads(manifest_path.read_text())
    detector = ServiceDetector(args.model, args.threads)
    splits = split_calibration_test(validation_videos(args.src), args.seed)
    scored: dict[str, list[VideoScore]] = {}
    for split, names in splits.items():
        scored[split] = []
        for name in names:
            scored[split].append(score_video(detector, args.src / f"{name}.mp4", args.frame_step))
            print(f"{split}: {name} ({len(scored[split][-1].frames)} frames)", flush=True)

    if args.threshold is None:
        threshold = ruled_threshold(scored["calibration"], args.min_precision, args.max_false_drones_per_frame)
        rule = {"picked_on": "calibration half (drone-class boxes; drone videos, and every other kind's frames as negatives)",
                "min_precision": args.min_precision, "match_iou": MATCH_IOU, "rule": RULE}
        if args.max_false_drones_per_frame is not None:
            rule |= {"rule": RULE + CAP_RULE, "max_false_drones_per_frame": args.max_false_drones_per_frame}
    else:
        threshold = args.threshold
        rule = {"picked_on": "given (--threshold)", "min_precision": args.min_precision, "match_iou": MATCH_IOU,
                "rule": "a fixed threshold"}
    report: dict = {
        "environment": environment(args.model),
        "config": {
            "path": "swarmtrack_detector.backends.create_backend(OnnxConfig(execution_provider='cpu')).detect, native resolution",
            "nms_iou": detector.nms_iou, "score_floor": detector.score_floor, "frame_step": args.frame_step,
            "split_seed": args.seed, "threshold_rule": rule, "source": str(args.src),
            "command": "python -m swarmtrack_train.score " + " ".join(argv if argv is not None else sys.argv[1:]),
        },
        "threshold": threshold,
        "model_classes": published_classes(detector),
        "splits": splits,
        "splits_metrics": {split: split_metrics(videos, threshold, args.min_precision) for split, videos in scored.items()}
        # The whole validation set too: AP needs no threshold, so both halves may be pooled for it
        # (the threshold-bound figures of this row include the half the threshold was picked on).
        | {"all": split_metrics([v for videos in scored.values() for v in videos], threshold, args.min_precision)},
        "videos": [video_row(v, split, threshold) for split, videos in scored.items() for v in videos],
    }
    _no_ap_for_unknown_classes(report)
    synthetic = {}
    for item in args.synthetic:
        name, folder = item.split("=", 1)
        d, t = predict_folder(detector, YoloFolder(Path(folder)))
        d, t = _as_drone_task([VideoScore(name, "drone", [], d, t)])
        metrics = summarise(d, t, threshold)
        metrics.pop("ap50_by_class", None)
        synthetic[name] = {k: _r(v) for k, v in metrics.items()} | {"folder": folder}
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
