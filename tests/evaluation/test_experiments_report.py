"""Experiment scenario files, and the report (tables, CSV, JSON, plots) built from a results document."""

import copy
import csv
import json

import pytest
import yaml

from swarmtrack_camera.sim import load_scenario
from swarmtrack_eval import plots, report
from swarmtrack_eval.cli import main
from swarmtrack_eval.evaluate import score_run
from swarmtrack_eval.experiments import BASE, DENSITIES, EXPERIMENTS, run_key, scenario_documents, stale_scenarios
from swarmtrack_eval.peers import make_tracker
from swarmtrack_eval.run import selected_points


def test_committed_scenario_files_are_current_and_valid():
    """Every experiment point has a committed YAML file equal to the generator's, loadable by the camera."""
    assert stale_scenarios() == []
    assert main(["scenarios", "--check"]) == 0
    for experiment in EXPERIMENTS.values():
        for point in experiment.points:
            scenario = load_scenario(point.path)
            assert scenario.name == point.scenario
            assert (scenario.camera.width, scenario.camera.height, scenario.fps) == (800, 800, 25.0)
            assert scenario.drone.size_m == 0.3


def without(doc: dict, field: tuple[str, ...]) -> dict:
    """A deep copy of ``doc`` without its name and the nested ``field``."""
    doc = copy.deepcopy({k: v for k, v in doc.items() if k != "name"})
    inner = doc
    for key in field[:-1]:
        inner = inner[key]
    del inner[field[-1]]
    return doc


@pytest.mark.parametrize("experiment, field", [
    ("angle", ("camera", "elevation_deg")), ("distance", ("camera", "distance_m")),
    ("count", ("n_drones",)), ("density", ("volume", "size_m")), ("tracking", ("n_drones",)),
])
def test_each_sweep_varies_one_parameter_from_the_paper_setup(experiment, field):
    """Apart from the swept field, every point of a sweep is the paper's set-up (BASE) exactly."""
    docs = scenario_documents()
    swept = []
    for point in EXPERIMENTS[experiment].points:
        assert without(docs[point.scenario], field) == without(BASE, field), point.scenario
        value = docs[point.scenario]
        for key in field:
            value = value[key]
        swept.append(value)
    assert len(set(swept)) == len(swept)


def test_sweep_values_are_the_papers():
    assert [p.value for p in EXPERIMENTS["angle"].points] == [0, 30, 60, 90]
    assert [p.value for p in EXPERIMENTS["distance"].points] == [2, 3, 5, 7, 9]
    assert [p.value for p in EXPERIMENTS["count"].points] == [5, 10, 15, 20, 25]
    assert [p.value for p in EXPERIMENTS["tracking"].points] == [10, 20, 30]
    docs = scenario_documents()
    for rho, point in zip(DENSITIES, EXPERIMENTS["density"].points):
        doc = docs[point.scenario]
        assert doc["n_drones"] / doc["volume"]["size_m"] ** 3 == pytest.approx(rho, rel=1e-3)
    assert docs["crisscross_20"]["motion"]["type"] == "crisscross"


def test_identical_scenarios_share_one_run():
    docs = scenario_documents()
    same = {run_key(docs[name]) for name in ("tracking_10", "angle_00", "distance_3m", "count_10")}
    assert len(same) == 1
    assert run_key(docs["tracking_10"]) != run_key(docs["tracking_20"])


def test_quick_selection_and_unknown_experiment():
    chosen = selected_points(["tracking", "crisscross"], quick=True)
    assert {k: [p.scenario for p in v] for k, v in chosen.items()} == {
        "tracking": ["tracking_10"], "crisscross": ["crisscross_20"]}
    with pytest.raises(ValueError, match="unknown experiments"):
        selected_points(["nope"], quick=False)


@pytest.fixture(scope="module")
def results(recording):
    """A results document as run_experiments builds it, from the scripted recording."""
    run = score_run(recording, {name: make_tracker(name, 25.0) for name in ("ours", "norfair")}).as_dict()
    return {
        "meta": {"created": "2024-01-01T00:00:00+00:00", "machine": "test", "python": "3.11", "quick": True,
                 "frames_per_run": 60, "speed": 1.0, "gate_m": 0.3, "warmup_frames": 10, "wall_s": 1.0,
                 "workdir": "", "peers": ["ours", "norfair"], "skipped_peers": {"sort": "not installed (x)"},
                 "versions": {}},
        "experiments": {
            "tracking": {"title": "Tracking", "x_label": "drones", "points": [
                {"value": 10, "label": "10 drones", "scenario": "tracking_10", "run": "tracking_10"}]},
            "distance": {"title": "Camera distance", "x_label": "m", "points": [
                {"value": 3, "label": "3 m", "scenario": "distance_3m", "run": "tracking_10"},
                {"value": 5, "label": "5 m", "scenario": "distance_5m", "run": "tracking_10"}]},
        },
        "runs": {"tracking_10": run},
    }


