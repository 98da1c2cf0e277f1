"""Tracker speed on one core: ms per update and Hz for 30 to 10,000 targets.

Scene: random-walk targets (accelerations ~1.5 m/s^2, speed <= 1 m/s, steered away from the
walls, and from each other when closer than 0.4 m, at 3 m/s^2) at the paper's density (30
drones in a 2 m cube, so the cube grows with the count), measured at 25 fps with anisotropic
stereo-like noise (5 mm lateral, 3 cm along the viewing axis y), 5% missed detections, scores
uniform in [0.3, 1] (so the low-score stage is exercised) and 1% + 2 clutter points.
Compares Tracker3D with the naive reference (one filterpy KalmanFilter per track, dense
association), run for at most 200 targets (it is quadratic). Also prints identity quality: id switches
(a target's detection feeding a different confirmed track than before) and the share of
detected target-frames whose detection fed a confirmed track.

    .venv/bin/python benchmarks/bench_tracker.py [--frames 200] [--targets 30 200 1000 3000 10000] [--imm] [--json OUT]

``--imm`` adds Tracker3D with the IMM motion model (TrackerConfig(motion_model="imm")) to every row.

``--json OUT`` also writes the rows and what ran (machine, versions, pinning, the command line).
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # must precede the numpy import to pin BLAS to one thread

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from swarmtrack_tracker.core import Tracker3D, TrackerConfig, TrackStatus
from swarmtrack_tracker.core.reference import FilterpyTracker3D

import provenance  # benchmarks/provenance.py

FRAME_DT = 0.04
NOISE_STD = np.array([0.005, 0.03, 0.005])  # m; the cameras look along +y
MISS_RATE = 0.05
SEPARATION_M = 0.4  # targets closer than this push apart at 3 m/s^2
REFERENCE_MAX_TARGETS = 200  # the naive reference's dense association is O(N M): beyond this it takes minutes


def scene_frames(num_targets, frames, seed=0):
    """Yields (t, positions, covariances, scores, target_of_row) per frame; target_of_row is
    -1 for clutter."""
    rng = np.random.default_rng(seed)
    half_side = (num_targets / 30.0) ** (1 / 3)  # 30 targets in a 2 m cube
    positions = rng.uniform(-half_side, half_side, (num_targets, 3))
    velocities = rng.normal(0.0, 0.4, (num_targets, 3))
    num_clutter = num_targets // 100 + 2
    for frame in range(frames):
        # Wandering plus a steering push back from the outer 20% of the cube, so targets
        # turn like drones instead of bouncing off walls (which no motion model follows).
        accelerations = rng.normal(0.0, 1.5, velocities.shape)
        accelerations -= 3.0 * np.sign(positions) * (np.abs(positions) > 0.8 * half_side)
        # Separation like the camera sim's flocking: 30 cm drones do not fly through each
        # other, and point targets that did would make the id numbers meaningless.
        pairs = cKDTree(positions).query_pairs(SEPARATION_M, output_type="ndarray")  # (P, 2)
        if pairs.size:
            away = positions[pairs[:, 0]] - positions[pairs[:, 1]]  # (P, 3)
            away *= 3.0 / np.maximum(np.linalg.norm(away, axis=1, keepdims=True), 1e-9)
            np.add.at(accelerations, pairs[:, 0], away)
            np.add.at(accelerations, pairs[:, 1], -away)
        velocities += accelerations * FRAME_DT
        speeds = np.linalg.norm(velocities, axis=1, keepdims=True)
        velocities *= np.minimum(1.0, 1.0 / np.maximum(speeds, 1e-9))
        positions += velocities * FRAME_DT

        seen = np.flatnonzero(rng.random(num_targets) > MISS_RATE)
        targets = np.concatenate([seen, np.full(num_clutter, -1)])
        truth = np.concatenate([positions[seen],
                                rng.uniform(-half_side, half_side, (num_clutter, 3))])
        order = rng.permutation(targets.size)
        measured = truth[order] + rng.normal(0.0, NOISE_STD, truth.shape)
        covariances = np.tile(np.diag(NOISE_STD**2), (targets.size, 1, 1))
        scores = rng.uniform(0.3, 1.0, targets.size)
        yield frame * FRAME_DT, measured, covariances, scores, targets[order]


def run(tracker, num_targets, frames, warmup=10):
    """Mean and 95th-percentile ms per update after warm-up, id switches, confirmed share."""
    times_ms, last_id, switches, confirmed_hits, target_frames = [], {}, 0, 0, 0
    for frame, (t, positions, covs, scores, targets) in enumerate(
            scene_frames(num_targets, frames)):
        start = time.perf_counter()
        snapshot = tracker.update(t, positions, covs, scores)
        elapsed = time.perf_counter() - start
        if frame >= warmup:
            times_ms.append(1e3 * elapsed)
            target_frames += int(np.sum(targets >= 0))
        for track_id, row, status in zip(snapshot.ids, snapshot.det_index, snapshot.status):
            if row < 0 or targets[row] < 0:
                continue
            target = int(targets[row])
            if status == TrackStatus.CONFIRMED:
                switches += target in last_id and last_id[target] != track_id
                last_id[target] = int(track_id)
                confirmed_hits += frame >= warmup
    return np.mean(times_ms), np.percentile(times_ms, 95), switches, confirmed_hits / target_frames


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--targets", type=int, nargs="+", default=[30, 200, 1000, 3000, 10000],
                        help="the target counts, one table row each (and one for the reference up to "
                        f"{REFERENCE_MAX_TARGETS})")
    parser.add_argument("--json", type=Path, metavar="OUT", help="also write the rows and what ran to this file")
    parser.add_argument("--imm", action="store_true", help="also Tracker3D with the IMM motion model "
                        "(TrackerConfig(motion_model='imm'))")
    args = parser.parse_args()
    ran = provenance.start()
    pinning = "none"
    if hasattr(os, "sched_setaffinity"):
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        pinning = f"this process on CPU {cpu}"

    print(f"{args.frames} frames per run, first 10 not timed; one thread, one core")
    header = (f"{'targets':>7}  {'tracker':<22} {'ms/update':>9} {'p95 ms':>7} {'Hz':>7} "
              f"{'id sw':>5} {'confirmed':>9}")
    print(header)
    print("-" * len(header))
    rows = []
    for num_targets in args.targets:
        candidates = [("Tracker3D (batched)", Tracker3D())]
        if args.imm:
            candidates.append(("Tracker3D, IMM", Tracker3D(TrackerConfig(motion_model="imm"))))
        if num_targets <= REFERENCE_MAX_TARGETS:
            candidates.append(("filterpy + dense LSA", FilterpyTracker3D()))
        for name, tracker in candidates:
            mean_ms, p95_ms, switches, confirmed = run(tracker, num_targets, args.frames)
            print(f"{num_targets:>7}  {name:<22} {mean_ms:>9.2f} {p95_ms:>7.2f} "
                  f"{1e3 / mean_ms:>7.0f} {switches:>5} {confirmed:>9.1%}")
            rows.append({"targets": num_targets, "tracker": name, "mean_ms": mean_ms, "p95_ms": p95_ms,
                         "hz": 1e3 / mean_ms, "id_switches": switches, "confirmed": confirmed})
    if args.json:
        provenance.write_json(args.json, {"what_ran": ran.finish(
            frames=args.frames, targets=args.targets, warmup_frames=10, threads="1 (OMP, OpenBLAS and MKL threads 1)", pinning=pinning),
            "rows": rows})


if __name__ == "__main__":
    main()
