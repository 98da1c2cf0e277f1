"""What ``swarmtrack up`` starts: its detector workers and the cores each one's inference gets."""

import argparse
import json

from swarmtrack_cli.launcher import default_detectors, detector_threads, service_plan


def test_two_detector_workers_wherever_two_cores_share_the_work():
    assert [default_detectors(cores) for cores in (1, 2, 4, 16)] == [1, 2, 2, 2]


def test_each_worker_gets_its_share_of_half_the_cores_and_at_least_one_thread():
    assert [detector_threads(2, cores) for cores in (1, 2, 4, 16)] == [1, 1, 1, 4]
    assert detector_threads(1, 2) == 1 and detector_threads(1, 16) == 8


def test_the_plan_starts_the_asked_for_workers_with_their_threads(monkeypatch):
    monkeypatch.setattr("os.cpu_count", lambda: 8)
    args = argparse.Namespace(router="tcp/127.0.0.1:7447", standby=False, api_host="127.0.0.1", api_port=8000,
                              db="h.sqlite3", state_dir="state", model=None, backend="onnx", detectors=2,
                              scenario="paper_10", speed=1.0, max_frames=0, source=None, rig_file=None)
    plan = service_plan(args)
    detectors = [p for p in plan if p.name.startswith("detector-")]
    assert [p.name for p in detectors] == ["detector-0", "detector-1"]
    backends = [json.loads(p.env["SWARMTRACK_DETECTOR_BACKEND"]) for p in detectors]
    assert backends == [{"type": "onnx", "intra_op_threads": 2}] * 2  # 8 cores: half of them, shared by two
