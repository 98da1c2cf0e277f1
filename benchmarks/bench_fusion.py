"""Several rigs against one: fused world tracks and each rig alone, scored on the same frames.

    python benchmarks/bench_fusion.py record --seeds 1 2 3 4 5 --out /tmp/fusion   # crisscross pairs
    python benchmarks/bench_fusion.py record --scenario paper_30_2rigs --out /tmp/fusion
    python benchmarks/bench_fusion.py score /tmp/fusion/*.pkl [--peers stonesoup] [--rig-variant 'imm={"motion_model": "imm"}']
    python benchmarks/bench_fusion.py score /tmp/tune/*.pkl --fused-only --world '{"adaptive_accel_min_scale": 0.5}'
    python benchmarks/bench_fusion.py score /tmp/fusion/*.pkl --fused-only --late rig1=2   # rig1's clock 80 ms late
    python benchmarks/bench_fusion.py errors /tmp/fusion/*.pkl
    python benchmarks/bench_fusion.py coverage /tmp/fusion/paper_30_2rigs_onnx.pkl
    python benchmarks/bench_fusion.py cost --rigs 4 --drones 30

``record`` runs every rig of each scenario through the real pipeline (swarmtrack_eval.multirig,
lossless, frames 0..N-1, the classical detector unless --backend onnx) and keeps the recordings
(pickles: a local cache, not a format). ``score`` prints, per recording, each rig alone (our
tracker on that rig's points, against the drones that rig sees) and the fusion (our WorldTracker,
the fusion service's core, with --world's overrides of its WorldTrackerConfig, and any --peers fed
every rig's points, against the drones some rig sees; --fused-only leaves each rig alone out,
--rig-variant adds each rig alone with other TrackerConfig settings):
MOTA, IDF1, HOTA, identity switches, mean 3D error, coverage by confirmed tracks. ``errors``
splits each rig's point error along and across its line of sight (``errors.__doc__``).
``coverage`` says why drones lack a confirmed fused track (``coverage.__doc__``). ``cost``
times the world tracker alone (run it on one core: ``OMP_NUM_THREADS=1 taskset -c 0``): R rigs
each seeing every one of N drones at 25 Hz.
The crisscross pair family (fast swarms crossing near the centre, two rigs at 90 degrees) is
``multirig.crisscross_pair``; its seeds are drawn there, nothing here is tuned on them.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import platform
import sys
import time
from pathlib import Path

import numpy as np
import yaml


def record(args: argparse.Namespace) -> None:
    from swarmtrack_eval.multirig import crisscross_pair, record_rigs

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(f"crisscross_pair_s{s}", crisscross_pair(s)) for s in args.seeds]
    jobs += [(name, None) for name in args.scenario]
    for name, doc in jobs:
        path = name
        if doc is not None:
            path = out / f"{name}.yaml"
            path.write_text(yaml.safe_dump(doc, sort_keys=False))
        started = time.time()
        recs = record_rigs(path, out / f"run_{name}_{args.backend}", args.frames, backend={"type": args.backend})
        with open(out / f"{name}_{args.backend}.pkl", "wb") as f:
            pickle.dump({"scenario": name, "backend": args.backend, "recordings": recs}, f)
        print(f"{name}: {len(recs)} rigs, {args.frames} frames, recorded in {time.time() - started:.0f} s", flush=True)


def _row(label: str, score) -> str:
    mot = score.mot
    ms = f"{score.ms_per_frame:6.2f}" if score.ms_per_frame is not None else "     -"
    return (f"  {label:<34} MOTA {mot.mota:6.3f}  IDF1 {mot.idf1:6.3f}  HOTA {mot.hota:6.3f}  IDsw {mot.id_switches:4d}"
            f"  err {score.mean_error_m * 100:5.2f} cm  det {score.detection_rate:5.3f}  fp/f {score.false_tracks_per_frame:5.2f}"
            f"  ms {ms}")


def _mean_row(label: str, scores: list) -> str:
    mean = lambda values: float(np.mean(values))  # noqa: E731
    return (f"  {label:<36} MOTA {mean([s.mot.mota for s in scores]):6.3f}  IDF1 {mean([s.mot.idf1 for s in scores]):6.3f}"
            f"  HOTA {mean([s.mot.hota for s in scores]):6.3f}  IDsw {mean([s.mot.id_switches for s in scores]):6.1f}"
            f"  err {mean([s.mean_error_m for s in scores]) * 100:5.2f} cm  det {mean([s.detection_rate for s in scores]):5.3f}"
            f"  fp/f {mean([s.false_tracks_per_frame for s in scores]):5.2f}")


def _saved(path: str) -> dict:
    """A recording ``record`` wrote: its scenario, backend and each rig's Recording."""
    with open(path, "rb") as f:
        return pickle.load(f)


