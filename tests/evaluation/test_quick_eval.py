"""The quick form of the evaluation, through the real services over the bus (CI).

`python -m swarmtrack_eval run --quick`: 100 frames of 10 flocking drones and of the crisscross
hard case (20 drones), each through router, detector (the default: the shipped ONNX model, what
users run), triangulator, tracker and camera processes; the peers then run on the same recorded
points. The camera runs lossless (speed 0, the default: it waits for the detector), so every frame
is scored however busy the CPU is, and the scores repeat from run to run: this test guards
accuracy, benchmarks/bench_pipeline.py measures throughput. It takes 1.5-2.5 minutes on the 2-core
box under load (the classical detector is only a few seconds faster, so CI runs what users run).

Measured here (repeated runs agree to 0.001: lossless and seeded; shipped int8 model, 2026-12-22):
10 drones mean error 2.1 cm, detection rate 0.992, MOTA 0.982, IDF1 0.940 (2 switches), HOTA 0.883;
crisscross 2.4 cm, 0.984, MOTA 0.984, IDF1 0.992, HOTA 0.904. The floors sit a few points under that, so they catch a regression such as the old
box-centre disparities (MOTA 0.67 on 10 drones), not only a broken stage.
"""

import json
from pathlib import Path

import pytest

from swarmtrack_eval.cli import main
from swarmtrack_eval.peers import PEER_NAMES

pytestmark = pytest.mark.integration

FLOORS = {  # scenario: (max mean 3D error m, min detection rate, min MOTA, min IDF1, min HOTA)
    "tracking_10": (0.03, 0.97, 0.93, 0.93, 0.87),
    "crisscross_20": (0.035, 0.95, 0.93, 0.91, 0.82),
}


def last_stats(logs: Path) -> str:
    """Each stage's last counters (its "stats at stop" log line), to say where lost frames went."""
    lines = []
    for log in sorted(logs.glob("*.log")):
        stats = [line for line in log.read_text(errors="replace").splitlines() if "stats at stop" in line]
        lines.append(f"{log.stem}: {stats[-1] if stats else 'no stats line'}")
    return "\n".join(lines)


def test_quick_evaluation_meets_its_floors(tmp_path):
    assert main(["run", "--quick", "--out", str(tmp_path), "--workdir", str(tmp_path / "logs")]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    assert set(results["runs"]) == set(FLOORS)
    assert results["meta"]["backend"] == "onnx" and results["meta"]["model"]["shipped"]
    for name, (max_error, min_rate, min_mota, min_idf1, min_hota) in FLOORS.items():
        run = results["runs"][name]
        bus, mot = run["bus"], run["bus"]["mot"]
        report = f"{name}: {json.dumps({k: v for k, v in mot.items()})} error {bus['mean_error_m']}"
        assert run["frames_detected"] == run["frames_sent"], (
            f"{name}: lossless, yet frames {run['frames_undetected']} never came back from a detector "
            f"(announced dropped: {run['dropped_by_reason']}); {last_stats(tmp_path / 'logs' / name)}")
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
