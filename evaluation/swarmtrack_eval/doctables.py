"""The documents' tables, written from the committed results files (``python -m swarmtrack_eval doctables``).

Every table of README.md, docs/evaluation.md, training/README.md, results/monocular.md and
results/soak.md that reports a measurement, and every sentence that quotes one, sits between
``<!-- table:NAME:begin -->`` and ``<!-- table:NAME:end -->`` (docs/evaluation.md's runs:
``<!-- results:NAME:begin/end -->``, written by :mod:`.report`), and is exactly what this module
renders from a results file, with the file, its date and its machine in the line under it.
``--check`` writes nothing and fails, naming the section, where a document differs
(``tests/evaluation/test_doc_tables.py`` runs it).

The sources: results/results.json, results/seeds/results.json and results/classical/results.json
(``python -m swarmtrack_eval run``), results/detector.json (``python -m swarmtrack_train.score``),
results/monocular.json (``benchmarks/bench_monocular.py --json``), and the speed, scale-out,
recovery, hosts and soak files (results/speed/*.json, results/{scaleout,recovery,hosts,soak}.json:
``make results-speed``, benchmarks/run_results.py, which names the command behind each). The
paper's figures are the constants of ``report.PAPER_TRACKING``.
"""

from __future__ import annotations

import json
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from . import report

ROOT = Path(__file__).resolve().parents[2]
GENERATOR = "`python -m swarmtrack_eval doctables`"

# results/detector.json's synthetic sets, as the documents name them.
SYNTHETIC_LABELS = {
    "synthetic_val": "synthetic, another seed",
    "synthetic_9m": "synthetic, rig 9 m away",
    "synthetic_30drones": "synthetic, 30 drones",
    "synthetic_30drones_9m": "synthetic, 30 drones at 9 m",
}


@dataclass(frozen=True)
class Section:
    name: str  # what --check names
    doc: str  # the document, relative to the repository root
    begin: str
    end: str
    render: Callable[[Path], str]  # repository root -> the text between the markers
    sources: tuple[str, ...] = ()  # the results files it reads, relative to the repository root


def table_markers(name: str) -> tuple[str, str]:
    return f"<!-- table:{name}:begin -->", f"<!-- table:{name}:end -->"


def _load(root: Path, rel: str) -> dict:
    return json.loads((root / rel).read_text())


def _run_source(rel: str, meta: dict) -> str:
    versions = ", ".join(f"{k} {v}" for k, v in meta.get("versions", {}).items() if k in ("numpy", "eclipse-zenoh"))
    return f"`{rel}` ({meta['created']}, {meta['machine']}, python {meta['python']}, {versions})"


def _source_line(*sources: str, extra: str = "") -> str:
    return f"_Written by {GENERATOR} from {' and '.join(sources)}{extra}._"


def _thousands(n) -> str:
    return f"{n:,}"


# --- README: accuracy -------------------------------------------------------------------------------------------

SEEDS_JSON, CLASSICAL_JSON, FULL_JSON = ("results/seeds/results.json", "results/classical/results.json",
                                         "results/results.json")
INT8_JSON = "results/int8/results.json"
FAMILY_JSON, FAMILY_CLASSICAL_JSON = "results/family/results.json", "results/family_classical/results.json"
# A held-out family seed (7), run once after the settings were chosen.
FAMILY_S7_JSON, FAMILY_S7_CLASSICAL_JSON = "results/family_s7/results.json", "results/family_s7_classical/results.json"
DENSE_JSON, DENSE_CLASSICAL_JSON = "results/dense/results.json", "results/dense_classical/results.json"


def _accuracy_cells(runs: list[dict]) -> list[str]:
    bus = [run["bus"] for run in runs]
    std = statistics.fmean(b["std_error_m"] for b in bus)
    error = f"{report._pm([b['mean_error_m'] for b in bus], report._cm)} cm ({report._cm(std)})"
    tracked = report._pm([b["detection_rate"] for b in bus], lambda v: f"{v * 100:.1f}") + " %"
    return [error, tracked, *(report._pm([b["mot"][k] for b in bus]) for k in ("mota", "idf1", "hota"))]


