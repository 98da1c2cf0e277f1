"""Detector throughput: stereo pairs per second and per-pair latency (p50 / p95).

Runs the classical backend and, with ``--model PATH``, an ONNX model on the same 800x800
stereo pairs (drawn drone scenes, or simulator frames with ``--scenario``), and prints the
numbers side by side. ``--threads`` bounds OpenCV's and ONNX Runtime's thread pools
(1 = the one-core figure).

    .venv/bin/python benchmarks/bench_detector.py --pairs 200 [--model yolov6n.onnx]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from swarmtrack_detector.backends import ClassicalConfig, DetectorBackend, OnnxConfig, create_backend
from swarmtrack_detector.testing import drone_scene


def drawn_pairs(n: int, size: int, drones: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [(drone_scene(rng, (size, size), drones)[0], drone_scene(rng, (size, size), drones)[0]) for _ in range(n)]


def simulator_pairs(scenario: str, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    from swarmtrack_camera.sim import Simulator, load_scenario

    sc = load_scenario(scenario)
    sim = Simulator(sc, sc.build_rig())
    frames = [sim.step() for _ in range(n)]
    return [(f.left, f.right) for f in frames]


def measure(backend: DetectorBackend, pairs: list[tuple[np.ndarray, np.ndarray]], total: int) -> dict[str, float]:
    backend.warmup(pairs[0][0].shape[:2])
    latencies = np.empty(total)
    detections = 0
    start = time.perf_counter()
    for i in range(total):
        left, right = pairs[i % len(pairs)]
        t0 = time.perf_counter()
        left_dets, right_dets = backend.detect_pair(left, right)
        latencies[i] = time.perf_counter() - t0
        detections += len(left_dets) + len(right_dets)
    elapsed = time.perf_counter() - start
    return {
        "pairs_per_s": total / elapsed,
        "p50_ms": float(np.percentile(latencies, 50) * 1e3),
        "p95_ms": float(np.percentile(latencies, 95) * 1e3),
        "dets_per_image": detections / (2 * total),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=200, help="stereo pairs timed per backend")
    parser.add_argument("--size", type=int, default=800, help="image side in pixels (drawn scenes)")
    parser.add_argument("--drones", type=int, default=10, help="drones per drawn image")
    parser.add_argument("--threads", type=int, default=1, help="OpenCV / ONNX Runtime threads")
    parser.add_argument("--model", help="ONNX model to time next to the classical backend")
    parser.add_argument("--provider", default="auto", choices=["auto", "cpu", "cuda"])
    parser.add_argument("--scenario", help="simulator scenario YAML instead of drawn scenes")
    args = parser.parse_args()

    cv2.setNumThreads(args.threads)
    distinct = min(args.pairs, 20)
    if args.scenario:
        pairs = simulator_pairs(args.scenario, distinct)
    else:
        pairs = drawn_pairs(distinct, args.size, args.drones)

    backends: list[tuple[str, DetectorBackend]] = [("classical", create_backend(ClassicalConfig()))]
    if args.model:
        onnx_backend = create_backend(
            OnnxConfig(model_path=args.model, execution_provider=args.provider, intra_op_threads=args.threads)
        )
        label = f"onnx ({onnx_backend.layout}, {onnx_backend.providers[0].replace('ExecutionProvider', '')})"
        backends.append((label, onnx_backend))

    height, width = pairs[0][0].shape[:2]
    source = args.scenario or "drawn scenes"
    print(f"{args.pairs} stereo pairs of {width}x{height} ({source}), {args.threads} thread(s)")
    print(f"{'backend':<32} {'pairs/s':>9} {'p50 ms':>8} {'p95 ms':>8} {'dets/img':>9}")
    for label, backend in backends:
        r = measure(backend, pairs, args.pairs)
        print(
            f"{label:<32} {r['pairs_per_s']:>9.1f} {r['p50_ms']:>8.2f} {r['p95_ms']:>8.2f} {r['dets_per_image']:>9.1f}"
        )


if __name__ == "__main__":
    main()
