"""ROI mode against whole-frame detection: the detector alone, and the whole pipeline.

``frames``: renders each scenario's frames once, then runs the detector's backend on every whole
left image, on the image at half scale, and in ROI mode (swarmtrack_detector.roi, its own
detections guiding the next frames, as one worker does) on the same images, and prints per mode:
ms a frame (p50 / p95, the model and the tiling together), the pixels the model saw a frame, the
share of frames detected whole, and the left boxes' recall and precision against the simulator's
boxes (IoU >= 0.5, drones at least half visible; detections scoring >= 0.5), and for
``--appearing`` drones hidden (painted over with the scene behind them) until a frame of the first
half, the frames from its appearance to its first detection scoring the tracker's new_track_score
(where a track can start). One thread (``--threads``), the shipped int8 model unless ``--model``.

``plan``: the planner alone (roi.plan_frame), on the guides each frame had in a run of ROI mode:
ms a frame (p50 / p95 / mean, the best of ``--repeat`` runs of every frame) and the share of frames
planned whole. The model's time is not in it, so it measures what the planning costs beside it.

``pipeline``: runs each scenario and seed through the real services (swarmtrack_eval, lossless:
every frame, so the scores do not depend on the machine's load) twice, whole frames and ROI mode,
and prints MOTA, IDF1 and HOTA of the published tracks and the frames from a drone's first
appearance (in both views) to its first confirmed track (median and 90th percentile over the
drones, with the drones that entered after the first frame counted apart).

    .venv/bin/python benchmarks/bench_roi.py frames [--scenarios hd_30 hd_far_30 paper_30] [--frames 60] [--set object_px=48 ...]
    .venv/bin/python benchmarks/bench_roi.py plan [--scenarios swarm_60 paper_30 hd_30] [--frames 48] [--repeat 5]
    .venv/bin/python benchmarks/bench_roi.py pipeline [--scenarios tracking_10 crisscross_20] [--seeds 1 2 3 4 5] [--frames 200]
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from swarmtrack_camera.sim import Simulator, load_scenario
from swarmtrack_camera.sim.scenario import resolve_scenario
from swarmtrack_detector.backends import OnnxConfig, create_backend
from swarmtrack_detector.nms import box_iou
from swarmtrack_detector.roi import RoiDetector, RoiSettings

import provenance  # benchmarks/provenance.py

MATCH_IOU = 0.5
SCORE = 0.5
MIN_VISIBLE = 0.5


def matched(truth: np.ndarray, rows: np.ndarray, score: float = SCORE) -> np.ndarray:
    """(T,) bool: which true boxes a detection scoring >= score found, one-to-one, greedy by IoU."""
    rows = rows[rows[:, 4] >= score]
    found = np.zeros(truth.shape[0], dtype=bool)
    if truth.shape[0] == 0 or rows.shape[0] == 0:
        return found
    iou = box_iou(truth, rows[:, :4])
    while iou.size and iou.max() >= MATCH_IOU:
        t, d = np.unravel_index(np.argmax(iou), iou.shape)
        iou[t, :] = 0.0
        iou[:, d] = 0.0
        found[t] = True
    return found


def scenario_file(name: str) -> Path:
    """A path, a bundled scenario's name, or one of the evaluation's (evaluation/scenarios)."""
    from swarmtrack_eval.experiments import SCENARIO_DIR

    evaluation = SCENARIO_DIR / f"{name}.yaml"
    return evaluation if not Path(name).exists() and evaluation.exists() else resolve_scenario(name)


@dataclass
class View:
    """One left image as the modes see it, with the simulator's boxes of the drones in it."""

    seq: int
    image: np.ndarray
    truth: np.ndarray  # (T, 4) boxes of the drones at least MIN_VISIBLE visible (and appeared)
    ids: np.ndarray  # (T,)


