"""Every speed, scale-out, recovery, host and soak figure of the documents, measured in one go.

    .venv/bin/python benchmarks/run_results.py [PART ...] [--skip PART ...] [--list]
    make results-speed [PARTS="tracker pipeline"] [SKIP=soak]

Runs the parts below one after the other (each writes its results file under results/), prints how
long each took, and then, when every part succeeded, ``python -m swarmtrack_eval doctables``
writes the documents' tables from them. Run it on a quiet machine: every figure is a timing. All
parts: about 25 minutes expected on the 2-core development machine (the soak alone 12); the hosts
part needs root (network namespaces).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import provenance  # benchmarks/provenance.py

PY = sys.executable
MODELS = "services/detector/swarmtrack_detector/models"
# name -> (minutes expected on the 2-core machine, commands run from the repository root)
PARTS: dict[str, tuple[float, list[list[str]]]] = {
    "tracker": (0.5, [["benchmarks/bench_tracker.py", "--json", "results/speed/tracker.json"]]),
    # The float model (what GPUs run) and the int8 one (the CPU's default), one after the other.
    "detector-model": (1.0, [["benchmarks/bench_detector_model.py", "--json", "results/speed/detector_model.json"],
                             ["benchmarks/bench_detector_model.py", "--model", f"{MODELS}/drone_yolo6s_int8.onnx",
                              "--json", "results/speed/detector_model_int8.json"]]),
    "stereo-mode": (2.5, [["benchmarks/bench_stereo_mode.py", "--frames", "100", "--drones", "10", "30",
                           "--json", "results/speed/stereo_mode.json"]]),
    # The services' default (the int8 model on a CPU), then the float model in the same sitting.
    "pipeline": (3.0, [["benchmarks/bench_pipeline.py", "--frames", "100", "--drones", "10", "30",
                        "--json", "results/speed/pipeline.json"],
                       ["benchmarks/bench_pipeline.py", "--frames", "100", "--drones", "10", "30", "--model",
                        f"{MODELS}/drone_yolo6s.onnx", "--json", "results/speed/pipeline_float.json"]]),
    # What the demo's two workers with the overlapped stereo step replaced, right after "pipeline":
    # one worker, its stereo step overlapped, then one worker done serially (before issue 11's last step).
    "pipeline-workers": (3.0, [["benchmarks/bench_pipeline.py", "--frames", "100", "--drones", "10", "30",
                                "--detectors", "1", "--json", "results/speed/pipeline_1_worker.json"],
                               ["benchmarks/bench_pipeline.py", "--frames", "100", "--drones", "10", "30",
                                "--detectors", "1", "--serial-stereo", "--json",
                                "results/speed/pipeline_1_worker_serial.json"]]),
    "scaleout": (1.0, [["benchmarks/bench_scaleout.py", "--json", "results/scaleout.json"]]),
    "recovery": (2.0, [["benchmarks/measure_tests.py", "tests/integration/test_recovery.py", "--out",
                        "results/recovery.json", "--expect", "recovery"]]),
    "hosts": (4.0, [["benchmarks/measure_tests.py", "tests/hosts/test_hosts.py", "--out", "results/hosts.json",
                     "--runs", "2", "--expect", "hosts_link_cut", "hosts_router_restart", "hosts_api_partition"]]),
    "soak": (12.0, [["benchmarks/soak.py", "--minutes", "10", "--warmup-s", "60", "--json", "results/soak.json"]]),
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("parts", nargs="*", metavar="PART", help=f"default: all ({', '.join(PARTS)})")
    parser.add_argument("--skip", nargs="+", default=[], choices=list(PARTS), metavar="PART")
    parser.add_argument("--list", action="store_true", help="print the parts and their commands")
    args = parser.parse_args()
    if unknown := [p for p in args.parts if p not in PARTS]:
        parser.error(f"unknown parts {unknown}; the parts: {', '.join(PARTS)}")
    chosen = [p for p in (args.parts or PARTS) if p not in args.skip]
    if args.list:
        for name, (minutes, commands) in PARTS.items():
            print(f"{name} (about {minutes:g} min):\n" + "".join(f"  {' '.join(c)}\n" for c in commands), end="")
        return 0
    print(f"parts: {', '.join(chosen)}; expected about {sum(PARTS[p][0] for p in chosen):g} min on the 2-core "
          "machine", flush=True)
    started, took, failed = time.monotonic(), {}, []
    for name in chosen:
        t0 = time.monotonic()
        for command in PARTS[name][1]:
            print(f"\n== {name}: {' '.join(command)}", flush=True)
            if subprocess.run([PY, *command], cwd=provenance.REPO).returncode != 0:
                failed.append(name)
                break
        took[name] = time.monotonic() - t0
    print("\n| part | minutes | expected | |\n|---|---|---|---|")
    for name, seconds in took.items():
        print(f"| {name} | {seconds / 60:.1f} | {PARTS[name][0]:g} | {'FAILED' if name in failed else 'ok'} |")
    print(f"in all {(time.monotonic() - started) / 60:.1f} min")
    if failed:
        print(f"failed: {', '.join(failed)} (their results files were not replaced, or say BELOW)", file=sys.stderr)
        return 1
    return subprocess.run([PY, "-m", "swarmtrack_eval", "doctables"], cwd=provenance.REPO).returncode


if __name__ == "__main__":
    sys.exit(main())
