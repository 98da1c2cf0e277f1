"""The documents' tables are what ``python -m swarmtrack_eval doctables`` writes from the committed results files."""

import json
import os
import re
import shutil
import subprocess
import sys

import pytest

from swarmtrack_eval import doctables
from swarmtrack_eval.cli import main


def test_committed_tables_are_current(capsys):
    """Every marked table of the docs pages, training/README.md, results/monocular.md and results/soak.md,
    and every run's results.md, equals its render."""
    assert doctables.stale_sections() == []
    assert main(["doctables", "--check"]) == 0


def _copy(tmp_path):
    """The documents and results files the sections read, copied under tmp_path."""
    files = {s.doc for s in doctables.SECTIONS} | {f for s in doctables.SECTIONS for f in s.sources}
    for rel in files:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(doctables.ROOT / rel, tmp_path / rel)
    return tmp_path


def _edit_a_figure(body: str) -> str:
    """``body`` with one figure changed: the first digit of its first table data row (after the
    header's |---| line), or of the body where it has no table; measured figures change with
    every re-run, so the edit is found, not written down."""
    lines = body.split("\n")
    separators = [i for i, line in enumerate(lines) if line.startswith("|---")]
    start = sum(len(line) + 1 for line in lines[: separators[0] + 1]) if separators else 0
    match = re.compile(r"\d").search(body, start)
    assert match, f"no figure in {body[:200]!r}"
    digit = str((int(match.group()) + 1) % 10)
    return body[: match.start()] + digit + body[match.end():]


@pytest.mark.parametrize("section", doctables.SECTIONS, ids=lambda s: s.name)
def test_an_edited_table_fails_the_check(tmp_path, capsys, section):
    """Every generated table or sentence: one figure edited by hand makes the check fail and name it."""
    root = _copy(tmp_path)
    text = (root / section.doc).read_text()
    begin, end = section.span(text)
    (root / section.doc).write_text(text[:begin] + _edit_a_figure(text[begin:end]) + text[end:])
    assert f"{section.doc}: {section.name}" in doctables.stale_sections(root)
    assert doctables.main(check=True, root=root) == 1
    assert f"{section.doc}: {section.name}" in capsys.readouterr().err
    doctables.write_documents(root)  # writing puts the table back
    assert doctables.stale_sections(root) == []
    assert (root / section.doc).read_text() == text


def test_a_changed_results_file_fails_the_check(tmp_path):
    """A table follows its results file: a new detector.json makes the detector page's and training/README.md's
    detector tables stale."""
    root = _copy(tmp_path)
    path = root / "results/detector.json"
    report = json.loads(path.read_text())
    report["splits_metrics"]["test"]["ap30"] += 0.019
    path.write_text(json.dumps(report))
    stale = doctables.stale_sections(root)
    assert "docs/detector.md: detector" in stale and "training/README.md: training-detector" in stale


def test_the_stereo_mode_sentence_follows_its_file(tmp_path):
    """The "left_only costs ... of both's CPU time" figures are computed from the rows, not kept as text."""
    root = _copy(tmp_path)
    section = doctables.section("speed-stereo-mode")
    path = root / section.sources[0]
    doc = json.loads(path.read_text())
    for row in doc["rows"]:
        row["cpu_ms"] = 100.0 if row["stereo_mode"] == "both" else 50.0
    path.write_text(json.dumps(doc))
    assert "left_only costs 0.50 of both's CPU time per pair." in section.rendered(root)
    assert doctables.stale_sections(root) == ["docs/results.md: speed-stereo-mode"]


def test_the_hosts_table_spans_the_runs(tmp_path):
    """Two runs of the hosts tests give lo-hi per event; a run without lost frames does not hide the other's."""
    root = _copy(tmp_path)
    cut = {"token_gone_s": 0.91, "last_frame_lost_s": 0.0, "frames_lost": 0, "frames_by_other_host": 20,
           "rejoined_s": 0.3}
    router = {"router_back_s": 2.5, "tracks_after_listening_s": 1.1, "tracks_after_kill_s": 3.6}
    runs = [{"hosts_link_cut": cut, "hosts_router_restart": router},
            {"hosts_link_cut": {**cut, "token_gone_s": 0.97, "last_frame_lost_s": 0.57, "frames_lost": 2},
             "hosts_router_restart": {**router, "router_back_s": 7.94}}]
    section = doctables.section("hosts")
    path = root / section.sources[0]
    what_ran = json.loads(path.read_text())["what_ran"]
    path.write_text(json.dumps({"what_ran": what_ran, "runs": runs}))
    table = section.rendered(root)
    assert "| event | measured (2 runs) |" in table
    assert "| one detector host's link cut: its token gone at the camera host | 0.91-0.97 s after the cut |" in table
    assert "| 0.00-0.57 s after the cut, 0-2 frames lost |" in table
    assert "| 2.50-7.94 s after the kill |" in table and "| 1.10 s after it listened |" in table
    assert "API host cut off" not in table  # no run measured it
    runs[1]["hosts_link_cut"]["frames_lost"] = 0
    for run, seconds in zip(runs, (1.2, 2.0)):
        run["hosts_api_partition"] = {"partition_s": 10.02, "published": 250, "published_per_s": 25.0,
                                      "with_tracks": 248, "complete_after_heal_s": seconds}
    path.write_text(json.dumps({"what_ran": what_ran, "runs": runs}))
    table = section.rendered(root)
    assert "(it held them unacknowledged) | none lost |" in table
    assert ("| the API host cut off for 10 s: every TracksMsg published meanwhile in its history, none twice | "
            "1.20-2.00 s after the link returned (248 messages) |") in table


