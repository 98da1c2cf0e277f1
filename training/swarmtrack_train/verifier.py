"""Train the detector's verifier: a crop classifier (background / drone / bird / airplane /
helicopter) that takes a second look at every box the detector proposes
(swarmtrack_detector.verifier).

Sized for two CPU cores: the proposer runs once over the training frames and its boxes become
windows (``crops``, minutes: ``--context`` times the box's longer side, scaled to ``--crop-px``;
2.5 and 32 px shipped); the classifier learns from those windows (``train``, about a CPU-minute
an epoch at 32 px); ``export`` writes its ONNX file beside the detector's model and names it in
that model's manifest.

- Windows: every proposal of the detector (its service path: native resolution, its NMS, the
  service's score floor) on a training frame, labelled by the object it overlaps (IoU >= 0.3: that
  object's class; < 0.1 with every object: background; in between: left out), the best-scoring
  ``--background-per-image`` background proposals of a frame (the hard ones), and every labelled
  object once more with its box jittered (so an object the proposer missed on a training frame is
  still learnt). The window is the service's own (``crop_windows``).
- Split: by video (a hash of its name), so the held-out windows come from videos the classifier
  never saw; the published numbers are the scorer's (swarmtrack_train.score), on the validation
  videos, which neither the proposer nor the verifier trained on.

CLI::

    python -m swarmtrack_train.verifier crops --proposer MODEL.onnx --data /tmp/h4/train /tmp/synth/train \\
        --stride 2 1 --out /tmp/verifier/crops.npz
    python -m swarmtrack_train.verifier train --crops /tmp/verifier/crops.npz --epochs 12 --out /tmp/verifier/run
    python -m swarmtrack_train.verifier export --weights /tmp/verifier/run/last.pt --detector MODEL.onnx
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pickle
import time
import zlib
from pathlib import Path

import numpy as np
import torch
from swarmtrack_detector.backends import OnnxConfig, create_backend
from swarmtrack_detector.nms import NESTED_MAX_AREA_RATIO, box_area, box_intersection, box_iou
from swarmtrack_detector.verifier import (
    BACKGROUND,
    CropVerifier,
    VerifierManifest,
    box_size_features,
    crop_windows,
    to_verifier_input,
)
from torch import nn

from .datasets import YoloFolder
from .evaluate import ServiceDetector, rows_to_detections
from .halmstad import CLASS_NAMES
from .postprocess import Detections
from .score import (
    HALMSTAD,
    OTHER_KINDS,
    VideoScore,
    ruled_threshold,
    score_video,
    split_calibration_test,
    split_metrics,
    validation_videos,
)

VERIFIER_CLASSES = [BACKGROUND, *CLASS_NAMES]  # output order: background first, then the bus's
CROP_PX, CONTEXT, MIN_WINDOW_PX = 32, 2.5, 24
OBJECT_IOU, BACKGROUND_IOU = 0.3, 0.1
# A part of an object: the object at least this many times its area (larger than a loose box around it).
PART_AREA_RATIO = NESTED_MAX_AREA_RATIO


def video_of(path: Path) -> str:
    """``V_DRONE_011_00031.jpg`` -> ``V_DRONE_011``; a synthetic frame (``s00012_f03_L.jpg``) ->
    its folder and scene (``close_train/s00012``)."""
    head, _, tail = path.stem.rpartition("_")
    if tail.isdigit() and head:
        return head
    return f"{path.parent.parent.name}/{path.stem.split('_')[0]}"


def jittered(boxes: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(N, 4) xyxy boxes moved by up to 15 % of their size and rescaled by 0.8-1.25: what a
    proposer's box around the same object looks like."""
    centre = (boxes[:, :2] + boxes[:, 2:]) / 2
    size = boxes[:, 2:] - boxes[:, :2]
    centre = centre + rng.uniform(-0.15, 0.15, centre.shape) * size
    size = size * rng.uniform(0.8, 1.25, size.shape)
    return np.concatenate([centre - size / 2, centre + size / 2], axis=1).astype(np.float32)