def test_report_outputs(results, tmp_path):
    """JSON round-trips (NaN -> null), the CSV has a row per point and tracker, the Markdown shows the
    paper's figures beside ours, and every plot is a PNG under 200 KB."""
    report.write_json(results, tmp_path / "results.json")
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["runs"]["tracking_10"]["bus"]["mot"]["mota"] == pytest.approx(
        results["runs"]["tracking_10"]["bus"]["mot"]["mota"], abs=1e-5)
    report.write_csv(saved, tmp_path / "results.csv")
    rows = list(csv.DictReader(open(tmp_path / "results.csv")))
    assert len(rows) == 3 * 3  # 3 points x (bus, ours, norfair)
    assert {r["tracker"] for r in rows} == {"ours (bus)", "ours", "norfair"}
    text = report.markdown(saved)
    assert "| 10 | 6.8 | 2.5 |" in text  # the paper's 10-drone mean and sigma in cm
    assert "sort (not installed (x))" in text
    assert "Trackers side by side: tracking_10" in text
    made = plots.all_plots(saved, tmp_path)
    assert {p.name for p in made} == {"tracking_per_frame.png", "peers.png", "peers_hota.png", "sweep_distance.png"}
    for path in made:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert path.stat().st_size < 200_000


def test_report_command_rebuilds_from_saved_results(results, tmp_path, capsys):
    report.write_json(results, tmp_path / "results.json")
    assert main(["report", "--results", str(tmp_path / "results.json")]) == 0
    tables = (tmp_path / "results.md").read_text()
    assert tables in capsys.readouterr().out
    notes = tmp_path / "notes.md"  # --docs: the same tables in a Markdown file of one's own
    notes.write_text("# Notes\n")
    assert main(["report", "--results", str(tmp_path / "results.json"), "--docs", str(notes),
                 "--docs-section", "mine"]) == 0
    assert notes.read_text() == f"# Notes\n<!-- results:mine:begin -->\n{tables.rstrip()}\n<!-- results:mine:end -->\n"
    assert yaml.safe_load((tmp_path / "results.csv").read_text().splitlines()[0].split(",")[0]) == "experiment"


def test_a_failed_run_is_reported_and_left_out(results, tmp_path):
    """A scenario whose pipeline failed is named in the report; its points are skipped, the rest shown."""
    broken = copy.deepcopy(results)
    broken["experiments"]["distance"]["points"].append(
        {"value": 9, "label": "9 m", "scenario": "distance_9m", "run": "distance_9m"})
    broken["failed"] = {"distance_9m": "TimeoutError: camera still running after 160s"}
    text = report.markdown(broken)
    assert "Run distance_9m FAILED and is left out: TimeoutError" in text
    assert "| 9 m |" not in text and "| 3 m |" in text
    report.write_csv(broken, tmp_path / "results.csv")
    assert not any(r["scenario"] == "distance_9m" for r in csv.DictReader(open(tmp_path / "results.csv")))
    assert (plots.sweep(broken, "distance", tmp_path)).exists()


def test_seeded_points_show_mean_and_spread_over_seeds(results, recording, tmp_path):
    """A point with one run per seed: its cells are mean ± sample std over the seeds, the CSV has a
    row per seed, and the header names the detector and the seeds."""
    other = score_run(recording, {name: make_tracker(name, 25.0) for name in ("ours", "norfair")},
                      warmup_frames=20).as_dict()
    seeded = copy.deepcopy(results)
    seeded["meta"].update(seeds=2, backend="onnx", model={"path": "models/x.onnx", "shipped": True})
    seeded["runs"]["tracking_10"].update(scenario="tracking_10", seed=7)
    seeded["runs"]["tracking_10_s8"] = {"scenario": "tracking_10", "seed": 8, **other}
    for exp in seeded["experiments"].values():
        for point in exp["points"]:
            point["runs"] = ["tracking_10", "tracking_10_s8"]
    report.write_json(seeded, tmp_path / "results.json")
    saved = json.loads((tmp_path / "results.json").read_text())
    text = report.markdown(saved)
    motas = [saved["runs"][r]["bus"]["mot"]["mota"] for r in ("tracking_10", "tracking_10_s8")]
    mean, spread = sum(motas) / 2, abs(motas[0] - motas[1]) / 2 ** 0.5
    assert f"{mean:.3f} ± {spread:.3f}" in text
    assert "ONNX detector (models/x.onnx, shipped)" in text and "with 2 seeds (its file's seed" in text
    saved["meta"]["first_seed"] = 200  # run --first-seed 200: the header names the seeds instead
    assert "with 2 seeds (200 to 201, in place of the files' own)" in report.markdown(saved)
    assert "Trackers side by side: tracking_10" in text
    report.write_csv(saved, tmp_path / "results.csv")
    rows = list(csv.DictReader(open(tmp_path / "results.csv")))
    assert len(rows) == 3 * 2 * 3  # 3 points x 2 seeds x (bus, ours, norfair)
    assert {r["seed"] for r in rows} == {"7", "8"}
    assert plots.all_plots(saved, tmp_path)


