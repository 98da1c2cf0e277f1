"""Issue 29: Stone Soup as a peer (swarmtrack_eval/stonesoup_peer.py), tuned on recordings no evaluation runs.

    # 1. record members of a scenario family through the real services (lossless, the classical detector),
    #    each from its own rig and from a second rig 90 degrees round it (the same seed: the same swarm),
    #    on family seed 29 (the evaluation reports seed 1 and 7; our tracker was tuned on 2 and 3):
    .venv/bin/python benchmarks/bench_stonesoup.py record --out /tmp/ss29 --members 3 4 5 --frames 200
    # 2. score Stone Soup configurations on them, each rig alone and both rigs fused (update_rigs):
    #    the defaults, then one field at a time over the listed values (the other fields at the defaults)
    .venv/bin/python benchmarks/bench_stonesoup.py score /tmp/ss29 --vary gate=3,4,5 process_noise=0.2,1
    .venv/bin/python benchmarks/bench_stonesoup.py score /tmp/ss29 --base '{"associator": "jpda"}' --vary gate=3,4
    # 3. the per-frame cost on synthetic swarms (constant velocity, anisotropic stereo-like covariances):
    .venv/bin/python benchmarks/bench_stonesoup.py cost --drones 10 30

Scores are the evaluation's (evaluate.score_outputs: MOTA, IDF1, HOTA, mean 3D error of the matched
pairs, gate 0.3 m) after the first 10 frames; two rigs are scored against every drone in view of
either rig. "ours" (Tracker3D as shipped) is scored on each rig alone for reference.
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

import provenance  # benchmarks/provenance.py

FAMILY_SEED = 29  # no evaluation or tuning runs it
SECOND_RIG_TURN_DEG = 90.0
WARMUP_FRAMES = 10


def rig_docs(family_seed: int, index: int) -> dict[str, dict]:
    """One family member seen from its own rig ("a") and from one 90 degrees round the volume ("b")."""
    from swarmtrack_eval.family import member

    doc = member(family_seed, index)
    turned = (doc["camera"]["azimuth_deg"] + SECOND_RIG_TURN_DEG + 180.0) % 360.0 - 180.0
    other = {**doc, "name": f"{doc['name']}_b", "camera": {**doc["camera"], "azimuth_deg": round(turned, 1)}}
    return {"a": {**doc, "name": f"{doc['name']}_a"}, "b": other}


def cmd_record(args) -> None:
    from swarmtrack_eval.run import detector_backend, record

    out = Path(args.out)
    (out / "yaml").mkdir(parents=True, exist_ok=True)
    for index in args.members:
        for doc in rig_docs(args.family_seed, index).values():
            target = out / f"{doc['name']}.pkl"
            if target.exists():
                print(f"{target.name}: kept", flush=True)
                continue
            path = out / "yaml" / f"{doc['name']}.yaml"
            path.write_text(yaml.safe_dump(doc, sort_keys=False))
            started = time.monotonic()
            with tempfile.TemporaryDirectory(prefix="bench-stonesoup-") as work:
                rec = record(path, Path(work), args.frames, speed=0.0, backend=detector_backend(args.backend))
            target.write_bytes(pickle.dumps(rec))
            print(f"{target.name}: {len(rec.points)} frames in {time.monotonic() - started:.0f} s", flush=True)


def recordings(folder: Path) -> dict[str, dict[str, object]]:
    """{member name: {"a": Recording, "b": Recording}} of the members recorded from both rigs."""
    found: dict[str, dict[str, object]] = {}
    for path in sorted(folder.glob("*_[ab].pkl")):
        found.setdefault(path.stem[:-2], {})[path.stem[-1]] = pickle.loads(path.read_bytes())
    return {name: rigs for name, rigs in found.items() if set(rigs) == {"a", "b"}}


def _row(score, times) -> dict:
    return {"mota": score.mot.mota, "idf1": score.mot.idf1, "hota": score.mot.hota,
            "id_switches": score.mot.id_switches, "error_cm": 100 * score.mean_error_m,
            "ms": float(np.mean(times))}


def _frames(rec, frames: int | None) -> list[int]:
    return sorted(rec.points)[:frames]


def score_single(rec, make, frames: int | None = None) -> dict:
    from swarmtrack_eval.evaluate import run_tracker, score_outputs
    from swarmtrack_eval.peers import PointsFrame

    seqs = _frames(rec, frames)
    outputs, times = run_tracker(make(), [PointsFrame.from_message(rec.points[s]) for s in seqs])
    return _row(score_outputs("x", rec.truth, outputs, [s for s in seqs if s in rec.truth][WARMUP_FRAMES:]), times)


def score_fused(recs, make, frames: int | None = None) -> dict:
    """Both rigs' points of each seq through update_rigs. Each recording ran on its own clock, so
    every rig's frame takes the first rig's capture time of that seq (a seq is one simulated instant)."""
    from swarmtrack_eval.evaluate import score_outputs
    from swarmtrack_eval.multirig import union_truth
    from swarmtrack_eval.peers import PointsFrame

    seqs = [s for s in _frames(recs[0], frames) if all(s in r.points for r in recs)]
    tracker, outputs, times = make(), {}, []
    for seq in seqs:
        when = recs[0].points[seq].capture_time_s
        rigs = [dataclasses.replace(PointsFrame.from_message(r.points[seq]), t=when) for r in recs]
        started = time.perf_counter()
        outputs[seq] = tracker.update_rigs(rigs)
        times.append((time.perf_counter() - started) * 1e3)
    truth = union_truth({k: r.truth for k, r in enumerate(recs)})  # every drone some rig sees
    return _row(score_outputs("x", truth, outputs, [s for s in seqs if s in truth][WARMUP_FRAMES:]), times)


def configurations(base: dict, vary: list[str]) -> dict[str, dict]:
    """{label: StoneSoupConfig overrides}: the base, then each ``field=v1,v2`` value on its own."""
    configs = {"base": dict(base)}
    for spec in vary:
        field, values = spec.split("=", 1)
        for value in values.split(","):
            configs[f"{field}={value}"] = {**base, field: json.loads(value) if value[0] not in "gj" else value}
    return configs


METRICS = ("mota", "idf1", "hota", "id_switches", "error_cm", "ms")


def _mean(rows: list[dict]) -> dict:
    return {k: float(np.mean([r[k] for r in rows])) for k in METRICS}


_RECORDINGS: dict = {}  # per worker process: the folder's recordings, loaded once


def _score_task(task: tuple) -> tuple:
    """One (row label, StoneSoupConfig overrides or None for ours, member, rigs "a", "b" or "ab") -> its scores."""
    from swarmtrack_eval.peers import make_tracker
    from swarmtrack_eval.stonesoup_peer import StoneSoupConfig, StoneSoupTracker

    folder, frames, label, overrides, name, rigs = task
    if folder not in _RECORDINGS:
        _RECORDINGS[folder] = recordings(Path(folder))
    pair = _RECORDINGS[folder][name]
    fps = pair["a"].fps
    if overrides is None:
        make = lambda: make_tracker("ours", fps)  # noqa: E731
    else:
        config = dataclasses.replace(StoneSoupConfig(), **overrides)
        make = lambda: StoneSoupTracker(fps, config)  # noqa: E731
    if rigs == "ab":
        return label, rigs, score_fused([pair["a"], pair["b"]], make, frames)
    return label, rigs, score_single(pair[rigs], make, frames)


def cmd_score(args) -> None:
    from concurrent.futures import ProcessPoolExecutor

    from swarmtrack_eval.stonesoup_peer import StoneSoupConfig

    run = provenance.start()
    names = sorted(recordings(Path(args.dir)))
    if not names:
        sys.exit(f"no pairs of recordings (*_a.pkl, *_b.pkl) in {args.dir}")
    configs = configurations(json.loads(args.base), args.vary)
    folder = str(Path(args.dir).resolve())
    tasks = [] if args.no_ours else [(folder, args.frames, "ours (one rig)", None, n, r) for n in names for r in "ab"]
    tasks += [(folder, args.frames, label, overrides, n, r)
              for label, overrides in configs.items() for n in names for r in ("a", "b", "ab")]
    rows: dict[str, dict[str, list]] = {}
    with ProcessPoolExecutor(args.jobs) as pool:
        for label, rigs, row in pool.map(_score_task, tasks):
            rows.setdefault(label, {}).setdefault("two" if rigs == "ab" else "one", []).append(row)
    table = {label: {key: _mean(values) for key, values in kinds.items()} for label, kinds in rows.items()}
    what = run.finish(recordings=names, frames=args.frames, jobs=args.jobs, base=json.loads(args.base),
                      configurations=configs, defaults=dataclasses.asdict(StoneSoupConfig()))
    print_table(table, what)
    if args.json:
        provenance.write_json(Path(args.json), {"what_ran": what, "table": table})


def print_table(table: dict, what: dict) -> None:
    machine = what["machine"]
    print(f"{len(what['recordings'])} members x 2 rigs ({', '.join(what['recordings'])}), "
          f"{what['frames'] or 'all'} frames; {machine['cpu_model']}, {machine['cores']} cores, {what['jobs']} jobs, "
          f"load {machine['load_average_1min']}; stonesoup {_version('stonesoup')}")
    print("one rig: mean over every rig alone; two rigs: update_rigs on both; error: mean 3D error of matched pairs")
    head = "".join(f"{k:>9}" for k in ("MOTA", "IDF1", "HOTA", "IDsw", "err cm", "ms"))
    print(f"{'configuration':<34}{'one rig':^54}|{'two rigs':^54}")
    print(f"{'':<34}{head}|{head}")
    for label, row in table.items():
        cells = []
        for key in ("one", "two"):
            r = row.get(key)
            cells.append("".join(f"{r[k]:>9.3f}" if k in ("mota", "idf1", "hota") else f"{r[k]:>9.1f}"
                                 for k in METRICS) if r else " " * 54)
        print(f"{label:<34}{cells[0]}|{cells[1]}")


def _version(dist: str) -> str:
    from importlib.metadata import version

    return version(dist)


def synthetic_frames(n: int, frames: int, rigs: int, seed: int = 0):
    """Per frame, one PointsFrame per rig: n drones on constant-velocity paths (1 m/s) in a 2 m cube,
    each rig's points 5 mm across and 3 cm along its line of sight (rig k looks along x or y in turn)."""
    from swarmtrack_eval.peers import PointsFrame

    rng = np.random.default_rng(seed)
    start, velocity = rng.uniform(-1, 1, (n, 3)), rng.normal(0, 0.6, (n, 3))
    sigmas = [np.array([0.03, 0.005, 0.005]) if k % 2 == 0 else np.array([0.005, 0.03, 0.005]) for k in range(rigs)]
    for f in range(frames):
        t = f / 25.0
        truth = start + velocity * t
        yield [PointsFrame(f, t, truth + rng.normal(0, s, (n, 3)), np.tile(np.diag(s**2), (n, 1, 1)), np.ones(n),
                           np.zeros((n, 4)), np.zeros((n, 4))) for s in sigmas]


