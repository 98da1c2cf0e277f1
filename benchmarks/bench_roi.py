"""ROI mode against whole-frame detection: the detector alone, and the whole pipeline.

``frames``: renders each scenario's frames once, then runs the detector's backend on every whole
left image, on the image at half scale, and in ROI mode (swarmtrack_detector.roi, its own
detections guiding the next frames, as one worker does) on the same images, and prints per mode:
ms a frame (p50 / p95, the model and the tiling together), the pixels the model saw a frame, the
share of frames detected whole, and the left boxes' recall and precision against the simulator's
boxes (IoU >= 0.5, drones at least half visible; detections scoring >= 0.5). One thread
(``--threads``), the shipped int8 model unless ``--model``.

``pipeline``: runs each scenario and seed through the real services (swarmtrack_eval, lossless:
every frame, so the scores do not depend on the machine's load) twice, whole frames and ROI mode,
and prints MOTA, IDF1 and HOTA of the published tracks and the frames from a drone's first
appearance (in both views) to its first confirmed track (median and 90th percentile over the
drones, with the drones that entered after the first frame counted apart).

    .venv/bin/python benchmarks/bench_roi.py frames [--scenarios hd_30 hd_far_30 paper_30] [--frames 60] [--set object_px=48 ...]
    .venv/bin/python benchmarks/bench_roi.py pipeline [--scenarios tracking_10 crisscross_20] [--seeds 1 2 3 4 5] [--frames 200]
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import time
from pathlib import Path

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


def scenario_file(name: str) -> Path:
    """A path, a bundled scenario's name, or one of the evaluation's (evaluation/scenarios)."""
    from swarmtrack_eval.experiments import SCENARIO_DIR

    evaluation = SCENARIO_DIR / f"{name}.yaml"
    return evaluation if not Path(name).exists() and evaluation.exists() else resolve_scenario(name)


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


def frames_command(args) -> None:
    overrides = dict(item.split("=", 1) for item in args.set)
    settings = RoiSettings.model_validate({"enabled": True, **overrides})
    backend = create_backend(OnnxConfig(model_path=args.model, intra_op_threads=args.threads))
    print(f"{provenance.cpu_model()}, load {provenance.load_1min()} | model {backend.model_path.name}, "
          f"{args.threads} thread(s) | {settings}")
    print(f"{'scenario':<14} {'mode':<6} {'p50 ms':>7} {'p95 ms':>7} {'Mpx':>6} {'whole':>6} {'recall':>7} {'prec.':>6}")
    for scenario_name in args.scenarios:
        scenario = load_scenario(scenario_file(scenario_name))
        sim = Simulator(scenario, scenario.build_rig())
        frames = [sim.step() for _ in range(args.frames)]
        backend.warmup(frames[0].left.shape[:2])
        full_pixels = frames[0].left.shape[0] * frames[0].left.shape[1]
        roi = RoiDetector(backend, settings)

        def full(frame):
            return backend.detect(frame.left), full_pixels, True

        def half(frame):
            small = cv2.resize(frame.left, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
            rows = backend.detect(small)
            rows[:, :4] *= 2.0
            return rows, full_pixels // 4, True

        def tiled(frame):
            rows = roi.detect(frame.left, frame.seq)
            plan = roi.last_plan
            return rows, full_pixels if plan.whole_frame else plan.pixels, plan.whole_frame

        for result in (run_mode("full", full, frames), run_mode("half", half, frames), run_mode("roi", tiled, frames)):
            print(f"{scenario_name:<14} {result['mode']:<6} {result['p50']:7.1f} {result['p95']:7.1f} "
                  f"{result['mpx']:6.2f} {result['whole']:6.2f} {result['recall']:7.3f} {result['precision']:6.3f}")


def confirmation_delays(rec, gate_m: float) -> tuple[list[int], list[int]]:
    """Frames from each drone's first frame in both views to the first frame a confirmed track
    matches it (within gate_m, one-to-one): (drones there from the first frame, drones that came later)."""
    from swarmtrack_eval.metrics import match_positions

    first_seen: dict[int, int] = {}
    confirmed_at: dict[int, int] = {}
    start = min(rec.truth)
    for seq in sorted(rec.truth):
        drones = [d for d in rec.truth[seq].drones if d.box_left is not None and d.box_right is not None]
        for d in drones:
            first_seen.setdefault(d.id, seq)
        tracks = [t for t in rec.tracks[seq].tracks if t.status == "confirmed"] if seq in rec.tracks else []
        truth_pos = np.array([d.position for d in drones], float).reshape(-1, 3)
        track_pos = np.array([t.position for t in tracks], float).reshape(-1, 3)
        pairs, _ = match_positions(truth_pos, track_pos, gate_m)
        for row in np.asarray(pairs).reshape(-1, 2)[:, 0]:
            confirmed_at.setdefault(drones[int(row)].id, seq)
    delays = {i: confirmed_at[i] - first_seen[i] for i in first_seen if i in confirmed_at}
    return ([v for i, v in delays.items() if first_seen[i] == start],
            [v for i, v in delays.items() if first_seen[i] > start])


def pipeline_command(args) -> None:
    import tempfile

    import yaml

    from swarmtrack_eval.evaluate import DEFAULT_GATE_M, score_run
    from swarmtrack_eval.run import detector_backend, record, seeded_scenario

    workdir = Path(args.workdir or tempfile.mkdtemp(prefix="bench-roi-"))
    modes = {"whole": None, "roi": {"roi": {"enabled": True}}}
    print(f"{provenance.cpu_model()}, load {provenance.load_1min()} | shipped model, lossless, {args.frames} frames")
    print(f"{'scenario':<16} {'seed':>4} {'mode':<6} {'MOTA':>6} {'IDF1':>6} {'HOTA':>6} {'IDsw':>5} "
          f"{'confirm p50/p90':>15} {'later p50 (n)':>14} {'detect ms':>9}")
    summary: dict[tuple[str, str], list] = {}
    for name in args.scenarios:
        base = scenario_file(name)
        for seed in args.seeds:
            path = seeded_scenario(base, seed, f"{yaml.safe_load(base.read_text())['name']}_s{seed}", workdir)
            for mode, extra in modes.items():
                rec = record(path, workdir / f"{name}_s{seed}_{mode}", args.frames, 0.0, detector_backend(),
                             detector_extra=extra)
                mot = score_run(rec).bus.mot
                early, later = confirmation_delays(rec, DEFAULT_GATE_M)
                later_text = f"{np.median(later):5.1f} ({len(later)})" if later else "  - (0)"
                detect_ms = float(np.mean(list(rec.detect_ms.values())))
                print(f"{name:<16} {seed:>4} {mode:<6} {mot.mota:6.3f} {mot.idf1:6.3f} {mot.hota:6.3f} "
                      f"{mot.id_switches:5d} {np.median(early):7.1f}/{np.percentile(early, 90):5.1f} {later_text:>14} "
                      f"{detect_ms:9.1f}",
                      flush=True)
                summary.setdefault((name, mode), []).append((mot.mota, mot.idf1, mot.hota, early, later, detect_ms))
    print("\nmeans over the seeds (confirmation frames: median over every drone of every seed)")
    for (name, mode), rows in summary.items():
        early = [d for r in rows for d in r[3]]
        later = [d for r in rows for d in r[4]]
        print(f"{name:<16} {mode:<6} MOTA {np.mean([r[0] for r in rows]):.3f}  IDF1 {np.mean([r[1] for r in rows]):.3f}"
              f"  HOTA {np.mean([r[2] for r in rows]):.3f}  confirm p50 {np.median(early):.1f}"
              f"  later p50 {np.median(later) if later else float('nan'):.1f} ({len(later)} drones)"
              f"  detect {np.mean([r[5] for r in rows]):.1f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    frames = sub.add_parser("frames", help="the detector alone on rendered frames")
    frames.add_argument("--scenarios", nargs="+", default=["hd_30", "hd_far_30", "paper_30"])
    frames.add_argument("--frames", type=int, default=60)
    frames.add_argument("--threads", type=int, default=1)
    frames.add_argument("--model", default=None, help="ONNX model (default: the shipped one)")
    frames.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="RoiSettings fields")
    pipeline = sub.add_parser("pipeline", help="MOTA, IDF1 and confirmation delay through the services")
    pipeline.add_argument("--scenarios", nargs="+", default=["tracking_10", "crisscross_20", "hd_far_30"])
    pipeline.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3, 4, 5])
    pipeline.add_argument("--frames", type=int, default=200)
    pipeline.add_argument("--workdir", default=None, help="service logs (default: a new temporary folder)")
    args = parser.parse_args()
    {"frames": frames_command, "pipeline": pipeline_command}[args.command](args)


if __name__ == "__main__":
    main()
