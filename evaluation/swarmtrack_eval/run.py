"""Runs the experiments: each scenario through the real services over the bus, then scores it.

One ``Pipeline`` per distinct scenario and seed (router, tracker, triangulator, detector and camera as
separate processes; the detector runs the shipped ONNX model unless told otherwise); the Recorder's messages become a ``Recording``, scored by evaluate.py with
our published tracks and every available peer tracker on the same recorded points.
"""

from __future__ import annotations

import hashlib
import platform
import tempfile
import time
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

import yaml
from tqdm import tqdm

from swarmtrack_camera.sim import load_scenario, resolve_scenario

from .evaluate import DEFAULT_GATE_M, DEFAULT_WARMUP_FRAMES, Recording, RunScore, score_run
from .experiments import EXPERIMENTS, PEER_SCENARIOS, QUICK_POINTS, Experiment, Point, file_experiment, run_key
from .peers import PEER_NAMES, available_peers, make_tracker
from .pipeline import Pipeline


DEFAULT_BACKEND = "onnx"  # what users run: the services' default, the shipped ONNX model


def detector_backend(backend: str = DEFAULT_BACKEND, model: Path | None = None) -> dict:
    """The detector service's backend setting: ``{"type": "onnx"}`` (shipped model), another
    ONNX model, or ``{"type": "classical"}`` (the paper's contour detection)."""
    if backend == "classical":
        if model is not None:
            raise ValueError("--model is an ONNX model: it needs --backend onnx")
        return {"type": "classical"}
    if backend != "onnx":
        raise ValueError(f"unknown backend {backend!r}: onnx or classical")
    return {"type": "onnx"} if model is None else {"type": "onnx", "model_path": str(Path(model).resolve())}