def cmd_cost(args) -> None:
    from swarmtrack_eval.peers import make_tracker

    run = provenance.start()
    rows = []
    for n in args.drones:
        for name in ("stonesoup", "stonesoup-jpda", "ours"):
            for rigs in (1, 2):
                if rigs == 2 and name == "ours":
                    continue
                tracker, times = make_tracker(name, 25.0), []
                for frames in synthetic_frames(n, args.frames, rigs):
                    started = time.perf_counter()
                    tracker.update(frames[0]) if rigs == 1 else tracker.update_rigs(frames)
                    times.append((time.perf_counter() - started) * 1e3)
                rows.append({"drones": n, "tracker": name, "rigs": rigs, "ms_mean": float(np.mean(times[10:])),
                             "ms_p95": float(np.percentile(times[10:], 95))})
    what = run.finish(frames=args.frames)
    machine = what["machine"]
    print(f"per-frame update cost, {args.frames} frames (first 10 not timed); {machine['cpu_model']}, "
          f"{machine['cores']} cores, load {machine['load_average_1min']}; stonesoup {_version('stonesoup')}")
    print(f"{'drones':>7} {'tracker':<16}{'rigs':>5}{'ms mean':>10}{'ms p95':>10}")
    for r in rows:
        print(f"{r['drones']:>7} {r['tracker']:<16}{r['rigs']:>5}{r['ms_mean']:>10.1f}{r['ms_p95']:>10.1f}")
    if args.json:
        provenance.write_json(Path(args.json), {"what_ran": what, "rows": rows})


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True)
    rec = sub.add_parser("record", help="record family members from two rigs through the real services")
    rec.add_argument("--out", required=True)
    rec.add_argument("--family-seed", type=int, default=FAMILY_SEED)
    rec.add_argument("--members", type=int, nargs="+", default=[3, 4, 5])
    rec.add_argument("--frames", type=int, default=200)
    rec.add_argument("--backend", choices=["onnx", "classical"], default="classical")
    rec.set_defaults(func=cmd_record)
    sc = sub.add_parser("score", help="score Stone Soup configurations on the recordings")
    sc.add_argument("dir")
    sc.add_argument("--base", default="{}", help="JSON StoneSoupConfig overrides every row starts from")
    sc.add_argument("--vary", nargs="*", default=[], metavar="FIELD=V1,V2",
                    help="one row per value (JSON numbers, null; gnn/jpda as is), the other fields at --base")
    sc.add_argument("--no-ours", action="store_true", help="leave out the reference row of our tracker")
    sc.add_argument("--frames", type=int, default=None, help="score the first N frames of each recording (default all)")
    sc.add_argument("--jobs", type=int, default=2, help="worker processes (the ms column is then under contention)")
    sc.add_argument("--json", help="also write the table and what ran here")
    sc.set_defaults(func=cmd_score)
    co = sub.add_parser("cost", help="per-frame cost on synthetic swarms")
    co.add_argument("--drones", type=int, nargs="+", default=[10, 30])
    co.add_argument("--frames", type=int, default=100)
    co.add_argument("--json")
    co.set_defaults(func=cmd_cost)
    args = parser.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
