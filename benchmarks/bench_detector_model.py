"""Raw onnxruntime speed of the shipped detector model (no pre/post-processing, no NMS).

Times one forward pass of ``services/detector/swarmtrack_detector/models/drone_yolo6s.onnx`` on the CPU for a single frame and a stereo
pair (batch 2) at 800x800 (the paper's size) and 640x512 (the Halmstad videos), with 1 and 2
threads, and prints median / best milliseconds and stereo pairs per second. Needs only numpy and
onnxruntime (the service environment, not the training one).

    .venv/bin/python benchmarks/bench_detector_model.py [--model services/detector/swarmtrack_detector/models/drone_yolo6s.onnx] [--repeats 30] [--json OUT]

``--json OUT`` also writes the rows and what ran (machine, versions, the model's sha256, the command line).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

import provenance  # benchmarks/provenance.py

REPO = Path(__file__).resolve().parents[1]


def time_run(session: ort.InferenceSession, shape: tuple[int, int, int, int], repeats: int) -> tuple[float, float]:
    name = session.get_inputs()[0].name
    x = np.random.default_rng(0).random(shape, dtype=np.float32)
    for _ in range(3):
        session.run(None, {name: x})
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        session.run(None, {name: x})
        times.append(time.perf_counter() - start)
    return 1000 * float(np.median(times)), 1000 * float(np.min(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=REPO / "services" / "detector" / "swarmtrack_detector" / "models" / "drone_yolo6s.onnx")
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--json", type=Path, metavar="OUT", help="also write the rows and what ran to this file")
    args = parser.parse_args()
    ran = provenance.start()
    manifest = args.model.with_suffix(".json")
    if manifest.is_file():
        info = json.loads(manifest.read_text())
        print(f"model {info['name']}: {info['architecture']['parameters']} parameters, sha256 {info['sha256'][:12]}")
    print(f"{'threads':>7} {'batch':>5} {'input':>9} {'median ms':>10} {'best ms':>8} {'pairs/s':>8}")
    rows = []
    for threads in (1, 2):
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        session = ort.InferenceSession(str(args.model), options, providers=["CPUExecutionProvider"])
        for batch in (1, 2):
            for height, width in ((800, 800), (512, 640)):
                median, best = time_run(session, (batch, 3, height, width), args.repeats)
                pairs = batch / 2 * 1000 / median
                print(f"{threads:>7} {batch:>5} {width:>4}x{height:<4} {median:>10.1f} {best:>8.1f} {pairs:>8.1f}")
                rows.append({"threads": threads, "batch": batch, "width": width, "height": height,
                             "median_ms": median, "best_ms": best, "pairs_per_s": pairs})
    if args.json:
        provenance.write_json(args.json, {"what_ran": ran.finish(
            backend="onnxruntime CPUExecutionProvider, inter-op threads 1", model=provenance.model_info(args.model),
            repeats=args.repeats, pinning="none"), "rows": rows})


if __name__ == "__main__":
    main()