def test_missing_markers_are_an_error(tmp_path):
    root = _copy(tmp_path)
    (root / "training/README.md").write_text("no tables here\n")
    with pytest.raises(ValueError, match="training-detector"):
        doctables.stale_sections(root)


def test_every_results_file_a_section_reads_is_named(tmp_path):
    """_copy and the check follow Section.sources: a section renders from the files it names, each of them read."""
    root = _copy(tmp_path)
    assert doctables.stale_sections(root) == []
    for section in doctables.SECTIONS:
        assert section.sources, section.name
        for rel in section.sources:
            (root / rel).rename(root / (rel + ".moved"))
            with pytest.raises(FileNotFoundError):
                section.rendered(root)
            (root / (rel + ".moved")).rename(root / rel)


def test_each_run_has_its_results_md_and_the_evaluation_page_links_it():
    """docs/evaluation.md embeds no run's tables: it links each run's results.md, a section of its own."""
    runs = [s for s in doctables.SECTIONS if s.markers is None]
    assert len(runs) == len(doctables.RUNS) == 12
    page = (doctables.ROOT / "docs/evaluation.md").read_text()
    assert "<!-- results:" not in page.replace("`<!-- results:", "")  # only the --docs option's description
    for s in runs:
        assert s.doc.endswith("/results.md") and s.sources == (s.doc.replace(".md", ".json"),)
        assert f"](../{s.doc})" in page, s.doc


def test_the_docs_option_writes_between_its_markers_or_appends(tmp_path):
    """``run`` / ``report --docs FILE [--docs-section NAME]``: the tables between that section's markers,
    the rest of the file untouched; a file without them gets the block at its end."""
    doc = tmp_path / "evaluation.md"
    main_begin, main_end = doctables.results_markers()
    begin, end = doctables.results_markers("classical")
    doc.write_text(f"a\n{main_begin}\nmain\n{main_end}\nb\n{begin}\nold\n{end}\nc\n")
    doctables.write_results_section(doc, "new", "classical")
    assert doc.read_text() == f"a\n{main_begin}\nmain\n{main_end}\nb\n{begin}\nnew\n{end}\nc\n"
    doctables.write_results_section(doc, "newer\n")
    assert doc.read_text() == f"a\n{main_begin}\nnewer\n{main_end}\nb\n{begin}\nnew\n{end}\nc\n"
    doctables.write_results_section(doc, "dense's", "dense")
    assert doc.read_text().endswith("c\n<!-- results:dense:begin -->\ndense's\n<!-- results:dense:end -->\n")
    with pytest.raises(ValueError):
        doctables.results_markers("bad name")


BENCHMARKS = doctables.ROOT / "benchmarks"


def _bench(*args, env=None):
    return subprocess.run([sys.executable, *args], cwd=doctables.ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, **(env or {})})


def test_a_benchmark_json_renders_its_table_with_what_ran(tmp_path):
    """bench_tracker --json, for real (few frames): the results page's tracker table follows its file, and the line
    under it names the command, the machine and the pinning; the committed page is then stale."""
    root = _copy(tmp_path)
    section = doctables.section("speed-tracker")
    out = root / section.sources[0]
    done = _bench(str(BENCHMARKS / "bench_tracker.py"), "--frames", "12", "--json", str(out))
    assert done.returncode == 0, done.stderr
    doc = json.loads(out.read_text())
    ran = doc["what_ran"]
    assert ran["command"].startswith("benchmarks/bench_tracker.py --frames 12 --json ")
    assert ran["machine"]["cores"] == os.cpu_count() and ran["pinning"].startswith("this process on CPU")
    assert "numpy" in ran["versions"] and "transcribed_from" not in ran
    printed = done.stdout.splitlines()
    ours = next(r for r in doc["rows"] if r["targets"] == 30 and r["tracker"].startswith("Tracker3D"))
    assert any(line.split()[:2] == ["30", "Tracker3D"] and f"{ours['mean_ms']:.2f}" in line for line in printed)
    table = section.rendered(root)
    assert f"| 30 | {ours['mean_ms']:.1f} ms ({ours['hz']:.0f} Hz) |" in table
    assert "| 1,000 |" in table and "`benchmarks/bench_tracker.py --frames 12" in table and ran["date"] in table
    assert "docs/results.md: speed-tracker" in doctables.stale_sections(root)


