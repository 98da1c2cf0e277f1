"""The documents' generated text, written from the committed results files (``python -m swarmtrack_eval doctables``).

Every table of the docs pages (docs/results.md, docs/detector.md, docs/deployment.md), training/README.md,
results/monocular.md and results/soak.md that reports a measurement, and every sentence that quotes
one, sits between ``<!-- table:NAME:begin -->`` and
``<!-- table:NAME:end -->`` and is exactly what its :class:`Section` renders from its results files,
with the files, their dates and their machines in the line under it. Each evaluation run's tables
are its own results.md (beside its results.json, written by ``run`` and ``report``), a section that
is the whole file; docs/evaluation.md links to them. ``--check`` writes nothing and fails, naming
the section, where a document differs (``tests/evaluation/test_doc_tables.py`` runs it).

The sources, named once each in :data:`SECTIONS`: the runs' results.json (``python -m swarmtrack_eval
run``), results/detector*.json (``python -m swarmtrack_train.score``), results/monocular.json
(``benchmarks/bench_monocular.py --json``), and the speed, scale-out, recovery, hosts and soak files
(results/speed/*.json, results/{scaleout,recovery,hosts,soak}.json: ``make results-speed``,
benchmarks/run_results.py, which names the command behind each). The paper's figures are the
constants of ``report.PAPER_TRACKING``.
"""

from __future__ import annotations

import json
import re
import statistics
import sys
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Callable, NamedTuple

from swarmtrack_shared.schemas import DRONE_CLASS, OBJECT_CLASSES

from . import report
from .report import markdown_table, mean_std

ROOT = Path(__file__).resolve().parents[2]
GENERATOR = "`python -m swarmtrack_eval doctables`"


class Source(NamedTuple):
    """A results file as a section reads it: its path (relative to the repository root) and its contents."""
    rel: str
    data: dict


# --- markers and the one writer ------------------------------------------------------------------------------------

def table_markers(name: str) -> tuple[str, str]:
    return f"<!-- table:{name}:begin -->", f"<!-- table:{name}:end -->"


def results_markers(section: str = "") -> tuple[str, str]:
    """``<!-- results:begin -->`` / ``end``, or ``<!-- results:NAME:begin -->`` for a named section
    (``run --docs FILE --docs-section NAME``)."""
    if not section:
        return "<!-- results:begin -->", "<!-- results:end -->"
    if not re.fullmatch(r"[A-Za-z0-9_-]+", section):
        raise ValueError(f"docs section {section!r}: letters, digits, - and _ only")
    return f"<!-- results:{section}:begin -->", f"<!-- results:{section}:end -->"


def between(doc: str, begin: str, end: str) -> tuple[int, int]:
    """Where the text between one pair of markers starts and ends (the markers must be there, once)."""
    if doc.count(begin) != 1 or doc.count(end) != 1 or doc.index(begin) > doc.index(end):
        raise ValueError(f"expected one {begin} ... {end}")
    return doc.index(begin) + len(begin), doc.index(end)


def replace_between(doc: str, begin: str, end: str, body: str) -> str:
    """``doc`` with the text between one pair of markers replaced by ``body``, on lines of its own."""
    start, stop = between(doc, begin, end)
    return doc[:start] + "\n" + body.rstrip() + "\n" + doc[stop:]


def write_results_section(path: Path, text: str, section: str = "") -> None:
    """``run`` / ``report --docs``: a run's tables between a Markdown file's results markers, the
    block added at the file's end where it has none yet."""
    begin, end = results_markers(section)
    doc = path.read_text() if path.exists() else ""
    if begin in doc or end in doc:
        doc = replace_between(doc, begin, end, text)
    else:
        doc += ("\n" if doc and not doc.endswith("\n") else "") + f"{begin}\n{text.rstrip()}\n{end}\n"
    path.write_text(doc)


# --- the line under a table ----------------------------------------------------------------------------------------

def _source_line(*sources: str, extra: str = "") -> str:
    return f"_Written by {GENERATOR} from {' and '.join(sources)}{extra}._"


def _run_source(run: Source) -> str:
    """An evaluation run's results.json: when, where, which versions."""
    meta = run.data["meta"]
    versions = ", ".join(f"{k} {v}" for k, v in meta.get("versions", {}).items() if k in ("numpy", "eclipse-zenoh"))
    return f"`{run.rel}` ({meta['created']}, {meta['machine']}, python {meta['python']}, {versions})"


# what_ran's keys (benchmarks/provenance.py) that every benchmark file has; the others are the
# script's own settings, printed in order.
_GENERAL = {"command", "date", "duration_s", "machine", "python", "versions"}


def _settings(ran: dict) -> list[str]:
    out = []
    for key, value in ran.items():
        if key in _GENERAL or value is None:
            continue
        if key == "model":
            sha = value.get("sha256")
            value = f"{Path(value['path']).name}" + (f" (sha256 {sha[:12]}...)" if sha else "")
        if isinstance(value, list):
            value = " ".join(map(str, value))
        elif isinstance(value, dict):
            value = json.dumps(value)
        name, unit = key, ""
        for suffix in ("_s", "_ms"):  # warmup_s 60 -> warmup 60 s
            if key.endswith(suffix) and isinstance(value, (int, float)):
                name, unit, value = key[: -len(suffix)], " " + suffix[1:], f"{value:g}"
        out.append(f"{name.replace('_', ' ')} {value}{unit}")
    return out