def score(args: argparse.Namespace) -> None:
    from swarmtrack_eval.multirig import FusedOurs, score_multirig
    from swarmtrack_eval.peers import OursTracker
    from swarmtrack_fusion.core import WorldTrackerConfig
    from swarmtrack_tracker.core import TrackerConfig

    world = WorldTrackerConfig(**json.loads(args.world))
    print(f"# bench_fusion score: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"each rig alone with the default TrackerConfig"
          + "".join(f" and as 'ours {name}' with TrackerConfig(**{json.dumps(o)})" for name, o in args.rig_variant)
          + f", fused with WorldTrackerConfig(**{args.world})"
          + "".join(f"; {rig}'s points {n} frames late in the fused view" for rig, n in args.late))
    rows: dict[str, list] = {}  # row label -> its scores, one per recording (or rig)
    for path in args.recordings:
        saved = _saved(path)
        recs = saved["recordings"]
        first = next(iter(recs.values()))
        drones = len(next(iter(first.truth.values())).drones)
        fused = {"ours fused": FusedOurs(config=world),
                 "ours fused, confirmed": FusedOurs(statuses=("confirmed",), config=world)}
        if args.late:  # the same, fusing the late rig as it sent its points
            fused["ours fused, offset not corrected"] = FusedOurs(
                config=world.model_copy(update={"clock_correction_min_s": None}))
        rig_trackers = {} if args.fused_only else {
            "ours": OursTracker, "ours, confirmed": lambda: OursTracker(statuses=("confirmed",))}
        for label, overrides in ([] if args.fused_only else args.rig_variant):
            rig_trackers[f"ours {label}"] = lambda o=overrides: OursTracker(TrackerConfig(**o))
        for peer in args.peers:
            from swarmtrack_eval.peers import make_tracker

            fused[f"{peer} fused"] = make_tracker(peer, first.fps)
            if not args.fused_only:
                rig_trackers[peer] = lambda peer=peer: make_tracker(peer, first.fps)
        result = score_multirig(saved["scenario"], recs, fused, rig_trackers, late_frames=dict(args.late))
        print(f"\n{saved['scenario']} ({drones} drones, {len(recs)} rigs, {saved['backend']} detector, "
              f"{result.frames_scored} frames scored)")
        for rig, scores in result.per_rig.items():
            for name, s in scores.items():
                if name in rig_trackers:
                    print(_row(f"{rig} alone, {name}", s))
                    rows.setdefault(f"a rig alone, {name}", []).append(s)
        for name, s in result.fused.items():
            print(_row(name, s))
            rows.setdefault(name, []).append(s)
        world_tracker = fused["ours fused"].world
        print("  ours fused: clock offsets measured " + ", ".join(
            f"{rig} {dt * 1e3:+.1f} ms" for rig, dt in world_tracker.clocks.offsets_s().items())
            + "; corrected at the end: " + (", ".join(f"{rig} {dt * 1e3:+.1f} ms" for rig, dt in
                                                     world_tracker.corrections_s().items()) or "none"))
    if len(args.recordings) > 1:
        print(f"\nmean over the {len(args.recordings)} recordings (each rig alone: over every rig of them)")
        for name, scores in rows.items():
            print(_mean_row(f"{name} ({len(scores)})", scores))


