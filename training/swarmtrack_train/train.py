"""Train the detector on YOLO folders.

Defaults follow the paper's recipe (section 4): SGD, momentum 0.9, weight decay 5e-4, learning
rate 1e-3 with one warm-up epoch and a cosine schedule. The paper fine-tuned COCO weights; this
model trains from scratch, for which a larger ``--lr`` (0.01-0.02, the YOLOv6 from-scratch value)
converges much faster within a CPU budget. BatchNorm weights and biases get no weight decay, and
an exponential moving average (EMA) of the weights is what gets validated and saved.
``--time-budget-min`` makes the schedule follow wall time, for a CPU shared with other work.

Training runs on random ``--imgsz`` crops of full-resolution frames (see datasets.py), so one
"epoch" is ``--epoch-size`` crops drawn by the ``--weights`` of the ``--data`` folders.

CLI:
``python -m swarmtrack_train.train --data /tmp/halmstad_yolo/train /tmp/synth/train --val /tmp/halmstad_yolo/val
  --val-negatives /tmp/halmstad_yolo/val_birds --epochs 20 --out runs/drone``
"""

from __future__ import annotations

import argparse
import copy
import itertools
import json
import math
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader
from tqdm import tqdm

from .checkpoint import load_checkpoint, save_checkpoint
from .datasets import AugmentConfig, TrainCrops, YoloFolder, collate_crops
from .evaluate import TorchPredictor, evaluate_model
from .loss import DetectionLoss, LossConfig
from .model import DetectorConfig, DroneYolo, count_parameters, with_classes
from .onnx_init import calibrate_batchnorm, load_onnx_weights, max_difference_to_onnx


class ModelEMA:
    """Exponential moving average of weights and buffers; the decay ramps up from 0 over the
    first ~``tau`` updates so early random weights are forgotten quickly."""

    def __init__(self, model: nn.Module, decay: float = 0.999, tau: float = 500.0):
        self.ema = copy.deepcopy(model).eval()
        for p in self.ema.parameters():
            p.requires_grad_(False)
        self.decay, self.tau, self.updates = decay, tau, 0

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / self.tau))
        source = model.state_dict()
        for name, value in self.ema.state_dict().items():
            if value.dtype.is_floating_point:
                value.mul_(d).add_(source[name].detach(), alpha=1 - d)
            else:
                value.copy_(source[name])


def build_optimizer(model: nn.Module, lr: float, momentum: float, weight_decay: float) -> torch.optim.SGD:
    """SGD with weight decay on conv weights only (not on BatchNorm scales or biases)."""
    decay, no_decay = [], []
    for module in model.modules():
        for name, param in module.named_parameters(recurse=False):
            if isinstance(module, nn.BatchNorm2d) or name == "bias":
                no_decay.append(param)
            else:
                decay.append(param)
    return torch.optim.SGD(
        [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
        lr=lr, momentum=momentum, nesterov=True,
    )


def schedule_progress(step: int, total_steps: int, elapsed_s: float, budget_s: float | None,
                      cpu_s: float = 0.0, cpu_budget_s: float | None = None) -> float:
    """Fraction of training done: by steps, by wall time when a time budget is set (the cosine
    then ends on time however busy the shared CPU is), or by this process's CPU time when a CPU
    budget is set (runs of different configurations then get the same compute however busy the
    machine), whichever is furthest."""
    by_time = elapsed_s / budget_s if budget_s else 0.0
    by_cpu = cpu_s / cpu_budget_s if cpu_budget_s else 0.0
    return min(1.0, max(step / max(total_steps, 1), by_time, by_cpu))


def learning_rate(step: int, progress: float, warmup_steps: int, lr: float, final_fraction: float) -> float:
    """Linear warm-up over the first steps, then cosine decay from ``lr`` to ``lr * final_fraction``
    as ``progress`` goes from 0 to 1."""
    if step < warmup_steps:
        return lr * (step + 1) / warmup_steps
    return lr * (final_fraction + (1 - final_fraction) * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0))))


def _short_name(path: str | Path) -> str:
    """Last two path parts, e.g. 'halmstad_yolo/val': tells apart folders that share a name."""
    return "/".join(Path(path).parts[-2:])


def _worker_init(_: int) -> None:
    # Each loader worker decodes and augments with one thread; torch's threads go to training.
    cv2.setNumThreads(1)
    torch.set_num_threads(1)