def _machine(m: dict) -> str:
    load = m.get("load_average_1min")
    parts = [m.get("arch"), f"{m['cores']} cores" if m.get("cores") else None, m.get("cpu_model"),
             f"{m['memory_gib']:g} GiB" if m.get("memory_gib") else None, m.get("os"),
             f"load average {load[0]:g} at the start, {load[1]:g} at the end" if isinstance(load, list) else load]
    return ", ".join(p for p in parts if p)


def _ran(bench: Source) -> str:
    """A benchmark file: `file`, `command` (date, machine, versions; settings)."""
    ran = bench.data["what_ran"]
    versions = ", ".join(f"{k} {v}" for k, v in {"python": ran.get("python"), **ran.get("versions", {})}.items() if v)
    parts = [f"{ran['date']}, {_machine(ran['machine'])}", versions, ", ".join(_settings(ran))]
    return f"`{bench.rel}`, `{ran['command']}` ({'; '.join(p for p in parts if p)})"


def _benchmarks_line(*benches: Source) -> str:
    return _source_line(*map(_ran, benches))


def _thousands(n) -> str:
    return f"{n:,}"


def _range(values, fmt: str = "{:.2f}", unit: str = " s") -> str:
    """'lo-hi unit' over runs ('v unit' when they agree)."""
    lo, hi = fmt.format(min(values)), fmt.format(max(values))
    return (lo if lo == hi else f"{lo}{' to ' if min(values) < 0 else '-'}{hi}") + unit