def label_proposals(proposals: np.ndarray, truth_boxes: np.ndarray, truth_classes: np.ndarray,
                    distractors: np.ndarray, part_cover: float = 0.0) -> np.ndarray:
    """(K,) int: each proposal's verifier class (0 background, 1 + the object's class), -1 where
    it half overlaps something (neither an object nor clearly background).

    ``part_cover`` > 0: a proposal lying that much inside a labelled object at least
    ``PART_AREA_RATIO`` times its area, and overlapping no object by IoU >= 0.3, is a part of that
    object (a helicopter's skid, an airliner's tail, a drone inside a loosely drawn box) and takes
    its class: the service's verifier meets such boxes, and left out they were never learnt."""
    labels = np.zeros(proposals.shape[0], dtype=np.int64)
    if truth_boxes.shape[0]:
        iou = box_iou(proposals, truth_boxes)  # (K, T)
        best = iou.argmax(axis=1)
        best_iou = iou[np.arange(proposals.shape[0]), best]
        labels[best_iou >= BACKGROUND_IOU] = -1
        if part_cover > 0:
            inside = _covered_by(proposals, truth_boxes)  # (K, T): share of each proposal inside each object
            area = box_area(proposals)[:, None]
            parts = (inside >= part_cover) & (box_area(truth_boxes)[None, :] >= PART_AREA_RATIO * area)
            whole = np.where(parts, box_area(truth_boxes)[None, :], np.inf).argmin(axis=1)  # the smallest such object
            is_part = parts.any(axis=1) & (best_iou < OBJECT_IOU)
            labels[is_part] = 1 + truth_classes[whole[is_part]]
        labels[best_iou >= OBJECT_IOU] = 1 + truth_classes[best[best_iou >= OBJECT_IOU]]
    if distractors.shape[0]:
        near = box_iou(proposals, distractors).max(axis=1) >= BACKGROUND_IOU
        labels[near & (labels == 0)] = -1
    return labels


def _covered_by(boxes: np.ndarray, others: np.ndarray) -> np.ndarray:
    """(K, T): the share of each of ``boxes``' area that lies inside each of ``others``."""
    return box_intersection(boxes, others) / np.maximum(box_area(boxes), 1e-9)[:, None]


def collect(folder: YoloFolder, proposer: ServiceDetector, stride: int, background_per_image: int,
            rng: np.random.Generator, crop_px: int = CROP_PX, context: float = CONTEXT,
            part_cover: float = 0.0) -> dict[str, np.ndarray]:
    """Windows, box sizes, labels and video names of every ``stride``-th image of a folder."""
    windows, sizes, labels, videos = [], [], [], []
    for index in range(0, len(folder), stride):
        item = folder.items[index]
        image = folder.load(index)
        proposals = proposer.detect(image).boxes_xyxy.astype(np.float32)  # score-sorted
        kinds = label_proposals(proposals, item.boxes_xyxy, item.classes.astype(np.int64), item.distractors_xyxy,
                                part_cover)
        background = np.flatnonzero(kinds == 0)[:background_per_image]
        keep = np.concatenate([np.flatnonzero(kinds > 0), background])
        boxes = np.concatenate([proposals[keep], jittered(item.boxes_xyxy, rng)])
        kind = np.concatenate([kinds[keep], 1 + item.classes.astype(np.int64)])
        if boxes.shape[0] == 0:
            continue
        windows.append(crop_windows(image, boxes, crop_px, context, MIN_WINDOW_PX))
        sizes.append(box_size_features(boxes))
        labels.append(kind)
        videos.extend([video_of(item.path)] * boxes.shape[0])
    return {"windows": np.concatenate(windows), "sizes": np.concatenate(sizes),
            "labels": np.concatenate(labels), "videos": np.asarray(videos)}


