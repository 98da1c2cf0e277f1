"""Monocular mode on real Halmstad footage: detection precision/recall and tracks per video.

Usage: .venv/bin/python benchmarks/bench_monocular.py [--backend classical|onnx --model PATH]
       [--drones V_DRONE_001,V_DRONE_002] [--birds V_BIRD_001] [--max-frames 0]

Drone videos are scored against their labels (IoU 0.3 and 0.5); on bird videos every detection
of a drone detector is a false alarm, so the number that matters is detections per frame.
Reads ../shared/data/halmstad-drone (relative to the repo root).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

from swarmtrack_eval.halmstad import load_halmstad_labels
from swarmtrack_eval.monocular import make_backend, run_monocular

HALMSTAD = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "halmstad-drone"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backend", choices=("classical", "onnx"), default="classical")
    parser.add_argument("--model", type=Path)
    parser.add_argument("--drones", default="V_DRONE_001,V_DRONE_002,V_DRONE_003")
    parser.add_argument("--birds", default="V_BIRD_001,V_BIRD_002")
    parser.add_argument("--max-frames", type=int, default=0, help="frames per video (0: all)")
    args = parser.parse_args()
    if not HALMSTAD.is_dir():
        print(f"Halmstad data not found at {HALMSTAD}", file=sys.stderr)
        return 2
    backend = make_backend(args.backend, args.model)
    header = (f"{'video':<13} {'frames':>6} {'det/frame':>9} {'P@0.3':>6} {'R@0.3':>6} {'P@0.5':>6} {'R@0.5':>6} "
              f"{'ids':>4} {'covered':>7} {'switches':>8} {'ms/frame':>8}")
    print(f"backend {args.backend}; P/R: detection precision/recall; covered: labelled frames with a "
          "confirmed track at IoU >= 0.3")
    print(header)
    for name in [n for n in args.drones.split(",") if n] + [n for n in args.birds.split(",") if n]:
        video = HALMSTAD / f"{name}.mp4"
        is_drone = name.startswith("V_DRONE")
        labels = load_halmstad_labels(video.with_suffix(".csv")) if is_drone else None
        r = run_monocular(video, backend, labels, args.max_frames, backend_name=args.backend)
        if is_drone:
            d3, d5, t = r.detection["iou=0.3"], r.detection["iou=0.5"], r.tracks
            scores = (f"{d3['precision']:6.3f} {d3['recall']:6.3f} {d5['precision']:6.3f} {d5['recall']:6.3f} "
                      f"{t['distinct_confirmed_ids']:4.0f} {t['coverage']:7.3f} {t['id_switches']:8.0f}")
        else:
            scores = f"{'-':>6} {'-':>6} {'-':>6} {'-':>6} {r.tracks['distinct_confirmed_ids']:4.0f} {'-':>7} {'-':>8}"
        print(f"{name:<13} {r.frames:6d} {r.detections_per_frame:9.2f} {scores} {r.detect_ms_mean:8.1f}", flush=True)
    backend.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