def rendered_views(scenario_name: str, count: int, appearing: int, seed: int = 0) -> tuple[list[View], dict[int, int]]:
    """The scenario's first ``count`` left images; ``appearing`` drones (drawn with ``seed``) are
    painted over with the scene behind them until a frame drawn in [5, count / 2], so that they
    appear there as a new drone does. Returns the views and each appearing drone's first frame."""
    scenario = load_scenario(scenario_file(scenario_name))
    sim = Simulator(scenario, scenario.build_rig())
    rng = np.random.default_rng(seed)
    hidden = rng.choice(scenario.n_drones, size=min(appearing, scenario.n_drones), replace=False)
    first_frame = {int(k) + 1: int(rng.integers(5, max(count // 2, 6))) for k in hidden}  # SimFrame ids are 1..N
    background = sim.backgrounds[0]
    views = []
    for _ in range(count):
        frame = sim.step()
        image = frame.left.copy()
        shown = (frame.visible_left >= MIN_VISIBLE) & np.isfinite(frame.boxes_left[:, 0])
        for k, drone in enumerate(frame.ids):
            if frame.seq < first_frame.get(int(drone), 0) and np.isfinite(frame.boxes_left[k, 0]):
                x0, y0, x1, y1 = np.round(frame.boxes_left[k] + [-3, -3, 3, 3]).astype(int).clip(0)
                image[y0:y1, x0:x1] = background[y0:y1, x0:x1]
                shown[k] = False
        views.append(View(frame.seq, image, frame.boxes_left[shown], frame.ids[shown]))
    return views, first_frame


def run_mode(name, detect, views, first_frame, new_track_score: float):
    """The mode's timing, pixels, recall and precision over the views, and each appearing drone's
    frames from its appearance to its first detection scoring new_track_score (a track's start)."""
    times, pixels, whole = [], [], 0
    truths = found = dets = 0
    discovered: dict[int, int] = {}
    for view in views:
        t0 = time.perf_counter()
        rows, frame_pixels, was_whole = detect(view)
        times.append(time.perf_counter() - t0)
        pixels.append(frame_pixels)
        whole += was_whole
        truths += view.truth.shape[0]
        found += int(matched(view.truth, rows).sum())
        dets += int((rows[:, 4] >= SCORE).sum())
        for drone in view.ids[matched(view.truth, rows, new_track_score)]:
            if int(drone) in first_frame and int(drone) not in discovered:
                discovered[int(drone)] = view.seq - first_frame[int(drone)]
    times_ms = np.array(times[3:]) * 1e3  # the first frames warm the tile shapes
    delays = list(discovered.values())
    return {"mode": name, "p50": np.percentile(times_ms, 50), "p95": np.percentile(times_ms, 95),
            "mpx": np.mean(pixels) / 1e6, "whole": whole / len(views),
            "recall": found / max(truths, 1), "precision": found / max(dets, 1),
            "found_new": f"{len(delays)}/{len(first_frame)}",
            "delay": (f"{np.median(delays):.1f}/{max(delays)}" if delays else "-")}


def frames_command(args) -> None:
    from swarmtrack_tracker.core import TrackerConfig

    overrides = dict(item.split("=", 1) for item in args.set)
    settings = RoiSettings.model_validate({"enabled": True, **overrides})
    backend = create_backend(OnnxConfig(model_path=args.model, intra_op_threads=args.threads))
    new_track_score = TrackerConfig().new_track_score
    print(f"{provenance.cpu_model()}, load {provenance.load_1min()} | model {backend.model_path.name}, "
          f"{args.threads} thread(s) | {args.frames} frames, {args.appearing} drones appearing | {settings}")
    print(f"{'scenario':<14} {'mode':<6} {'p50 ms':>7} {'p95 ms':>7} {'Mpx':>6} {'whole':>6} {'recall':>7} {'prec.':>6} "
          f"{'new found':>9} {'frames to find p50/max':>22}")
    for scenario_name in args.scenarios:
        views, first_frame = rendered_views(scenario_name, args.frames, args.appearing)
        backend.warmup(views[0].image.shape[:2])
        full_pixels = views[0].image.shape[0] * views[0].image.shape[1]
        roi = RoiDetector(backend, settings)

        def full(view):
            return backend.detect(view.image), full_pixels, True

        def half(view):
            small = cv2.resize(view.image, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
            rows = backend.detect(small)
            rows[:, :4] *= 2.0
            return rows, full_pixels // 4, True

        def tiled(view):
            rows = roi.detect(view.image, view.seq)
            plan = roi.last_plan
            return rows, full_pixels if plan.whole_frame else plan.pixels, plan.whole_frame

        for mode, detect in (("full", full), ("half", half), ("roi", tiled)):
            r = run_mode(mode, detect, views, first_frame, new_track_score)
            print(f"{scenario_name:<14} {r['mode']:<6} {r['p50']:7.1f} {r['p95']:7.1f} {r['mpx']:6.2f} {r['whole']:6.2f} "
                  f"{r['recall']:7.3f} {r['precision']:6.3f} {r['found_new']:>9} {r['delay']:>22}", flush=True)


def plan_command(args) -> None:
    from swarmtrack_detector.roi import plan_frame

    settings = RoiSettings(enabled=True)
    backend = create_backend(OnnxConfig(model_path=args.model, intra_op_threads=1))
    print(f"{provenance.cpu_model()}, load {provenance.load_1min()} | guides from {backend.model_path.name} in ROI mode, "
          f"{args.frames} frames, best of {args.repeat} | {settings}")
    print(f"{'scenario':<14} {'guides p50':>10} {'plan p50 ms':>11} {'plan p95 ms':>11} {'mean ms':>8} {'whole':>6}")
    for scenario_name in args.scenarios:
        views, _ = rendered_views(scenario_name, args.frames, 0)
        image_hw = views[0].image.shape[:2]
        detector = RoiDetector(backend, settings)
        guides = []
        for view in views:
            guides.append(detector.memory.guides(view.seq))
            detector.detect(view.image, view.seq)
        times, whole = [], 0
        for view, frame_guides in zip(views, guides):
            best = np.inf
            for _ in range(args.repeat):
                started = time.perf_counter()
                plan = plan_frame(frame_guides, view.seq, image_hw, settings)
                best = min(best, time.perf_counter() - started)
            times.append(best * 1e3)
            whole += plan.whole_frame
        counts = [0 if g is None else g.shape[0] for g in guides]
        print(f"{scenario_name:<14} {np.median(counts):10.0f} {np.percentile(times, 50):11.2f} {np.percentile(times, 95):11.2f} "
              f"{np.mean(times):8.2f} {whole / len(views):6.2f}", flush=True)


def confirmation_delays(rec, gate_m: float) -> tuple[list[int], list[int]]:
    """Frames from each drone's first frame in both views to the first frame a confirmed track
    matches it (within gate_m, one-to-one): (drones there from the first frame, drones that came later)."""
    from swarmtrack_eval.evaluate import tracks_frame, truth_in_view
    from swarmtrack_eval.metrics import match_positions

    first_seen: dict[int, int] = {}
    confirmed_at: dict[int, int] = {}
    start = min(rec.truth)
    for seq in sorted(rec.truth):
        ids, truth_pos = truth_in_view(rec.truth[seq])
        for drone in ids:
            first_seen.setdefault(int(drone), seq)
        track_pos = tracks_frame(rec.tracks[seq], ("confirmed",)).positions if seq in rec.tracks else np.zeros((0, 3))
        pairs, _ = match_positions(truth_pos, track_pos, gate_m)
        for row in np.asarray(pairs).reshape(-1, 2)[:, 0]:
            confirmed_at.setdefault(int(ids[int(row)]), seq)
    delays = {i: confirmed_at[i] - first_seen[i] for i in first_seen if i in confirmed_at}
    return ([v for i, v in delays.items() if first_seen[i] == start],
            [v for i, v in delays.items() if first_seen[i] > start])


def pipeline_command(args) -> None:
    import tempfile

    import yaml

    from swarmtrack_eval.evaluate import DEFAULT_GATE_M, score_run
    from swarmtrack_eval.run import detector_backend, record, seeded_scenario

    workdir = Path(args.workdir or tempfile.mkdtemp(prefix="bench-roi-"))
    modes = {"whole": None, "roi": {"roi": {"enabled": True}}}
    print(f"{provenance.cpu_model()}, load {provenance.load_1min()} | shipped model, lossless, {args.frames} frames")
    print(f"{'scenario':<16} {'seed':>4} {'mode':<6} {'MOTA':>6} {'IDF1':>6} {'HOTA':>6} {'IDsw':>5} "
          f"{'confirm p50/p90':>15} {'later p50 (n)':>14} {'detect ms':>9}")
    summary: dict[tuple[str, str], list] = {}
    for name in args.scenarios:
        base = scenario_file(name)
        for seed in args.seeds:
            path = seeded_scenario(base, seed, f"{yaml.safe_load(base.read_text())['name']}_s{seed}", workdir)
            for mode, extra in modes.items():
                rec = record(path, workdir / f"{name}_s{seed}_{mode}", args.frames, 0.0, detector_backend(),
                             detector_extra=extra)
                mot = score_run(rec).bus.mot
                early, later = confirmation_delays(rec, DEFAULT_GATE_M)
                later_text = f"{np.median(later):5.1f} ({len(later)})" if later else "  - (0)"
                detect_ms = float(np.mean(list(rec.detect_ms.values())))
                print(f"{name:<16} {seed:>4} {mode:<6} {mot.mota:6.3f} {mot.idf1:6.3f} {mot.hota:6.3f} "
                      f"{mot.id_switches:5d} {np.median(early):7.1f}/{np.percentile(early, 90):5.1f} {later_text:>14} "
                      f"{detect_ms:9.1f}",
                      flush=True)
                summary.setdefault((name, mode), []).append((mot.mota, mot.idf1, mot.hota, early, later, detect_ms))
    print("\nmeans over the seeds (confirmation frames: median over every drone of every seed)")
    for (name, mode), rows in summary.items():
        early = [d for r in rows for d in r[3]]
        later = [d for r in rows for d in r[4]]
        print(f"{name:<16} {mode:<6} MOTA {np.mean([r[0] for r in rows]):.3f}  IDF1 {np.mean([r[1] for r in rows]):.3f}"
              f"  HOTA {np.mean([r[2] for r in rows]):.3f}  confirm p50 {np.median(early):.1f}"
              f"  later p50 {np.median(later) if later else float('nan'):.1f} ({len(later)} drones)"
              f"  detect {np.mean([r[5] for r in rows]):.1f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    frames = sub.add_parser("frames", help="the detector alone on rendered frames")
    frames.add_argument("--scenarios", nargs="+", default=["hd_30", "hd_far_30", "paper_30"])
    frames.add_argument("--frames", type=int, default=60)
    frames.add_argument("--threads", type=int, default=1)
    frames.add_argument("--model", default=None, help="ONNX model (default: the shipped one)")
    frames.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="RoiSettings fields")
    frames.add_argument("--appearing", type=int, default=5, help="drones hidden until a frame of the first half "
                        "(painted over with the scene behind them): how soon each mode finds a new drone")
    plan = sub.add_parser("plan", help="the planner alone, on the guides of a run")
    plan.add_argument("--scenarios", nargs="+", default=["swarm_60", "paper_30", "hd_30"])
    plan.add_argument("--frames", type=int, default=48)
    plan.add_argument("--repeat", type=int, default=5)
    plan.add_argument("--model", default=None, help="ONNX model (default: the shipped one)")
    pipeline = sub.add_parser("pipeline", help="MOTA, IDF1 and confirmation delay through the services")
    pipeline.add_argument("--scenarios", nargs="+", default=["tracking_10", "crisscross_20", "hd_far_30"])
    pipeline.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3, 4, 5])
    pipeline.add_argument("--frames", type=int, default=200)
    pipeline.add_argument("--workdir", default=None, help="service logs (default: a new temporary folder)")
    args = parser.parse_args()
    {"frames": frames_command, "plan": plan_command, "pipeline": pipeline_command}[args.command](args)


if __name__ == "__main__":
    main()
