"""A seeded, randomised scenario family: swarms the fixed experiments do not contain.

``member(family_seed, index)`` draws one scenario document (the camera simulator's schema,
``swarmtrack_camera.sim.scenario.Scenario``) from its own generator, seeded by (family seed,
index): a family of N is the first N members, so 4 members of seed 2 are the first 4 of its 8.
Each member draws, independently of the others (uniform unless stated; ``RANGES`` holds every bound):

- 10-50 drones at a density of 1.5-3.75 per m^3 (3.75: the paper's 30 drones in a 2 m cube), so
  the volume's edge is (n / density)^(1/3);
- motion: crisscross, flocking and random waypoints in turn (member index mod 3), typical speed 0.5-3 m/s; the models'
  acceleration limits follow the speed (2.5 x speed per second, 3-8 m/s^2) so a fast swarm can
  turn;
- the rig 1.4-2.2 volume edges from its centre (1.4: the cube's corners just inside the
  67 deg field of view), azimuth -180-180 deg, elevation 0-45 deg;
- background sky, clouds, ground or buildings (ground 0.5-2 m below the volume floor);
- sensor noise 1-4 grey levels, lighting gain, blur, per-drone size and colour spread.

A member's seed (the simulator's: initial positions, paths, looks) is drawn too, so every member
is a different swarm.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from .experiments import Experiment, Point

RANGES: dict[str, tuple[float, float]] = {
    "n_drones": (10, 50),
    "density_per_m3": (1.5, 3.75),
    "speed_mps": (0.5, 3.0),
    "distance_edges": (1.4, 2.2),  # rig distance in volume edges
    "azimuth_deg": (-180.0, 180.0),
    "elevation_deg": (0.0, 45.0),
    "ground_below_m": (0.5, 2.0),  # ground plane under the volume floor
    "noise_sigma": (1.0, 4.0),
    "lighting_low": (0.7, 1.0),
    "lighting_high": (1.0, 1.3),
    "blur_high_px": (0.0, 1.2),
    "drone_size_jitter": (0.0, 0.2),
    "drone_colour_jitter": (0.0, 25.0),
}
MOTIONS = ("crisscross", "flocking", "random_waypoints")
BACKGROUNDS = ("sky", "clouds", "ground", "buildings")
FPS = 25.0
DURATION_S = 20.0  # longer than any run here; the camera stops after --frames


def _accel_mps2(speed: float) -> float:
    return round(min(8.0, max(3.0, 2.5 * speed)), 2)


def _motion(kind: str, speed: float) -> dict:
    if kind == "crisscross":
        return {"type": kind, "speed_mps": speed}
    if kind == "flocking":  # boids keep their speed within these bounds
        return {"type": kind, "speed_mps": speed, "min_speed_mps": round(0.6 * speed, 3),
                "max_speed_mps": round(1.4 * speed, 3), "max_accel_mps2": _accel_mps2(speed)}
    # waypoints: cruise speeds spread +-30 % around speed_mps (the model's default jitter)
    return {"type": kind, "speed_mps": speed, "max_speed_mps": round(1.3 * speed, 3),
            "max_accel_mps2": _accel_mps2(speed)}


def member(family_seed: int, index: int) -> dict:
    """Scenario document of member ``index`` of the family drawn from ``family_seed``."""
    rng = np.random.default_rng([family_seed, index])

    def draw(key: str, digits: int = 2) -> float:
        low, high = RANGES[key]
        return round(float(rng.uniform(low, high)), digits)

    n = int(rng.integers(RANGES["n_drones"][0], RANGES["n_drones"][1] + 1))
    edge = round((n / draw("density_per_m3")) ** (1.0 / 3.0), 3)
    kind = MOTIONS[index % len(MOTIONS)]  # in turn, so any family of 3 or more has every motion
    speed = draw("speed_mps")
    distance = round(edge * draw("distance_edges"), 2)
    camera = {"distance_m": distance, "azimuth_deg": draw("azimuth_deg", 1),
              "elevation_deg": draw("elevation_deg", 1)}
    background: dict = {"type": BACKGROUNDS[int(rng.integers(len(BACKGROUNDS)))]}
    ground = round(-edge / 2.0 - draw("ground_below_m"), 2)  # drawn always: later draws keep their order
    if background["type"] in ("ground", "buildings"):
        background["ground_z_m"] = ground
    randomisation = {
        "lighting_gain": [draw("lighting_low"), draw("lighting_high")],
        "blur_sigma_px": [0.0, draw("blur_high_px")],
        "drone_size_jitter": draw("drone_size_jitter"),
        "drone_colour_jitter": draw("drone_colour_jitter", 1),
    }
    return {
        "name": f"family_s{family_seed}_{index:02d}",
        "seed": int(rng.integers(0, 2**31 - 1)),
        "n_drones": n,
        "fps": FPS,
        "duration_s": DURATION_S,
        "volume": {"size_m": edge},
        "motion": _motion(kind, speed),
        "camera": camera,
        "background": background,
        "noise": {"sigma": draw("noise_sigma")},
        "randomisation": randomisation,
    }


def family(members: int, family_seed: int) -> list[dict]:
    return [member(family_seed, k) for k in range(members)]


def describe(doc: dict) -> str:
    """A member in a table row: ``34 flocking 1.2 m/s, 2.4 m cube, rig 4.1 m az 30 el 20, buildings``."""
    cam, motion = doc["camera"], doc["motion"]
    return (f"{doc['n_drones']} {motion['type'].replace('_', ' ')} {motion['speed_mps']:.1f} m/s, "
            f"{doc['volume']['size_m']:.1f} m cube, rig {cam['distance_m']:.1f} m az {cam['azimuth_deg']:.0f} "
            f"el {cam['elevation_deg']:.0f}, {doc['background']['type']}")


def write_family(members: int, family_seed: int, directory: Path) -> list[Path]:
    """Every member's YAML into ``directory`` (so a run can be inspected and repeated); their paths."""
    directory.mkdir(parents=True, exist_ok=True)
    header = (f"# Member of the scenario family of seed {family_seed} (`python -m swarmtrack_eval run --family N "
              f"--family-seed {family_seed}`, swarmtrack_eval/family.py).\n")
    paths = []
    for doc in family(members, family_seed):
        path = directory / f"{doc['name']}.yaml"
        path.write_text(header + yaml.safe_dump(doc, sort_keys=False))
        paths.append(path)
    return paths


def family_experiment(paths: list[Path], family_seed: int) -> Experiment:
    """The members as one experiment, one point each (value: the member's index)."""
    points = []
    for index, path in enumerate(paths):
        doc = yaml.safe_load(Path(path).read_text())
        points.append(Point(float(index), f"{index:02d}: {describe(doc)}", doc["name"], Path(path).resolve()))
    return Experiment(f"family_s{family_seed}", f"Scenario family, seed {family_seed} ({len(paths)} members)",
                      "member", tuple(points))

