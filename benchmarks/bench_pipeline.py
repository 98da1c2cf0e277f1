"""Throughput of the whole pipeline and of each stage, on this machine.

    .venv/bin/python benchmarks/bench_pipeline.py [--frames 150] [--drones 10 30 | --scenarios hd_30 ...]
        [--roi] [--prerender | --replay] [--model PATH] [--no-verify] [--stereo-mode left_only|both] [--threads N] [--detectors N]
        [--serial-stereo] [--warmup 25] [--rounds 3] [--json OUT]

``--scenarios`` runs bundled scenarios by name (hd_30, hd_far_30, swarm_60) instead of paper_N;
``--roi`` runs the detector in ROI mode (swarmtrack_detector.roi), in the stage timing as in the services;
``--prerender`` has the camera render its frames before it starts (a camera that renders nothing, as a
real one or a replay: the end-to-end rows then carry no render cost); ``--replay`` has no camera at
all: the scenario's frames are written to a recording first (``swarmtrack_eval.pipeline.simulated_recording``,
as ``swarmtrack record --frames`` stores a camera's) and ``swarmtrack replay --restamp --frames-to-live
--max-in-flight 2`` feeds them: each frame stamped when it is published and routed to the worker
with the fewest unanswered, a frame that finds both holding two dropped, as the camera does.

Per stage: each numerical core timed in this process on the same simulated frames (one process,
no thread pinning; ONNX Runtime threads as ``swarmtrack up`` gives each detector worker on this
machine unless --threads). End to end: the demo's services (``--detectors`` workers) as separate
processes over a real zenoh router, ``--warmup`` frames first that are not measured, then the
camera running as fast as it can (frames that find every detector busy are dropped, so the
figure is what the pipeline sustains), plus the frames dropped (with the camera's reasons) and
the latency from capture to tracks at the real 25 fps (``--rounds`` runs, the median one shown).
Latency is measured in the recording process: capture time (the camera's clock) to the arrival
of the frame's tracks, and per hop (p50 of each frame's own
times): capture -> detector (routing, transport, waiting in flight: the detections' arrival less
the detector's own detect_ms), detect, -> points (transport + triangulation), -> tracks
(transport, the tracker's reorder wait, tracking). ``--json OUT`` also writes the rows and what ran
(machine, versions, model and its sha256, threads, the command line) for ``swarmtrack_eval doctables``.
"""

from __future__ import annotations

import argparse
import collections
import os
import platform
import statistics
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from swarmtrack_camera.settings import CameraSettings
from swarmtrack_camera.sim import Simulator, load_scenario
from swarmtrack_cli.launcher import default_detectors, detector_threads
from swarmtrack_detector.backends import ClassicalConfig, OnnxConfig, create_backend
from swarmtrack_detector.core import to_detections
from swarmtrack_detector.roi import RoiDetector, RoiSettings
from swarmtrack_detector.settings import DetectorSettings
from swarmtrack_detector.stereo import right_partners, stereo_disparities
from swarmtrack_eval.pipeline import Pipeline, simulated_recording
from swarmtrack_shared import schemas
from swarmtrack_tracker.core import Tracker3D, TrackerConfig
from swarmtrack_tracker.core.messages import measurement_arrays, tracks_message
from swarmtrack_triangulator.core import StereoMatchConfig
from swarmtrack_triangulator.core import points_message

import provenance  # benchmarks/provenance.py

SCENARIOS = {10: "paper_10", 20: "paper_20", 30: "paper_30"}
# The replay drops a frame that finds both workers holding this many, as the camera does (its
# max_in_flight): the rows then compare a recording's pace with the camera's under one policy.
REPLAY_MAX_IN_FLIGHT = CameraSettings.model_fields["max_in_flight"].default


def ms(samples: list[float]) -> float:
    return statistics.median(samples) * 1e3


