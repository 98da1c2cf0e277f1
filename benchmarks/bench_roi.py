"""ROI mode against full-frame detection, frame by frame on the simulator's left images.

For each scenario: renders the frames once, then runs the detector's backend on every whole left
image and ROI mode (swarmtrack_detector.roi, its own detections guiding the next frames, as one
worker does) on the same images, and prints per mode: ms a frame (p50 / p95, the model and the
tiling together), the pixels the model saw a frame, the share of frames detected whole, and the
left boxes' recall and precision against the simulator's boxes (IoU >= 0.5, drones at least half
visible; detections scoring >= 0.5). One thread (``--threads``), the shipped int8 model unless
``--model``.

    .venv/bin/python benchmarks/bench_roi.py [--scenarios hd_30 paper_30] [--frames 60] [--set tile_px=96 ...]
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import time

import cv2
import numpy as np

from swarmtrack_camera.sim import Simulator, load_scenario
from swarmtrack_camera.sim.scenario import resolve_scenario
from swarmtrack_detector.backends import OnnxConfig, create_backend
from swarmtrack_detector.nms import box_iou
from swarmtrack_detector.roi import RoiDetector, RoiSettings

import provenance  # benchmarks/provenance.py

MATCH_IOU = 0.5
SCORE = 0.5
MIN_VISIBLE = 0.5


def matched(truth: np.ndarray, rows: np.ndarray) -> tuple[int, int]:
    """(true boxes found, detections that found one), greedy by IoU."""
    rows = rows[rows[:, 4] >= SCORE]
    if truth.shape[0] == 0 or rows.shape[0] == 0:
        return 0, 0
    iou = box_iou(truth, rows[:, :4])
    found = 0
    while iou.size and iou.max() >= MATCH_IOU:
        t, d = np.unravel_index(np.argmax(iou), iou.shape)
        iou[t, :] = 0.0
        iou[:, d] = 0.0
        found += 1
    return found, found


def run_mode(name, detect, frames):
    times, pixels, whole = [], [], 0
    truths = found = dets = 0
    for frame in frames:
        t0 = time.perf_counter()
        rows, frame_pixels, was_whole = detect(frame)
        times.append(time.perf_counter() - t0)
        pixels.append(frame_pixels)
        whole += was_whole
        visible = (frame.visible_left >= MIN_VISIBLE) & np.isfinite(frame.boxes_left[:, 0])
        truth = frame.boxes_left[visible]
        hit, _ = matched(truth, rows)
        truths += truth.shape[0]
        found += hit
        dets += int((rows[:, 4] >= SCORE).sum())
    times_ms = np.array(times[3:]) * 1e3  # the first frames warm the tile shapes
    return {"mode": name, "p50": np.percentile(times_ms, 50), "p95": np.percentile(times_ms, 95),
            "mpx": np.mean(pixels) / 1e6, "whole": whole / len(frames),
            "recall": found / max(truths, 1), "precision": found / max(dets, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenarios", nargs="+", default=["hd_30", "paper_30"])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--model", default=None, help="ONNX model (default: the shipped one)")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="RoiSettings fields")
    args = parser.parse_args()
    overrides = dict(item.split("=", 1) for item in args.set)
    settings = RoiSettings.model_validate({"enabled": True, **overrides})
    backend = create_backend(OnnxConfig(model_path=args.model, intra_op_threads=args.threads))
    print(f"{provenance.cpu_model()}, load {provenance.load_1min()} | model {backend.model_path.name}, {args.threads} thread(s) | {settings}")
    print(f"{'scenario':<14} {'mode':<6} {'p50 ms':>7} {'p95 ms':>7} {'Mpx':>6} {'whole':>6} {'recall':>7} {'prec.':>6}")
    for scenario_name in args.scenarios:
        scenario = load_scenario(resolve_scenario(scenario_name))
        sim = Simulator(scenario, scenario.build_rig())
        frames = [sim.step() for _ in range(args.frames)]
        backend.warmup(frames[0].left.shape[:2])
        full_pixels = frames[0].left.shape[0] * frames[0].left.shape[1]
        roi = RoiDetector(backend, settings)

        def full(frame):
            return backend.detect(frame.left), full_pixels, True

        def tiled(frame):
            rows = roi.detect(frame.left, frame.seq)
            plan = roi.last_plan
            return rows, full_pixels if plan.whole_frame else plan.pixels, plan.whole_frame

        def half(frame):
            small = cv2.resize(frame.left, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
            rows = backend.detect(small)
            rows[:, :4] *= 2.0
            return rows, full_pixels // 4, True

        for result in (run_mode("full", full, frames), run_mode("half", half, frames), run_mode("roi", tiled, frames)):
            print(f"{scenario_name:<14} {result['mode']:<6} {result['p50']:7.1f} {result['p95']:7.1f} "
                  f"{result['mpx']:6.2f} {result['whole']:6.2f} {result['recall']:7.3f} {result['precision']:6.3f}")


if __name__ == "__main__":
    main()