def errors(args: argparse.Namespace) -> None:
    """Where each rig's 3D error comes from: its points matched to the truth (nearest, within
    0.3 m), the error along the point's covariance's long axis (the line of sight) and across it,
    the normalised error squared (3 when the covariance is right), and our tracker's confirmed,
    measured tracks on the same frames."""
    from swarmtrack_eval.metrics import match_positions
    from swarmtrack_eval.peers import PointsFrame
    from swarmtrack_tracker.core import Tracker3D

    print(f"# bench_fusion errors: {platform.machine()}, Python {platform.python_version()}; points within 0.3 m "
          "of a drone, frames 10 on; our tracker's default TrackerConfig")
    for path in args.recordings:
        saved = _saved(path)
        print(f"\n{saved['scenario']} ({saved['backend']} detector)")
        for rig, rec in saved["recordings"].items():
            tracker = Tracker3D()
            along, across, nis, tracked = [], [], [], []
            for seq in sorted(rec.points):
                frame = PointsFrame.from_message(rec.points[seq])
                snap = tracker.update(frame.t, frame.positions, frame.covariances, frame.scores)
                if seq < 10 or seq not in rec.truth:
                    continue
                truth = np.array([d.position for d in rec.truth[seq].drones])
                pairs, _ = match_positions(truth, frame.positions, 0.3)
                for j, i in pairs:
                    error, cov = frame.positions[i] - truth[j], frame.covariances[i]
                    axis = np.linalg.eigh(cov)[1][:, -1]
                    along.append(abs(error @ axis))
                    across.append(np.sqrt(max(error @ error - (error @ axis) ** 2, 0.0)))
                    nis.append(error @ np.linalg.solve(cov, error))
                shown = (snap.status == 1) & (snap.det_index >= 0)
                tracked += list(match_positions(truth, snap.positions[shown], 0.3)[1])
            along, across = np.array(along), np.array(across)
            print(f"  {rig}: {along.size} points, 3D error {np.hypot(along, across).mean() * 100:5.2f} cm "
                  f"(along the line of sight {along.mean() * 100:4.2f}, across {across.mean() * 100:4.2f} cm), "
                  f"normalised error squared mean {np.mean(nis):4.2f} (3 if the covariances were right); "
                  f"confirmed measured tracks {np.mean(tracked) * 100:5.2f} cm")


def coverage(args: argparse.Namespace) -> None:
    """Why a drone some rig sees has no confirmed fused track in a frame: of those drone-frames
    (frames 10 on), how many a coasting (lost) track covers and how many nothing does (nearest
    reported track farther than the scoring gate), how many rigs had a point within 10 cm of the
    drone, and how far the nearest point of any rig was."""
    from swarmtrack_eval.evaluate import DEFAULT_GATE_M, DEFAULT_WARMUP_FRAMES, truth_in_view
    from swarmtrack_eval.metrics import match_positions
    from swarmtrack_eval.multirig import FusedOurs, common_seqs, one_instant, union_truth
    from swarmtrack_eval.peers import PointsFrame
    from swarmtrack_fusion.core import WorldTrackerConfig
    from swarmtrack_tracker.core import TrackStatus

    world = WorldTrackerConfig(**json.loads(args.world))
    print(f"# bench_fusion coverage: {platform.machine()}, Python {platform.python_version()}, "
          f"WorldTrackerConfig(**{args.world}); frames {DEFAULT_WARMUP_FRAMES} on, gate {DEFAULT_GATE_M} m")
    for path in args.recordings:
        saved = _saved(path)
        recs = saved["recordings"]
        seqs = common_seqs(recs)
        truth = union_truth({rig: rec.truth for rig, rec in recs.items()})
        fused = FusedOurs(config=world)
        total, by_track, rigs_near, nearest = 0, {"lost": 0, "none": 0}, np.zeros(len(recs) + 1, int), []
        for seq in seqs:
            frames = one_instant([PointsFrame.from_message(rec.points[seq]) for rec in recs.values()])
            fused.update_rigs(frames)
            if seq < seqs[0] + DEFAULT_WARMUP_FRAMES:
                continue
            snap = fused.last_snapshot
            _, drones = truth_in_view(truth[seq])
            shown = snap.reported
            matched = dict(match_positions(drones, snap.positions[shown], DEFAULT_GATE_M)[0])
            status = snap.status[shown]
            total += len(drones)
            for j, drone in enumerate(drones):
                if j in matched and status[matched[j]] == int(TrackStatus.CONFIRMED):
                    continue
                by_track["lost" if j in matched else "none"] += 1
                dists = [np.linalg.norm(fr.positions - drone, axis=1).min() for fr in frames if len(fr.positions)]
                rigs_near[sum(d < 0.1 for d in dists)] += 1
                nearest.append(min(dists, default=np.inf))
        missing = by_track["lost"] + by_track["none"]
        print(f"\n{saved['scenario']} ({saved['backend']} detector, {len(recs)} rigs): {total} drone-frames, "
              f"{missing} ({missing / max(total, 1) * 100:.1f} %) without a confirmed track: "
              f"{by_track['lost']} covered by a coasting track, {by_track['none']} by none")
        if missing:
            quartiles = np.percentile(np.array(nearest), [25, 50, 75]) * 100
            print("  rigs with a point within 10 cm of the drone: "
                  + ", ".join(f"{k}: {n}" for k, n in enumerate(rigs_near))
                  + f"; nearest point of any rig: quartiles {quartiles[0]:.0f} / {quartiles[1]:.0f} / "
                  f"{quartiles[2]:.0f} cm")


