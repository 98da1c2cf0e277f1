"""The randomised scenario family (swarmtrack_eval/family.py), its summary table and `run --family`."""

import json

import numpy as np
import pytest
import yaml

from swarmtrack_camera.sim import load_scenario
from swarmtrack_camera.sim.motion import make_motion
from swarmtrack_camera.sim.scenario import Scenario
from swarmtrack_eval import report
from swarmtrack_eval.cli import main
from swarmtrack_eval.family import BACKGROUNDS, MOTIONS, RANGES, family, family_experiment, member, write_family


def within(key: str, value: float, slack: float = 0.0) -> bool:
    low, high = RANGES[key]
    return low - slack <= value <= high + slack


def test_a_seed_gives_the_same_family_and_a_longer_family_extends_it():
    assert family(5, 1) == family(5, 1)
    assert family(3, 1) == family(5, 1)[:3]
    assert member(2, 4) == family(5, 2)[4]


def test_members_differ_within_and_across_seeds():
    docs = family(6, 1) + family(6, 2)
    names = [d["name"] for d in docs]
    assert len(set(names)) == len(docs)
    bodies = [json.dumps({k: v for k, v in d.items() if k != "name"}, sort_keys=True) for d in docs]
    assert len(set(bodies)) == len(docs)
    assert len({d["seed"] for d in docs}) == len(docs)  # a different swarm each, not only other settings
    assert len({d["n_drones"] for d in docs}) > 3


@pytest.mark.parametrize("family_seed", [0, 1, 2, 17])
def test_every_member_validates_and_stays_within_the_ranges(family_seed):
    docs = family(12, family_seed)
    assert [d["motion"]["type"] for d in docs[:3]] == list(MOTIONS)
    for doc in docs:
        scenario = Scenario.model_validate(doc)  # the camera's schema: unknown keys and bad values fail
        edge = scenario.volume.size_m
        assert within("n_drones", scenario.n_drones)
        assert within("density_per_m3", scenario.n_drones / edge**3, slack=0.02)
        assert within("speed_mps", scenario.motion.speed_mps)
        assert within("distance_edges", scenario.camera.distance_m / edge, slack=0.01)
        assert within("azimuth_deg", scenario.camera.azimuth_deg)
        assert within("elevation_deg", scenario.camera.elevation_deg)
        assert scenario.background.type in BACKGROUNDS
        if scenario.background.has_ground:
            assert within("ground_below_m", -edge / 2 - scenario.background.ground_z_m, slack=0.01)
        assert within("noise_sigma", scenario.noise.sigma)
        gain, blur = scenario.randomisation.lighting_gain, scenario.randomisation.blur_sigma_px
        assert within("lighting_low", gain[0]) and within("lighting_high", gain[1])
        assert blur[0] == 0.0 and within("blur_high_px", blur[1])
        assert within("drone_size_jitter", scenario.randomisation.drone_size_jitter)
        assert within("drone_colour_jitter", scenario.randomisation.drone_colour_jitter)
        if scenario.motion.type != "crisscross":  # crisscross's layout search takes seconds: run by the CLI test
            bound = scenario.volume.half_m - scenario.max_drone_radius_m
            motion = make_motion(scenario, bound, np.random.default_rng(scenario.seed))
            assert motion.positions.shape == (scenario.n_drones, 3)
            assert np.all(np.abs(motion.positions) <= bound + 1e-9)


def test_written_members_load_as_scenarios_and_form_one_experiment(tmp_path):
    paths = write_family(3, 5, tmp_path)
    assert [p.name for p in paths] == [f"family_s5_{k:02d}.yaml" for k in range(3)]
    for k, path in enumerate(paths):
        assert yaml.safe_load(path.read_text()) == member(5, k)
        assert load_scenario(path).name == f"family_s5_{k:02d}"
    exp = family_experiment(paths, 5)
    assert exp.name == "family_s5" and [p.scenario for p in exp.points] == [p.stem for p in paths]
    assert [p.path for p in exp.points] == [p.resolve() for p in paths]
    assert exp.points[1].label.startswith(f"01: {member(5, 1)['n_drones']} flocking")


def _score(mota: float, idf1: float, hota: float, switches: int) -> dict:
    return {"mot": {"mota": mota, "idf1": idf1, "hota": hota, "id_switches": switches}}


def test_family_table_means_over_members_and_counts_wins():
    """Two members: ours wins member 0 on everything, loses member 1 on MOTA and ID switches and ties HOTA."""
    runs = {
        "m0": {"bus": _score(0.9, 0.8, 0.7, 2), "trackers": {"ours": _score(0.9, 0.8, 0.7, 2),
                                                            "norfair": _score(0.8, 0.7, 0.6, 5)}},
        "m1": {"bus": _score(0.6, 0.9, 0.5, 9), "trackers": {"ours": _score(0.6, 0.9, 0.5, 9),
                                                            "norfair": _score(0.7, 0.5, 0.5, 4)}},
    }
    results = {"experiments": {"family_s1": {"points": [{"runs": ["m0"]}, {"runs": ["m1"]}]}}, "runs": runs}
    table = report.family_table(results, "family_s1").splitlines()
    assert table[0] == "| tracker | MOTA | IDF1 | HOTA | ID sw. |"
    std = lambda a, b: abs(a - b) / 2**0.5  # noqa: E731 - sample std of two values
    assert table[2] == (f"| ours (bus) | 0.750 ± {std(0.9, 0.6):.3f} | 0.850 ± {std(0.8, 0.9):.3f} "
                        f"| 0.600 ± {std(0.7, 0.5):.3f} | 5.5 ± {std(2, 9):.1f} |")
    assert table[4].startswith("| norfair | 0.750 ± ")
    assert table[-1] == "| members where ours >= the best peer | 1 / 2 | 2 / 2 | 2 / 2 | 1 / 2 |"


def test_run_rejects_a_negative_family():
    with pytest.raises(SystemExit) as exc:
        main(["run", "--family", "-1"])
    assert exc.value.code == 2


@pytest.mark.integration
def test_run_family_end_to_end(tmp_path):
    """Two members, 30 frames each, through the real services; peers side by side and the summary."""
    out = tmp_path / "out"
    assert main(["run", "--family", "2", "--family-seed", "3", "--frames", "30", "--peers", "ours", "norfair",
                 "--out", str(out), "--workdir", str(tmp_path / "logs")]) == 0
    results = json.loads((out / "results.json").read_text())
    names = [f"family_s3_{k:02d}" for k in range(2)]
    assert list(results["experiments"]) == ["family_s3"] and results["meta"]["families"] == ["family_s3"]
    assert [p["scenario"] for p in results["experiments"]["family_s3"]["points"]] == names
    assert set(results["runs"]) == set(names) and not results["failed"]
    for k, name in enumerate(names):
        assert yaml.safe_load((out / "family_scenarios" / f"{name}.yaml").read_text()) == member(3, k)
        run = results["runs"][name]
        assert run["frames_detected"] == run["frames_sent"] == 30
        assert set(run["trackers"]) == {"ours", "norfair"}
        assert run["bus"]["detection_rate"] > 0.3  # the services really tracked this member's drones
    text = (out / "results.md").read_text()
    assert "### Over the family: Scenario family, seed 3 (2 members)" in text
    assert "| members where ours >= the best peer |" in text
    assert all(f"### Trackers side by side: {name}" in text for name in names)