def test_documents_from_before_seeds_and_backends_still_report(results):
    """No ``runs`` per point, no backend in meta: one run per point, the classical detector."""
    assert "runs" not in results["experiments"]["tracking"]["points"][0]
    text = report.markdown(results)
    assert "classical detector" in text and " ± " not in text.split("### Paper")[1].split("###")[0]


def test_scenario_files_seeds_and_backends(tmp_path):
    """--scenario FILE is an experiment of its own; a seed replaces the file's; --backend/--model."""
    from swarmtrack_eval.experiments import file_experiment
    from swarmtrack_eval.run import detector_backend, seeded_scenario

    path = EXPERIMENTS["crisscross"].points[0].path
    exp = file_experiment(path)
    assert (exp.name, exp.points[0].path, exp.points[0].label) == ("crisscross_20", path, "20 drones crisscross")
    assert file_experiment(path, {"crisscross_20"}).name == "crisscross_20_2"
    copy_path = tmp_path / "tracking.yaml"
    copy_path.write_text(EXPERIMENTS["tracking"].points[0].path.read_text())
    assert file_experiment(copy_path).name == "tracking_2"  # the name of an experiment is taken
    seeded = seeded_scenario(path, 8, "crisscross_20_s8", tmp_path)
    doc, original = yaml.safe_load(seeded.read_text()), yaml.safe_load(path.read_text())
    assert (doc["seed"], doc["name"]) == (8, "crisscross_20_s8")
    assert {k: v for k, v in doc.items() if k not in ("seed", "name")} == {
        k: v for k, v in original.items() if k not in ("seed", "name")}
    assert load_scenario(seeded).name == "crisscross_20_s8"
    from swarmtrack_eval import cli, run

    assert cli.DEFAULT_BACKEND == run.DEFAULT_BACKEND == "onnx"
    assert detector_backend() == {"type": "onnx"}
    assert detector_backend("classical") == {"type": "classical"}
    assert detector_backend("onnx", tmp_path / "m.onnx") == {"type": "onnx", "model_path": str(tmp_path / "m.onnx")}
    with pytest.raises(ValueError):
        detector_backend("classical", tmp_path / "m.onnx")


@pytest.mark.parametrize("argv", [
    ["run", "--backend", "classical", "--model", "x.onnx"],
    ["run", "--model", "/nonexistent/model.onnx"],
    ["run", "--seeds", "0"],
    ["run", "--first-seed", "-1"],
    ["run", "--scenario", "/nonexistent/scenario.yaml"],
])
def test_run_rejects_bad_arguments_before_running(argv):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2


def test_seed_plan_from_the_files_own_seed_or_a_first_seed(tmp_path):
    """--seeds N runs the file's seed and the next ones; --first-seed S runs S, S+1, ... instead,
    each from a copy of the file with that seed, the first under the scenario's plain name."""
    from swarmtrack_eval.run import seed_plan

    path = EXPERIMENTS["crisscross"].points[0].path
    own = int(yaml.safe_load(path.read_text())["seed"])
    plan, runs = seed_plan({"crisscross_20": path}, 2, None, tmp_path)
    assert runs == {"crisscross_20": ["crisscross_20", f"crisscross_20_s{own + 1}"]}
    assert plan["crisscross_20"] == ("crisscross_20", own, path)
    assert yaml.safe_load(plan[f"crisscross_20_s{own + 1}"][2].read_text())["seed"] == own + 1

    plan, runs = seed_plan({"crisscross_20": path}, 3, 200, tmp_path)
    assert runs == {"crisscross_20": ["crisscross_20", "crisscross_20_s201", "crisscross_20_s202"]}
    for run_name, (scenario, seed, file) in plan.items():
        doc = yaml.safe_load(file.read_text())
        assert scenario == "crisscross_20" and file != path
        assert (doc["seed"], doc["name"]) == (seed, run_name)
    assert [seed for _, seed, _ in plan.values()] == [200, 201, 202]
