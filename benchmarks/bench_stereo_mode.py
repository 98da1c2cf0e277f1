"""The detector's two stereo modes side by side, in one process: cost and tracking accuracy.

    .venv/bin/python benchmarks/bench_stereo_mode.py [--frames 150] [--drones 10 30] [--backends onnx classical]
        [--threads N] [--json OUT]

left_only (the service's default) runs the backend on the left image and builds each right box
from the left box and its measured disparity; both (the paper's) runs the backend on both images.
Each mode sees the same simulated frames; the detector's output goes through the triangulator's
and the tracker's cores (no bus, no timing effects: every frame is processed), and the tracks are
scored against the simulator's truth as the evaluation does. Detect ms: median wall time and CPU
time of the whole detector step (backend, disparity measurement, right boxes) per stereo pair.
``--json OUT`` also writes the rows and what ran (machine, versions, the model's sha256, the command line).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
from swarmtrack_camera.service import truth_message
from swarmtrack_camera.sim import Simulator, load_scenario
from swarmtrack_detector.backends import ClassicalConfig, OnnxConfig, create_backend
from swarmtrack_detector.core import detections_message
from swarmtrack_detector.settings import DetectorSettings
from swarmtrack_detector.stereo import right_partners, stereo_disparities
from swarmtrack_eval.metrics import score_tracking
from swarmtrack_shared import schemas
from swarmtrack_tracker.core import Tracker3D, TrackerConfig
from swarmtrack_tracker.core.messages import measurement_arrays, tracks_message
from swarmtrack_triangulator.core import StereoMatchConfig, points_message

import provenance  # benchmarks/provenance.py

SCENARIOS = {10: "paper_10", 20: "paper_20", 30: "paper_30"}


def run(scenario: str, frames: int, backend, mode: str) -> dict:
    sc = load_scenario(scenario)
    rig = sc.build_rig()
    sim = Simulator(sc, rig)
    search, max_residual = DetectorSettings().disparity_search_px, DetectorSettings().max_match_residual
    tracker, match_cfg = Tracker3D(TrackerConfig()), StereoMatchConfig()
    truth, tracks = {}, {}
    wall, cpu, n_points, n_left = [], [], 0, 0
    for _ in range(frames):
        f = sim.step()
        header = schemas.FrameHeader(rig_id=rig.rig_id, seq=f.seq, capture_time_s=f.t, width=rig.width,
                                     height=rig.height, left_bytes=0, right_bytes=0)
        t0, c0 = time.perf_counter(), time.process_time()
        if mode == "left_only":  # as DetectorService._detect does
            left = backend.detect(f.left)
            disparities, residuals = stereo_disparities(f.left, f.right, left, *search, return_residuals=True)
            right = right_partners(left, disparities, residuals, max_residual)
        else:
            left, right = backend.detect_pair(f.left, f.right)
            disparities = stereo_disparities(f.left, f.right, left, *search)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        det = detections_message(header, left, right, disparities, "bench", 0.0)
        pts = points_message(det, rig, match_cfg, "bench")
        snap = tracker.update(f.t, *measurement_arrays(pts))
        tracks[f.seq] = tracks_message(snap, pts, "bench")
        truth[f.seq] = truth_message(f, rig.rig_id, f.t, "bench")
        n_points, n_left = n_points + len(pts.points), n_left + len(left)
    score = score_tracking(truth, tracks)
    return {"wall": statistics.median(wall) * 1e3, "cpu": statistics.median(cpu) * 1e3,
            "left": n_left / frames, "points": n_points / frames, "score": score}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--drones", type=int, nargs="+", default=[10, 30], choices=sorted(SCENARIOS))
    parser.add_argument("--backends", nargs="+", choices=("onnx", "classical"), default=["onnx", "classical"])
    parser.add_argument("--threads", type=int, default=0, help="ONNX Runtime intra-op threads (0: its default)")
    parser.add_argument("--json", type=Path, metavar="OUT", help="also write the rows and what ran to this file")
    args = parser.parse_args()
    ran = provenance.start()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, python "
          f"{platform.python_version()}, ONNX Runtime intra-op threads: {args.threads or 'its default'}, "
          f"{args.frames} frames per run, tracks scored as swarmtrack_eval does (warm-up 10 frames, gate 0.5 m)")
    header = ("backend", "drones", "stereo mode", "detect ms (wall)", "detect ms (CPU)", "left boxes / frame",
              "points / frame", "mean 3D error cm (std)", "drones tracked", "false tracks / frame", "track ids")
    print("| " + " | ".join(header) + " |\n|" + "---|" * len(header))
    rows = []
    for name in args.backends:
        backend = create_backend(OnnxConfig(intra_op_threads=args.threads) if name == "onnx" else ClassicalConfig())
        backend.warmup()
        backend.detect(np.full((800, 800, 3), 200, np.uint8))  # a batch of one: another shape to warm up
        for n in args.drones:
            for mode in ("both", "left_only"):
                r = run(SCENARIOS[n], args.frames, backend, mode)
                s = r["score"]
                print(f"| {name} | {n} | {mode} | {r['wall']:.1f} | {r['cpu']:.1f} | {r['left']:.1f} | "
                      f"{r['points']:.1f} | {s.mean_error_m * 100:.1f} ({s.std_error_m * 100:.1f}) | "
                      f"{s.detection_rate:.1%} | {s.false_tracks_per_frame:.2f} | {s.distinct_ids} |", flush=True)
                rows.append({"backend": name, "drones": n, "stereo_mode": mode, "wall_ms": r["wall"],
                             "cpu_ms": r["cpu"], "left_per_frame": r["left"], "points_per_frame": r["points"],
                             "mean_error_m": s.mean_error_m, "std_error_m": s.std_error_m,
                             "tracked": s.detection_rate, "false_tracks_per_frame": s.false_tracks_per_frame,
                             "track_ids": s.distinct_ids})
    if args.json:
        model = provenance.onnx_model(OnnxConfig(intra_op_threads=args.threads)) if "onnx" in args.backends else None
        provenance.write_json(args.json, {"what_ran": ran.finish(
            backend=" and ".join(args.backends), model=model, threads=args.threads or "ONNX Runtime's default",
            pinning="none", frames=args.frames), "header": list(header), "rows": rows})


if __name__ == "__main__":
    main()
