"""What ``swarmtrack up`` starts: its detector workers, the cores each one's inference gets, and
the same host plan that ``swarmtrack host`` reads from a file."""

import argparse
import json

import pytest

from swarmtrack_cli.hosts import host_plan, load_host, service_processes
from swarmtrack_cli.launcher import default_detectors, detector_threads, local_host


def test_two_detector_workers_wherever_two_cores_share_the_work():
    assert [default_detectors(cores) for cores in (1, 2, 4, 16)] == [1, 2, 2, 2]


def test_each_worker_gets_its_share_of_half_the_cores_and_at_least_one_thread():
    assert [detector_threads(2, cores) for cores in (1, 2, 4, 16)] == [1, 1, 1, 4]
    assert detector_threads(1, 2) == 1 and detector_threads(1, 16) == 8


def up_args(**overrides) -> argparse.Namespace:
    return argparse.Namespace(**{
        "router": "tcp/127.0.0.1:7447", "standby": False, "api_host": "127.0.0.1", "api_port": 8000,
        "history": "h.sqlite3", "state_dir": "state", "model": None, "backend": "onnx", "detectors": 2,
        "scenario": "paper_10", "speed": 1.0, "max_frames": 0, "source": None, "rig_file": None, "roi": False,
        **overrides})


def test_the_plan_starts_the_asked_for_workers_with_their_threads(monkeypatch):
    monkeypatch.setattr("os.cpu_count", lambda: 8)
    plan = service_processes(local_host(up_args()))
    assert [p.name for p in plan] == ["api", "tracker", "triangulator", "detector-0", "detector-1", "camera"]
    detectors = [p for p in plan if p.name.startswith("detector-")]
    assert [p.env["SWARMTRACK_DETECTOR_INSTANCE_ID"] for p in detectors] == ["detector-0", "detector-1"]
    backends = [json.loads(p.env["SWARMTRACK_DETECTOR_BACKEND"]) for p in detectors]
    assert backends == [{"type": "onnx", "intra_op_threads": 2}] * 2  # 8 cores: half of them, shared by two
    assert all(p.env["SWARMTRACK_CAMERA_SEQ_ORIGIN"] == "clock" for p in plan if p.name == "camera")


def test_up_roi_puts_every_detector_in_roi_mode(monkeypatch):
    from swarmtrack_detector.settings import DetectorSettings

    for args in (up_args(roi=True, scenario="hd_far_30"), up_args(roi=True, scenario="crisscross_2rigs")):
        detectors = [p for p in service_processes(local_host(args, now=1000.0)) if p.module == "swarmtrack_detector"]
        assert detectors
        for process in detectors:
            for name, value in process.env.items():
                monkeypatch.setenv(name, value)
            assert DetectorSettings().roi.enabled
    plain = [p for p in service_processes(local_host(up_args())) if p.module == "swarmtrack_detector"]
    assert all("SWARMTRACK_DETECTOR_ROI" not in p.env for p in plain)


def test_up_plans_its_machine_as_a_host_file_would(tmp_path):
    """One plan for both commands: ``up``'s host written out as a host file and run by ``swarmtrack
    host`` starts the same services with the same environments (behind its own router child)."""
    config = local_host(up_args(backend="classical", standby=True))
    path = tmp_path / "local.json"
    path.write_text(config.model_dump_json())
    from_file = host_plan(load_host(path), str(path))
    assert from_file[0].name == "router"
    ours = service_processes(config, standby=True)
    assert [(p.name, p.module, p.env) for p in from_file[1:]] == [(p.name, p.module, p.env) for p in ours]
    assert all(p.standby for p in ours) and not any(p.standby for p in from_file)


def test_a_multi_rig_scenario_runs_each_rigs_stages_and_the_fusion_on_one_shared_clock(monkeypatch):
    monkeypatch.setattr("os.cpu_count", lambda: 8)
    config = local_host(up_args(scenario="crisscross_2rigs"), now=1000.0)
    plan = service_processes(config)
    names = [p.name for p in plan]
    assert names[:2] == ["api", "fusion"] and names[-2:] == ["camera-rig0", "camera-rig1"]
    assert {"tracker-rig0", "tracker-rig1", "triangulator-rig0", "triangulator-rig1", "detector-rig0-0",
            "detector-rig1-0"} <= set(names)
    env = {p.name: p.env for p in plan}
    assert json.loads(env["fusion"]["SWARMTRACK_FUSION_RIGS"]) == ["rig0", "rig1"]
    for rig in ("rig0", "rig1"):
        camera = env[f"camera-{rig}"]
        assert camera["SWARMTRACK_CAMERA_SCENARIO_RIG"] == rig
        assert float(camera["SWARMTRACK_CAMERA_FRAME_CLOCK_EPOCH_S"]) == 1005.0  # one epoch for both
        assert env[f"tracker-{rig}"]["SWARMTRACK_TRACKER_RIG_ID"] == rig
        assert env[f"detector-{rig}-0"]["SWARMTRACK_DETECTOR_RIG_ID"] == rig
    with pytest.raises(ValueError, match="speed 1"):
        local_host(up_args(scenario="crisscross_2rigs", speed=0.0))
