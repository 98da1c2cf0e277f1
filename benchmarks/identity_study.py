"""Issue 12 (identities in dense swarms): record scenarios once, then compare trackers offline.

    # 1. run each scenario through the real services (lossless; --backend onnx or classical), a few seeds,
    #    and keep the recordings (pickled swarmtrack_eval.evaluate.Recording):
    .venv/bin/python benchmarks/identity_study.py record --out /tmp/idstudy --seeds 3 --frames 150 \
        evaluation/scenarios/dense_waypoints_15.yaml evaluation/scenarios/dense_crisscross_30.yaml \
        evaluation/scenarios/dense_flocking_40.yaml
    #    with seeds the evaluation never runs (it takes the file's seed and the next ones):
    .venv/bin/python benchmarks/identity_study.py record --out /tmp/id13/onnx --seeds 3 --first-seed 60 \
        evaluation/scenarios/crisscross_20.yaml evaluation/scenarios/tracking_30.yaml
    #    or the members of a scenario family (family.py; seed 1 is the reporting split: tune on
    #    2 and 3), with either detector:
    .venv/bin/python benchmarks/identity_study.py record --out /tmp/id12/onnx --family 8 --family-seed 2 \
        --backend onnx
    # 2. replay the recorded points through our tracker (variants of TrackerConfig) and the peers:
    .venv/bin/python benchmarks/identity_study.py score /tmp/idstudy --variants default legacy
    .venv/bin/python benchmarks/identity_study.py score /tmp/idstudy --peers norfair motpy \
        --variant 'nogate={"log_det_cost": false}'
    # or the triangulator's covariance settings, recomputed from the recorded boxes:
    .venv/bin/python benchmarks/identity_study.py score /tmp/idstudy --triangulator '{"oversize_tolerance": null}'

Scoring is ``evaluate.score_run`` (the evaluation's metrics, the same frames for every tracker);
the peers are those of ``peers.py``. A seed replaces the scenario file's own seed, so every seed
is a different swarm flying the same kind of scenario.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pickle
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

# Named TrackerConfig overrides; "default" is TrackerConfig() as shipped.
VARIANTS: dict[str, dict] = {
    "default": {},
    # The behaviour before issue 12: constant-velocity coasting, no bounds.
    "legacy": {"coast_velocity_half_life_s": None, "max_coast_distance_m": None},
    # Damping alone, without the distance bound.
    "damped_only": {"max_coast_distance_m": None},
    # Before the report policy and the scaled gate (issue 12, second round).
    "unscaled": {"report_lost_max_std_m": None, "gate_cov_scale": 1.0},
    # Before the swarm's floor on process noise (issue 12, third round): never below accel_std.
    "no_swarm_floor": {"adaptive_accel_min_scale": 1.0, "swarm_accel_quantile": None},
    # Before lost tracks were kept past max_lost_frames while plausible (issue 12, fifth round).
    "keep_25": {"lost_keep_max_std_m": None},
}


def _seeded(path: Path, seed: int, out: Path) -> Path:
    doc = yaml.safe_load(path.read_text())
    doc["seed"] = seed
    doc["name"] = f"{doc['name']}_s{seed}"
    target = out / f"{doc['name']}.yaml"
    target.write_text(yaml.safe_dump(doc, sort_keys=False))
    return target


def _scenario_files(args, out: Path) -> list[Path]:
    """The scenario files to record: each given file with ``--seeds`` seeds, then the first
    ``--family`` members of the family of ``--family-seed`` (family.py; their own seeds)."""
    from swarmtrack_eval.family import write_family

    paths = []
    for scenario in args.scenarios:
        base = yaml.safe_load(Path(scenario).read_text())["seed"] if args.first_seed is None else args.first_seed
        paths += [_seeded(Path(scenario), base + k, out / "yaml") for k in range(args.seeds)]
    if args.family:
        if args.family_seed == 1:
            print("warning: family seed 1 is the reporting split (results/family): do not tune on it",
                  file=sys.stderr)
        paths += write_family(args.family, args.family_seed, out / "yaml")
    return paths


def cmd_record(args) -> None:
    from swarmtrack_eval.run import detector_backend, record

    out = Path(args.out)
    (out / "yaml").mkdir(parents=True, exist_ok=True)
    backend = {**detector_backend(args.backend), **json.loads(args.detector)}
    paths = _scenario_files(args, out)
    if not paths:
        sys.exit("nothing to record: give scenario files or --family N")
    for path in paths:
        target = out / f"{path.stem}.pkl"
        if target.exists() and not args.force:
            print(f"{target.name}: kept", flush=True)
            continue
        started = time.monotonic()
        with tempfile.TemporaryDirectory(prefix="idstudy-") as work:
            rec = record(path, Path(work), args.frames, speed=0.0, backend=backend)
        target.write_bytes(pickle.dumps(rec))
        print(f"{target.name}: {len(rec.points)} frames in {time.monotonic() - started:.0f} s", flush=True)


def _variant(name_or_spec: str) -> tuple[str, dict]:
    if "=" in name_or_spec:
        name, spec = name_or_spec.split("=", 1)
        return name, json.loads(spec)
    return name_or_spec, VARIANTS[name_or_spec]


def load_recording(path: Path):
    """A pickled Recording; one written before a field was added gets that field's default
    (pickle restores the attributes it saved and skips __init__), so recordings kept from
    earlier sessions still replay."""
    rec = pickle.loads(path.read_bytes())
    for spec in dataclasses.fields(rec):
        if spec.name not in vars(rec) and spec.default_factory is not dataclasses.MISSING:
            object.__setattr__(rec, spec.name, spec.default_factory())
    return rec


def _scored_on_every_points_frame(rec):
    """score_run scores the frames the tracker service published; replaying offline, every
    frame with points counts (a frame the service missed gets an empty TracksMsg)."""
    from swarmtrack_shared import schemas

    tracks = dict(rec.tracks)
    for seq, msg in rec.points.items():
        tracks.setdefault(seq, schemas.TracksMsg(rig_id=msg.rig_id, seq=seq,
                                                 capture_time_s=msg.capture_time_s, tracks=[]))
    return dataclasses.replace(rec, tracks=tracks)


def _retriangulated(rec, overrides: dict):
    """The recording with every point's covariance computed again from its boxes by the
    triangulator's code with these StereoMatchConfig overrides (the positions come out the
    same), so triangulator settings are compared on the same points."""
    from swarmtrack_triangulator.core import StereoMatchConfig, triangulate_pairs

    cfg = StereoMatchConfig(**overrides)
    plain = StereoMatchConfig(**{**overrides, "oversize_tolerance": None})
    points = {}
    for seq, msg in rec.points.items():
        if not msg.points:
            points[seq] = msg
            continue
        left = np.array([p.left_box for p in msg.points])  # (P, 4)
        right = np.array([p.right_box for p in msg.points])  # (P, 4)
        disparity = np.array([p.disparity_px for p in msg.points])  # (P,)
        recorded = np.array([p.covariance for p in msg.points])  # (P, 3, 3)
        # A point does not say whether its disparity was the detector's measurement (the
        # detectors place the right box by it): take whichever reproduces the recorded covariance.
        _, as_measured, _ = triangulate_pairs(left, right, disparity, rec.rig, plain)
        _, from_boxes, _ = triangulate_pairs(left, right, np.full(len(disparity), np.nan), rec.rig, plain)
        measured = (np.linalg.norm(as_measured - recorded, axis=(1, 2))
                    < np.linalg.norm(from_boxes - recorded, axis=(1, 2)))  # (P,)
        _, cov, _ = triangulate_pairs(left, right, np.where(measured, disparity, np.nan), rec.rig, cfg)
        points[seq] = msg.model_copy(update={"points": [
            p.model_copy(update={"covariance": tuple(tuple(map(float, row)) for row in cov[i])})
            for i, p in enumerate(msg.points)]})
    return dataclasses.replace(rec, points=points)


def _ours(variant: dict):
    """Our tracker for a variant: TrackerConfig overrides."""
    from swarmtrack_eval.peers import OursTracker
    from swarmtrack_tracker.core import TrackerConfig

    return OursTracker(TrackerConfig(**variant))


METRICS = ("mota", "idf1", "hota", "id_switches", "false_positives", "misses")


def score_recordings(recordings: list[Path], variants: dict[str, dict], peers: list[str],
                     triangulator: dict | None = None) -> dict:
    """{recording stem: {tracker name: {metric: value, ..., "ms": ms/frame}}} (METRICS from the
    MOT summary). ``triangulator``: StereoMatchConfig overrides to recompute the points'
    covariances with (None: as recorded)."""
    from swarmtrack_eval.evaluate import score_run
    from swarmtrack_eval.peers import make_tracker

    table = {}
    for path in recordings:
        rec = _scored_on_every_points_frame(load_recording(path))
        if triangulator is not None:
            rec = _retriangulated(rec, triangulator)
        trackers = {f"ours:{name}": _ours(cfg) for name, cfg in variants.items()}
        trackers.update({peer: make_tracker(peer, rec.fps) for peer in peers})
        score = score_run(rec, trackers)
        table[path.stem] = {name: {**{k: getattr(s.mot, k) for k in METRICS}, "error_cm": 100 * s.mean_error_m,
                                   "ms": s.ms_per_frame}
                            for name, s in score.trackers.items()}
        print(f"  scored {path.stem}", file=sys.stderr, flush=True)
    return table


def _group(stem: str) -> str:
    """family_s2_04 -> family_s2; dense_flocking_40_s7 -> dense_flocking_40."""
    return stem.rpartition("_")[0] if stem.startswith("family_") else stem.rsplit("_s", 1)[0]


def print_table(table: dict) -> None:
    names = list(next(iter(table.values())))
    width = max(map(len, table)) + 2
    cell = 36
    print("MOTA / IDF1 / HOTA / ID switches / FP / FN / mean 3D error cm per recording (ms per frame in the summary)")
    print(f"{'recording':<{width}}" + "".join(f"{n:>{cell}}" for n in names))
    for stem, row in table.items():
        print(f"{stem:<{width}}" + "".join(
            f"{r['mota']:>7.3f} {r['idf1']:.3f} {r['hota']:.3f} {r['id_switches']:>4d} {r['false_positives']:>5d}"
            f" {r['misses']:>5d} {r['error_cm']:5.2f}".rjust(cell) for r in row.values()))
    peers = [n for n in names if not n.startswith("ours")]
    groups = sorted({_group(stem) for stem in table})
    for label, members in [(g, [s for s in table if _group(s) == g]) for g in groups] + [("ALL", list(table))]:
        if len(members) < 2 and label != "ALL":
            continue
        print(f"\n{label}: mean over {len(members)} recordings"
              + (f"; wins = recordings where it is >= the best of {', '.join(peers)}" if peers else ""))
        print(f"{'tracker':<28}{'MOTA':>8}{'IDF1':>8}{'HOTA':>8}{'IDsw':>8}{'FP':>8}{'FN':>8}{'err cm':>8}"
              + ("   wins MOTA/IDF1/HOTA/IDsw" if peers else ""))
        for n in names:
            mean = {k: np.mean([table[s][n][k] for s in members]) for k in (*METRICS, "error_cm")}
            line = (f"{n:<28}{mean['mota']:>8.3f}{mean['idf1']:>8.3f}{mean['hota']:>8.3f}"
                    f"{mean['id_switches']:>8.1f}{mean['false_positives']:>8.0f}{mean['misses']:>8.0f}"
                    f"{mean['error_cm']:>8.2f}")
            if peers:
                wins = []
                for k, better in (("mota", max), ("idf1", max), ("hota", max), ("id_switches", min)):
                    count = 0
                    for s in members:
                        best = better(table[s][p][k] for p in peers)
                        mine = table[s][n][k]
                        count += mine <= best if better is min else mine >= best
                    wins.append(str(count))
                line += "   " + "/".join(wins) + f" of {len(members)}"
            print(line)
    ms = {n: np.mean([row[n]["ms"] for row in table.values()]) for n in names}
    print("\nms/frame: " + ", ".join(f"{n} {v:.2f}" for n, v in ms.items()))


def cmd_score(args) -> None:
    recordings = sorted(Path(args.dir).glob("*.pkl"))
    if args.only:
        recordings = [p for p in recordings if any(o in p.stem for o in args.only)]
    if not recordings:
        sys.exit(f"no recordings (*.pkl) in {args.dir}")
    variants = dict(_variant(v) for v in (args.variants + args.variant))
    triangulator = json.loads(args.triangulator) if args.triangulator else None
    table = score_recordings(recordings, variants, args.peers, triangulator)
    print_table(table)
    if args.json:
        Path(args.json).write_text(json.dumps(table, indent=1))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True)
    rec = sub.add_parser("record", help="run scenarios through the real services, keep the recordings")
    rec.add_argument("scenarios", nargs="*")
    rec.add_argument("--out", required=True)
    rec.add_argument("--seeds", type=int, default=3, help="seeds per scenario file")
    rec.add_argument("--first-seed", type=int, help="seeds from this one on, instead of the file's own "
                     "(the evaluation runs the file's seed and the next ones: tune on others)")
    rec.add_argument("--family", type=int, default=0, help="also record the first N members of a scenario family")
    rec.add_argument("--family-seed", type=int, default=2, help="the family's seed (1 is the reporting split)")
    rec.add_argument("--backend", choices=["onnx", "classical"], default="onnx",
                     help="detector: the shipped int8 ONNX model or the classical contour detector")
    rec.add_argument("--detector", default="{}",
                     help="JSON overrides of the backend's settings, e.g. '{\"split_rounds\": 1}'")
    rec.add_argument("--frames", type=int, default=150)
    rec.add_argument("--force", action="store_true", help="re-record existing recordings")
    rec.set_defaults(func=cmd_record)
    sc = sub.add_parser("score", help="replay recordings through tracker variants and peers")
    sc.add_argument("dir")
    sc.add_argument("--variants", nargs="*", default=["default"], choices=sorted(VARIANTS))
    sc.add_argument("--variant", action="append", default=[], help="NAME=JSON TrackerConfig overrides")
    sc.add_argument("--peers", nargs="*", default=["norfair", "motpy"])
    sc.add_argument("--only", nargs="*", help="recordings whose name contains one of these")
    sc.add_argument("--triangulator", help="JSON StereoMatchConfig overrides: recompute the recorded "
                    "points' covariances with them first (e.g. '{\"oversize_tolerance\": null}')")
    sc.add_argument("--json", help="also write the table here")
    sc.set_defaults(func=cmd_score)
    args = parser.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
