"""The documents' tables, written from the committed results files (``python -m swarmtrack_eval doctables``).

Every table of README.md, docs/evaluation.md, training/README.md and results/monocular.md that
reports a measurement sits between ``<!-- table:NAME:begin -->`` and ``<!-- table:NAME:end -->``
(docs/evaluation.md's runs: ``<!-- results:NAME:begin/end -->``, written by :mod:`.report`), and is
exactly what this module renders from a results file, with the file, its date and its machine in
the line under it. ``--check`` writes nothing and fails, naming the section, where a document
differs (``tests/evaluation/test_doc_tables.py`` runs it).

The sources: results/results.json, results/seeds/results.json and results/classical/results.json
(``python -m swarmtrack_eval run``), results/detector.json (``python -m swarmtrack_train.score``) and
results/monocular.json (``benchmarks/bench_monocular.py --json``). The paper's figures are the
constants of ``report.PAPER_TRACKING``.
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
            rows.append([str(n), "classical", *_accuracy_cells(theirs[n][:1])])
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


# --- detector: README and training/README.md ----------------------------------------------------------------------

DETECTOR_JSON = "results/detector.json"


def _detector_source(det: dict) -> str:
    env = det["environment"]
    return _source_line(f"`{DETECTOR_JSON}` ({env['date']}, {env['machine']}, python {env['python']}, "
                        f"onnxruntime {env['onnxruntime']}, numpy {env['numpy']}, opencv {env['opencv']}; "
                        f"model sha256 {env['model_sha256'][:12]}...)")


def _detector_sets(det: dict) -> list[tuple[str, dict, bool]]:
    """(label, metrics, real) of every scored set: the test half, the calibration half, the synthetic ones."""
    out = []
    for split, name in (("test", "real, test half"), ("calibration", "real, calibration half")):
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


def readme_detector(root: Path) -> str:
    det = _load(root, DETECTOR_JSON)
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
    return report._table(header, rows) + "\n\n" + _detector_source(det)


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


# --- docs/evaluation.md: the runs' sections, written by report.markdown ------------------------------------------

def results_section(rel: str) -> Callable[[Path], str]:
    def render(root: Path) -> str:
        return report.markdown(_load(root, rel)).rstrip()
    return render


SECTIONS = (
    Section("readme-accuracy", "README.md", *table_markers("readme-accuracy"), readme_accuracy),
    Section("readme-accuracy-seed7", "README.md", *table_markers("readme-accuracy-seed7"), readme_accuracy_seed7),
    Section("readme-detector", "README.md", *table_markers("readme-detector"), readme_detector),
    Section("training-detector", "training/README.md", *table_markers("training-detector"), training_detector),
    Section("training-detector-videos", "training/README.md", *table_markers("training-detector-videos"),
            training_detector_videos),
    Section("results", "docs/evaluation.md", *report.docs_markers(""), results_section(FULL_JSON)),
    Section("results:seeds", "docs/evaluation.md", *report.docs_markers("seeds"), results_section(SEEDS_JSON)),
    Section("results:classical", "docs/evaluation.md", *report.docs_markers("classical"),
            results_section(CLASSICAL_JSON)),
    *(Section(f"monocular-{i}", "results/monocular.md", *table_markers(f"monocular-{i}"), monocular_table(i))
      for i in range(3)),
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
