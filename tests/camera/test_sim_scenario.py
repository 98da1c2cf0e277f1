"""Scenario files: validation messages and the shipped scenarios."""

from pathlib import Path

import numpy as np
import pytest
from swarmtrack_camera.sim import BUNDLED_SCENARIOS, Scenario, ScenarioError, Simulator, load_scenario
from swarmtrack_shared.rig import StereoRig

SCENARIO_DIR = BUNDLED_SCENARIOS
SCENARIO_FILES = sorted(SCENARIO_DIR.glob("*.yaml"))


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.yaml"
    path.write_text(text)
    return path


def test_paper_scenarios_are_shipped():
    """The four paper cases exist (the camera service defaults to paper_10)."""
    names = {path.stem for path in SCENARIO_FILES}
    assert {"paper_10", "paper_20", "paper_30", "crisscross_10"} <= names


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: p.stem)
def test_every_scenario_file_loads_and_runs(path):
    """Each shipped file validates, builds its rig and renders frames of the configured size."""
    scenario = load_scenario(path)
    assert scenario.name == path.stem
    rig = scenario.build_rig()
    assert isinstance(rig, StereoRig) and rig.rig_id == scenario.rig_id
    sim = Simulator(scenario, rig)
    frame = sim.step()
    assert frame.left.shape == (scenario.camera.height, scenario.camera.width, 3)
    assert len(frame.ids) == scenario.n_drones
    # Every drone of a shipped scenario is inside the field of view at the start.
    assert np.isfinite(frame.boxes_left).all() and np.isfinite(frame.boxes_right).all()


def test_paper_10_matches_the_paper_setup():
    """paper_10: 10 flocking drones, 2 m cube at the origin, 30 cm drones, rig 3 m away, 800x800 @ 25 fps."""
    scenario = load_scenario(SCENARIO_DIR / "paper_10.yaml")
    assert scenario.n_drones == 10 and scenario.motion.type == "flocking"
    assert scenario.volume.size_m == 2.0 and scenario.volume.centre == (0.0, 0.0, 0.0)
    assert scenario.drone.size_m == 0.3 and scenario.fps == 25
    rig = scenario.build_rig()
    assert (rig.width, rig.height) == (800, 800)
    midpoint = rig.t_world_from_left + rig.R_world_from_left[:, 0] * rig.baseline_m / 2
    assert np.linalg.norm(midpoint) == pytest.approx(3.0)
    assert load_scenario(SCENARIO_DIR / "crisscross_10.yaml").motion.type == "crisscross"


@pytest.mark.parametrize(
    "text, field",
    [
        ("motion: {type: flocking, max_speed_mps: -1}", "motion.flocking.max_speed_mps"),
        ("volume: {sise_m: 2.0}", "volume.sise_m"),
        ("n_drones: 0", "n_drones"),
        ("motion: {type: hover}", "motion"),
        ("camera: {distance_m: 1.0}", "camera.distance_m"),
        ("noise: {sigma: -2}", "noise.sigma"),
        ("randomisation: {lighting_gain: [1.5, 0.5]}", "randomisation.lighting_gain"),
        ("background: {type: ground, ground_z_m: -0.5}", "background.ground_z_m"),
        ("n_drones: 2\nmotion: {type: static, positions_m: [[0, 0, 0]]}", "motion.positions_m"),
        ("drone: {body_bgr: [0, 0, 300]}", "drone.body_bgr"),
    ],
)
def test_validation_errors_name_the_field(tmp_path, text, field):
    """A bad value or unknown key is rejected with a message naming the field's dotted path."""
    with pytest.raises(ScenarioError) as info:
        load_scenario(_write(tmp_path, text))
    assert field in str(info.value)


def test_unreadable_files_give_clear_errors(tmp_path):
    """Broken YAML and a non-mapping document are ScenarioErrors, not crashes deeper down."""
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenario(_write(tmp_path, "motion: {type: [flocking"))
    with pytest.raises(ScenarioError, match="mapping"):
        load_scenario(_write(tmp_path, "- 1\n- 2\n"))


def test_empty_file_gives_the_paper_defaults(tmp_path):
    """Defaults reproduce the paper set-up, so a file only has to state what differs."""
    assert load_scenario(_write(tmp_path, "")) == Scenario()


def test_a_multi_rig_scenario_gives_each_rig_its_place_and_the_same_swarm():
    scenario = load_scenario("crisscross_2rigs")
    assert scenario.rig_ids == ["rig0", "rig1"]
    rig0, rig1 = scenario.build_rigs()
    assert (rig0.rig_id, rig1.rig_id) == ("rig0", "rig1")
    # 90 degrees apart around the volume, both 3 m from its centre, looking at it.
    assert np.isclose(np.dot(rig0.R_world_from_left[:, 2], rig1.R_world_from_left[:, 2]), 0.0, atol=1e-9)
    for rig in (rig0, rig1):
        assert np.isclose(np.linalg.norm(rig.t_world_from_left + rig.R_world_from_left[:, 0] * rig.baseline_m / 2),
                          3.0, atol=1e-6)
    frames = [Simulator(scenario.for_rig(r), rig).step() for r, rig in (("rig0", rig0), ("rig1", rig1))]
    assert np.array_equal(frames[0].positions_world, frames[1].positions_world)  # one truth, two views
    assert not np.array_equal(frames[0].left, frames[1].left)
    with pytest.raises(ValueError, match="no rig rig7"):
        scenario.for_rig("rig7")


def test_multi_rig_validation_names_the_rig(tmp_path):
    text = "rigs:\n  - {rig_id: a}\n  - {rig_id: b, distance_m: 1.0}\n"
    with pytest.raises(ScenarioError, match=r"rigs\[1\] \(b\).*distance_m"):
        load_scenario(_write(tmp_path, text))
    with pytest.raises(ScenarioError, match="unique"):
        load_scenario(_write(tmp_path, "rigs:\n  - {rig_id: a}\n  - {rig_id: a}\n"))