def readme_accuracy(root: Path) -> str:
    seeds, classical = _load(root, SEEDS_JSON), _load(root, CLASSICAL_JSON)
    ours = {int(p["value"]): runs for p, runs in report.scored_point_runs(seeds, "tracking")}
    theirs = {int(p["value"]): runs for p, runs in report.scored_point_runs(classical, "tracking")}
    rows = []
    for n in sorted(set(report.PAPER_TRACKING) | set(ours) | set(theirs)):
        if n in report.PAPER_TRACKING:
            mean, sigma = report.PAPER_TRACKING[n]
            rows.append([str(n), "paper", f"{report._cm(mean)} cm ({report._cm(sigma)})", "-", "-", "-", "-"])
        if n in ours:
            rows.append([str(n), f"ONNX, {len(ours[n])} seeds", *_accuracy_cells(ours[n])])
        if n in theirs:
            rows.append([str(n), f"classical, {len(theirs[n])} seed{'s' if len(theirs[n]) > 1 else ''}",
                         *_accuracy_cells(theirs[n])])
    table = report._table(["drones", "detector", "mean 3D error (std)", "drones tracked", "MOTA", "IDF1", "HOTA"],
                          rows)
    return table + "\n\n" + _source_line(_run_source(SEEDS_JSON, seeds["meta"]),
                                         _run_source(CLASSICAL_JSON, classical["meta"]),
                                         extra="; paper: its section 4.5 (`report.PAPER_TRACKING`)")


def readme_accuracy_seed7(root: Path) -> str:
    """The full run's tracking and crisscross points (the scenario files' seed), ONNX and classical."""
    full, classical = _load(root, FULL_JSON), _load(root, CLASSICAL_JSON)
    rows = []
    for exp in ("tracking", "crisscross"):
        for label, doc in (("ONNX", full), ("classical", classical)):
            if exp not in doc["experiments"]:
                continue
            for point, runs in report.scored_point_runs(doc, exp):
                rows.append([point["label"], label, *_accuracy_cells(runs[:1])])
    table = report._table(["scenario", "detector", "mean 3D error (std)", "drones tracked", "MOTA", "IDF1", "HOTA"],
                          rows)
    return table + "\n\n" + _source_line(_run_source(FULL_JSON, full["meta"]),
                                         _run_source(CLASSICAL_JSON, classical["meta"]))


# The runs of the peers table: (results file, detector label).
PEER_RUNS = ((SEEDS_JSON, "ONNX float"), (INT8_JSON, "ONNX int8"), (CLASSICAL_JSON, "classical"),
             (DENSE_JSON, "ONNX int8"), (DENSE_CLASSICAL_JSON, "classical"))
# Held-out seeds (run --first-seed 200): the same scenarios, seeds no setting was chosen on.
HELDOUT_INT8_JSON, HELDOUT_CLASSICAL_JSON = "results/heldout_int8/results.json", "results/heldout_classical/results.json"
HELDOUT_RUNS = ((HELDOUT_INT8_JSON, "ONNX int8"), (HELDOUT_CLASSICAL_JSON, "classical"))
PEER_METRICS = (("mota", "MOTA", max), ("idf1", "IDF1", max), ("hota", "HOTA", max),
                ("id_switches", "ID switches", min))


def _peer_rows(docs: list[tuple[str, str, dict]], wins: bool = False) -> list[list[str]]:
    """A row per scenario and detector: ours (mean ± std over the seeds) against the best peer's
    mean on each metric; ``wins``: also in how many runs ours is at least as good as every peer."""
    rows = []
    for _, detector, doc in docs:
        for exp in doc["experiments"]:
            for point, runs in report.scored_point_runs(doc, exp):
                peers = sorted(set(runs[0]["trackers"]) - {"ours", "ours-confirmed"})
                cells, won = [], []
                for key, _, better in PEER_METRICS:
                    ours = [run["trackers"]["ours"]["mot"][key] for run in runs]
                    mean = {peer: statistics.fmean(run["trackers"][peer]["mot"][key] for run in runs)
                            for peer in peers}
                    best = better(mean, key=mean.get)
                    fmt = report._f if key != "id_switches" else (lambda v: f"{v:.1f}")
                    cells.append(f"{report._pm(ours, fmt)} ({best} {fmt(mean[best])})")
                    won.append(sum(better([mine, *(run["trackers"][p]["mot"][key] for p in peers)]) == mine
                                   for mine, run in zip(ours, runs)))
                if wins:
                    cells.append(" / ".join(map(str, won)))
                rows.append([point["label"] if exp in ("tracking", "crisscross") else exp, detector,
                             str(len(runs)), *cells])
    return rows