class CropNet(nn.Module):
    """About 2 million multiply-adds a 32 px window (the cost grows with the window's area):
    five 3x3 convolutions (three of stride 2), global pooling, the box's size beside the pooled
    features, two linear layers. Global pooling makes it independent of the window's side."""

    def __init__(self, num_classes: int = len(VERIFIER_CLASSES), width: int = 32, dropout: float = 0.0) -> None:
        super().__init__()

        def block(cin: int, cout: int, stride: int) -> nn.Sequential:
            return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU())

        self.width, self.dropout = width, dropout
        self.features = nn.Sequential(
            block(3, width // 2, 2), block(width // 2, width, 2), block(width, width, 1),
            block(width, 2 * width, 2), block(2 * width, 2 * width, 1), nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.head = nn.Sequential(nn.Linear(2 * width + 2, 2 * width), nn.ReLU(), nn.Dropout(dropout),
                                  nn.Linear(2 * width, num_classes))

    def forward(self, windows: torch.Tensor, sizes: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([self.features(windows), sizes], dim=1))


class Averaged(nn.Module):
    """The exported graph: the mean of its nets' probabilities (one net: its probabilities).
    Two nets trained differently erred on different windows: on the calibration half their mean
    kept more drones than the one that suppressed false drones best and suppressed more than the
    one that kept drones best."""

    def __init__(self, nets: list[CropNet]) -> None:
        super().__init__()
        self.nets = nn.ModuleList(nets)

    def forward(self, windows: torch.Tensor, sizes: torch.Tensor) -> torch.Tensor:
        return torch.stack([torch.softmax(net(windows, sizes), dim=1) for net in self.nets]).mean(dim=0)


def load_net(weights: Path) -> tuple[CropNet, dict]:
    """A trained net (eval mode) and its checkpoint's fields."""
    checkpoint = torch.load(weights, map_location="cpu")
    checkpoint.setdefault("crop_px", CROP_PX)  # checkpoints from before the window was a setting
    checkpoint.setdefault("context", CONTEXT)
    net = CropNet(width=checkpoint["width"], dropout=checkpoint.get("dropout", 0.0))
    net.load_state_dict(checkpoint["state_dict"])
    return net.eval(), checkpoint


def held_out(videos: np.ndarray, fraction: float) -> np.ndarray:
    """(N,) bool: the windows of videos whose name hashes into the held-out ``fraction``."""
    names, inverse = np.unique(videos, return_inverse=True)
    chosen = np.array([zlib.crc32(name.encode()) % 1000 < 1000 * fraction for name in names])
    return chosen[inverse]


def augment(windows: np.ndarray, sizes: np.ndarray, rng: np.random.Generator,
            strong: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Left-right flips, brightness and contrast, and the size by up to 10 %; ``strong`` adds what
    else differs between videos (shifts of up to 2 px, colour casts, a fifth in grey, sensor noise).
    On the calibration half, the strong set cost drone AP (the verifier took more real drones
    for birds), so the shipped verifier was trained without it."""
    n = windows.shape[0]
    windows = windows.astype(np.float32)
    flip = rng.random(n) < 0.5
    windows[flip] = windows[flip, :, ::-1]
    gain = rng.uniform(0.75, 1.25, (n, 1, 1, 1))
    offset = rng.uniform(-20, 20, (n, 1, 1, 1))
    if strong:
        for axis in (1, 2):
            windows = np.roll(windows, int(rng.integers(-2, 3)), axis=axis)  # one shift a batch and axis
        grey = rng.random(n) < 0.2
        windows[grey] = windows[grey].mean(axis=3, keepdims=True)
        gain = gain * rng.uniform(0.9, 1.1, (n, 1, 1, 3))
        windows += rng.normal(0.0, 1.0, windows.shape).astype(np.float32) * rng.uniform(0, 8, (n, 1, 1, 1))
    windows = windows * gain + offset
    sizes = sizes + np.log2(rng.uniform(0.9, 1.1, sizes.shape)).astype(np.float32)
    return np.clip(windows, 0, 255), sizes


def confusion(net: nn.Module, windows: np.ndarray, sizes: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(C, C) counts: rows the true class, columns the predicted one."""
    net.eval()
    predicted = [np.empty(0, dtype=np.int64)]
    with torch.no_grad():
        for start in range(0, windows.shape[0], 2048):
            logits = net(torch.from_numpy(to_verifier_input(windows[start:start + 2048])),
                         torch.from_numpy(sizes[start:start + 2048]))
            predicted.append(logits.argmax(dim=1).numpy())
    counts = np.zeros((len(VERIFIER_CLASSES),) * 2, dtype=np.int64)
    np.add.at(counts, (labels, np.concatenate(predicted)), 1)
    return counts


def train(args: argparse.Namespace) -> None:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    data = np.load(args.crops)
    valid = data["labels"] >= 0
    windows, sizes, labels = data["windows"][valid], data["sizes"][valid], data["labels"][valid]
    crop_px = windows.shape[1]  # the side the windows were cut at (crops --crop-px)
    context = float(data["context"]) if "context" in data.files else CONTEXT  # crops --context
    hold = held_out(data["videos"][valid], args.held_out)
    train_idx, val_idx = np.flatnonzero(~hold), np.flatnonzero(hold)
    counts = np.bincount(labels[train_idx], minlength=len(VERIFIER_CLASSES))
    # Inverse square-root frequency: the rare classes count, background does not swamp them.
    class_weight = torch.tensor((counts.max() / np.maximum(counts, 1)) ** 0.5, dtype=torch.float32)
    net = CropNet(width=args.width, dropout=args.dropout)
    optimiser = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-4)
    steps_per_epoch = max(1, train_idx.size // args.batch)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, args.lr, total_steps=args.epochs * steps_per_epoch)
    loss_fn = nn.CrossEntropyLoss(weight=class_weight)
    args.out.mkdir(parents=True, exist_ok=True)
    log = (args.out / "results.jsonl").open("a")
    print(f"windows: train {train_idx.size} ({dict(zip(VERIFIER_CLASSES, counts.tolist()))}), held out {val_idx.size}")
    started, cpu_started = time.time(), time.process_time()
    for epoch in range(1, args.epochs + 1):
        net.train()
        order = rng.permutation(train_idx)
        total = 0.0
        for step in range(steps_per_epoch):
            batch = order[step * args.batch:(step + 1) * args.batch]
            batch_windows, batch_sizes = augment(windows[batch], sizes[batch], rng, args.strong_augment)
            logits = net(torch.from_numpy(to_verifier_input(batch_windows)), torch.from_numpy(batch_sizes))
            loss = loss_fn(logits, torch.from_numpy(labels[batch]))
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            schedule.step()
            total += loss.item()
        table = confusion(net, windows[val_idx], sizes[val_idx], labels[val_idx])
        recall = (np.diag(table) / np.maximum(table.sum(axis=1), 1)).round(3)
        row = {"epoch": epoch, "loss": round(total / steps_per_epoch, 4), "minutes": round((time.time() - started) / 60, 2),
               "cpu_minutes": round((time.process_time() - cpu_started) / 60, 2),
               "held_out_recall": dict(zip(VERIFIER_CLASSES, recall.tolist())), "confusion": table.tolist()}
        print(json.dumps(row), flush=True)
        log.write(json.dumps(row) + "\n")
        log.flush()
        torch.save({"width": net.width, "dropout": net.dropout, "crop_px": crop_px, "context": context,
                    "state_dict": net.state_dict(), "epoch": epoch}, args.out / "last.pt")


def training_record(weights: Path, epoch: int, parameters: int) -> dict:
    """What the run beside ``weights`` logged up to ``epoch`` (its results.jsonl): epochs, CPU
    minutes, the held-out videos' recall per class."""
    log = weights.parent / "results.jsonl"
    rows = [json.loads(line) for line in log.read_text().splitlines()] if log.is_file() else []
    rows = [row for row in rows if row["epoch"] <= epoch][-epoch:]
    record: dict = {"epochs": epoch, "parameters": parameters}
    if rows:
        record |= {"cpu_minutes": rows[-1]["cpu_minutes"], "held_out_recall": rows[-1]["held_out_recall"]}
    return record


def export(args: argparse.Namespace) -> None:
    """The ONNX file (probabilities out: the mean of the given nets'); with ``--detector``, beside
    that model and named in its manifest (and in the int8 twin's, where there is one)."""
    loaded = [load_net(weights) for weights in args.weights]
    windows = {(checkpoint["crop_px"], checkpoint["context"]) for _, checkpoint in loaded}
    if len(windows) != 1:
        raise SystemExit(f"the nets were trained on different windows (side, context) {sorted(windows)}: "
                         "average nets of one kind")
    crop_px, context = windows.pop()
    detectors = [Path(d) for d in args.detector]
    out = args.out or detectors[0].with_name(detectors[0].stem + "_verifier.onnx")
    example = (torch.zeros(2, 3, crop_px, crop_px), torch.zeros(2, 2))
    torch.onnx.export(Averaged([net for net, _ in loaded]), example, str(out), input_names=["windows", "sizes"],
                      output_names=["probabilities"], opset_version=13, dynamo=False,
                      dynamic_axes={"windows": {0: "boxes"}, "sizes": {0: "boxes"}, "probabilities": {0: "boxes"}})
    import onnx  # torch's exporter needs it, so the training environment has it

    # The window's context in the file itself, for tune (its side is the input's shape; the
    # manifest says both for the service).
    model = onnx.load(str(out))
    model.metadata_props.add(key="context", value=str(context))
    onnx.save(model, str(out))
    print(f"wrote {out}")
    training = {"nets": [training_record(weights, checkpoint["epoch"], sum(p.numel() for p in net.parameters()))
                         for weights, (net, checkpoint) in zip(args.weights, loaded)], "reproduce": args.reproduce}
    for detector in detectors:
        if detector.parent.resolve() != out.parent.resolve():
            raise SystemExit(f"the verifier must lie beside {detector}")
        manifest_path = detector.with_suffix(".json")
        manifest = json.loads(manifest_path.read_text())
        manifest["verifier"] = {
            "file": out.name, "class_names": VERIFIER_CLASSES, "crop_px": crop_px, "context": context,
            "min_window_px": MIN_WINDOW_PX, "score_power": args.score_power, "object_power": args.object_power,
            "max_crops": args.max_crops, "min_score": args.min_score, "sha256": hashlib.sha256(out.read_bytes()).hexdigest(), "training": training,
        }
        manifest_path.write_text(json.dumps(manifest, indent=1) + "\n")
        print(f"named it in {manifest_path}")


class VerdictRecorder:
    """The detector without its verifier, as score.score_video drives it, keeping every frame's
    rows and each verifier's probabilities for them, so that any verifier at any score power can
    be scored after one pass over the videos."""

    def __init__(self, detector: Path, verifiers: list[CropVerifier], max_crops: int, threads: int) -> None:
        self.backend = create_backend(OnnxConfig(model_path=detector, verify=False, execution_provider="cpu",
                                                 intra_op_threads=threads))
        self.verifiers, self.max_crops = verifiers, max_crops
        self.frames: list[tuple[np.ndarray, list[np.ndarray]]] = []

    def detect(self, image: np.ndarray) -> Detections:
        rows = self.backend.detect(image)[: self.max_crops]
        nothing = np.zeros((0, len(VERIFIER_CLASSES)), np.float32)
        self.frames.append((rows, [v.probabilities(image, rows[:, :4]) if rows.shape[0] else nothing
                                   for v in self.verifiers]))
        return rows_to_detections(rows)


def window_of(verifier_onnx: Path) -> tuple[int, float]:
    """The window an exported verifier takes: its side (the input is (boxes, 3, side, side)) and
    its context (written by ``export``; files from before it have the shipped 2.5)."""
    import onnx

    model = onnx.load(str(verifier_onnx))
    side = int(model.graph.input[0].type.tensor_type.shape.dim[2].dim_value)
    context = {p.key: p.value for p in model.metadata_props}.get("context", CONTEXT)
    return side, float(context)


def _recorded_pass(args: argparse.Namespace, recorder: VerdictRecorder) -> list:
    """The calibration videos' rows and probabilities: from ``--record`` where that file was written
    by a pass with the same detector, verifiers and frames, else by a pass now (then saved there)."""
    key = {"detector": hashlib.sha256(args.detector.read_bytes()).hexdigest(),
           "verifiers": [hashlib.sha256(path.read_bytes()).hexdigest() for path in args.verifier],
           "max_crops": args.max_crops, "frame_step": args.frame_step, "seed": args.seed, "src": str(args.src)}
    if args.record and args.record.is_file():
        with args.record.open("rb") as f:
            saved = pickle.load(f)
        if saved["key"] == key:
            print(f"recorded pass read from {args.record}", flush=True)
            return saved["recorded"]
        print(f"{args.record} is of another pass: running again", flush=True)
    recorded = []
    for name in split_calibration_test(validation_videos(args.src), args.seed)["calibration"]:
        recorder.frames = []
        recorded.append((score_video(recorder, args.src / f"{name}.mp4", args.frame_step), recorder.frames))
        print(f"{name}: {len(recorder.frames)} frames", flush=True)
    if args.record:
        args.record.parent.mkdir(parents=True, exist_ok=True)
        with args.record.open("wb") as f:
            pickle.dump({"key": key, "recorded": recorded}, f)
    return recorded


def tune(args: argparse.Namespace) -> None:
    """Each verifier at each score power, on the calibration half only (the test half stays for
    score.py's report), against the proposer alone."""
    verifiers = []
    for path in args.verifier:
        side, context = window_of(path)
        manifest = VerifierManifest(file=path.name, class_names=VERIFIER_CLASSES, crop_px=side, context=context,
                                    min_window_px=MIN_WINDOW_PX)
        verifiers.append(CropVerifier(manifest, path.parent, {n: i for i, n in enumerate(CLASS_NAMES)}))
    recorder = VerdictRecorder(args.detector, verifiers, args.max_crops, args.threads)
    floor = recorder.backend.config.score_threshold
    recorded = _recorded_pass(args, recorder)
    print(f"| verifier | score power / object power | threshold | drone AP@0.3 / AP@0.5 | P / R, IoU 0.3 (P with non-drone frames) | "
          f"own R at P >= {args.min_precision} | false drones / frame: bird / airplane / helicopter (worst video) | "
          "bird / airplane / helicopter AP@0.5 |")
    print("|---|---|---|---|---|---|---|---|")
    object_powers = [None] + [p for p in args.object_powers if p not in args.powers]
    trials = [(None, None, None)] + [(k, power, object_power) for k in range(len(verifiers)) for power in args.powers
                                     for object_power in object_powers]
    for which, power, object_power in trials:  # (None, None, None): the proposer alone
        videos = []
        for video, frames in recorded:
            detections = []
            for rows, probabilities in frames:
                if which is not None and rows.shape[0]:
                    looked_at = rows[:, 4] >= args.min_score
                    rows = verifiers[which].combine(
                        rows, looked_at, probabilities[which][looked_at] if looked_at.any() else None, power,
                        object_power)
                    rows = rows[rows[:, 4] >= floor]
                detections.append(rows_to_detections(rows))
            videos.append(VideoScore(video.name, video.kind, video.frames, detections, video.truths))
        threshold = ruled_threshold(videos, args.min_precision,
                                    None if args.max_false_drones_per_frame < 0 else args.max_false_drones_per_frame)
        m = split_metrics(videos, threshold, args.min_precision)
        c = m["classes"]
        name = "none (the proposer alone)" if which is None else f"`{args.verifier[which]}`"
        powers = '-' if power is None else f"{power} / {power if object_power is None else object_power}"
        print(f"| {name} | {powers} | {threshold:.3f} | {m['ap30']:.3f} / {m['ap50']:.3f} | "
              f"{m['precision_iou30']:.2f} / {m['recall_iou30']:.2f} ({m['precision_iou30_with_negatives']:.2f}) | "
              f"{m['own_recall_iou30']:.2f} | "
              + " / ".join(f"{c[k]['false_drones_per_frame']:.3f}" for k in OTHER_KINDS)
              + f" ({max(c[k]['worst_video_false_drones_per_frame'] for k in OTHER_KINDS):.3f}) | "
              + " / ".join(f"{c[k]['ap50']:.2f}" for k in OTHER_KINDS) + " |", flush=True)


def crops(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(args.seed)
    proposer = ServiceDetector(args.proposer, threads=args.threads)
    if proposer.manifest.model_dump().get("verifier"):
        raise SystemExit("the proposer already has a verifier: give the model without one")
    strides = args.stride + [args.stride[-1]] * (len(args.data) - len(args.stride))
    parts = []
    for source, stride in zip(args.data, strides):
        started = time.time()
        parts.append(collect(YoloFolder(source), proposer, stride, args.background_per_image, rng, args.crop_px,
                             args.context, args.part_cover))
        print(f"{source}: {parts[-1]['labels'].size} windows in {time.time() - started:.0f} s "
              f"({np.bincount(parts[-1]['labels'] + 1, minlength=6).tolist()} left-out/bg/drone/bird/airplane/helicopter)",
              flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(args.out, context=np.float64(args.context), **{key: np.concatenate([p[key] for p in parts]) for key in parts[0]})


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("crops", help="run the proposer over training folders and save labelled windows")
    c.add_argument("--proposer", type=Path, required=True, help="the detector's ONNX model (without a verifier)")
    c.add_argument("--data", type=Path, nargs="+", required=True)
    c.add_argument("--stride", type=int, nargs="+", default=[1], help="every n-th image, per folder (the last repeats)")
    c.add_argument("--background-per-image", type=int, default=8)
    c.add_argument("--crop-px", type=int, default=CROP_PX, help="the side windows are scaled to")
    c.add_argument("--context", type=float, default=CONTEXT, help="a window's side in multiples of its box's longer side")
    c.add_argument("--part-cover", type=float, default=0.0,
                   help="label a proposal lying this much inside a much larger object as that object (0: left out)")
    c.add_argument("--threads", type=int, default=1)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--out", type=Path, required=True)
    t = sub.add_parser("train", help="train the crop classifier")
    t.add_argument("--crops", type=Path, required=True)
    t.add_argument("--epochs", type=int, default=12)
    t.add_argument("--batch", type=int, default=256)
    t.add_argument("--lr", type=float, default=3e-3)
    t.add_argument("--width", type=int, default=32)
    t.add_argument("--dropout", type=float, default=0.0, help="before the last layer")
    t.add_argument("--strong-augment", action="store_true", help="also shifts, colour casts, grey, noise")
    t.add_argument("--held-out", type=float, default=0.1, help="fraction of the videos held out")
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", type=Path, required=True)
    u = sub.add_parser("tune", help="score the verifier at several score powers on the calibration half")
    u.add_argument("--detector", type=Path, required=True, help="the proposer's ONNX model")
    u.add_argument("--verifier", type=Path, nargs="+", required=True, help="verifier ONNX files (export --out)")
    u.add_argument("--powers", type=float, nargs="+", default=[0.5, 1.0, 2.0])
    u.add_argument("--object-powers", type=float, nargs="*", default=[],
                   help="also each of these powers on p(an object), the score power then on p(class | an object)")
    u.add_argument("--record", type=Path, help="save the pass's rows and probabilities here, or read them if saved")
    u.add_argument("--max-crops", type=int, default=100)
    u.add_argument("--min-score", type=float, default=0.2, help="proposals under it are left unverified")
    u.add_argument("--src", type=Path, default=HALMSTAD)
    u.add_argument("--frame-step", type=int, default=3)
    u.add_argument("--seed", type=int, default=0)
    u.add_argument("--min-precision", type=float, default=0.9)
    u.add_argument("--max-false-drones-per-frame", type=float, default=0.05, metavar="F",
                   help="the threshold is also at least the lowest at which every video of another kind has at most F "
                        "false drones a frame, as score.py picks it (negative: the precision rule alone)")
    u.add_argument("--threads", type=int, default=2)
    e = sub.add_parser("export", help="write the ONNX file beside the detector and name it in its manifest")
    e.add_argument("--weights", type=Path, nargs="+", required=True, help="one net, or several to average")
    e.add_argument("--detector", type=Path, nargs="*", default=[],
                   help="the detector's ONNX models (float, int8): their manifests name the verifier")
    e.add_argument("--out", type=Path, help="where to write it (default: beside the first --detector)")
    e.add_argument("--reproduce", nargs="*", default=[], help="the commands that made it, for the manifest")
    e.add_argument("--score-power", type=float, default=1.0)
    e.add_argument("--object-power", type=float, help="the power on p(an object) (default: the score power)")
    e.add_argument("--max-crops", type=int, default=100)
    e.add_argument("--min-score", type=float, default=0.2)
    args = parser.parse_args(argv)
    {"crops": crops, "train": train, "tune": tune, "export": export}[args.command](args)


if __name__ == "__main__":
    main()
