"""Synthetic YOLO dataset from the camera service's swarm simulator, with domain randomisation.

Each scene is a randomised :class:`swarmtrack_camera.sim.Scenario`: 10-30 drones, rig distance
2-9 m from the volume centre at a random azimuth/elevation, background type (sky, clouds, ground,
buildings) with random sky/ground colours and cloud cover, motion model, drone colour, lighting
gain, optics blur, sensor noise, drone size and colour spread. A scene contributes
``frames_per_scene`` frames (``frame_gap`` simulator steps apart), left and right views both.
Boxes of drones less than ``min_visible`` visible (occluded or cut by the border) are left out.

``layout="grid"`` cycles the drone count over (10, 20, 30) and the distance over (2.5, 5.5, 9 m)
so that a validation set surely holds dense 30-drone scenes and far 9 m ones.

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
from pydantic import ValidationError
from tqdm import tqdm

from .datasets import write_yolo_labels, xyxy_to_xywhn

GRID_DRONES = (10, 20, 30)
GRID_DISTANCES_M = (2.5, 5.5, 9.0)


def _colour(rng: np.random.Generator, base: tuple[int, int, int], spread: float) -> list[int]:
    return [int(v) for v in np.clip(np.asarray(base) + rng.uniform(-spread, spread, 3), 0, 255)]


def random_scenario_dict(
    rng: np.random.Generator, scene_seed: int, n_drones: int | None = None, distance_m: float | None = None
) -> dict:
    """One randomised scenario as a plain dict (validated by the caller)."""
    n_drones = int(rng.integers(10, 31)) if n_drones is None else n_drones
    distance_m = float(rng.uniform(2.0, 9.0)) if distance_m is None else distance_m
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
        "motion": {"type": motion, "speed_mps": float(rng.uniform(0.4, 1.0))}
        | ({"min_speed_mps": 0.2, "max_speed_mps": 1.2} if motion == "flocking" else {}),
        "drone": {"size_m": 0.3, "body_bgr": list(body), "arm_bgr": _colour(rng, (34, 34, 36), 20)},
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
            "drone_size_jitter": 0.15,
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
                n_drones = GRID_DRONES[scene % len(GRID_DRONES)]
                distance = GRID_DISTANCES_M[(scene // len(GRID_DRONES)) % len(GRID_DISTANCES_M)]
            scene_seed = int(rng.integers(0, 2**31))
            try:
                scenario = Scenario.model_validate(random_scenario_dict(rng, scene_seed, n_drones, distance))
            except ValidationError:
                continue  # a rare inconsistent draw (e.g. crowding); draw again
            simulator = Simulator(scenario, scenario.build_rig())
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
    args = parser.parse_args(argv)
    summary = generate(args.out, args.images, args.seed, args.frames_per_scene, args.frame_gap, args.min_visible, args.layout)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
