"""The quick form of the evaluation, through the real services over the bus (CI).

`python -m swarmtrack_eval run --quick`: 100 frames of 10 flocking drones and of the crisscross
hard case (20 drones), each through router, detector, triangulator, tracker and camera
processes; the peers then run on the same recorded points. The camera runs lossless (speed 0,
the default: it waits for the detector), so every frame is scored however busy the CPU is: this
test guards accuracy, benchmarks/bench_pipeline.py measures throughput. The floors sit well under what the
2-core box measures (10 drones: mean error ~4 cm, detection rate ~0.97, MOTA ~0.8, IDF1 ~0.9;
crisscross: ~6 cm, 0.92, 0.5, 0.57), so they catch a broken stage, not noise.
"""

import json

import pytest

from swarmtrack_eval.cli import main
from swarmtrack_eval.peers import PEER_NAMES

pytestmark = pytest.mark.integration

FLOORS = {  # scenario: (max mean 3D error m, min detection rate, min MOTA, min IDF1, min HOTA)
    "tracking_10": (0.06, 0.90, 0.60, 0.70, 0.55),
    "crisscross_20": (0.10, 0.80, 0.20, 0.35, 0.25),
}


def test_quick_evaluation_meets_its_floors(tmp_path):
    assert main(["run", "--quick", "--out", str(tmp_path), "--workdir", str(tmp_path / "logs")]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    assert set(results["runs"]) == set(FLOORS)
    for name, (max_error, min_rate, min_mota, min_idf1, min_hota) in FLOORS.items():
        run = results["runs"][name]
        bus, mot = run["bus"], run["bus"]["mot"]
        report = f"{name}: {json.dumps({k: v for k, v in mot.items()})} error {bus['mean_error_m']}"
        assert run["frames_detected"] == run["frames_sent"], f"{name}: lossless, yet frames were lost on the way"
        assert bus["mean_error_m"] <= max_error, report
        assert bus["detection_rate"] >= min_rate, report
        assert mot["mota"] >= min_mota, report
        assert mot["idf1"] >= min_idf1, report
        assert mot["hota"] >= min_hota, report
        assert run["floor"]["pairs"] > 0 and run["floor"]["depth_sigma_m"] > 0
        assert set(run["trackers"]) == set(PEER_NAMES)
        # our core, re-run in-process on the recorded points, reproduces what the tracker service published
        assert run["trackers"]["ours"]["mot"]["idf1"] == pytest.approx(mot["idf1"], abs=0.02)
    for name in ("results.csv", "results.md", "tracking_per_frame.png", "peers.png"):
        assert (tmp_path / name).stat().st_size > 0