TICKS_PER_S = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far, all its threads (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS_PER_S  # utime, stime: fields 14 and 15 of stat(5)


class CpuSampler:
    """Cores each process of a pipeline run keeps busy: every service process's CPU seconds and
    this one's (the router and the recording client run in it), read every ``interval_s`` from
    the first reading after ``start_when()`` holds (so a camera's start-up and prerendering do not
    count) to the end, so that a process that exits (the camera, at its last frame) keeps its
    last reading."""

    def __init__(self, run: Pipeline, start_when, interval_s: float = 0.2) -> None:
        self.run, self.start_when, self.interval_s = run, start_when, interval_s
        self.started: float | None = None
        self.first: dict[str, float] = {}
        self.last: dict[str, tuple[float, float]] = {}  # name -> (CPU seconds, monotonic time)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, name="cpu-sampler", daemon=True)

    def _read(self) -> None:
        if self.started is None:
            if not self.start_when():
                return
            self.started = time.monotonic()
        now = time.monotonic()
        pids = {p.name: p.process.pid for p in self.run.processes if p.running()} | {"router + recorder": os.getpid()}
        for name, pid in pids.items():
            try:
                seconds = cpu_seconds(pid)
            except (FileNotFoundError, ProcessLookupError):  # it exited between the two reads
                continue
            self.first.setdefault(name, seconds)
            self.last[name] = (seconds, now)

    def _sample(self) -> None:
        while not self._stop.wait(self.interval_s):
            self._read()

    def __enter__(self) -> "CpuSampler":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self._read()

    def cores(self) -> dict[str, float]:
        """Per process, CPU seconds over wall seconds, each to its own last reading."""
        if self.started is None:
            return {}
        return {name: (seconds - self.first[name]) / max(at - self.started, 1e-9)
                for name, (seconds, at) in self.last.items()}


def stage_times(scenario: str, frames: int, backend_cfg, stereo_mode: str, roi: RoiSettings) -> dict[str, float]:
    sc = load_scenario(scenario)
    rig = sc.build_rig()
    sim, backend = Simulator(sc, rig), create_backend(backend_cfg)
    backend.warmup((rig.height, rig.width))
    regions = RoiDetector(backend, roi) if roi.enabled else None
    tracker, match_cfg = Tracker3D(TrackerConfig()), StereoMatchConfig()
    settings = DetectorSettings()
    t_sim, t_det, t_tri, t_trk = [], [], [], []
    for _ in range(frames):
        t0 = time.perf_counter()
        f = sim.step()
        t1 = time.perf_counter()
        if stereo_mode == "left_only":  # what the detector service does (DetectorService._detect)
            left = backend.detect(f.left) if regions is None else regions.detect(f.left, f.seq)
            disparities, residuals = stereo_disparities(f.left, f.right, left, *settings.disparity_search_px,
                                                        return_residuals=True)
            right = right_partners(left, disparities, residuals, settings.max_match_residual)
        else:
            left, right = backend.detect_pair(f.left, f.right)
            disparities = stereo_disparities(f.left, f.right, left, *settings.disparity_search_px)
        t2 = time.perf_counter()
        det_msg = schemas.DetectionsMsg(rig_id=rig.rig_id, seq=f.seq, capture_time_s=f.t, width=rig.width,
                                        height=rig.height, left=to_detections(left, disparities),
                                        right=to_detections(right))
        t3 = time.perf_counter()
        pts = points_message(det_msg, rig, match_cfg, "bench")
        t4 = time.perf_counter()
        snap = tracker.update(f.t, *measurement_arrays(pts))
        tracks_message(snap, pts, "bench")
        t5 = time.perf_counter()
        t_sim.append(t1 - t0)
        t_det.append(t2 - t1)
        t_tri.append(t4 - t3)
        t_trk.append(t5 - t4)
    return {"sim": ms(t_sim), "detect": ms(t_det), "triangulate": ms(t_tri), "track": ms(t_trk)}


def end_to_end(scenario: str, frames: int, backend: dict, speed: float, detector_extra: dict,
               detectors: int = 1, warmup: int = 0, camera_extra: dict | None = None,
               replay: Path | None = None) -> dict:
    """Over the bus, ``warmup`` frames then ``frames`` measured ones: tracked frames per second (from
    the first to the last measured frame's tracks), latency p50 / p95 ms, frames dropped and why
    (the camera's announcements), per-hop p50 ms. The warm-up frames count for nothing: a
    deployment runs for hours, and its first second (sessions, shared memory and caches
    warming up in every process) is not its pace."""
    measured = range(warmup, warmup + frames)
    with tempfile.TemporaryDirectory() as tmp, Pipeline(scenario, Path(tmp), max_frames=warmup + frames,
                                                        backend=backend, speed=speed, detector_extra=detector_extra,
                                                        detectors=detectors, camera_extra=camera_extra,
                                                        replay=replay, replay_max_in_flight=REPLAY_MAX_IN_FLIGHT) as run:
        with CpuSampler(run, start_when=lambda: bool(run.recorder.tracks)) as cpu:
            run.wait_for_camera(timeout_s=600)
        rec = run.recorder
        tracked = [seq for seq in measured if seq in rec.tracks]
        arrivals = sorted(rec.arrivals[seq] for seq in tracked)
        latencies = [rec.arrivals[seq] - rec.tracks[seq].capture_time_s for seq in tracked]
        reasons = collections.Counter(rec.dropped[seq].reason for seq in measured if seq in rec.dropped)
        hops: dict[str, list[float]] = {"to detector": [], "detect": [], "to points": [], "to tracks": []}
        for seq in tracked:
            msg = rec.tracks[seq]
            if seq in rec.detection_arrivals and seq in rec.points_arrivals and rec.detections.get(seq):
                detect_s = rec.detections[seq][0].detect_ms / 1e3
                hops["to detector"].append(rec.detection_arrivals[seq] - msg.capture_time_s - detect_s)
                hops["detect"].append(detect_s)
                hops["to points"].append(rec.points_arrivals[seq] - rec.detection_arrivals[seq])
                hops["to tracks"].append(rec.arrivals[seq] - rec.points_arrivals[seq])
    lat = np.array(latencies) * 1e3
    return {"fps": (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]) if len(arrivals) > 1 else float("nan"),
            "p50": float(np.percentile(lat, 50)), "p95": float(np.percentile(lat, 95)),
            "dropped": frames - len(tracked), "reasons": dict(sorted(reasons.items())),
            "hops": {name: ms(v) if v else float("nan") for name, v in hops.items()},
            # from the camera's start to the last frame's tracks, warm-up frames included
            "cpu_cores": cpu.cores()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--drones", type=int, nargs="+", default=[10, 30], choices=sorted(SCENARIOS))
    parser.add_argument("--scenarios", nargs="+", default=None, metavar="NAME",
                        help="bundled scenarios (or YAML paths) instead of --drones' paper_N")
    parser.add_argument("--roi", action="store_true", help="the detector in ROI mode (roi.enabled)")
    parser.add_argument("--prerender", action="store_true", help="end to end, the camera renders its frames "
                        "before it starts (prerender_frames): what a camera that renders nothing costs")
    parser.add_argument("--replay", action="store_true", help="end to end, no camera: a recording of the "
                        "scenario's frames (written first) fed by `swarmtrack replay --restamp` at the pace asked")
    parser.add_argument("--backend", choices=("onnx", "classical"), default="onnx",
                        help="detector backend (default: the shipped ONNX model, what the services run)")
    parser.add_argument("--model", type=Path, help="another ONNX model (with --backend onnx)")
    parser.add_argument("--no-verify", action="store_true", help="without the verifier the model's manifest names")
    parser.add_argument("--stereo-mode", choices=("left_only", "both"), default=DetectorSettings().stereo_mode,
                        help="the detector's stereo mode (default: the service's default)")
    parser.add_argument("--threads", type=int, help="ONNX Runtime intra-op threads per detector (default: what "
                        "swarmtrack up gives each worker on this machine, half the cores shared among them)")
    parser.add_argument("--serial-stereo", action="store_true", help="the detector's stereo step after its CNN "
                        "pass instead of overlapped with the next frame's (overlap_stereo off)")
    parser.add_argument("--rounds", type=int, default=3, help="runs at 25 fps per row (the median one is shown)")
    parser.add_argument("--warmup", type=int, default=25, help="frames sent first and not measured (1 s at 25 fps)")
    parser.add_argument("--detectors", type=int, default=default_detectors(),
                        help="detector workers sharing the frames, end to end (default: swarmtrack up's on this machine)")
    parser.add_argument("--json", type=Path, metavar="OUT", help="also write the rows and what ran to this file")
    args = parser.parse_args()
    ran = provenance.start()
    if args.backend == "classical":
        backend_cfg = ClassicalConfig()
    else:
        threads = detector_threads(args.detectors) if args.threads is None else args.threads
        onnx_args = ({"model_path": args.model} if args.model else {}) | {"intra_op_threads": threads,
                                                                         "verify": not args.no_verify}
        backend_cfg = OnnxConfig(**onnx_args)
    roi = RoiSettings(enabled=args.roi)
    detector_extra = {"stereo_mode": args.stereo_mode, "overlap_stereo": not args.serial_stereo,
                      **({"roi": {"enabled": True}} if args.roi else {})}
    # The services get the very config the stage timing uses, so both rows describe one detector.
    backend_env = backend_cfg.model_dump(mode="json", exclude_defaults=True) | {"type": backend_cfg.type}
    model = provenance.onnx_model(backend_cfg)  # the file the backend resolves, as the services do
    threads = getattr(backend_cfg, "intra_op_threads", None)
    model_text = f", model {model['path']} (sha256 {model['sha256'][:12]})" if model else ""
    model_text += ", its verifier " + ("off" if args.no_verify else "on (where its manifest names one)") if model else ""
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, python "
          f"{platform.python_version()}, backend: {backend_cfg.type}{model_text}, stereo mode {args.stereo_mode}, "
          f"ONNX Runtime intra-op threads: {threads if threads else 'its default'}, {args.detectors} detector worker(s), "
          f"{args.frames} frames per run after {args.warmup} warm-up frames, ROI mode {'on' if args.roi else 'off'}, "
          f"frames {'replayed from a recording' if args.replay else 'prerendered' if args.prerender else 'rendered live'}")
    header = ("scenario" if args.scenarios else "drones", "sim ms", "detect ms", "triang. ms", "track ms", "e2e fps (camera flat out)",
              "e2e fps (camera at 25)", "dropped at 25 (why)", "latency p50 ms", "p95 ms",
              "p50 hops at 25: to detector / detect / to points / to tracks ms")
    print("| " + " | ".join(header) + " |\n|" + "---|" * len(header))
    rows = []
    camera_extra = {"prerender_frames": args.warmup + args.frames} if args.prerender else None
    runs = {name: name for name in args.scenarios} if args.scenarios else {n: SCENARIOS[n] for n in args.drones}
    recordings = tempfile.TemporaryDirectory() if args.replay else None
    for n, scenario in runs.items():
        stages = stage_times(scenario, args.frames, backend_cfg, args.stereo_mode, roi)
        replay = None
        if recordings is not None:
            replay = simulated_recording(scenario, Path(recordings.name) / f"{scenario}.mcap", args.warmup + args.frames)
        flat = end_to_end(scenario, args.frames, backend_env, 0.0, detector_extra, args.detectors, args.warmup,
                          camera_extra, replay)
        # This machine's pace varies from minute to minute (a round's detect hop was 32 ms, the next
        # one's 54 ms): several rounds at 25 fps, the table shows the median one by frames dropped.
        rounds = [end_to_end(scenario, args.frames, backend_env, 1.0, detector_extra, args.detectors, args.warmup,
                             camera_extra, replay)
                  for _ in range(args.rounds)]
        if replay is not None:
            replay.unlink()
        live = sorted(rounds, key=lambda r: r["dropped"])[len(rounds) // 2]
        reasons = ", ".join(f"{k} {v}" for k, v in live["reasons"].items()) or "-"
        dropped = f"{live['dropped']} ({reasons})" + (
            f"; rounds {' / '.join(str(r['dropped']) for r in rounds)}" if len(rounds) > 1 else "")
        row = (n, stages["sim"], stages["detect"], stages["triangulate"], stages["track"], flat["fps"], live["fps"],
               dropped, live["p50"], live["p95"],
               " / ".join(f"{v:.1f}" for v in live["hops"].values()))
        print("| " + " | ".join(f"{v:.1f}" if isinstance(v, float) else str(v) for v in row) + " |", flush=True)
        rows.append({"scenario" if args.scenarios else "drones": n, **{f"{k}_ms": v for k, v in stages.items()}, "fps_flat_out": flat["fps"],
                     "fps_at_25": live["fps"], "dropped_at_25": live["dropped"], "dropped_reasons": live["reasons"],
                     "latency_p50_ms": live["p50"], "latency_p95_ms": live["p95"], "hops_p50_ms": live["hops"],
                     "rounds_at_25": [{k: r[k] for k in ("dropped", "reasons", "p50", "p95", "fps")} for r in rounds],
                     "cpu_cores_flat_out": flat["cpu_cores"], "cpu_cores_at_25": live["cpu_cores"]})
    # Where the cores go: a stage slower in the pipeline than alone either waits for a core or
    # shares one; the sum against the machine's cores says which.
    print(f"\nCPU cores each process kept busy (CPU seconds over wall seconds, first tracks to the last; "
          f"{os.cpu_count()} cores):\n")
    names = sorted({name for row in rows for key in ("cpu_cores_flat_out", "cpu_cores_at_25") for name in row[key]})
    cores_header = ("scenario" if args.scenarios else "drones", "camera pace", *names, "total")
    print("| " + " | ".join(cores_header) + " |\n|" + "---|" * len(cores_header))
    for row in rows:
        for label, key in (("flat out", "cpu_cores_flat_out"), ("at 25", "cpu_cores_at_25")):
            cores = row[key]
            print("| " + " | ".join([f"{row['scenario' if args.scenarios else 'drones']}", label,
                                      *(f"{cores[n]:.2f}" if n in cores else "-" for n in names),
                                      f"{sum(cores.values()):.2f}"]) + " |", flush=True)
    if args.json:
        provenance.write_json(args.json, {"what_ran": ran.finish(
            backend=backend_cfg.type, model=model, stereo_mode=args.stereo_mode,
            verifier=getattr(backend_cfg, "verify", None),
            threads=(threads or "ONNX Runtime's default") if backend_cfg.type == "onnx" else None,
            pinning="none", frames=args.frames, warmup_frames=args.warmup, rounds_at_25=args.rounds,
            detectors=args.detectors,
            overlap_stereo=not args.serial_stereo, roi=roi.model_dump() if args.roi else None,
            prerendered=args.prerender, replayed=args.replay),
            "header": list(header), "rows": rows})


if __name__ == "__main__":
    main()