def init_from_onnx(path: Path, loader: DataLoader, calibration_batches: int) -> DroneYolo:
    """The exported model's weights in the training model (onnx_init.py), checked against
    onnxruntime on training crops before and after its BatchNorm statistics are calibrated on them."""
    model = load_onnx_weights(path)
    batches = [images for images, _ in itertools.islice(iter(loader), max(calibration_batches, 1))]
    probe = batches[0][:4].numpy()
    before = max_difference_to_onnx(model, path, probe)
    calibrate_batchnorm(model, batches)
    after = max_difference_to_onnx(model, path, probe)
    print(json.dumps({"init_onnx": str(path), "max_abs_difference_to_onnxruntime": [before, after],
                      "bn_calibration_images": sum(len(b) for b in batches)}), flush=True)
    if max(before, after) > 1e-2:
        raise RuntimeError(f"the loaded weights differ from {path} by {max(before, after):.2e}")
    return model.train()


def train(args: argparse.Namespace) -> dict:
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    folders = [YoloFolder(p, single_class=args.single_class) for p in args.data]
    num_classes = max(f.num_classes() for f in folders)
    if args.names and len(args.names) != num_classes:
        raise ValueError(f"--names gives {len(args.names)} classes, the data has {num_classes}")
    augment = AugmentConfig(
        crop_size=args.imgsz, mosaic_probability=args.mosaic, scale_min=args.scale[0], scale_max=args.scale[1]
    )
    dataset = TrainCrops(folders, args.weights, augment, samples_per_epoch=args.epoch_size)
    loader = DataLoader(
        dataset, batch_size=args.batch, num_workers=args.workers, collate_fn=collate_crops,
        worker_init_fn=_worker_init, persistent_workers=args.workers > 0, drop_last=True,
    )
    val_folders = {_short_name(p): YoloFolder(p, single_class=args.single_class) for p in [*args.val, *args.val_negatives]}

    if args.resume_weights and args.init_onnx:
        raise ValueError("give --resume-weights or --init-onnx, not both")
    if args.resume_weights:
        model, _ = load_checkpoint(args.resume_weights)
        model = with_classes(model, num_classes).train()
    elif args.init_onnx:
        # The exported model may know fewer classes than the data (the drone-only detector as the
        # start of a four-class one): its classifier grows, its drone row kept.
        model = with_classes(init_from_onnx(args.init_onnx, loader, args.bn_calibration_batches), num_classes).train()
    else:
        model = DroneYolo(DetectorConfig(num_classes=num_classes, widths=tuple(args.widths), depths=tuple(args.depths), head_width=args.head_width))
    criterion = DetectionLoss(LossConfig(score_target=args.score_target))
    optimizer = build_optimizer(model, args.lr, args.momentum, args.weight_decay)
    ema = ModelEMA(model)
    steps_per_epoch = len(loader)
    total_steps = steps_per_epoch * args.epochs
    warmup_steps = max(int(args.warmup_epochs * steps_per_epoch), 1)
    print(json.dumps({"parameters": count_parameters(model), "train_images": [len(f) for f in folders],
                      "steps_per_epoch": steps_per_epoch, "epochs": args.epochs}), flush=True)

    history, best_ap, step, started = [], -1.0, 0, time.time()
    budget_s = args.time_budget_min * 60 if args.time_budget_min else None
    cpu_budget_s = args.cpu_budget_min * 60 if args.cpu_budget_min else None
    cpu_started = time.process_time()  # every thread of this process (loader workers are not counted)

    def progress_now() -> float:
        return schedule_progress(step, total_steps, time.time() - started, budget_s,
                                 time.process_time() - cpu_started, cpu_budget_s)

    steps_this_epoch = 0
    for epoch in range(args.epochs):
        model.train()
        sums = {"loss": 0.0, "cls": 0.0, "box": 0.0, "positives": 0}
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{args.epochs}", unit="batch", mininterval=args.log_interval)
        for images, targets in bar:
            progress = progress_now()
            if progress >= 1.0:
                break
            lr = learning_rate(step, progress, warmup_steps, args.lr, args.final_lr_fraction)
            momentum = args.momentum if step >= warmup_steps else 0.8 + (args.momentum - 0.8) * step / warmup_steps
            for group in optimizer.param_groups:
                group["lr"], group["momentum"] = lr, momentum
            cls_logits, reg, grid = model(images)
            loss, parts = criterion(cls_logits, reg, grid, targets)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            optimizer.step()
            ema.update(model)
            step += 1
            steps_this_epoch += 1
            sums["loss"] += float(loss.detach())
            for key in ("cls", "box", "positives"):
                sums[key] += parts[key]
            bar.set_postfix(loss=f"{float(loss.detach()):.3f}", cls=f"{parts['cls']:.3f}", box=f"{parts['box']:.3f}", lr=f"{lr:.2e}", refresh=False)
        record = {"epoch": epoch + 1, "lr": lr, "minutes": round((time.time() - started) / 60, 2),
                  "cpu_minutes": round((time.process_time() - cpu_started) / 60, 2)}
        record.update({k: round(v / max(steps_this_epoch, 1), 4) for k, v in sums.items()})
        record["steps"], steps_this_epoch = steps_this_epoch, 0
        if val_folders:
            metrics = evaluate_model(
                TorchPredictor(ema.ema), val_folders, threshold=None, min_precision=args.min_precision,
                pick_on=[_short_name(p) for p in [*args.val[:1], *args.val_negatives]],
                max_images=args.val_images, seed=args.seed,
            )
            record["val"] = {name: {k: round(v, 4) if isinstance(v, float) else v for k, v in m.items()} for name, m in metrics.items()}
            # best.pt: mean AP50 over the folders with targets (real and synthetic count alike).
            main_ap = float(np.mean([metrics[_short_name(p)]["ap50"] for p in args.val]))
        else:
            main_ap = -record["loss"]
        history.append(record)
        print(json.dumps(record), flush=True)
        with (out / "results.jsonl").open("a") as log:
            log.write(json.dumps(record) + "\n")
        extra = {"epoch": epoch + 1, "record": record, "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}}
        save_checkpoint(out / "last.pt", ema.ema, extra)
        if main_ap > best_ap:
            best_ap = main_ap
            save_checkpoint(out / "best.pt", ema.ema, extra)
        if progress_now() >= 1.0:
            print(json.dumps({"finished": "schedule complete", "epoch": epoch + 1, "steps": step}), flush=True)
            break
    return {"best_ap50": best_ap, "history": history}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description="Train the swarmtrack drone detector.")
    parser.add_argument("--data", nargs="+", required=True, help="YOLO folders / list files (training)")
    parser.add_argument("--weights", type=float, nargs="+", default=None, help="sampling weight per --data")
    parser.add_argument("--val", nargs="*", default=[], help="validation folders; their mean AP50 picks best.pt")
    parser.add_argument("--val-negatives", nargs="*", default=[], help="target-free validation folders (birds)")
    parser.add_argument("--val-images", type=int, default=400, help="images per validation folder each epoch")
    parser.add_argument("--names", nargs="*", default=["drone"])
    parser.add_argument("--single-class", action="store_true", help="map every class id to 0")
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--epoch-size", type=int, default=None, help="crops per epoch (default: number of images)")
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--imgsz", type=int, default=320, help="training crop side (multiple of 16)")
    parser.add_argument("--scale", type=float, nargs=2, default=(0.6, 1.6), help="random image scale range")
    parser.add_argument("--mosaic", type=float, default=0.5)
    parser.add_argument("--lr", type=float, default=1e-3, help="peak learning rate (paper: 1e-3)")
    parser.add_argument("--final-lr-fraction", type=float, default=0.01)
    parser.add_argument("--momentum", type=float, default=0.9)
    parser.add_argument("--weight-decay", type=float, default=5e-4)
    parser.add_argument("--warmup-epochs", type=float, default=1.0)
    parser.add_argument("--min-precision", type=float, default=0.9,
                        help="validation threshold: highest recall at this precision on the first --val folder plus the negatives")
    parser.add_argument("--widths", type=int, nargs=4, default=list(DetectorConfig().widths))
    parser.add_argument("--depths", type=int, nargs=3, default=list(DetectorConfig().depths))
    parser.add_argument("--head-width", type=int, default=DetectorConfig().head_width)
    parser.add_argument("--score-target", choices=["iou", "aligned"], default="iou",
                        help="class target of a box's best cell: its IoU (YOLOv6) or 1 (scores comparable across loosely labelled videos)")
    parser.add_argument("--resume-weights", type=Path, default=None, help="start from a checkpoint's weights (fine-tune)")
    parser.add_argument("--init-onnx", type=Path, default=None,
                        help="start from an exported model's folded weights (fine-tune; architecture from its manifest)")
    parser.add_argument("--bn-calibration-batches", type=int, default=8,
                        help="--init-onnx: training batches that set the BatchNorm statistics before the first step")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--workers", type=int, default=0, help="loader processes; 0 is fastest on 2 cores (no thread oversubscription)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--time-budget-min", type=float, default=None,
                        help="wall-clock budget: the cosine schedule runs on elapsed time and training stops when it is spent")
    parser.add_argument("--cpu-budget-min", type=float, default=None,
                        help="CPU-time budget (this process, all its threads): the schedule runs on CPU time, so "
                             "configurations compared on a shared machine get the same compute")
    parser.add_argument("--log-interval", type=float, default=30.0, help="seconds between progress-bar updates")
    parser.add_argument("--out", type=Path, default=Path("/tmp/swarmtrack_runs/drone"))
    return parser


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    result = train(args)
    print(json.dumps({"best_ap50": result["best_ap50"]}), flush=True)


if __name__ == "__main__":
    main()
