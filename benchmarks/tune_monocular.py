"""Monocular tracker score thresholds for the shipped detector, chosen on one half, reported on the other.

    .venv/bin/python benchmarks/tune_monocular.py [--model PATH] [--score-threshold 0.25]
        [--high 0.46 0.4 ...] [--new 0.55 0.5 ...] [--low 0.25] [--max-false 0.05] [--json OUT]

The detector runs once over every video of results/detector.json's calibration and test halves
(the Halmstad validation videos split by video, each kind apart, as ``swarmtrack_train.score``
split them); its boxes are kept and the monocular tracker (``swarmtrack_eval.monocular``, drones
scored, other classes counted apart) replays them under every (high, low, new-track) threshold
triple of the grid. The rule, on the calibration half only: the highest MOTA-like accuracy on
the drone videos, pooled, (covered - false drone tracks - id switches) / labelled drones (a
labelled drone without a confirmed drone track over it is a miss), among the triples whose mean
false drone tracks a frame over the bird, airplane and helicopter videos is at most
``--max-false``. Prints each half's row for every
triple (the chosen one marked), so the test half's figures are read at the calibration half's
choice. Accuracy does not depend on the machine's load; one thread.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from swarmtrack_detector.backends.onnx import resolve_model_path
from swarmtrack_eval.halmstad import load_halmstad_labels
from swarmtrack_eval.monocular import PixelTrackingConfig, make_backend, run_monocular

REPO = Path(__file__).resolve().parents[1]
HALMSTAD = REPO.parent / "shared" / "data" / "halmstad-drone"


class RecordingBackend:
    """A backend's detections, kept per call, so that a video's frames can be fed again."""

    def __init__(self, backend) -> None:
        self.backend, self.rows = backend, []

    def detect(self, image: np.ndarray) -> np.ndarray:
        rows = np.asarray(self.backend.detect(image)).reshape(-1, 6)
        self.rows.append(rows)
        return rows


class ReplayBackend:
    """The rows one RecordingBackend kept, in the order they were detected."""

    def __init__(self, rows: list[np.ndarray]) -> None:
        self._rows = iter(rows)

    def detect(self, image: np.ndarray) -> np.ndarray:
        return next(self._rows)


def labelled_drones(report) -> float:
    """The labelled drones of one drone video's report (each found or missed once)."""
    counts = report.detection["iou=0.3"]
    return counts["true_positives"] + counts["false_negatives"]


def summary(reports: dict[str, object]) -> dict[str, float]:
    """The drone videos' pooled accuracy, mean coverage, false drone tracks a frame and identity
    switches; the other videos' false drone tracks a frame (mean and worst video) and their
    other-class tracks."""
    drones = [r for name, r in reports.items() if name.startswith("V_DRONE")]
    labelled = sum(labelled_drones(r) for r in drones)
    covered = sum(r.tracks["coverage"] * labelled_drones(r) for r in drones)
    false = sum(r.tracks["false_tracks_per_frame"] * r.frames for r in drones)
    switches = sum(r.tracks["id_switches"] for r in drones)
    others = {name: r for name, r in reports.items() if not name.startswith("V_DRONE")}
    other_false = {name: r.tracks["confirmed_per_frame"] for name, r in others.items()}
    worst = max(other_false, key=other_false.get)
    return {"accuracy": (covered - false - switches) / labelled,
            "coverage": statistics.mean(r.tracks["coverage"] for r in drones),
            "false_on_drone_videos": statistics.mean(r.tracks["false_tracks_per_frame"] for r in drones),
            "id_switches": float(switches),
            "false_on_other_videos": statistics.mean(other_false.values()),
            "worst_other_video": other_false[worst], "worst_other_name": worst,
            "other_class_tracks_on_other_videos": statistics.mean(
                r.tracks["other_class_tracks_per_frame"] for r in others.values())}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, help="another ONNX model (default: the shipped one)")
    parser.add_argument("--score-threshold", type=float, default=0.25, help="the detector's score floor")
    parser.add_argument("--high", type=float, nargs="+", default=[0.46, 0.4, 0.35, 0.3])
    parser.add_argument("--new", type=float, nargs="+", default=[0.55, 0.5, 0.45, 0.4, 0.35])
    parser.add_argument("--low", type=float, nargs="+", default=[0.25])
    parser.add_argument("--max-false", type=float, default=0.05,
                        help="the rule's bound on mean false drone tracks a frame over the other kinds' videos")
    parser.add_argument("--json", type=Path, help="also write every row and what ran here")
    args = parser.parse_args()
    splits = json.loads((REPO / "results" / "detector.json").read_text())["splits"]
    backend = make_backend("onnx", args.model, args.score_threshold)
    model = resolve_model_path(backend.config)
    kept: dict[str, tuple[list[np.ndarray], list | None]] = {}
    for name in splits["calibration"] + splits["test"]:
        video = HALMSTAD / f"{name}.mp4"
        labels = load_halmstad_labels(video.with_suffix(".csv")) if name.startswith("V_DRONE") else None
        recorder = RecordingBackend(backend)
        run_monocular(video, recorder, labels)
        kept[name] = (recorder.rows, labels)
    backend.close()
    triples = [(h, lo, n) for h in args.high for lo in args.low for n in args.new if lo < h <= n]
    rows = []
    for triple in triples:
        tracking = PixelTrackingConfig(score_thresholds=triple)
        for split, names in splits.items():
            reports = {name: run_monocular(HALMSTAD / f"{name}.mp4", ReplayBackend(kept[name][0]), kept[name][1],
                                           tracking=tracking) for name in names}
            rows.append({"split": split, "high": triple[0], "low": triple[1], "new": triple[2], **summary(reports)})
    calibration = [r for r in rows if r["split"] == "calibration"]
    allowed = [r for r in calibration if r["false_on_other_videos"] <= args.max_false] or calibration
    best = max(allowed, key=lambda r: (r["accuracy"], -r["false_on_other_videos"]))
    chosen = (best["high"], best["low"], best["new"])
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores; model {model.name}, detector score floor "
          f"{args.score_threshold}; drones scored, other classes apart; rule: the calibration half's highest accuracy "
          f"with at most {args.max_false} false drone tracks a frame over its other videos -> "
          f"high / low / new {chosen[0]} / {chosen[1]} / {chosen[2]}\n")
    print("| half | high / low / new | drone videos: accuracy (pooled) | covered (mean) | false drone tracks / frame | id switches "
          "| bird, airplane, helicopter videos: false drone tracks / frame (mean) | worst video | their other-class "
          "tracks / frame |\n|---|---|---|---|---|---|---|---|---|")
    for r in sorted(rows, key=lambda r: (r["split"] != "calibration", -r["new"], -r["high"])):
        mark = " (chosen)" if (r["high"], r["low"], r["new"]) == chosen else ""
        print(f"| {r['split']} | {r['high']} / {r['low']} / {r['new']}{mark} | {r['accuracy']:.3f} | {r['coverage']:.3f} | "
              f"{r['false_on_drone_videos']:.3f} | {r['id_switches']:.0f} | {r['false_on_other_videos']:.3f} | "
              f"{r['worst_other_video']:.3f} ({r['worst_other_name']}) | {r['other_class_tracks_on_other_videos']:.3f} |")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "command": "benchmarks/tune_monocular.py " + " ".join(sys.argv[1:]),
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores, {platform.system()} {platform.release()}",
            "model": str(model.relative_to(REPO)) if model.is_relative_to(REPO) else str(model),
            "score_threshold": args.score_threshold, "max_false": args.max_false, "chosen": chosen,
            "splits": splits, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
