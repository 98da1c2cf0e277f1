"""The paper's simulated experiments (section 4) as scenario files, one per experiment point.

Every scenario starts from the paper's set-up: a 2 m cube centred at the origin, 30 cm drones
flocking, the stereo rig 3 m from the cube centre at the same height, 800x800 at 25 fps (our
default rig: fx = fy = 600 px, baseline 0.12 m). Each experiment varies one thing:

- ``tracking``: 10, 20 and 30 drones (sections 4.5.1-4.5.3, the paper's headline numbers);
- ``angle``: the rig's elevation above the horizontal, 0, 30, 60 and 90 degrees (90: looking
  straight down; section 4.6 varies the viewing angle 0-90 degrees with 90 the top view);
- ``distance``: the rig 2, 3, 5, 7 and 9 m from the cube centre (section 4.7);
- ``count``: 5 to 25 drones in the same cube (section 4.8);
- ``density``: 10 drones in a shrinking cube, 1.33 to 3.38 drones per m^3 (section 4.9 varies
  the "simulation size" for 10 drones);
- ``crisscross``: the paper's hard case (the confusion effect): 20 drones on straight paths
  through the centre region, all crossing.

Within a sweep every point keeps the same seed, so the swarm flies the same way and only the
varied parameter changes (the drone-count sweeps necessarily draw different swarms). Points
whose scenarios are identical apart from their name (e.g. 10 drones at 3 m and 0 degrees appears
in four sweeps) are run once by the evaluation and shared.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import yaml

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
SEED = 7  # every sweep's swarm

BASE: dict = {
    "seed": SEED,
    "n_drones": 10,
    "fps": 25.0,
    "duration_s": 12.0,  # longer than any run here; the camera stops after max_frames
    "volume": {"size_m": 2.0},
    "drone": {"size_m": 0.3},
    "motion": {"type": "flocking"},
    "camera": {"distance_m": 3.0, "azimuth_deg": 0.0, "elevation_deg": 0.0, "width": 800, "height": 800,
               "fx": 600.0, "fy": 600.0, "baseline_m": 0.12},
}


@dataclass(frozen=True)
class Point:
    """One point of an experiment: its x value, label and scenario name (file stem).

    ``file``: the scenario's YAML where it is not one of SCENARIO_DIR's (``run --scenario FILE``).
    """

    value: float
    label: str
    scenario: str
    file: Path | None = None

    @property
    def path(self) -> Path:
        return self.file or SCENARIO_DIR / f"{self.scenario}.yaml"


@dataclass(frozen=True)
class Experiment:
    name: str
    title: str
    x_label: str
    points: tuple[Point, ...]


def _density_edge_m(drones: int, density_per_m3: float) -> float:
    return round((drones / density_per_m3) ** (1.0 / 3.0), 4)


def _scenario(name: str, **changes) -> dict:
    """BASE with nested changes, e.g. _scenario("x", camera={"distance_m": 5.0})."""
    doc = copy.deepcopy(BASE)
    for key, value in changes.items():
        if isinstance(value, dict):
            doc[key] = {**doc[key], **value}
        else:
            doc[key] = value
    return {"name": name, **doc}


DENSITIES = (1.33, 1.73, 2.20, 2.75, 3.38)  # drones per m^3, the paper's section 4.9 labels

# name -> (experiment, x value, label, scenario document)
_POINTS: list[tuple[str, float, str, dict]] = (
    [("tracking", n, f"{n} drones", _scenario(f"tracking_{n:02d}", n_drones=n)) for n in (10, 20, 30)]
    + [("angle", el, f"{el} deg", _scenario(f"angle_{el:02d}", camera={"elevation_deg": float(el)}))
       for el in (0, 30, 60, 90)]
    + [("distance", d, f"{d} m", _scenario(f"distance_{d}m", camera={"distance_m": float(d)}))
       for d in (2, 3, 5, 7, 9)]
    + [("count", n, f"{n} drones", _scenario(f"count_{n:02d}", n_drones=n)) for n in (5, 10, 15, 20, 25)]
    + [("density", rho, f"{rho:.2f}/m^3",
        _scenario(f"density_{rho:.2f}".replace(".", "p"), volume={"size_m": _density_edge_m(10, rho)}))
       for rho in DENSITIES]
    + [("crisscross", 20, "20 drones crisscross",
        _scenario("crisscross_20", n_drones=20, motion={"type": "crisscross"}))]
)

EXPERIMENTS: dict[str, Experiment] = {}
_TITLES = {
    "tracking": ("Tracking 10, 20 and 30 drones", "drones"),
    "angle": ("Camera elevation", "elevation (deg)"),
    "distance": ("Camera distance", "distance from the cube centre (m)"),
    "count": ("Number of drones (2 m cube)", "drones"),
    "density": ("Swarm density (10 drones)", "drones per m^3"),
    "crisscross": ("Crisscross (hard case)", "drones"),
}
for _name, (_title, _x) in _TITLES.items():
    EXPERIMENTS[_name] = Experiment(_name, _title, _x, tuple(
        Point(float(v), label, doc["name"]) for exp, v, label, doc in _POINTS if exp == _name))

# Runs whose peer comparison goes into the tables and keeps per-frame series for every tracker.
PEER_SCENARIOS = ("tracking_10", "tracking_20", "tracking_30", "crisscross_20")

# The CI form: a short run of the easy and the hard case.
QUICK = ("tracking", "crisscross")
QUICK_POINTS = {"tracking": ("tracking_10",), "crisscross": ("crisscross_20",)}


def file_experiment(path: Path, taken: set[str] = frozenset()) -> Experiment:
    """Any scenario YAML as an experiment of its own (one point), named after the file's stem
    (with a number appended where that name is already taken)."""
    path = Path(path)
    doc = yaml.safe_load(path.read_text())
    name, k = path.stem, 2
    while name in taken or name in EXPERIMENTS:
        name, k = f"{path.stem}_{k}", k + 1
    drones = int(doc.get("n_drones", 0))
    motion = (doc.get("motion") or {}).get("type", "")
    label = f"{drones} drones" + (f" {motion}" if motion else "")
    return Experiment(name, f"Scenario {path.name}", "scenario", (Point(float(drones), label, name, path.resolve()),))


def scenario_documents() -> dict[str, dict]:
    """Every experiment scenario: file stem -> YAML document."""
    return {doc["name"]: doc for _, _, _, doc in _POINTS}


def scenario_text(doc: dict) -> str:
    header = "# Generated by `python -m swarmtrack_eval scenarios` (swarmtrack_eval/experiments.py); edit there.\n"
    return header + yaml.safe_dump(doc, sort_keys=False)


def write_scenarios(directory: Path = SCENARIO_DIR) -> list[Path]:
    """Write every scenario file; returns the paths written."""
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, doc in scenario_documents().items():
        path = directory / f"{name}.yaml"
        path.write_text(scenario_text(doc))
        written.append(path)
    return written


def stale_scenarios(directory: Path = SCENARIO_DIR) -> list[str]:
    """Names whose file is missing or differs from what write_scenarios would write."""
    stale = []
    for name, doc in scenario_documents().items():
        path = directory / f"{name}.yaml"
        if not path.exists() or path.read_text() != scenario_text(doc):
            stale.append(name)
    return stale


def run_key(scenario_doc: dict) -> str:
    """Identity of a scenario for running: its content without the name."""
    return yaml.safe_dump({k: v for k, v in scenario_doc.items() if k != "name"}, sort_keys=True)