def record(scenario_path: Path, workdir: Path, frames: int, speed: float = 1.0,
           backend: dict | None = None, rig_id: str | None = None, detector_extra: dict | None = None) -> Recording:
    """Run one scenario through the real pipeline and keep what it published.

    ``backend`` is the detector's setting (see ``detector_backend``); default the shipped ONNX model.
    ``rig_id``: which rig of a multi-rig scenario (None: the first). ``detector_extra``: further
    detector settings (e.g. ``{"roi": {"enabled": True}}``).
    """
    scenario_path = resolve_scenario(scenario_path)  # a path, or a bundled scenario's name
    scenario = load_scenario(scenario_path).for_rig(rig_id)
    rig_extra = {} if rig_id is None else {"camera_extra": {"scenario_rig": rig_id}}
    with Pipeline(str(scenario_path.resolve()), workdir, max_frames=frames, speed=speed,
                  backend=backend or detector_backend(), rig_id=scenario.rig_id, detector_extra=detector_extra,
                  **rig_extra) as run:
        run.wait_for_camera(timeout_s=120 + 4 * frames / scenario.fps)
        rec = run.recorder
        return Recording(
            scenario=scenario.name, rig=scenario.build_rig(), fps=scenario.fps, frames_sent=frames,
            truth=dict(rec.truth), points=dict(rec.points), tracks=dict(rec.tracks),
            detected_seqs=frozenset(rec.detections), truth_arrivals=dict(rec.truth_arrivals),
            dropped={seq: msg.reason for seq, msg in rec.dropped.items()},
            detect_ms={seq: msgs[0].detect_ms for seq, msgs in rec.detections.items()},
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


def seeded_scenario(path: Path, seed: int, name: str, directory: Path) -> Path:
    """A copy of a scenario file with ``seed`` in place of its own (a different swarm flying the
    same kind of scenario, as in benchmarks/identity_study.py), named ``name``."""
    doc = yaml.safe_load(Path(path).read_text())
    doc["seed"], doc["name"] = seed, name
    directory.mkdir(parents=True, exist_ok=True)
    target = directory / f"{name}.yaml"
    target.write_text(yaml.safe_dump(doc, sort_keys=False))
    return target


def seed_plan(scenario_files: dict[str, Path], seeds: int, first_seed: int | None,
              directory: Path) -> tuple[dict[str, tuple[str, int, Path]], dict[str, list[str]]]:
    """Which runs to make: ``seeds`` seeds of each scenario (name -> file), from its file's own
    seed or from ``first_seed``. Returns run name -> (scenario, seed, scenario file), and each
    scenario's run names. The first seed's run keeps the scenario's plain name; every other run
    gets a copy of the file with its seed and name (``seeded_scenario``, in ``directory``)."""
    plan: dict[str, tuple[str, int, Path]] = {}
    seed_runs: dict[str, list[str]] = {}
    for name, path in scenario_files.items():
        own = int(yaml.safe_load(path.read_text()).get("seed", 0))
        base = own if first_seed is None else first_seed
        seed_runs[name] = []
        for seed in range(base, base + seeds):
            run_name = name if seed == base else f"{name}_s{seed}"
            file = path if (seed, run_name) == (own, name) else seeded_scenario(path, seed, run_name, directory)
            plan[run_name] = (name, seed, file)
            seed_runs[name].append(run_name)
    return plan, seed_runs


def run_experiments(experiments: list[str], *, quick: bool = False, frames: int = 200, speed: float = 0.0,
                    peers: tuple[str, ...] = PEER_NAMES, gate_m: float = DEFAULT_GATE_M,
                    warmup_frames: int = DEFAULT_WARMUP_FRAMES, workdir: Path | None = None,
                    progress: bool = True, scenarios: tuple[Path, ...] = (), backend: str = DEFAULT_BACKEND,
                    model: Path | None = None, seeds: int = 1, first_seed: int | None = None,
                    families: tuple[Experiment, ...] = ()) -> dict:
    """Run and score every selected point; returns the results document (see report.py).

    ``scenarios``: further scenario files, each scored as an experiment of its own (with the peers
    side by side). ``seeds``: every scenario runs with its file's seed and the ``seeds - 1`` next
    ones (``first_seed``: from that seed on instead, for seeds nothing was tuned on); a point's
    ``runs`` then lists one run per seed and the tables show mean ± std over them.
    ``families``: scenario families (family.py), each an experiment with a point per member, its
    peers side by side per member and summarised over the members (report.family_table).
    """
    if seeds < 1:
        raise ValueError("seeds must be at least 1")
    detector = detector_backend(backend, model)
    chosen = {name: (EXPERIMENTS[name].title, EXPERIMENTS[name].x_label, points)
              for name, points in selected_points(experiments, quick).items()}
    peer_scenarios = list(PEER_SCENARIOS)
    for path in scenarios:
        exp = file_experiment(path, set(chosen))
        chosen[exp.name] = (exp.title, exp.x_label, exp.points)
        peer_scenarios.append(exp.points[0].scenario)
    for exp in families:
        chosen[exp.name] = (exp.title, exp.x_label, exp.points)
        peer_scenarios += [p.scenario for p in exp.points]
    usable, skipped = available_peers(peers)
    by_key: dict[str, str] = {}  # run key -> scenario that ran it (identical scenarios run once)
    alias: dict[str, str] = {}
    for _, _, points in chosen.values():
        for point in points:
            key = run_key(yaml.safe_load(point.path.read_text()))
            alias[point.scenario] = by_key.setdefault(key, point.scenario)
    workdir = Path(workdir or tempfile.mkdtemp(prefix="swarmtrack-eval-"))
    scenario_files = {name: next(p.path for _, _, pts in chosen.values() for p in pts if p.scenario == name)
                      for name in sorted(set(alias.values()), key=list(alias.values()).index)}
    plan, seed_runs = seed_plan(scenario_files, seeds, first_seed, workdir / "scenarios")
    runs: dict[str, dict] = {}
    failed: dict[str, str] = {}
    started = time.monotonic()
    bar = tqdm(list(plan), desc="runs", unit="run", disable=not progress)
    for run_name in bar:
        name, seed, path = plan[run_name]
        bar.set_postfix_str(run_name)
        scenario = load_scenario(path)
        try:
            rec = record(path, workdir / run_name, frames, speed, detector)
            trackers = {peer: make_tracker(peer, scenario.fps, scenario.drone.size_m) for peer in usable}
            score: RunScore = score_run(rec, trackers, skipped, gate_m=gate_m, warmup_frames=warmup_frames)
        except Exception as exc:  # noqa: BLE001 - one broken run is reported; the other scenarios still run
            failed[run_name] = f"{type(exc).__name__}: {exc}"[:2000]
            bar.write(f"{run_name} failed: {failed[run_name][:300]} (logs in {workdir / run_name})")
            continue
        runs[run_name] = {"scenario": name, "seed": seed, **score.as_dict()}
        # per-frame series of the peers only where the tables compare them, and for the file's own seed
        if name not in peer_scenarios or run_name != name:
            for tracker in runs[run_name]["trackers"].values():
                tracker.pop("per_frame")
        bar.set_postfix_str(f"{run_name}: {score.bus.mean_error_m * 100:.1f} cm, MOTA {score.bus.mot.mota:.2f}")
    return {
        "meta": {
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
            "python": platform.python_version(), "quick": quick, "frames_per_run": frames, "speed": speed,
            "gate_m": gate_m, "warmup_frames": warmup_frames, "wall_s": round(time.monotonic() - started, 1),
            "workdir": str(workdir), "peers": list(usable), "skipped_peers": skipped,
            "backend": backend, "detector": detector, "model": _model_meta(detector), "seeds": seeds,
            "first_seed": first_seed,
            "peer_scenarios": peer_scenarios, "families": [exp.name for exp in families], "versions": _versions(),
        },
        "experiments": {
            name: {"title": title, "x_label": x_label,
                   "points": [{"value": p.value, "label": p.label, "scenario": p.scenario, "run": alias[p.scenario],
                               "runs": seed_runs[alias[p.scenario]]} for p in points]}
            for name, (title, x_label, points) in chosen.items()
        },
        "runs": runs,
        "failed": failed,
    }


def _model_meta(detector: dict) -> dict | None:
    """The ONNX model that ran: its path (relative to the repository where it lies inside) and sha256."""
    if detector["type"] != "onnx":
        return None
    from swarmtrack_detector.backends import SHIPPED_INT8_MODEL, SHIPPED_MODEL, parse_detector_config
    from swarmtrack_detector.backends.onnx import resolve_model_path

    path = resolve_model_path(parse_detector_config(detector)).resolve()
    root = Path(__file__).resolve().parents[2]
    shown = str(path.relative_to(root)) if path.is_relative_to(root) else str(path)
    digest = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None
    return {"path": shown, "shipped": path in (SHIPPED_MODEL.resolve(), SHIPPED_INT8_MODEL.resolve()),
            "sha256": digest}


def _versions() -> dict[str, str]:
    out = {}
    for dist in ("motmetrics", "trackeval", "norfair", "motpy", "trackers", "numpy", "eclipse-zenoh"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    return out
