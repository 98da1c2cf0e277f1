"""Synthetic YOLO dataset from the camera service's swarm simulator, with domain randomisation.

Each scene is a randomised :class:`swarmtrack_camera.sim.Scenario`: 10-30 drones, rig distance
2-9 m from the volume centre at a random azimuth/elevation, background type (sky, clouds, ground,
buildings) with random sky/ground colours and cloud cover, motion model, drone colour, lighting
gain, optics blur, sensor noise, drone size and colour spread. A scene contributes
``frames_per_scene`` frames (``frame_gap`` simulator steps apart), left and right views both.
Boxes of drones less than ``min_visible`` visible (occluded or cut by the border) are left out.

``layout="grid"`` cycles the drone count over (10, 20, 30) and the distance over (2.5, 5.5, 9 m)
so that a validation set surely holds dense 30-drone scenes and far 9 m ones (``--grid-drones``,
``--grid-distances`` change them).

Close range (``--distance-range 1 2``, or grid distances below 2 m): the rig must stand outside the
swarm's volume (the scenario checks it), so the volume shrinks from the paper's 2 m cube to what a
rig at that distance can see whole, and the drone count is capped at what starts apart in it
(2 at 1 m, the requested count from about 1.5 m). At 1-2 m drones fill 50-300 px (training/README.md's 900-image
close_train set: 35 % of its boxes 50-100 px wide, 64 % 100-200 px, under 1 % wider).

Output: ``out/images/*.jpg``, ``out/labels/*.txt`` and ``out/scenes.jsonl`` (one line per scene:
its parameters and image names), e.g. /tmp/synth/train; never inside the repo.

CLI: ``python -m swarmtrack_train.synthetic --out /tmp/synth/train --images 4000 --seed 1``
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from .datasets import write_yolo_labels, xyxy_to_xywhn

GRID_DRONES = (10, 20, 30)
GRID_DISTANCES_M = (2.5, 5.5, 9.0)


def _colour(rng: np.random.Generator, base: tuple[int, int, int], spread: float) -> list[int]:
    return [int(v) for v in np.clip(np.asarray(base) + rng.uniform(-spread, spread, 3), 0, 255)]


DRONE_SIZE_M, SIZE_JITTER, START_SEPARATION_M = 0.3, 0.15, 0.35  # the scenario's drone and spacing
PAPER_VOLUME_M = 2.0


def volume_for_distance(distance_m: float) -> float:
    """Edge of the largest cube (at most the paper's 2 m) whose circumscribed sphere plus a drone
    radius lies beyond a rig ``distance_m`` from its centre, with 3 cm to spare."""
    radius = DRONE_SIZE_M * (1 + SIZE_JITTER) / 2
    return round(min(PAPER_VOLUME_M, 2 * (distance_m - radius - 0.03) / math.sqrt(3)), 3)


def drones_that_fit(volume_m: float) -> int:
    """The scenario's crowding rule: drones whose start spheres fill at most 30 % of the inner cube."""
    inner = volume_m - DRONE_SIZE_M * (1 + SIZE_JITTER)
    return max(1, int(0.3 * inner**3 / (math.pi / 6 * START_SEPARATION_M**3)))


def random_scenario_dict(
    rng: np.random.Generator, scene_seed: int, n_drones: int | None = None, distance_m: float | None = None,
    drones_range: tuple[int, int] = (10, 30), distance_range: tuple[float, float] = (2.0, 9.0),
) -> dict:
    """One randomised scenario as a plain dict (validated by the caller)."""
    n_drones = int(rng.integers(drones_range[0], drones_range[1] + 1)) if n_drones is None else n_drones
    distance_m = float(rng.uniform(*distance_range)) if distance_m is None else distance_m
    volume_m = volume_for_distance(distance_m)
    n_drones = min(n_drones, drones_that_fit(volume_m))
    background = str(rng.choice(["sky", "clouds", "ground", "buildings"], p=[0.15, 0.3, 0.25, 0.3]))
    sky = rng.choice(3)  # clear blue, overcast grey, low sun
    zenith, horizon = [((205, 160, 110), (238, 226, 214)), ((175, 172, 170), (215, 214, 212)),
                       ((190, 150, 120), (150, 190, 235))][sky]
    motion = str(rng.choice(["flocking", "crisscross", "random_waypoints"]))
    dark_drone = rng.random() < 0.7
    body = (52, 48, 46) if dark_drone else tuple(int(v) for v in rng.integers(0, 256, 3))
    elevation = float(rng.uniform(-10.0, 60.0))
    ground_z = float(rng.uniform(-4.0, -1.3))
    if background in ("ground", "buildings"):
        # The rig must stay above the ground plane.
        lowest = math.degrees(math.asin(max(-1.0, min(1.0, (ground_z + 0.2) / distance_m))))
        elevation = max(elevation, lowest + 1.0)
    return {
        "name": f"synth_{scene_seed}",
        "seed": scene_seed,
        "n_drones": n_drones,
        "volume": {"size_m": volume_m},
        "motion": {"type": motion, "speed_mps": float(rng.uniform(0.4, 1.0))}
        | ({"min_speed_mps": 0.2, "max_speed_mps": 1.2} if motion == "flocking" else {}),
        "drone": {"size_m": DRONE_SIZE_M, "body_bgr": list(body), "arm_bgr": _colour(rng, (34, 34, 36), 20)},
        "camera": {"distance_m": distance_m, "azimuth_deg": float(rng.uniform(-180, 180)), "elevation_deg": elevation},
        "background": {
            "type": background,
            "sky_zenith_bgr": _colour(rng, zenith, 20),
            "sky_horizon_bgr": _colour(rng, horizon, 15),
            "cloud_cover": float(rng.uniform(0.0, 0.9)),
            "ground_z_m": ground_z,
            "ground_bgr": _colour(rng, (72, 112, 98), 35),
            "n_buildings": int(rng.integers(10, 80)),
        },
        "noise": {"sigma": float(rng.uniform(0.0, 5.0))},
        "randomisation": {
            "lighting_gain": [0.6, 1.3],
            "blur_sigma_px": [0.0, 1.2],
            "drone_size_jitter": SIZE_JITTER,
            "drone_colour_jitter": 25.0,
        },
    }


def frame_labels(
    boxes_xyxy: np.ndarray, visible: np.ndarray, width: int, height: int, min_visible: float, min_px: float = 2.0
) -> np.ndarray:
    """Simulator boxes (N, 4) with NaN rows + visible fractions (N,) -> kept boxes (K, 4) xywhn."""
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    finite = np.isfinite(boxes).all(1) & np.isfinite(visible)
    keep = finite & (np.nan_to_num(visible) >= min_visible)
    boxes = boxes[keep]
    xywhn = xyxy_to_xywhn(boxes, width, height)
    big_enough = (xywhn[:, 2] * width >= min_px) & (xywhn[:, 3] * height >= min_px)
    return xywhn[big_enough]


def generate(
    out: Path, n_images: int, seed: int, frames_per_scene: int = 6, frame_gap: int = 12,
    min_visible: float = 0.3, layout: str = "random", jpeg_quality: int = 92,
    drones_range: tuple[int, int] = (10, 30), distance_range: tuple[float, float] = (2.0, 9.0),
    grid_drones: tuple[int, ...] = GRID_DRONES, grid_distances: tuple[float, ...] = GRID_DISTANCES_M,
) -> dict:
    """Render scenes until ``n_images`` images are written; -> summary counts."""
    from swarmtrack_camera.sim import Scenario, Simulator

    if layout not in ("random", "grid"):
        raise ValueError("layout is 'random' or 'grid'")
    if n_images < 1 or frames_per_scene < 1 or frame_gap < 1:
        raise ValueError("n_images, frames_per_scene and frame_gap must be >= 1")
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "labels").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    written = n_boxes = scene = 0
    bar = tqdm(total=n_images, desc="synthetic", unit="img", mininterval=10)
    with (out / "scenes.jsonl").open("w") as scenes_log:
        while written < n_images:
            n_drones = distance = None
            if layout == "grid":
                n_drones = grid_drones[scene % len(grid_drones)]
                distance = grid_distances[(scene // len(grid_drones)) % len(grid_distances)]
            scene_seed = int(rng.integers(0, 2**31))
            try:
                scenario = Scenario.model_validate(
                    random_scenario_dict(rng, scene_seed, n_drones, distance, drones_range, distance_range))
                simulator = Simulator(scenario, scenario.build_rig())
            except ValueError:  # pydantic's ValidationError too
                continue  # an inconsistent draw (crowding; crisscross paths in a small volume); draw again
            for _ in range(int(rng.integers(0, 50))):  # desynchronise scenes from their start layout
                simulator.step()
            names = []
            for index in range(frames_per_scene):
                frame = simulator.step()
                for view, image, boxes, visible in (
                    ("L", frame.left, frame.boxes_left, frame.visible_left),
                    ("R", frame.right, frame.boxes_right, frame.visible_right),
                ):
                    if written >= n_images:
                        break
                    stem = f"s{scene:05d}_f{index:02d}_{view}"
                    height, width = image.shape[:2]
                    labels = frame_labels(boxes, visible, width, height, min_visible)
                    cv2.imwrite(str(out / "images" / f"{stem}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
                    write_yolo_labels(out / "labels" / f"{stem}.txt", np.zeros(len(labels)), labels)
                    names.append(stem)
                    written += 1
                    n_boxes += len(labels)
                    bar.update(1)
                for _ in range(frame_gap - 1):
                    simulator.step()
            scenes_log.write(json.dumps({"scene": scene, "images": names, "scenario": scenario.model_dump(mode="json")}) + "\n")
            scene += 1
    bar.close()
    return {"images": written, "boxes": n_boxes, "scenes": scene, "seed": seed, "layout": layout}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Render a randomised synthetic YOLO dataset.")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--images", type=int, default=4000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--frames-per-scene", type=int, default=6)
    parser.add_argument("--frame-gap", type=int, default=12, help="simulator steps between kept frames")
    parser.add_argument("--min-visible", type=float, default=0.3, help="hide boxes less visible than this")
    parser.add_argument("--layout", choices=["random", "grid"], default="random")
    parser.add_argument("--drones-range", type=int, nargs=2, default=(10, 30), help="random layout: drones per scene")
    parser.add_argument("--distance-range", type=float, nargs=2, default=(2.0, 9.0),
                        help="random layout: rig distance from the swarm's centre, m (below 2 the volume shrinks)")
    parser.add_argument("--grid-drones", type=int, nargs="+", default=GRID_DRONES)
    parser.add_argument("--grid-distances", type=float, nargs="+", default=GRID_DISTANCES_M)
    args = parser.parse_args(argv)
    summary = generate(args.out, args.images, args.seed, args.frames_per_scene, args.frame_gap, args.min_visible,
                       args.layout, drones_range=tuple(args.drones_range), distance_range=tuple(args.distance_range),
                       grid_drones=tuple(args.grid_drones), grid_distances=tuple(args.grid_distances))
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