def _and(items: list[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


# --- the evaluation's runs: accuracy and peers -------------------------------------------------------------------

def detector_label(meta: dict) -> str:
    """"classical", "ONNX int8" or "ONNX float": the detector a run's meta names."""
    if meta.get("backend", "classical") != "onnx":  # runs from before --backend ran the classical one
        return "classical"
    return "ONNX int8" if "int8" in Path((meta.get("model") or {}).get("path", "")).name else "ONNX float"


def _accuracy_cells(runs: list[dict]) -> list[str]:
    bus = [run["bus"] for run in runs]
    std = statistics.fmean(b["std_error_m"] for b in bus)
    error = f"{mean_std([b['mean_error_m'] for b in bus], report.in_cm)} cm ({report.in_cm(std)})"
    tracked = mean_std([b["detection_rate"] for b in bus], lambda v: f"{v * 100:.1f}") + " %"
    return [error, tracked, *(mean_std([b["mot"][k] for b in bus]) for k in ("mota", "idf1", "hota"))]


ACCURACY_HEADER = ["mean 3D error (std)", "drones tracked", "MOTA", "IDF1", "HOTA"]


def accuracy(seeds: Source, classical: Source) -> str:
    """The paper's tracking figures beside ours over the seeds, ONNX and classical."""
    ours = {int(p["value"]): runs for p, runs in report.scored_point_runs(seeds.data, "tracking")}
    theirs = {int(p["value"]): runs for p, runs in report.scored_point_runs(classical.data, "tracking")}
    rows = []
    for n in sorted(set(report.PAPER_TRACKING) | set(ours) | set(theirs)):
        if n in report.PAPER_TRACKING:
            mean, sigma = report.PAPER_TRACKING[n]
            rows.append([str(n), "paper", f"{report.in_cm(mean)} cm ({report.in_cm(sigma)})", "-", "-", "-", "-"])
        if n in ours:
            rows.append([str(n), f"ONNX, {len(ours[n])} seeds", *_accuracy_cells(ours[n])])
        if n in theirs:
            rows.append([str(n), f"classical, {len(theirs[n])} seed{'s' if len(theirs[n]) > 1 else ''}",
                         *_accuracy_cells(theirs[n])])
    return (markdown_table(["drones", "detector", *ACCURACY_HEADER], rows) + "\n\n"
            + _source_line(_run_source(seeds), _run_source(classical),
                           extra="; paper: its section 4.5 (`report.PAPER_TRACKING`)"))


def accuracy_seed7(full: Source, classical: Source) -> str:
    """The full run's tracking and crisscross points (the scenario files' seed), ONNX and classical."""
    rows = []
    for exp in ("tracking", "crisscross"):
        for label, run in (("ONNX", full), ("classical", classical)):
            if exp not in run.data["experiments"]:
                continue
            for point, runs in report.scored_point_runs(run.data, exp):
                rows.append([point["label"], label, *_accuracy_cells(runs[:1])])
    return (markdown_table(["scenario", "detector", *ACCURACY_HEADER], rows) + "\n\n"
            + _source_line(_run_source(full), _run_source(classical)))


PEER_METRICS = (("mota", "MOTA", max), ("idf1", "IDF1", max), ("hota", "HOTA", max),
                ("id_switches", "ID switches", min))


def peer_rows(runs: list[Source], wins: bool = False) -> list[list[str]]:
    """A row per scenario and detector: ours (mean ± std over the seeds) against the best peer's
    mean on each metric; ``wins``: also in how many runs ours is at least as good as every peer."""
    rows = []
    for run in runs:
        doc = run.data
        for exp in doc["experiments"]:
            for point, seeds in report.scored_point_runs(doc, exp):
                peers = sorted(set(seeds[0]["trackers"]) - set(report.OURS))
                cells, won = [], []
                for key, _, better in PEER_METRICS:
                    ours = [seed["trackers"]["ours"]["mot"][key] for seed in seeds]
                    mean = {peer: statistics.fmean(seed["trackers"][peer]["mot"][key] for seed in seeds)
                            for peer in peers}
                    best = better(mean, key=mean.get)
                    fmt = report.decimals if key != "id_switches" else (lambda v: f"{v:.1f}")
                    cells.append(f"{mean_std(ours, fmt)} ({best} {fmt(mean[best])})")
                    won.append(sum(better([mine, *(seed["trackers"][p]["mot"][key] for p in peers)]) == mine
                                   for mine, seed in zip(ours, seeds)))
                if wins:
                    cells.append(" / ".join(map(str, won)))
                rows.append([point["label"] if exp in ("tracking", "crisscross") else exp,
                             detector_label(doc["meta"]), str(len(seeds)), *cells])
    return rows


def peers(*runs: Source, wins: bool = False) -> str:
    """Ours against the best peer on each metric, per scenario and detector, over every seed
    (issue 12's goal): every experiment of each run, in its order; ``wins``: with a last column of
    the runs where ours is at least as good as every peer, metric by metric (the held-out seeds)."""
    header = ["scenario", "detector", "seeds", *(f"{label}: ours (best peer)" for _, label, _ in PEER_METRICS)]
    if wins:
        header.append("runs with ours >= every peer: MOTA / IDF1 / HOTA / switches")
    return markdown_table(header, peer_rows(list(runs), wins)) + "\n\n" + _source_line(*map(_run_source, runs))


def run_tables(run: Source) -> str:
    """A run's own results.md: every table of the run (``report.markdown``)."""
    return report.markdown(run.data)


# --- detector: docs/detector.md and training/README.md -----------------------------------------------------------

# results/detector.json's synthetic sets, as the documents name them.
SYNTHETIC_LABELS = {
    "synthetic_val": "synthetic, another seed",
    "synthetic_9m": "synthetic, rig 9 m away",
    "synthetic_30drones": "synthetic, 30 drones",
    "synthetic_30drones_9m": "synthetic, 30 drones at 9 m",
}


def _detector_line(det: Source) -> str:
    env = det.data["environment"]
    return _source_line(f"`{det.rel}` ({env['date']}, {env['machine']}, python {env['python']}, "
                        f"onnxruntime {env['onnxruntime']}, numpy {env['numpy']}, opencv {env['opencv']}; "
                        f"model sha256 {env['model_sha256'][:12]}...)")


OTHER_KINDS = tuple(name for name in OBJECT_CLASSES if name != OBJECT_CLASSES[DRONE_CLASS])


def _detector_sets(det: dict) -> list[tuple[str, dict, bool]]:
    """(label, metrics, real) of every scored set: the test half, the calibration half, the synthetic ones."""
    out = []
    for split, name in (("test", "real, test half"), ("calibration", "real, calibration half"),
                        ("all", "real, whole validation set (both halves)")):
        if split not in det["splits_metrics"]:
            continue
        m = det["splits_metrics"][split]
        if "classes" in m:  # scored on every kind (four-class scoring)
            others = ", ".join(f"{c['videos']} {kind}" for kind, c in m["classes"].items())
            negatives = f"{others} videos, {_thousands(sum(c['frames'] for c in m['classes'].values()))} frames"
        else:
            negatives = f"{m['bird_videos']} bird videos, {_thousands(m['bird_frames'])} frames"
        label = (f"{name} ({m['drone_videos']} drone videos, {_thousands(m['images'])} frames, "
                 f"{_thousands(m['objects'])} drones; {negatives})" + (", threshold picked here" if split == "calibration" else ""))
        out.append((label, m, True))
    for key, m in det.get("synthetic", {}).items():
        label = f"{SYNTHETIC_LABELS.get(key, key)} ({_thousands(m['images'])} images, {_thousands(m['objects'])} drones)"
        out.append((label, m, False))
    return out


def _pr(m: dict, real: bool, split_test: bool) -> str:
    text = f"{m['precision_iou30']:.2f} / {m['recall_iou30']:.2f}"
    if real and split_test:
        if "classes" in m:
            text += f" ({m['precision_iou30_with_negatives']:.2f} with the non-drone frames)"
        else:
            text += f" ({m['precision_iou30_with_birds']:.2f} with the bird frames)"
    return text


def _false_drones(m: dict, real: bool) -> str:
    if not real:
        return "-"
    if "classes" in m:
        return " / ".join(f"{m['classes'][k]['false_drones_per_frame']:.3f}" if k in m["classes"] else "-"
                          for k in OTHER_KINDS)
    return f"{m['false_drones_per_bird_frame']:.3f}"


def detector(det: Source, training: bool = False) -> str:
    """docs/detector.md's detector table, the test half in bold; ``training``: training/README.md's, with
    the recall at IoU 0.5."""
    rows = []
    for i, (label, m, real) in enumerate(_detector_sets(det.data)):
        cells = [label, f"{m['ap30']:.2f}", f"{m['ap50']:.2f}", _pr(m, real, i == 0),
                 *([f"{m['recall_iou50']:.2f}"] if training else []), _false_drones(m, real)]
        if i == 0 and not training:
            label, *rest = cells
            cells = [f"**{label.split(' (')[0]}** ({label.split(' (', 1)[1]}"] + [f"**{c}**" for c in rest]
        rows.append(cells)
    at = "@" if training else "at "
    four = "classes" in det.data["splits_metrics"].get("test", {})
    false_header = ("false drones per frame: bird / airplane / helicopter" if four
                    else "false drones / bird frame" if training else "false drones per bird frame")
    header = ["set", "AP@0.3", "AP@0.5", f"precision / recall {at}{det.data['threshold']}, IoU 0.3",
              *(["recall, IoU 0.5"] if training else []), false_header]
    return markdown_table(header, rows) + "\n\n" + _detector_line(det)


def detector_classes(det: Source) -> str:
    """The other classes of a four-class scoring: per half, each class's videos, false drones and AP as itself."""
    rows = []
    for split, name in (("test", "test half"), ("calibration", "calibration half")):
        for kind, c in det.data["splits_metrics"][split].get("classes", {}).items():
            ap = "-" if c["ap50"] is None else f"{c['ap30']:.2f} / {c['ap50']:.2f}"
            rows.append([name, kind, f"{c['videos']} / {_thousands(c['frames'])}", f"{c['false_drones_per_frame']:.3f}",
                         f"{c['worst_video_false_drones_per_frame']:.3f}", ap])
    header = ["set", "class", "videos / frames", f"false drones per frame at {det.data['threshold']}",
              "worst video's", "AP@0.3 / AP@0.5 as itself"]
    return markdown_table(header, rows) + "\n\n" + _detector_line(det)


def detector_comparison(*scores: Source) -> str:
    """Models scored on the same frames (four-class scorings of one split), a row each: the test
    half's drones at the model's threshold, the other classes' false drones and AP, and the
    synthetic sets' AP@0.5."""
    def cell(value, digits: int = 2) -> str:
        return "-" if value is None else f"{value:.{digits}f}"

    rows = []
    for det in scores:
        d = det.data
        m = d["splits_metrics"]["test"]
        classes = m["classes"]
        synthetic = d.get("synthetic", {})
        rows.append([
            f"{', '.join(d['model_classes'])} (sha256 {d['environment']['model_sha256'][:12]}..."
            + (f" + verifier {d['environment']['verifier_sha256'][:12]}...)" if d["environment"].get("verifier") else ")"),
            f"{d['threshold']:.4f} ({d['config']['threshold_rule']['picked_on'].split(' (')[0]})",
            f"{m['ap30']:.2f} / {m['ap50']:.2f}",
            f"{m['precision_iou30']:.2f} / {m['recall_iou30']:.2f} ({m['precision_iou30_with_negatives']:.2f})",
            cell(m["own_recall_iou30"]),
            " / ".join(cell(classes[k]["false_drones_per_frame"], 3) for k in OTHER_KINDS),
            " / ".join(cell(classes[k]["worst_video_false_drones_per_frame"], 3) for k in OTHER_KINDS),
            " / ".join(cell(classes[k]["ap50"]) if k in d["model_classes"] else "-" for k in OTHER_KINDS),
            cell(synthetic.get("synthetic_val", {}).get("ap50")),
            " / ".join(cell(synthetic.get(f"synthetic_close_{dist}m", {}).get("ap50")) for dist in ("1.0", "1.5", "2.0")),
        ])
    header = ["model", "drone threshold", "drones AP@0.3 / AP@0.5", "P / R, IoU 0.3 (P with non-drone frames)",
              "own R at P >= 0.9 with non-drone frames", "false drones / frame: bird / airplane / helicopter",
              "worst video's", "bird / airplane / helicopter AP@0.5", "synthetic AP@0.5",
              "sim 1.0 / 1.5 / 2.0 m AP@0.5"]
    return (markdown_table(header, rows) + "\n\n"
            + _source_line(*(f"`{det.rel}` ({det.data['environment']['date']})" for det in scores)))


def training_detector_videos(det: Source) -> str:
    rows = []
    for split in ("test", "calibration"):
        for kind in ("drone", *OTHER_KINDS):
            for v in (v for v in det.data["videos"] if v["split"] == split and v["kind"] == kind):
                if kind == "drone":
                    rows.append([v["video"], split, str(v["frames"]), str(v["objects"]), f"{v['ap30']:.2f}",
                                 f"{v['ap50']:.2f}", f"{v['precision_iou30']:.2f}", f"{v['recall_iou30']:.2f}", "-"])
                else:
                    own = v.get("ap50_as_itself")
                    rows.append([v["video"], split, str(v["frames"]), "-", "-", "-" if own is None else f"{own:.2f}",
                                 "-", "-", f"{v['false_drones_per_frame']:.3f}"])
    header = ["video", "split", "frames", "drones", "AP@0.3", "AP@0.5", "precision", "recall", "false drones / frame"]
    return markdown_table(header, rows) + "\n\n" + _detector_line(det)


def monocular(index: int, mono: Source) -> str:
    """Entry ``index`` of results/monocular.json: its table as the script printed it."""
    run = mono.data["runs"][index]
    versions = ", ".join(f"{k} {v}" for k, v in run["versions"].items())
    return (markdown_table(run["header"], run["rows"]) + "\n\n"
            + _source_line(f"`{mono.rel}` entry {index} ({run['date']}, {run['machine']}, {versions}; "
                           f"`{run['command']}`)"))


# --- speed, scale-out, recovery, hosts, soak: the benchmarks' --json files ---------------------------------------
# Each file holds "what_ran" (benchmarks/provenance.py) and the figures.

def _f1(v) -> str:
    return f"{v:.1f}" if isinstance(v, float) else str(v)


def _pipeline_cells(row: dict) -> list[str]:
    """A bench_pipeline row as the script prints it."""
    dropped = str(row["dropped_at_25"])
    if "dropped_reasons" in row:  # the camera's announcements (files written before did not keep them)
        dropped += f" ({', '.join(f'{k} {v}' for k, v in row['dropped_reasons'].items()) or '-'})"
    if len(row.get("rounds_at_25", ())) > 1:
        dropped += "; rounds " + " / ".join(str(r["dropped"]) for r in row["rounds_at_25"])
    values = (row["sim_ms"], row["detect_ms"], row["triangulate_ms"], row["track_ms"], row["fps_flat_out"],
              row["fps_at_25"], dropped, row["latency_p50_ms"], row["latency_p95_ms"])
    return [_f1(v) for v in values] + [" / ".join(f"{v:.1f}" for v in row["hops_p50_ms"].values())]


def speed_pipeline(pipeline: Source) -> str:
    rows = [[str(r["drones"]), *_pipeline_cells(r)] for r in pipeline.data["rows"]]
    return markdown_table(pipeline.data["header"], rows) + "\n\n" + _benchmarks_line(pipeline)


def speed_workers(*configurations: Source) -> str:
    """The demo's configuration and what it replaced, by drone count side by side."""
    def workers(ran: dict) -> str:
        stereo = "overlapped" if ran.get("overlap_stereo", False) else "serial"
        return f"{ran.get('detectors', 1)}, stereo step {stereo}"

    docs = [c.data for c in configurations]
    rows = [[str(r["drones"]), workers(doc["what_ran"]), *_pipeline_cells(r)]
            for same_drones in zip(*(doc["rows"] for doc in docs)) for doc, r in zip(docs, same_drones)]
    header = [docs[0]["header"][0], "detector workers", *docs[0]["header"][1:]]
    return markdown_table(header, rows) + "\n\n" + _benchmarks_line(*configurations)


def speed_stereo_mode(stereo: Source) -> str:
    doc = stereo.data
    rows = [[r["backend"], str(r["drones"]), r["stereo_mode"], f"{r['wall_ms']:.1f} / {r['cpu_ms']:.1f}",
             f"{r['points_per_frame']:.1f}", f"{r['mean_error_m'] * 100:.1f} ({r['std_error_m'] * 100:.1f})",
             f"{r['tracked']:.1%}", f"{r['false_tracks_per_frame']:.2f}", str(r["track_ids"])] for r in doc["rows"]]
    header = ["backend", "drones", "stereo mode", "detect ms (wall / CPU)", "points / frame",
              "mean 3D error cm (std)", "drones tracked", "false tracks / frame", "track ids"]
    cpu = {(r["backend"], r["drones"], r["stereo_mode"]): r["cpu_ms"] for r in doc["rows"]}
    ratios = [cpu[(b, n, "left_only")] / cpu[(b, n, "both")] for b, n, mode in cpu
              if mode == "both" and (b, n, "left_only") in cpu]
    return (markdown_table(header, rows) + f"\n\nleft_only costs {_range(ratios, unit='')} of both's CPU time per "
            "pair.\n\n" + _benchmarks_line(stereo))


def speed_tracker(tracker: Source) -> str:
    by = {(r["targets"], r["tracker"].split()[0]): r for r in tracker.data["rows"]}
    rows = []
    for n in sorted({t for t, _ in by}):
        ours, ref = by[(n, "Tracker3D")], by.get((n, "filterpy"))
        rows.append([_thousands(n), f"{ours['mean_ms']:.1f} ms ({ours['hz']:.0f} Hz)",
                     f"{ref['mean_ms']:.1f} ms" if ref else "-"])
    return (markdown_table(["targets", "batched tracker", "filterpy per track + dense assignment"], rows) + "\n\n"
            + _benchmarks_line(tracker))


def _model_ms(doc: dict, threads: int, batch: int) -> float:
    return next(r["median_ms"] for r in doc["rows"]
                if (r["threads"], r["batch"], r["width"], r["height"]) == (threads, batch, 800, 800))


def detector_model_speed(float_model: Source, int8_model: Source) -> str:
    """The float and the int8 model's forward pass, measured one after the other."""
    ort = float_model.data["what_ran"].get("versions", {}).get("onnxruntime")
    cells = []
    for threads in (1, 2):
        f1, i1 = _model_ms(float_model.data, threads, 1), _model_ms(int8_model.data, threads, 1)
        f2, i2 = _model_ms(float_model.data, threads, 2), _model_ms(int8_model.data, threads, 2)
        cells.append(f"{threads} thread{'s' if threads > 1 else ''}: one frame {f1:.1f} ms float, {i1:.1f} ms int8 "
                     f"(x{f1 / i1:.2f}), a stereo pair {f2:.1f} / {i2:.1f} ms")
    return (f"One forward pass of the model at 800x800 on the CPU{f' (onnxruntime {ort})' if ort else ''}, median, "
            f"without pre- and post-processing: {'; '.join(cells)} (`benchmarks/bench_detector_model.py`, the two "
            "models one after the other; it also prints 640x512).\n\n" + _benchmarks_line(float_model, int8_model))


def speed_precision(*pipelines: Source) -> str:
    """The whole pipeline with the int8 model (the CPU's default) and with the float model, one after the other."""
    rows = [[str(r["drones"]), Path(p.data["what_ran"]["model"]["path"]).name, *_pipeline_cells(r)]
            for p in pipelines for r in p.data["rows"]]
    rows.sort(key=lambda row: (int(row[0]), row[1]))
    first, *rest = pipelines[0].data["header"]
    return markdown_table([first, "model", *rest], rows) + "\n\n" + _benchmarks_line(*pipelines)


def scaleout(bench: Source) -> str:
    doc = bench.data
    rows = doc["rows"]
    rates = _and([f"{r['frames_per_s']:.1f}" for r in rows])
    speedups = ", ".join(f"x{r['speedup']:.2f}" for r in rows[1:])
    return (f"`benchmarks/bench_scaleout.py` (detectors standing for remote GPUs, {doc['what_ran']['latency_ms']:g} ms "
            f"a pair): {rates} frames/s with {_and([str(r['detectors']) for r in rows])} detectors ({speedups}).\n\n"
            + _benchmarks_line(bench))


def hosts(bench: Source) -> str:
    runs = bench.data["runs"]
    cut = [run["hosts_link_cut"] for run in runs]
    router = [run["hosts_router_restart"] for run in runs]
    api = [run["hosts_api_partition"] for run in runs if "hosts_api_partition" in run]  # a later test's
    rows = [
        ["one detector host's link cut: its token gone at the camera host",
         _range([c["token_gone_s"] for c in cut]) + " after the cut"],
        ["the last frame lost to the cut host (it held them unacknowledged)",
         _range([c["last_frame_lost_s"] for c in cut]) + " after the cut, "
         + _range([c["frames_lost"] for c in cut], "{:d}", " frames") + " lost"
         if any(c["frames_lost"] for c in cut) else "none lost"],
        ["the link restored: frames to that host again", _range([c["rejoined_s"] for c in cut]) + " later"],
        ["the CPU host's router `kill -9`ed: listening again (0.5 s backoff, then a process start)",
         _range([r["router_back_s"] for r in router]) + " after the kill"],
        ["tracks at the API host again", _range([r["tracks_after_listening_s"] for r in router])
         + " after it listened"],
    ]
    if api:
        rows.append([f"the API host cut off for {_range([a['partition_s'] for a in api], '{:.0f}')}: every TracksMsg "
                     "published meanwhile in its history, none twice",
                     _range([a["complete_after_heal_s"] for a in api]) + " after the link returned ("
                     + _range([a["with_tracks"] for a in api], "{:d}", " messages") + ")"])
    table = markdown_table(["event", f"measured ({len(runs)} run{'s' if len(runs) > 1 else ''})"], rows)
    return table + "\n\n" + _benchmarks_line(bench)


RECOVERY_STAGES = ("tracker", "api", "detector", "triangulator", "camera")  # the test's order


def _survived(stage: str, runs: list[dict]) -> str:
    if stage == "tracker":
        return "; ".join(f"{r['ids'][1]} of {r['ids'][0]}" for r in runs) + " confirmed ids kept"
    if stage == "api":
        counts = "; ".join(f"{r['window'][1]} of {r['window'][0]}" for r in runs)
        return f"every TracksMsg of the outage ({counts}), no duplicate row"
    if stage == "detector":
        lost = "; ".join(str(r["lost_with_worker"]) for r in runs)
        return f"its in-flight frames ({lost}) announced `worker_lost`, none tracked"
    return "new seqs above every stored one" if stage == "camera" else "-"


def recovery(bench: Source) -> str:
    """The test's figures per stage, as ranges over its runs; what survived is what the test asserts."""
    all_runs = [run["recovery"] for run in bench.data["runs"]]
    rss = any("standby_rss_mb" in r for run in all_runs for r in run.values())
    header = ["stage killed", "no process for", "start-up", "tracks again after the kill", "after its ready line",
              *(["standby RSS"] if rss else []), "what survived"]
    rows, quick = [], []
    for stage in RECOVERY_STAGES:
        runs = [run[stage] for run in all_runs]
        name = label = {"api": "API"}.get(stage, stage)
        if runs[0].get("freeze_s"):
            label += f" (stopped {runs[0]['freeze_s']:g} s, then killed)"
        ready = [r for r in runs if r["startup_s"] is not None]
        rows.append([label, _range([r["down_s"] for r in runs]),
                     _range([r["startup_s"] for r in ready], "{:.1f}") if ready else "-",
                     _range([r["recovery_s"] for r in runs], "{:.1f}"),
                     _range([r["after_start_s"] - r["startup_s"] for r in ready], "{:.1f}") if ready else "-",
                     *([_range([r["standby_rss_mb"] for r in runs], "{:.0f}", " MB")] if rss else []),
                     _survived(stage, runs)])
        if max(r["recovery_s"] for r in runs) <= 2.0:
            quick.append(name)
    return (markdown_table(header, rows) + "\n\nTracks again within 2 s of the kill (the issue's aim): "
            f"{_and(quick) if quick else 'no stage'}.\n\n" + _benchmarks_line(bench))


def soak_sentence(bench: Source) -> str:
    doc = bench.data
    ran, services = doc["what_ran"], doc["services"]
    restarts = sum(s["restarts"] for s in services)
    return (f"{ran['minutes']:g} min at {ran['fps']} fps with {ran['drones']} drones, backend {ran['backend']}, "
            f"after {ran['warmup_s']:g} s of warm-up ([results/soak.md](../results/soak.md)): resident memory grew "
            f"{_range([s['growth_pct'] for s in services], '{:.1f}', ' %')} per service, {restarts} restarts; "
            f"{_thousands(doc['messages_in_history'])} of {_thousands(doc['messages_seen'])} TracksMsg and "
            f"{_thousands(doc['rows_expected'] - doc['rows_missing'])} of {_thousands(doc['rows_expected'])} rows "
            "in the history.\n\n" + _benchmarks_line(bench))


def soak_table(bench: Source) -> str:
    doc = bench.data
    rows = [[s["service"], f"{s['rss_start_mb']:.1f}", f"{s['rss_end_mb']:.1f}", f"{s['growth_pct']:+.1f} %",
             str(s["restarts"])] for s in doc["services"]]
    header = ["service", "RSS after warm-up MB", "RSS at the end MB", "growth", "restarts"]
    return (markdown_table(header, rows) + f"\n\nTracksMsg with tracks seen by a client: {doc['messages_seen']}; in "
            f"the history: {doc['messages_in_history']}; rows expected {doc['rows_expected']}, missing "
            f"{doc['rows_missing']}.\n\n" + _benchmarks_line(bench))


# --- the registry ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Section:
    name: str  # what --check names
    doc: str  # the document, relative to the repository root
    render: Callable[..., str]  # one Source per file of ``sources``, in order -> the section's text
    sources: tuple[str, ...]  # the results files it reads, relative to the repository root
    markers: tuple[str, str] | None  # (begin, end) in ``doc``; None: the section is the whole document

    def span(self, text: str) -> tuple[int, int]:
        """Where this section's text starts and ends in ``text``, a version of its document."""
        return between(text, *self.markers) if self.markers else (0, len(text))

    def body(self, text: str) -> str:
        start, stop = self.span(text)
        return text[start:stop]

    def put(self, text: str, body: str) -> str:
        """``text`` with this section's text replaced by ``body``."""
        return replace_between(text, *self.markers, body) if self.markers else body.rstrip() + "\n"

    def rendered(self, root: Path = ROOT) -> str:
        """What the section should say, from its results files under ``root``."""
        return self.render(*(Source(rel, json.loads((root / rel).read_text())) for rel in self.sources))


def _table(name: str, doc: str, render: Callable[..., str], *sources: str) -> Section:
    return Section(name, doc, render, sources, table_markers(name))


def run_json(run: str) -> str:
    """An evaluation run's results.json ("": the full run of every experiment, ``results/`` itself)."""
    return f"results/{run}/results.json" if run else "results/results.json"


def _run_section(run: str) -> Section:
    """A run's results.md, written by ``run`` and ``report`` beside its results.json."""
    return Section(f"results:{run}" if run else "results", run_json(run).replace(".json", ".md"), run_tables,
                   (run_json(run),), None)


def speed(name: str) -> str:
    return f"results/speed/{name}.json"


# The docs site's pages (mkdocs.yml) that hold generated tables, and the training pipeline's README.
RESULTS, DETECTOR, DEPLOYMENT = "docs/results.md", "docs/detector.md", "docs/deployment.md"
TRAINING = "training/README.md"
DETECTOR_JSON, MONOCULAR_JSON, SOAK_JSON = "results/detector.json", "results/monocular.json", "results/soak.json"
# The four-class candidate (training/checkpoints/ft4/drone_yolo6s_4class.onnx), scored on every kind.
FOUR_CLASS_JSON = "results/detector_four_class.json"
DETECTOR_MODEL_JSONS = (speed("detector_model"), speed("detector_model_int8"))
# The runs of docs/evaluation.md, each with its results.md: the full run (the float model, the
# files' seed), 5 seeds of each detector, 20 held-out seeds (--first-seed 200), the randomised
# family (its tuning-free seed 1 and the held-out seed 7) and the dense swarms.
RUNS = ("", "seeds", "classical", "int8", "heldout_int8", "heldout_classical", "family", "family_classical",
        "family_s7", "family_s7_classical", "dense", "dense_classical")

SECTIONS = (
    _table("accuracy", RESULTS, accuracy, run_json("seeds"), run_json("classical")),
    _table("accuracy-seed7", RESULTS, accuracy_seed7, run_json(""), run_json("classical")),
    _table("peers", RESULTS, peers, *map(run_json, ("seeds", "int8", "classical", "dense", "dense_classical"))),
    _table("peers-heldout", RESULTS, partial(peers, wins=True), run_json("heldout_int8"),
           run_json("heldout_classical")),
    _table("speed-pipeline", RESULTS, speed_pipeline, speed("pipeline")),
    # The demo's configuration and what it replaced, one after the other (make results-speed's pipeline parts).
    _table("speed-workers", RESULTS, speed_workers,
           *map(speed, ("pipeline", "pipeline_1_worker", "pipeline_1_worker_serial"))),
    _table("speed-stereo-mode", RESULTS, speed_stereo_mode, speed("stereo_mode")),
    _table("speed-tracker", RESULTS, speed_tracker, speed("tracker")),
    _table("speed-precision", RESULTS, speed_precision, speed("pipeline"), speed("pipeline_float")),
    _table("detector", DETECTOR, detector, DETECTOR_JSON),
    _table("detector-int8", DETECTOR, detector, "results/detector_int8.json"),
    _table("detector-speed", DETECTOR, detector_model_speed, *DETECTOR_MODEL_JSONS),
    _table("hosts", DEPLOYMENT, hosts, "results/hosts.json"),
    _table("scaleout", DEPLOYMENT, scaleout, "results/scaleout.json"),
    _table("recovery", DEPLOYMENT, recovery, "results/recovery.json"),
    _table("soak-summary", DEPLOYMENT, soak_sentence, SOAK_JSON),
    _table("training-detector", TRAINING, partial(detector, training=True), DETECTOR_JSON),
    _table("training-detector-videos", TRAINING, training_detector_videos, DETECTOR_JSON),
    _table("training-detector-four", TRAINING, partial(detector, training=True), FOUR_CLASS_JSON),
    _table("training-detector-four-classes", TRAINING, detector_classes, FOUR_CLASS_JSON),
    _table("training-detector-four-videos", TRAINING, training_detector_videos, FOUR_CLASS_JSON),
    _table("training-detector-four-compared", TRAINING, detector_comparison, DETECTOR_JSON, FOUR_CLASS_JSON,
           "results/detector_drone_only_4kinds.json", "results/detector_drone_only_4kinds_picked.json"),
    _table("training-detector-speed", TRAINING, detector_model_speed, *DETECTOR_MODEL_JSONS),
    *(_table(f"monocular-{i}", "results/monocular.md", partial(monocular, i), MONOCULAR_JSON) for i in range(3)),
    _table("soak", "results/soak.md", soak_table, SOAK_JSON),
    *map(_run_section, RUNS),
)


def section(name: str) -> Section:
    return next(s for s in SECTIONS if s.name == name)


# --- checking and writing ------------------------------------------------------------------------------------------

def render_documents(root: Path = ROOT, names: list[str] | None = None) -> dict[str, tuple[str, str, list[str]]]:
    """{document: (text now, text as it should be, sections that differ)}."""
    out: dict[str, tuple[str, str, list[str]]] = {}
    for s in SECTIONS:
        if names and s.name not in names:
            continue
        path = root / s.doc
        now, want, stale = out.get(s.doc) or ((path.read_text() if path.exists() else ""),) * 2 + ([],)
        try:
            new = s.put(want, s.rendered(root))
            differs = s.body(now) != s.body(new)
        except ValueError as exc:
            raise ValueError(f"{s.doc}, section {s.name}: {exc}") from None
        out[s.doc] = (now, new, stale + [s.name] if differs else stale)
    return out


def stale_sections(root: Path = ROOT) -> list[str]:
    """'document: section' of every section that differs from what its results files give."""
    return [f"{doc}: {name}" for doc, (_, _, stale) in render_documents(root).items() for name in stale]


def write_documents(root: Path = ROOT, names: list[str] | None = None) -> list[str]:
    written = []
    for doc, (now, new, stale) in render_documents(root, names).items():
        if new != now:
            (root / doc).write_text(new)
            written += [f"{doc}: {name}" for name in stale]
    return written


def main(check: bool, sections: list[str] | None = None, root: Path = ROOT) -> int:
    if check:
        stale = stale_sections(root)
        if stale:
            print("tables out of date (run `python -m swarmtrack_eval doctables`):\n  " + "\n  ".join(stale),
                  file=sys.stderr)
            return 1
        print(f"{len(SECTIONS)} tables are current")
        return 0
    for line in write_documents(root, sections) or ["every table was current"]:
        print(line)
    return 0
