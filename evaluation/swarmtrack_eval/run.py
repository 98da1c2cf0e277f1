"""Runs the experiments: each scenario through the real services over the bus, then scores it.

One ``Pipeline`` per distinct scenario (router, tracker, triangulator, detector and camera as
separate processes); the Recorder's messages become a ``Recording``, scored by evaluate.py with
our published tracks and every available peer tracker on the same recorded points.
"""

from __future__ import annotations

import platform
import tempfile
import time
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

import yaml
from tqdm import tqdm

from swarmtrack_camera.sim import load_scenario

from .evaluate import DEFAULT_GATE_M, DEFAULT_WARMUP_FRAMES, Recording, RunScore, score_run
from .experiments import EXPERIMENTS, PEER_SCENARIOS, QUICK_POINTS, Point, run_key
from .peers import PEER_NAMES, available_peers, make_tracker
from .pipeline import Pipeline


def record(scenario_path: Path, workdir: Path, frames: int, speed: float = 1.0) -> Recording:
    """Run one scenario through the real pipeline and keep what it published."""
    scenario = load_scenario(scenario_path)
    # The classical backend, as in the published results (docs/evaluation.md); the shipped ONNX
    # model is scored by the integration tests and benchmarks/bench_detector_model.py.
    with Pipeline(str(Path(scenario_path).resolve()), workdir, max_frames=frames, speed=speed,
                  backend={"type": "classical"}) as run:
        run.wait_for_camera(timeout_s=120 + 4 * frames / scenario.fps)
        rec = run.recorder
        return Recording(
            scenario=scenario.name, rig=scenario.build_rig(), fps=scenario.fps, frames_sent=frames,
            truth=dict(rec.truth), points=dict(rec.points), tracks=dict(rec.tracks),
            detected_seqs=frozenset(rec.detections), truth_arrivals=dict(rec.truth_arrivals),
        )


def selected_points(experiments: list[str], quick: bool) -> dict[str, tuple[Point, ...]]:
    """Experiment name -> the points to run (the quick form keeps only QUICK_POINTS)."""
    unknown = set(experiments) - set(EXPERIMENTS)
    if unknown:
        raise ValueError(f"unknown experiments {sorted(unknown)}; known: {', '.join(EXPERIMENTS)}")
    chosen = {}
    for name in experiments:
        points = EXPERIMENTS[name].points
        if quick:
            points = tuple(p for p in points if p.scenario in QUICK_POINTS.get(name, ()))
        if points:
            chosen[name] = points
    return chosen


def run_experiments(experiments: list[str], *, quick: bool = False, frames: int = 200, speed: float = 0.0,
                    peers: tuple[str, ...] = PEER_NAMES, gate_m: float = DEFAULT_GATE_M,
                    warmup_frames: int = DEFAULT_WARMUP_FRAMES, workdir: Path | None = None,
                    progress: bool = True) -> dict:
    """Run and score every selected point; returns the results document (see report.py)."""
    chosen = selected_points(experiments, quick)
    usable, skipped = available_peers(peers)
    by_key: dict[str, str] = {}  # run key -> scenario that ran it (identical scenarios run once)
    alias: dict[str, str] = {}
    for points in chosen.values():
        for point in points:
            key = run_key(yaml.safe_load(point.path.read_text()))
            alias[point.scenario] = by_key.setdefault(key, point.scenario)
    to_run = sorted(set(alias.values()), key=list(alias.values()).index)
    workdir = Path(workdir or tempfile.mkdtemp(prefix="swarmtrack-eval-"))
    runs: dict[str, dict] = {}
    failed: dict[str, str] = {}
    started = time.monotonic()
    bar = tqdm(to_run, desc="scenarios", unit="run", disable=not progress)
    for name in bar:
        bar.set_postfix_str(name)
        path = next(p.path for pts in chosen.values() for p in pts if p.scenario == name)
        scenario = load_scenario(path)
        try:
            rec = record(path, workdir / name, frames, speed)
            trackers = {peer: make_tracker(peer, scenario.fps, scenario.drone.size_m) for peer in usable}
            score: RunScore = score_run(rec, trackers, skipped, gate_m=gate_m, warmup_frames=warmup_frames)
        except Exception as exc:  # noqa: BLE001 - one broken run is reported; the other scenarios still run
            failed[name] = f"{type(exc).__name__}: {exc}"[:2000]
            bar.write(f"{name} failed: {failed[name][:300]} (logs in {workdir / name})")
            continue
        runs[name] = score.as_dict()
        if name not in PEER_SCENARIOS:  # per-frame series of the peers only where the tables compare them
            for tracker in runs[name]["trackers"].values():
                tracker.pop("per_frame")
        bar.set_postfix_str(f"{name}: {score.bus.mean_error_m * 100:.1f} cm, MOTA {score.bus.mot.mota:.2f}")
    return {
        "meta": {
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
            "python": platform.python_version(), "quick": quick, "frames_per_run": frames, "speed": speed,
            "gate_m": gate_m, "warmup_frames": warmup_frames, "wall_s": round(time.monotonic() - started, 1),
            "workdir": str(workdir), "peers": list(usable), "skipped_peers": skipped,
            "versions": _versions(),
        },
        "experiments": {
            name: {"title": EXPERIMENTS[name].title, "x_label": EXPERIMENTS[name].x_label,
                   "points": [{"value": p.value, "label": p.label, "scenario": p.scenario, "run": alias[p.scenario]}
                              for p in points]}
            for name, points in chosen.items()
        },
        "runs": runs,
        "failed": failed,
    }


def _versions() -> dict[str, str]:
    out = {}
    for dist in ("motmetrics", "trackeval", "norfair", "motpy", "trackers", "numpy", "eclipse-zenoh"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    return out