def _peers_table(root: Path, runs: tuple[tuple[str, str], ...], wins: bool = False) -> str:
    """The peers table of ``runs`` ((results file, detector label) each); ``wins``: with a last
    column of the runs where ours is at least as good as every peer, metric by metric."""
    docs = [(rel, detector, _load(root, rel)) for rel, detector in runs]
    header = ["scenario", "detector", "seeds", *(f"{label}: ours (best peer)" for _, label, _ in PEER_METRICS)]
    if wins:
        header.append("runs with ours >= every peer: MOTA / IDF1 / HOTA / switches")
    table = report._table(header, _peer_rows(docs, wins))
    return table + "\n\n" + _source_line(*(_run_source(rel, doc["meta"]) for rel, _, doc in docs))


def readme_peers(root: Path) -> str:
    """Ours against the best peer on each metric, per scenario and detector, over every seed
    (issue 12's goal): a cell is ours (mean ± std over the seeds), then the best peer's mean.
    Every experiment of each run, in its order."""
    return _peers_table(root, PEER_RUNS)


def readme_peers_heldout(root: Path) -> str:
    """The peers table on seeds that no setting was chosen on (``run --first-seed``), with how
    many runs ours is at least as good as every peer in, metric by metric."""
    return _peers_table(root, HELDOUT_RUNS, wins=True)


# --- detector: README and training/README.md ----------------------------------------------------------------------

DETECTOR_JSON, DETECTOR_INT8_JSON = "results/detector.json", "results/detector_int8.json"


def _detector_source(det: dict, rel: str = DETECTOR_JSON) -> str:
    env = det["environment"]
    return _source_line(f"`{rel}` ({env['date']}, {env['machine']}, python {env['python']}, "
                        f"onnxruntime {env['onnxruntime']}, numpy {env['numpy']}, opencv {env['opencv']}; "
                        f"model sha256 {env['model_sha256'][:12]}...)")


def _detector_sets(det: dict) -> list[tuple[str, dict, bool]]:
    """(label, metrics, real) of every scored set: the test half, the calibration half, the synthetic ones."""
    out = []
    for split, name in (("test", "real, test half"), ("calibration", "real, calibration half"),
                        ("all", "real, whole validation set (both halves)")):
        if split not in det["splits_metrics"]:
            continue
        m = det["splits_metrics"][split]
        label = (f"{name} ({m['drone_videos']} drone videos, {_thousands(m['images'])} frames, "
                 f"{_thousands(m['objects'])} drones; {m['bird_videos']} bird videos, {_thousands(m['bird_frames'])} "
                 "frames)" + (", threshold picked here" if split == "calibration" else ""))
        out.append((label, m, True))
    for key, m in det.get("synthetic", {}).items():
        label = f"{SYNTHETIC_LABELS.get(key, key)} ({_thousands(m['images'])} images, {_thousands(m['objects'])} drones)"
        out.append((label, m, False))
    return out


def _pr(m: dict, real: bool, split_test: bool) -> str:
    text = f"{m['precision_iou30']:.2f} / {m['recall_iou30']:.2f}"
    if real and split_test:
        text += f" ({m['precision_iou30_with_birds']:.2f} with the bird frames)"
    return text


def readme_detector(root: Path, rel: str = DETECTOR_JSON) -> str:
    det = _load(root, rel)
    rows = []
    for i, (label, m, real) in enumerate(_detector_sets(det)):
        cells = [label, f"{m['ap30']:.2f}", f"{m['ap50']:.2f}", _pr(m, real, i == 0),
                 f"{m['false_drones_per_bird_frame']:.3f}" if real else "-"]
        if i == 0:
            label, *rest = cells
            cells = [f"**{label.split(' (')[0]}** ({label.split(' (', 1)[1]}"] + [f"**{c}**" for c in rest]
        rows.append(cells)
    header = ["set", "AP@0.3", "AP@0.5", f"precision / recall at {det['threshold']}, IoU 0.3",
              "false drones per bird frame"]
    return report._table(header, rows) + "\n\n" + _detector_source(det, rel)