MEASURING_TEST = """
import json, os
from pathlib import Path

def test_measures():
    assert {ok}
    here = Path(__file__).parent
    run = len(list(here.glob("ran-*")))  # the second run's tracker takes 0.4 s longer
    (here / f"ran-{{run}}").touch()
    runs = {{"tracker": [1.0, 3.0 + 0.4 * run], "api": [0.5, 1.5], "detector": [None, 1.2],
            "triangulator": [None, 2.2], "camera": [0.8, 1.0]}}
    figures = {{stage: {{"down_s": 0.02, "startup_s": startup, "recovery_s": recovery, "after_start_s": recovery - 0.01,
                       "freeze_s": 0.3 if stage == "detector" else 0.0}}
               for stage, (startup, recovery) in runs.items()}}
    figures["tracker"]["ids"], figures["api"]["window"], figures["detector"]["lost_with_worker"] = [10, 9, 10], [80, 80], 2
    Path(os.environ["SWARMTRACK_MEASURE_OUT"], "recovery.json").write_text(json.dumps(figures))
"""


def test_measured_test_figures_are_collected_and_rendered(tmp_path):
    """measure_tests.py runs a test with SWARMTRACK_MEASURE_OUT, as the recovery test is run, and the deployment page's
    recovery table is computed from what it wrote; a failing test writes no file."""
    root = _copy(tmp_path)
    test = tmp_path / "measuring" / "test_measuring.py"
    test.parent.mkdir()
    section = doctables.section("recovery")
    out = root / section.sources[0]
    test.write_text(MEASURING_TEST.format(ok="False"))
    failed = _bench(str(BENCHMARKS / "measure_tests.py"), str(test), "--out", str(tmp_path / "none.json"),
                    "--expect", "recovery")
    assert failed.returncode == 1 and not (tmp_path / "none.json").exists()
    test.write_text(MEASURING_TEST.format(ok="True"))
    done = _bench(str(BENCHMARKS / "measure_tests.py"), str(test), "--out", str(out), "--runs", "2",
                  "--expect", "recovery")
    assert done.returncode == 0, done.stdout + done.stderr
    doc = json.loads(out.read_text())
    assert len(doc["runs"]) == 2 and doc["what_ran"]["runs"] == 2
    table = section.rendered(root)
    # tracker: start-up 1.0 s, tracks again 3.0 and 3.4 s, 3.0 - 0.01 - 1.0 and 3.4 - 0.01 - 1.0 after ready
    assert "| tracker | 0.02 s | 1.0 s | 3.0-3.4 s | 2.0-2.4 s | 9 of 10; 9 of 10 confirmed ids kept |" in table
    assert "| detector (stopped 0.3 s, then killed) | 0.02 s | - | 1.2 s | - |" in table
    assert "| API | 0.02 s | 0.5 s | 1.5 s | 1.0 s | every TracksMsg of the outage (80 of 80; 80 of 80)" in table
    assert "within 2 s of the kill (the issue's aim): API, detector and camera." in table
    assert "docs/deployment.md: recovery" in doctables.stale_sections(root)


def test_peer_rows_count_the_runs_where_ours_is_at_least_as_good_as_every_peer():
    """The held-out table's last column: per metric, the runs where ours is >= every peer
    (<= for ID switches), ties included; made best, then worst, in every run of the first row."""
    rel = doctables.run_json("int8")
    doc = json.loads((doctables.ROOT / rel).read_text())
    exp = next(iter(doc["experiments"]))
    first_point_runs = next(iter(doctables.report.scored_point_runs(doc, exp)))[1]

    def wins_of_first_row():
        row = doctables.peer_rows([doctables.Source(rel, doc)], wins=True)[0]
        assert row[1] == "ONNX int8"  # the detector, as the run's meta names it
        return [int(n) for n in row[-1].split(" / ")], int(row[2])

    for best in (True, False):
        for run in first_point_runs:
            peers = [t for name, t in run["trackers"].items() if name not in ("ours", "ours-confirmed")]
            for key, _, better in doctables.PEER_METRICS:
                values = [p["mot"][key] for p in peers]
                wants_high = better is max
                run["trackers"]["ours"]["mot"][key] = (max(values) if wants_high == best else min(values)) + (
                    0.0 if best else (-1.0 if wants_high else 1.0))
        wins, seeds = wins_of_first_row()
        assert wins == ([seeds] * 4 if best else [0] * 4)
