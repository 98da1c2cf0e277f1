"""Scale-out: frames/s with 1, 2 and 4 detectors, each standing for a remote GPU (80 ms a pair).

    .venv/bin/python benchmarks/bench_scaleout.py [--detectors 1 2 4] [--latency-ms 80] [--seconds 8] [--json OUT]

The real camera (simulator, unpaced and lossless: it sends a frame as soon as a detector has a
free slot) and N real detector processes over a real zenoh router on loopback; each detector's
backend is ``swarmtrack_detector.testing.FixedLatencyBackend`` (it sleeps, so the cores stay free
for everything else). The rate is the detections messages per second seen on the bus once every
detector has answered, over ``--seconds``. Target: N detectors give at least 0.8 N x one's rate.
``--json OUT`` also writes the rows and what ran (machine, versions, the command line).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path

from swarmtrack_cli.processes import ServiceProcess, service_env, stop_all
from swarmtrack_shared import keys
from swarmtrack_shared.testing import client_session, local_router

import provenance  # benchmarks/provenance.py

# A detector process whose registry maps "classical" to the fixed-latency stand-in.
DETECTOR = """
import sys
from swarmtrack_detector import backends, testing
testing.FixedLatencyBackend.latency_s = {latency_s!r}
backends._BACKENDS["classical"] = "swarmtrack_detector.testing:FixedLatencyBackend"
from swarmtrack_shared.service import run_service
from swarmtrack_detector.service import DetectorService
from swarmtrack_detector.settings import DetectorSettings
sys.exit(run_service("detector", DetectorSettings, DetectorService))
"""


def run(n: int, latency_s: float, seconds: float, logs: Path) -> float:
    with local_router() as router, client_session(router) as session:
        lock, seen = threading.Lock(), []

        def on_detections(sample) -> None:
            with lock:
                seen.append((time.monotonic(), str(sample.attachment.to_bytes())))

        sub = session.declare_subscriber(keys.detections("rig0"), on_detections)
        procs = [ServiceProcess(f"detector-{i}", "swarmtrack_detector",
                                service_env("DETECTOR", router, instance_id=f"detector-{i}",
                                            backend={"type": "classical"}),
                                log_path=logs / f"n{n}-detector-{i}.log",
                                argv=["-c", DETECTOR.format(latency_s=latency_s)]) for i in range(n)]
        procs.append(ServiceProcess("camera", "swarmtrack_camera",
                                    service_env("CAMERA", router, speed=0, lossless=True, publish_truth=False),
                                    log_path=logs / f"n{n}-camera.log"))
        try:
            for proc in procs:
                proc.start()
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:  # every detector has answered at least once
                with lock:
                    producers = {p for _, a in seen for p in (f"detector-{i}" for i in range(n)) if p in a}
                if len(producers) == n:
                    break
                time.sleep(0.2)
            else:
                raise RuntimeError(f"only {len(producers)} of {n} detectors answered; see {logs}")
            time.sleep(1.0)
            with lock:
                start = len(seen)
            t0 = time.monotonic()
            time.sleep(seconds)
            with lock:
                count, t1 = len(seen) - start, time.monotonic()
            return count / (t1 - t0)
        finally:
            sub.undeclare()
            stop_all(procs)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--detectors", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--latency-ms", type=float, default=80.0)
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--json", type=Path, metavar="OUT", help="also write the rows and what ran to this file")
    args = parser.parse_args()
    ran = provenance.start()
    logs = Path(tempfile.mkdtemp(prefix="bench-scaleout-"))
    rates = {n: run(n, args.latency_ms / 1e3, args.seconds, logs) for n in args.detectors}
    base = rates[min(rates)] / min(rates)
    ideal = 1e3 / args.latency_ms
    print(f"\nscale-out, detector latency {args.latency_ms:.0f} ms a pair (ideal {ideal:.1f} frames/s each); "
          f"logs in {logs}\n")
    print("| detectors | frames/s | x one detector | target (0.8 N) | |")
    print("|---|---|---|---|---|")
    ok, rows = True, []
    for n, rate in rates.items():
        speedup = rate / base
        good = speedup >= 0.8 * n
        ok &= good
        print(f"| {n} | {rate:.1f} | {speedup:.2f} | {0.8 * n:.1f} | {'ok' if good else 'BELOW'} |")
        rows.append({"detectors": n, "frames_per_s": rate, "speedup": speedup, "target": 0.8 * n, "ok": good})
    if args.json:
        provenance.write_json(args.json, {"what_ran": ran.finish(
            backend=f"swarmtrack_detector.testing.FixedLatencyBackend ({args.latency_ms:g} ms a pair, sleeping)",
            camera="simulator paper_10, unpaced, lossless", latency_ms=args.latency_ms, measured_s=args.seconds,
            pinning="none"), "rows": rows})
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