def readme_detector_int8(root: Path) -> str:
    return readme_detector(root, DETECTOR_INT8_JSON)


def training_detector(root: Path) -> str:
    det = _load(root, DETECTOR_JSON)
    rows = [[label, f"{m['ap30']:.2f}", f"{m['ap50']:.2f}", _pr(m, real, i == 0), f"{m['recall_iou50']:.2f}",
             f"{m['false_drones_per_bird_frame']:.3f}" if real else "-"]
            for i, (label, m, real) in enumerate(_detector_sets(det))]
    header = ["set", "AP@0.3", "AP@0.5", f"precision / recall @{det['threshold']}, IoU 0.3", "recall, IoU 0.5",
              "false drones / bird frame"]
    return report._table(header, rows) + "\n\n" + _detector_source(det)


def training_detector_videos(root: Path) -> str:
    det = _load(root, DETECTOR_JSON)
    rows = []
    for split in ("test", "calibration"):
        for kind in ("drone", "bird"):
            for v in (v for v in det["videos"] if v["split"] == split and v["kind"] == kind):
                if kind == "drone":
                    rows.append([v["video"], split, str(v["frames"]), str(v["objects"]), f"{v['ap30']:.2f}",
                                 f"{v['ap50']:.2f}", f"{v['precision_iou30']:.2f}", f"{v['recall_iou30']:.2f}", "-"])
                else:
                    rows.append([v["video"], split, str(v["frames"]), "-", "-", "-", "-", "-",
                                 f"{v['false_drones_per_frame']:.3f}"])
    header = ["video", "split", "frames", "drones", "AP@0.3", "AP@0.5", "precision", "recall", "false drones / frame"]
    return report._table(header, rows) + "\n\n" + _detector_source(det)


# --- monocular: results/monocular.md -----------------------------------------------------------------------------

MONOCULAR_JSON = "results/monocular.json"


def monocular_table(index: int) -> Callable[[Path], str]:
    def render(root: Path) -> str:
        run = _load(root, MONOCULAR_JSON)["runs"][index]
        versions = ", ".join(f"{k} {v}" for k, v in run["versions"].items())
        return (report._table(run["header"], run["rows"]) + "\n\n"
                + _source_line(f"`{MONOCULAR_JSON}` entry {index} ({run['date']}, {run['machine']}, {versions}; "
                               f"`{run['command']}`)"))
    return render


# --- speed, scale-out, recovery, hosts, soak: the benchmarks' --json files ---------------------------------------
# Each file holds "what_ran" (benchmarks/provenance.py) and the figures. A file transcribed from a
# script's pasted output of before --json existed says so ("transcribed_from"); `make results-speed`
# replaces it with the script's own.

PIPELINE_JSON = "results/speed/pipeline.json"
# The demo's configuration and what it replaced, one after the other (make results-speed's pipeline parts).
WORKERS_JSONS = (PIPELINE_JSON, "results/speed/pipeline_1_worker.json", "results/speed/pipeline_1_worker_serial.json")
STEREO_JSON, TRACKER_JSON = "results/speed/stereo_mode.json", "results/speed/tracker.json"
DETECTOR_MODEL_JSONS = ("results/speed/detector_model.json", "results/speed/detector_model_int8.json")
SCALEOUT_JSON, PIPELINE_FLOAT_JSON = "results/scaleout.json", "results/speed/pipeline_float.json"
RECOVERY_JSON, HOSTS_JSON, SOAK_JSON = "results/recovery.json", "results/hosts.json", "results/soak.json"
# what_ran's keys that every file has; the others are the script's own settings, printed in order.
_GENERAL = {"command", "date", "duration_s", "machine", "python", "versions", "transcribed_from", "note"}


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


