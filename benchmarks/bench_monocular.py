"""Monocular mode on real Halmstad footage: detection precision/recall and tracks per video.

Usage: .venv/bin/python benchmarks/bench_monocular.py [--backend onnx|classical --model PATH]
       [--score-threshold S] [--track-scores HIGH LOW NEW] [--drones V_DRONE_007,...]
       [--birds V_BIRD_006,...] [--class drone|all] [--max-frames 0] [--json results/monocular.json --title TEXT]

Drone videos are scored against their labels (the corrected Halmstad CSVs, every labelled
object; IoU 0.3 and 0.5); on bird videos (and airplane and helicopter ones) every drone detection
is a false alarm, so the numbers that matter are drone detections and confirmed drone tracks per
frame. Only ``--class``'s classes count (drones by default, as the API does): tracks the tracker
voted another class are counted apart (other-class tracks/frame). Prints a Markdown table
(the monocular figures of docs/cameras.md are this script's output with the settings given there).
Reads ../shared/data/halmstad-drone (relative to the repo root). ``--json OUT`` also stores the
table's rows, with the date, machine, versions and command, as the entry ``--title`` of OUT (other
entries are kept): ``python -m swarmtrack_eval doctables`` renders
results/monocular.md's tables from results/monocular.json.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

from swarmtrack_detector.backends.onnx import resolve_model_path
from swarmtrack_eval.halmstad import load_halmstad_labels
from swarmtrack_eval.monocular import PixelTrackingConfig, make_backend, parse_classes, run_monocular

HALMSTAD = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "halmstad-drone"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backend", choices=("classical", "onnx"), default="onnx")
    parser.add_argument("--model", type=Path, help="another ONNX model (default: the shipped one)")
    parser.add_argument("--score-threshold", type=float, help="detector score threshold (default: the backend's)")
    parser.add_argument("--track-scores", type=float, nargs=3, metavar=("HIGH", "LOW", "NEW"),
                        help="tracker score thresholds (default: the paper's 0.6 0.1 0.7)")
    parser.add_argument("--drones", default="V_DRONE_007,V_DRONE_011,V_DRONE_012")
    parser.add_argument("--birds", default="V_BIRD_006,V_BIRD_013")
    parser.add_argument("--class", dest="classes", default="drone",
                        help="the classes scored as targets: a name, a comma list or all (default: drone)")
    parser.add_argument("--max-frames", type=int, default=0, help="frames per video (0: all)")
    parser.add_argument("--json", type=Path, default=None, metavar="OUT",
                        help="also store the rows as entry --title of this JSON file (other entries kept)")
    parser.add_argument("--title", default=None, help="the entry's heading (default: the command line's options)")
    args = parser.parse_args()
    if not HALMSTAD.is_dir():
        print(f"Halmstad data not found at {HALMSTAD}", file=sys.stderr)
        return 2
    classes = parse_classes(args.classes)
    backend = make_backend(args.backend, args.model, args.score_threshold)
    tracking = PixelTrackingConfig(score_thresholds=tuple(args.track_scores) if args.track_scores else None)
    threshold = args.score_threshold if args.score_threshold is not None else backend.config.score_threshold
    # the file the backend runs: model_path unset means the shipped model for this machine's provider
    model = f" {resolve_model_path(backend.config).name}" if args.backend == "onnx" else ""
    print(f"machine: {platform.machine()}, backend {args.backend}{model}, detector score threshold {threshold}, "
          f"tracker thresholds {args.track_scores or 'paper 0.6 0.1 0.7'}; P/R: detection precision/recall; "
          f"covered: labelled objects with a confirmed track at IoU >= 0.3; classes scored: {args.classes} "
          "(det/frame: their detections)")
    header = ("video", "frames", "objects", "det/frame", "P@0.3", "R@0.3", "P@0.5", "R@0.5", "ids", "covered",
              "switches", "false tracks/frame", "confirmed/frame", "other-class tracks/frame")
    print("| " + " | ".join(header) + " |\n|" + "---|" * len(header))
    rows = []
    for name in [n for n in args.drones.split(",") if n] + [n for n in args.birds.split(",") if n]:
        video = HALMSTAD / f"{name}.mp4"
        is_drone = name.startswith("V_DRONE")
        labels = load_halmstad_labels(video.with_suffix(".csv")) if is_drone else None
        r = run_monocular(video, backend, labels, args.max_frames, tracking=tracking, backend_name=args.backend,
                          classes=classes)
        t = r.tracks
        if is_drone:
            d3, d5 = r.detection["iou=0.3"], r.detection["iou=0.5"]
            objects = int(d3["true_positives"] + d3["false_negatives"])
            row = (name, r.frames, objects, f"{r.target_detections / r.frames:.2f}", f"{d3['precision']:.3f}",
                   f"{d3['recall']:.3f}", f"{d5['precision']:.3f}", f"{d5['recall']:.3f}",
                   f"{t['distinct_confirmed_ids']:.0f}", f"{t['coverage']:.3f}", f"{t['id_switches']:.0f}",
                   f"{t['false_tracks_per_frame']:.3f}", f"{t['confirmed_per_frame']:.3f}",
                   f"{t['other_class_tracks_per_frame']:.3f}")
        else:
            row = (name, r.frames, 0, f"{r.target_detections / r.frames:.2f}", "-", "-", "-", "-",
                   f"{t['distinct_confirmed_ids']:.0f}", "-", "-", f"{t['confirmed_per_frame']:.3f}",
                   f"{t['confirmed_per_frame']:.3f}", f"{t['other_class_tracks_per_frame']:.3f}")
        rows.append([str(v) for v in row])
        print("| " + " | ".join(str(v) for v in row) + " |", flush=True)
    backend.close()
    if args.json is not None:
        write_json(args.json, args, threshold, list(header), rows)
    return 0


def write_json(path: Path, args: argparse.Namespace, threshold: float, header: list[str], rows: list) -> None:
    import cv2
    import numpy
    import onnxruntime

    options = " ".join(sys.argv[1:])
    entry = {
        "title": args.title or options,
        "command": "benchmarks/bench_monocular.py " + options,
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores, {platform.system()} {platform.release()}",
        "versions": {"python": platform.python_version(), "onnxruntime": onnxruntime.__version__,
                     "numpy": numpy.__version__, "opencv": cv2.__version__},
        "backend": args.backend, "model": str(args.model) if args.model else None,
        "score_threshold": threshold, "track_scores": args.track_scores, "classes": args.classes,
        "header": header, "rows": rows,
    }
    doc = json.loads(path.read_text()) if path.exists() else {"runs": []}
    titles = [r["title"] for r in doc["runs"]]
    if entry["title"] in titles:
        doc["runs"][titles.index(entry["title"])] = entry
    else:
        doc["runs"].append(entry)
    path.write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    sys.exit(main())
