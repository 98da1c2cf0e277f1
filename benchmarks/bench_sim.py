"""Simulator speed: milliseconds per rendered stereo pair (800x800, with truth), on one core.

Usage: .venv/bin/python benchmarks/bench_sim.py [--frames 200] [--threads 1] [--scenarios hd_30 swarm_60]

Targets (camera service at 25 fps on one core with room to spare): <= 15 ms per pair for 10
drones and <= 25 ms for 30. Runs the shipped scenarios plus the 30-drone case on every background.
"""

from __future__ import annotations

import argparse
import os
import time

# Pin BLAS/OpenMP before numpy loads, so the numbers are for one core.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2
import numpy as np
from swarmtrack_camera.sim import BUNDLED_SCENARIOS, Simulator, load_scenario

SCENARIOS = BUNDLED_SCENARIOS
WARMUP = 10


def bench(scenario, frames: int) -> dict:
    start = time.perf_counter()
    sim = Simulator(scenario, scenario.build_rig())
    init_s = time.perf_counter() - start
    for _ in range(WARMUP):
        sim.step()
    times = []
    visible = []
    cpu_start = time.process_time()
    for _ in range(frames):
        tick = time.perf_counter()
        frame = sim.step()
        times.append(time.perf_counter() - tick)
        visible.append(frame.visible_left)
    ms = np.array(times) * 1e3
    return {
        "init_s": init_s,
        # CPU time per pair: on a shared machine this is the steadier measure of one core's cost.
        "cpu": (time.process_time() - cpu_start) / frames * 1e3,
        "mean": ms.mean(),
        "p50": np.percentile(ms, 50),
        "p95": np.percentile(ms, 95),
        "occluded": float(np.mean(np.concatenate(visible) < 0.5)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1, help="OpenCV threads")
    parser.add_argument("--scenarios", nargs="+", metavar="NAME",
                        help="bundled scenarios to run (default: all, and paper_30 on every background)")
    args = parser.parse_args()
    cv2.setNumThreads(args.threads)

    if args.scenarios:
        cases = [(name, load_scenario(name)) for name in args.scenarios]
    else:
        cases = [(path.stem, load_scenario(path)) for path in sorted(SCENARIOS.glob("*.yaml"))]
        paper_30 = load_scenario(SCENARIOS / "paper_30.yaml")
        for background in ("sky", "ground", "buildings"):
            cases.append((f"paper_30/{background}", paper_30.model_copy(
                update={"background": paper_30.background.model_copy(update={"type": background})})))

    print(f"cv2 threads={args.threads}, {args.frames} frames after {WARMUP} warm-up, ms per stereo pair")
    header = f"{'scenario':<28}{'drones':>7}{'init s':>8}{'mean':>8}{'p50':>8}{'p95':>8}{'cpu':>8}{'vis<0.5':>9}"
    print(header)
    print("-" * len(header))
    for name, scenario in cases:
        r = bench(scenario, args.frames)
        print(f"{name:<28}{scenario.n_drones:>7}{r['init_s']:>8.2f}{r['mean']:>8.2f}{r['p50']:>8.2f}"
              f"{r['p95']:>8.2f}{r['cpu']:>8.2f}{r['occluded']:>9.1%}")
    print("mean/p50/p95: wall-clock ms; cpu: process CPU ms per pair (both views, truth, noise)")
    print("vis<0.5: share of (drone, frame) pairs less than half visible in the left view")


if __name__ == "__main__":
    main()