def _ran(rel: str, doc: dict) -> str:
    """`file`: `command` (date, machine, versions; settings), for the line under a table."""
    ran = doc["what_ran"]
    versions = ", ".join(f"{k} {v}" for k, v in {"python": ran.get("python"), **ran.get("versions", {})}.items() if v)
    parts = [f"{ran['date']}, {_machine(ran['machine'])}", versions, ", ".join(_settings(ran)), ran.get("note")]
    text = f"`{rel}`, `{ran['command']}` ({'; '.join(p for p in parts if p)})"
    if ran.get("transcribed_from"):
        text += (f", transcribed from {ran['transcribed_from']} (what that output did not print is unrecorded; "
                 "`make results-speed` writes the script's own file)")
    return text


def _range(values, fmt: str = "{:.2f}", unit: str = " s") -> str:
    """'lo-hi unit' over runs ('v unit' when they agree)."""
    lo, hi = fmt.format(min(values)), fmt.format(max(values))
    return (lo if lo == hi else f"{lo}{' to ' if min(values) < 0 else '-'}{hi}") + unit


def _and(items: list[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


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


def readme_speed_pipeline(root: Path) -> str:
    doc = _load(root, PIPELINE_JSON)
    rows = [[str(r["drones"]), *_pipeline_cells(r)] for r in doc["rows"]]
    return report._table(doc["header"], rows) + "\n\n" + _source_line(_ran(PIPELINE_JSON, doc))


def readme_speed_workers(root: Path) -> str:
    docs = [_load(root, rel) for rel in WORKERS_JSONS]

    def workers(ran: dict) -> str:
        stereo = "overlapped" if ran.get("overlap_stereo", False) else "serial"
        return f"{ran.get('detectors', 1)}, stereo step {stereo}"

    # By drone count, the configurations side by side.
    rows = [[str(r["drones"]), workers(doc["what_ran"]), *_pipeline_cells(r)]
            for same_drones in zip(*(doc["rows"] for doc in docs)) for doc, r in zip(docs, same_drones)]
    header = [docs[0]["header"][0], "detector workers", *docs[0]["header"][1:]]
    return report._table(header, rows) + "\n\n" + _source_line(*(_ran(rel, d) for rel, d in zip(WORKERS_JSONS, docs)))


def readme_speed_stereo_mode(root: Path) -> str:
    doc = _load(root, STEREO_JSON)
    rows = [[r["backend"], str(r["drones"]), r["stereo_mode"], f"{r['wall_ms']:.1f} / {r['cpu_ms']:.1f}",
             f"{r['points_per_frame']:.1f}", f"{r['mean_error_m'] * 100:.1f} ({r['std_error_m'] * 100:.1f})",
             f"{r['tracked']:.1%}", f"{r['false_tracks_per_frame']:.2f}", str(r["track_ids"])] for r in doc["rows"]]
    header = ["backend", "drones", "stereo mode", "detect ms (wall / CPU)", "points / frame",
              "mean 3D error cm (std)", "drones tracked", "false tracks / frame", "track ids"]
    cpu = {(r["backend"], r["drones"], r["stereo_mode"]): r["cpu_ms"] for r in doc["rows"]}
    ratios = [cpu[(b, n, "left_only")] / cpu[(b, n, "both")] for b, n, mode in cpu
              if mode == "both" and (b, n, "left_only") in cpu]
    return (report._table(header, rows) + f"\n\nleft_only costs {_range(ratios, unit='')} of both's CPU time per "
            "pair.\n\n" + _source_line(_ran(STEREO_JSON, doc)))


def readme_speed_tracker(root: Path) -> str:
    doc = _load(root, TRACKER_JSON)
    by = {(r["targets"], r["tracker"].split()[0]): r for r in doc["rows"]}
    rows = []
    for n in sorted({t for t, _ in by}):
        ours, ref = by[(n, "Tracker3D")], by.get((n, "filterpy"))
        rows.append([_thousands(n), f"{ours['mean_ms']:.1f} ms ({ours['hz']:.0f} Hz)",
                     f"{ref['mean_ms']:.1f} ms" if ref else "-"])
    return (report._table(["targets", "batched tracker", "filterpy per track + dense assignment"], rows) + "\n\n"
            + _source_line(_ran(TRACKER_JSON, doc)))


def _model_ms(doc: dict, threads: int, batch: int) -> float:
    return next(r["median_ms"] for r in doc["rows"]
                if (r["threads"], r["batch"], r["width"], r["height"]) == (threads, batch, 800, 800))


def detector_model_speed(root: Path) -> str:
    """The float and the int8 model's forward pass, measured one after the other."""
    docs = {rel: _load(root, rel) for rel in DETECTOR_MODEL_JSONS}
    float_doc, int8_doc = docs.values()
    ort = float_doc["what_ran"].get("versions", {}).get("onnxruntime")
    cells = []
    for threads in (1, 2):
        f1, i1 = _model_ms(float_doc, threads, 1), _model_ms(int8_doc, threads, 1)
        f2, i2 = _model_ms(float_doc, threads, 2), _model_ms(int8_doc, threads, 2)
        cells.append(f"{threads} thread{'s' if threads > 1 else ''}: one frame {f1:.1f} ms float, {i1:.1f} ms int8 "
                     f"(x{f1 / i1:.2f}), a stereo pair {f2:.1f} / {i2:.1f} ms")
    return (f"One forward pass of the model at 800x800 on the CPU{f' (onnxruntime {ort})' if ort else ''}, median, "
            f"without pre- and post-processing: {'; '.join(cells)} (`benchmarks/bench_detector_model.py`, the two "
            "models one after the other; it also prints 640x512).\n\n"
            + _source_line(*(_ran(rel, d) for rel, d in docs.items())))


def readme_speed_precision(root: Path) -> str:
    """The whole pipeline with the int8 model (the CPU's default) and with the float model, one after the other."""
    docs = {rel: _load(root, rel) for rel in (PIPELINE_JSON, PIPELINE_FLOAT_JSON)}
    rows = [[str(r["drones"]), Path(doc["what_ran"]["model"]["path"]).name, *_pipeline_cells(r)]
            for doc in docs.values() for r in doc["rows"]]
    rows.sort(key=lambda row: (int(row[0]), row[1]))
    first, *rest = next(iter(docs.values()))["header"]
    header = [first, "model", *rest]
    return report._table(header, rows) + "\n\n" + _source_line(*(_ran(rel, d) for rel, d in docs.items()))


def readme_scaleout(root: Path) -> str:
    doc = _load(root, SCALEOUT_JSON)
    rows = doc["rows"]
    rates = _and([f"{r['frames_per_s']:.1f}" for r in rows])
    speedups = ", ".join(f"x{r['speedup']:.2f}" for r in rows[1:])
    return (f"`benchmarks/bench_scaleout.py` (detectors standing for remote GPUs, {doc['what_ran']['latency_ms']:g} ms "
            f"a pair): {rates} frames/s with {_and([str(r['detectors']) for r in rows])} detectors ({speedups}).\n\n"
            + _source_line(_ran(SCALEOUT_JSON, doc)))


def _pasted(doc: dict) -> str | None:
    """A file transcribed from a table pasted before its script wrote files carries that table (and the
    sentence under it) as it was."""
    if "table" not in doc:
        return None
    pasted = doc["table"]
    return report._table(pasted["header"], pasted["rows"]) + (f"\n\n{pasted['text']}" if pasted.get("text") else "")


def readme_hosts(root: Path) -> str:
    doc = _load(root, HOSTS_JSON)
    if pasted := _pasted(doc):
        return pasted + "\n\n" + _source_line(_ran(HOSTS_JSON, doc))
    runs = doc["runs"]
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
    table = report._table(["event", f"measured ({len(runs)} run{'s' if len(runs) > 1 else ''})"], rows)
    return table + "\n\n" + _source_line(_ran(HOSTS_JSON, doc))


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


def readme_recovery(root: Path) -> str:
    """The test's figures per stage, as ranges over its runs; what survived is what the test asserts."""
    doc = _load(root, RECOVERY_JSON)
    if pasted := _pasted(doc):
        return pasted + "\n\n" + _source_line(_ran(RECOVERY_JSON, doc))
    all_runs = [run["recovery"] for run in doc["runs"]]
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
    return (report._table(header, rows) + "\n\nTracks again within 2 s of the kill (the issue's aim): "
            f"{_and(quick) if quick else 'no stage'}.\n\n" + _source_line(_ran(RECOVERY_JSON, doc)))


def readme_soak(root: Path) -> str:
    doc = _load(root, SOAK_JSON)
    ran, services = doc["what_ran"], doc["services"]
    restarts = sum(s["restarts"] for s in services)
    return (f"{ran['minutes']:g} min at {ran['fps']} fps with {ran['drones']} drones, backend {ran['backend']}, "
            f"after {ran['warmup_s']:g} s of warm-up ([results/soak.md](results/soak.md)): resident memory grew "
            f"{_range([s['growth_pct'] for s in services], '{:.1f}', ' %')} per service, {restarts} restarts; "
            f"{_thousands(doc['messages_in_history'])} of {_thousands(doc['messages_seen'])} TracksMsg and "
            f"{_thousands(doc['rows_expected'] - doc['rows_missing'])} of {_thousands(doc['rows_expected'])} rows "
            "in the history.\n\n" + _source_line(_ran(SOAK_JSON, doc)))


def soak_table(root: Path) -> str:
    doc = _load(root, SOAK_JSON)
    rows = [[s["service"], f"{s['rss_start_mb']:.1f}", f"{s['rss_end_mb']:.1f}", f"{s['growth_pct']:+.1f} %",
             str(s["restarts"])] for s in doc["services"]]
    header = ["service", "RSS after warm-up MB", "RSS at the end MB", "growth", "restarts"]
    return (report._table(header, rows) + f"\n\nTracksMsg with tracks seen by a client: {doc['messages_seen']}; in "
            f"the history: {doc['messages_in_history']}; rows expected {doc['rows_expected']}, missing "
            f"{doc['rows_missing']}.\n\n" + _source_line(_ran(SOAK_JSON, doc)))


# --- docs/evaluation.md: the runs' sections, written by report.markdown ------------------------------------------

def results_section(rel: str) -> Callable[[Path], str]:
    def render(root: Path) -> str:
        return report.markdown(_load(root, rel)).rstrip()
    return render


def _table_section(name: str, doc: str, render: Callable[[Path], str], *sources: str) -> Section:
    return Section(name, doc, *table_markers(name), render, sources)


SECTIONS = (
    _table_section("readme-accuracy", "README.md", readme_accuracy, SEEDS_JSON, CLASSICAL_JSON),
    _table_section("readme-accuracy-seed7", "README.md", readme_accuracy_seed7, FULL_JSON, CLASSICAL_JSON),
    _table_section("readme-peers", "README.md", readme_peers, *(rel for rel, _ in PEER_RUNS)),
    _table_section("readme-peers-heldout", "README.md", readme_peers_heldout, *(rel for rel, _ in HELDOUT_RUNS)),
    _table_section("readme-speed-pipeline", "README.md", readme_speed_pipeline, PIPELINE_JSON),
    _table_section("readme-speed-workers", "README.md", readme_speed_workers, *WORKERS_JSONS),
    _table_section("readme-speed-stereo-mode", "README.md", readme_speed_stereo_mode, STEREO_JSON),
    _table_section("readme-speed-tracker", "README.md", readme_speed_tracker, TRACKER_JSON),
    _table_section("readme-speed-precision", "README.md", readme_speed_precision, PIPELINE_JSON, PIPELINE_FLOAT_JSON),
    _table_section("readme-detector", "README.md", readme_detector, DETECTOR_JSON),
    _table_section("readme-detector-int8", "README.md", readme_detector_int8, DETECTOR_INT8_JSON),
    _table_section("readme-detector-speed", "README.md", detector_model_speed, *DETECTOR_MODEL_JSONS),
    _table_section("readme-hosts", "README.md", readme_hosts, HOSTS_JSON),
    _table_section("readme-scaleout", "README.md", readme_scaleout, SCALEOUT_JSON),
    _table_section("readme-recovery", "README.md", readme_recovery, RECOVERY_JSON),
    _table_section("readme-soak", "README.md", readme_soak, SOAK_JSON),
    _table_section("training-detector", "training/README.md", training_detector, DETECTOR_JSON),
    _table_section("training-detector-videos", "training/README.md", training_detector_videos, DETECTOR_JSON),
    _table_section("training-detector-speed", "training/README.md", detector_model_speed, *DETECTOR_MODEL_JSONS),
    Section("results", "docs/evaluation.md", *report.docs_markers(""), results_section(FULL_JSON), (FULL_JSON,)),
    Section("results:seeds", "docs/evaluation.md", *report.docs_markers("seeds"), results_section(SEEDS_JSON),
            (SEEDS_JSON,)),
    Section("results:classical", "docs/evaluation.md", *report.docs_markers("classical"),
            results_section(CLASSICAL_JSON), (CLASSICAL_JSON,)),
    Section("results:int8", "docs/evaluation.md", *report.docs_markers("int8"), results_section(INT8_JSON),
            (INT8_JSON,)),
    Section("results:heldout_int8", "docs/evaluation.md", *report.docs_markers("heldout_int8"),
            results_section(HELDOUT_INT8_JSON), (HELDOUT_INT8_JSON,)),
    Section("results:heldout_classical", "docs/evaluation.md", *report.docs_markers("heldout_classical"),
            results_section(HELDOUT_CLASSICAL_JSON), (HELDOUT_CLASSICAL_JSON,)),
    Section("results:family", "docs/evaluation.md", *report.docs_markers("family"), results_section(FAMILY_JSON),
            (FAMILY_JSON,)),
    Section("results:family_classical", "docs/evaluation.md", *report.docs_markers("family_classical"),
            results_section(FAMILY_CLASSICAL_JSON), (FAMILY_CLASSICAL_JSON,)),
    Section("results:family_s7", "docs/evaluation.md", *report.docs_markers("family_s7"),
            results_section(FAMILY_S7_JSON), (FAMILY_S7_JSON,)),
    Section("results:family_s7_classical", "docs/evaluation.md", *report.docs_markers("family_s7_classical"),
            results_section(FAMILY_S7_CLASSICAL_JSON), (FAMILY_S7_CLASSICAL_JSON,)),
    Section("results:dense", "docs/evaluation.md", *report.docs_markers("dense"), results_section(DENSE_JSON),
            (DENSE_JSON,)),
    Section("results:dense_classical", "docs/evaluation.md", *report.docs_markers("dense_classical"),
            results_section(DENSE_CLASSICAL_JSON), (DENSE_CLASSICAL_JSON,)),
    *(_table_section(f"monocular-{i}", "results/monocular.md", monocular_table(i), MONOCULAR_JSON) for i in range(3)),
    _table_section("soak", "results/soak.md", soak_table, SOAK_JSON),
)


def replace_between(doc: str, begin: str, end: str, body: str) -> str:
    """``doc`` with the text between one pair of markers replaced by ``body`` (the markers must be there, once)."""
    if doc.count(begin) != 1 or doc.count(end) != 1 or doc.index(begin) > doc.index(end):
        raise ValueError(f"expected one {begin} ... {end}")
    head, rest = doc.split(begin, 1)
    return head + begin + "\n" + body.rstrip() + "\n" + end + rest.split(end, 1)[1]


def render_documents(root: Path = ROOT, names: list[str] | None = None) -> dict[str, tuple[str, str, list[str]]]:
    """{document: (text now, text as it should be, sections that differ)}."""
    out: dict[str, tuple[str, str, list[str]]] = {}
    for section in SECTIONS:
        if names and section.name not in names:
            continue
        now, want, stale = out.get(section.doc) or ((root / section.doc).read_text(),) * 2 + ([],)
        try:
            new = replace_between(want, section.begin, section.end, section.render(root))
        except ValueError as exc:
            raise ValueError(f"{section.doc}, section {section.name}: {exc}") from None
        if _between(now, section) != _between(new, section):
            stale = stale + [section.name]
        out[section.doc] = (now, new, stale)
    return out


def _between(doc: str, section: Section) -> str:
    return doc.split(section.begin, 1)[1].split(section.end, 1)[0]


def stale_sections(root: Path = ROOT) -> list[str]:
    """'document: section' of every table that differs from what its results file gives."""
    return [f"{doc}: {name}" for doc, (_, _, stale) in render_documents(root).items() for name in stale]


def write_documents(root: Path = ROOT, names: list[str] | None = None) -> list[str]:
    written = []
    for doc, (now, new, stale) in render_documents(root, names).items():
        if new != now:
            (root / doc).write_text(new)
            written += [f"{doc}: {name}" for name in stale]
    return written


def main(check: bool, sections: list[str] | None = None, root: Path = ROOT) -> int:
    import sys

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