def cost(args: argparse.Namespace) -> None:
    from swarmtrack_fusion.core import RigPoints, WorldTracker

    rng = np.random.default_rng(0)
    world = WorldTracker()
    phase = rng.uniform(0, 2 * np.pi, args.drones)
    height = rng.uniform(-1, 1, args.drones)
    times = []
    for k in range(args.frames):
        t = k / 25.0
        truth = np.stack([1.5 * np.cos(t + phase), 1.5 * np.sin(t + phase), height], axis=1)
        sets = []
        for r in range(args.rigs):
            sigmas = np.full(3, 0.005)
            sigmas[r % 2] = 0.05  # rigs looking along x or y
            cov = np.diag(sigmas**2)
            sets.append(RigPoints(f"rig{r}", t, truth + rng.normal(0, sigmas, truth.shape),
                                  np.repeat(cov[None], args.drones, 0), np.full(args.drones, 0.9),
                                  np.zeros(args.drones, np.int64)))
        started = time.perf_counter()
        world.update(t, sets)
        times.append((time.perf_counter() - started) * 1e3)
    steady = np.array(times[25:])
    print(f"# bench_fusion cost: {platform.machine()}, {os.cpu_count()} cores, one thread, Python "
          f"{platform.python_version()}; {args.rigs} rigs x {args.drones} drones, {args.frames} frames at 25 Hz")
    print(f"  world tracker update: mean {steady.mean():.2f} ms, p95 {np.percentile(steady, 95):.2f} ms, "
          f"max {steady.max():.2f} ms (budget at 25 Hz: 40 ms; target 10 ms)")


def _late(text: str) -> tuple[str, int]:
    rig, _, frames = text.partition("=")
    if not rig or not frames.lstrip("-").isdigit():
        raise argparse.ArgumentTypeError(f"expected RIG=FRAMES (an integer), got {text!r}")
    return rig, int(frames)


def _variant(text: str) -> tuple[str, dict]:
    name, sep, overrides = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=JSON, got {text!r}")
    return name, json.loads(overrides)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("record")
    p.add_argument("--seeds", type=int, nargs="*", default=[])
    p.add_argument("--scenario", nargs="*", default=[], help="bundled or YAML multi-rig scenarios")
    p.add_argument("--frames", type=int, default=250)
    p.add_argument("--backend", choices=("classical", "onnx"), default="classical")
    p.add_argument("--out", required=True)
    p = sub.add_parser("score")
    p.add_argument("recordings", nargs="+")
    p.add_argument("--peers", nargs="*", default=[], help="peer trackers (swarmtrack_eval.peers) fed every rig's points")
    p.add_argument("--world", default="{}", help="JSON overrides of the fusion's WorldTrackerConfig")
    p.add_argument("--fused-only", action="store_true", help="leave out each rig alone")
    p.add_argument("--late", action="append", default=[], type=_late, metavar="RIG=FRAMES",
                   help="the fused view gets RIG's points FRAMES frames late (a clock offset), and a row "
                        "'ours fused, offset not corrected'")
    p.add_argument("--rig-variant", action="append", default=[], type=_variant, metavar="NAME=JSON",
                   help="also each rig alone with these TrackerConfig overrides, as 'ours NAME' (repeatable)")
    p = sub.add_parser("errors")
    p.add_argument("recordings", nargs="+")
    p = sub.add_parser("coverage")
    p.add_argument("recordings", nargs="+")
    p.add_argument("--world", default="{}", help="JSON overrides of the fusion's WorldTrackerConfig")
    p = sub.add_parser("cost")
    p.add_argument("--rigs", type=int, default=4)
    p.add_argument("--drones", type=int, default=30)
    p.add_argument("--frames", type=int, default=250)
    args = parser.parse_args(argv)
    {"record": record, "score": score, "errors": errors, "coverage": coverage, "cost": cost}[args.command](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
