"""Issue 12 (identities in dense swarms): record scenarios once, then compare trackers offline.

    # 1. run each scenario through the real services (classical detector, lossless), a few seeds,
    #    and keep the recordings (pickled swarmtrack_eval.evaluate.Recording):
    .venv/bin/python benchmarks/identity_study.py record --out /tmp/idstudy --seeds 3 --frames 150 \
        evaluation/scenarios/dense_waypoints_15.yaml evaluation/scenarios/dense_crisscross_30.yaml \
        evaluation/scenarios/dense_flocking_40.yaml
    # 2. replay the recorded points through our tracker (variants of TrackerConfig) and the peers:
    .venv/bin/python benchmarks/identity_study.py score /tmp/idstudy --variants default legacy
    .venv/bin/python benchmarks/identity_study.py score /tmp/idstudy --peers norfair motpy \
        --variant 'nogate={"log_det_cost": false}'

Scoring is ``evaluate.score_run`` (the evaluation's metrics, the same frames for every tracker);
the peers are those of ``peers.py``. A seed replaces the scenario file's own seed, so every seed
is a different swarm flying the same kind of scenario.
"""

from __future__ import annotations

import argparse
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
}


def _seeded(path: Path, seed: int, out: Path) -> Path:
    doc = yaml.safe_load(path.read_text())
    doc["seed"] = seed
    doc["name"] = f"{doc['name']}_s{seed}"
    target = out / f"{doc['name']}.yaml"
    target.write_text(yaml.safe_dump(doc, sort_keys=False))
    return target


def cmd_record(args) -> None:
    from swarmtrack_eval.run import record

    out = Path(args.out)
    (out / "yaml").mkdir(parents=True, exist_ok=True)
    for scenario in args.scenarios:
        base = yaml.safe_load(Path(scenario).read_text())["seed"]
        for k in range(args.seeds):
            path = _seeded(Path(scenario), base + k, out / "yaml")
            target = out / f"{path.stem}.pkl"
            if target.exists() and not args.force:
                print(f"{target.name}: kept", flush=True)
                continue
            started = time.monotonic()
            with tempfile.TemporaryDirectory(prefix="idstudy-") as work:
                rec = record(path, Path(work), args.frames, speed=0.0)
            target.write_bytes(pickle.dumps(rec))
            print(f"{target.name}: {len(rec.points)} frames in {time.monotonic() - started:.0f} s", flush=True)


def _variant(name_or_spec: str) -> tuple[str, dict]:
    if "=" in name_or_spec:
        name, spec = name_or_spec.split("=", 1)
        return name, json.loads(spec)
    return name_or_spec, VARIANTS[name_or_spec]


def _scored_on_every_points_frame(rec):
    """score_run scores the frames the tracker service published; replaying offline, every
    frame with points counts (a frame the service missed gets an empty TracksMsg)."""
    import dataclasses

    from swarmtrack_shared import schemas

    tracks = dict(rec.tracks)
    for seq, msg in rec.points.items():
        tracks.setdefault(seq, schemas.TracksMsg(rig_id=msg.rig_id, seq=seq,
                                                 capture_time_s=msg.capture_time_s, tracks=[]))
    return dataclasses.replace(rec, tracks=tracks)


def score_recordings(recordings: list[Path], variants: dict[str, dict], peers: list[str]) -> dict:
    """{recording stem: {tracker name: (MOTA, IDF1, ID switches, ms/frame)}}."""
    from swarmtrack_eval.evaluate import score_run
    from swarmtrack_eval.peers import OursTracker, make_tracker
    from swarmtrack_tracker.core import TrackerConfig

    table = {}
    for path in recordings:
        rec = _scored_on_every_points_frame(pickle.loads(path.read_bytes()))
        trackers = {f"ours:{name}": OursTracker(TrackerConfig(**cfg)) for name, cfg in variants.items()}
        trackers.update({peer: make_tracker(peer, rec.fps) for peer in peers})
        score = score_run(rec, trackers)
        table[path.stem] = {name: (s.mot.mota, s.mot.idf1, s.mot.id_switches, s.ms_per_frame)
                            for name, s in score.trackers.items()}
    return table


def print_table(table: dict) -> None:
    names = list(next(iter(table.values())))
    width = max(map(len, table)) + 2
    print("MOTA / IDF1 / ID switches per recording (ms per frame in the summary)")
    print(f"{'recording':<{width}}" + "".join(f"{n:>22}" for n in names))
    for stem, row in table.items():
        print(f"{stem:<{width}}" + "".join(f"{m:>8.3f} {i:.3f} {s:>4d}" for m, i, s, _ in row.values()))
    families = sorted({stem.rsplit("_s", 1)[0] for stem in table})
    print("\nmean +- std over seeds")
    for family in families:
        rows = [row for stem, row in table.items() if stem.rsplit("_s", 1)[0] == family]
        print(f"{family:<{width}}", end="")
        for n in names:
            mota, idf1, sw = (np.array([r[n][k] for r in rows], float) for k in range(3))
            print(f"  {mota.mean():.3f}+-{mota.std():.3f} {idf1.mean():.3f} {sw.mean():5.1f}", end="")
        print()
    ms = {n: np.mean([row[n][3] for row in table.values()]) for n in names}
    print("\nms/frame: " + ", ".join(f"{n} {v:.2f}" for n, v in ms.items()))


def cmd_score(args) -> None:
    recordings = sorted(Path(args.dir).glob("*.pkl"))
    if args.only:
        recordings = [p for p in recordings if any(o in p.stem for o in args.only)]
    if not recordings:
        sys.exit(f"no recordings (*.pkl) in {args.dir}")
    variants = dict(_variant(v) for v in (args.variants + args.variant))
    table = score_recordings(recordings, variants, args.peers)
    print_table(table)
    if args.json:
        Path(args.json).write_text(json.dumps(table, indent=1))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True)
    rec = sub.add_parser("record", help="run scenarios through the real services, keep the recordings")
    rec.add_argument("scenarios", nargs="+")
    rec.add_argument("--out", required=True)
    rec.add_argument("--seeds", type=int, default=3)
    rec.add_argument("--frames", type=int, default=150)
    rec.add_argument("--force", action="store_true", help="re-record existing recordings")
    rec.set_defaults(func=cmd_record)
    sc = sub.add_parser("score", help="replay recordings through tracker variants and peers")
    sc.add_argument("dir")
    sc.add_argument("--variants", nargs="*", default=["default"], choices=sorted(VARIANTS))
    sc.add_argument("--variant", action="append", default=[], help="NAME=JSON TrackerConfig overrides")
    sc.add_argument("--peers", nargs="*", default=["norfair", "motpy"])
    sc.add_argument("--only", nargs="*", help="recordings whose name contains one of these")
    sc.add_argument("--json", help="also write the table here")
    sc.set_defaults(func=cmd_score)
    args = parser.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
