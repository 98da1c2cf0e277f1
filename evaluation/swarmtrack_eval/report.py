"""Tables from a results document (the dict ``run.run_experiments`` returns, saved as results.json).

Everything here reads only that document, so tables and plots can be rebuilt from a saved
results.json without running the pipeline again (``python -m swarmtrack_eval report``).
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from pathlib import Path

from .experiments import PEER_SCENARIOS

# The paper's figures (section 4.5): mean 3D error and its sigma, in metres.
PAPER_TRACKING = {10: (0.068, 0.025), 20: (0.097, 0.02), 30: (1.376, 0.659)}
BUS = "ours (bus)"
DOCS_BEGIN, DOCS_END = "<!-- results:begin -->", "<!-- results:end -->"

CSV_FIELDS = ("experiment", "value", "label", "scenario", "run", "tracker", "frames_scored", "mean_error_m",
              "std_error_m", "detection_rate", "false_tracks_per_frame", "mota", "motp_m", "idf1", "hota", "deta",
              "assa", "id_switches", "fragmentations", "false_positives", "misses", "ms_per_frame",
              "ms_per_frame_p95", "depth_floor_m", "nominal_depth_floor_m", "disparity_sigma_px", "frames_sent",
              "frames_detected", "realtime_factor")


def scored_points(results: dict, exp_name: str) -> list[tuple[dict, dict]]:
    """(point, run) of an experiment, leaving out points whose run failed."""
    return [(p, results["runs"][p["run"]]) for p in results["experiments"][exp_name]["points"]
            if p["run"] in results["runs"]]


def tracker_rows(run: dict) -> list[tuple[str, dict]]:
    """(name, score) for our bus tracks then every in-process tracker of one run."""
    return [(BUS, run["bus"])] + list(run["trackers"].items())


def csv_rows(results: dict) -> list[dict]:
    rows = []
    for exp_name in results["experiments"]:
        for point, run in scored_points(results, exp_name):
            for tracker, score in tracker_rows(run):
                mot = score["mot"]
                rows.append({
                    "experiment": exp_name, "value": point["value"], "label": point["label"],
                    "scenario": point["scenario"], "run": point["run"], "tracker": tracker,
                    "frames_scored": score["frames"], "mean_error_m": score["mean_error_m"],
                    "std_error_m": score["std_error_m"], "detection_rate": score["detection_rate"],
                    "false_tracks_per_frame": score["false_tracks_per_frame"], "mota": mot["mota"],
                    "motp_m": mot["motp"], "idf1": mot["idf1"], "hota": mot["hota"], "deta": mot["deta"],
                    "assa": mot["assa"], "id_switches": mot["id_switches"], "fragmentations": mot["fragmentations"],
                    "false_positives": mot["false_positives"], "misses": mot["misses"],
                    "ms_per_frame": score["ms_per_frame"], "ms_per_frame_p95": score["ms_per_frame_p95"],
                    "depth_floor_m": run["floor"]["depth_sigma_m"],
                    "nominal_depth_floor_m": run["floor"]["nominal_depth_sigma_m"],
                    "disparity_sigma_px": run["floor"]["disparity_sigma_px"], "frames_sent": run["frames_sent"],
                    "frames_detected": run["frames_detected"], "realtime_factor": run["realtime_factor"],
                })
    return rows


def write_csv(results: dict, path: Path) -> None:
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_FIELDS)
        writer.writeheader()
        for row in csv_rows(results):
            writer.writerow({k: _round(v) for k, v in row.items()})


def write_json(results: dict, path: Path) -> None:
    """Strict JSON: NaN (a metric with nothing to average) becomes null; number lists stay on one line."""
    text = json.dumps(_finite(results), indent=1, allow_nan=False)
    text = re.sub(r"\[\s+([-0-9.,eE\snul]+?)\s+\]", lambda m: "[" + re.sub(r"\s+", "", m.group(1)) + "]", text)
    path.write_text(text + "\n")


def _finite(value):
    if isinstance(value, float):
        return round(value, 5) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _round(value):
    return round(value, 5) if isinstance(value, float) else value


def _cm(value) -> str:
    return "-" if value is None or value != value else f"{value * 100:.1f}"


def _f(value, digits: int = 3) -> str:
    return "-" if value is None or value != value else f"{value:.{digits}f}"


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def paper_table(results: dict) -> str | None:
    if "tracking" not in results["experiments"]:
        return None
    rows = []
    for point, run in scored_points(results, "tracking"):
        n = int(point["value"])
        bus, floor = run["bus"], run["floor"]
        paper = PAPER_TRACKING.get(n, (None, None))
        rows.append([str(n), _cm(paper[0]), _cm(paper[1]), _cm(bus["mean_error_m"]), _cm(bus["std_error_m"]),
                     _f(bus["detection_rate"]), _f(bus["mot"]["mota"]), _f(bus["mot"]["idf1"]),
                     _f(bus["mot"]["hota"]), _cm(floor["depth_sigma_m"])])
    return _table(["drones", "paper mean (cm)", "paper sigma (cm)", "ours mean (cm)", "ours std (cm)",
                   "detection rate", "MOTA", "IDF1", "HOTA", "depth noise floor (cm)"], rows)


def sweep_table(results: dict, exp_name: str) -> str:
    exp = results["experiments"][exp_name]
    rows = []
    for point, run in scored_points(results, exp_name):
        bus, mot, floor = run["bus"], run["bus"]["mot"], run["floor"]
        dropped = run["frames_sent"] - run["frames_detected"]
        rows.append([point["label"], f"{_cm(bus['mean_error_m'])} ± {_cm(bus['std_error_m'])}",
                     _f(bus["detection_rate"]), _f(mot["mota"]), _cm(mot["motp"]), _f(mot["idf1"]),
                     str(mot["id_switches"]), str(mot["fragmentations"]), _f(mot["hota"]),
                     f"{_cm(floor['depth_sigma_m'])} ({_f(floor['disparity_sigma_px'], 2)} px)",
                     _cm(floor["nominal_depth_sigma_m"]), str(dropped)])
    return _table([exp["x_label"], "3D error mean ± std (cm)", "detection rate", "MOTA", "MOTP (cm)", "IDF1",
                   "ID sw.", "frag.", "HOTA", "floor, measured sigma_d (cm)", "floor, nominal (cm)",
                   "frames dropped"], rows)


def peers_table(results: dict, run_name: str) -> str:
    run = results["runs"][run_name]
    rows = []
    for tracker, score in tracker_rows(run):
        mot = score["mot"]
        cost = "-" if score["ms_per_frame"] is None else f"{score['ms_per_frame']:.2f}"
        rows.append([tracker, f"{_cm(score['mean_error_m'])} ± {_cm(score['std_error_m'])}",
                     _f(score["detection_rate"]), _f(mot["mota"]), _cm(mot["motp"]), _f(mot["idf1"]),
                     str(mot["id_switches"]), str(mot["fragmentations"]), _f(mot["hota"]), _f(mot["deta"]),
                     _f(mot["assa"]), cost])
    return _table(["tracker", "3D error (cm)", "detection rate", "MOTA", "MOTP (cm)", "IDF1", "ID sw.", "frag.",
                   "HOTA", "DetA", "AssA", "ms/frame"], rows)


def markdown(results: dict) -> str:
    meta = results["meta"]
    out = io.StringIO()
    out.write(f"Run {meta['created']} on {meta['machine']} (python {meta['python']}): {meta['frames_per_run']} "
              f"frames per scenario at speed {meta['speed']}, gate {meta['gate_m']} m, first "
              f"{meta['warmup_frames']} tracked frames skipped, {meta['wall_s']:.0f} s in all"
              f"{' (quick form)' if meta['quick'] else ''}.\n")
    for name, why in results.get("failed", {}).items():
        out.write(f"Run {name} FAILED and is left out: {why.splitlines()[0][:300]}\n")
    if meta["skipped_peers"]:
        out.write("Peers left out: " + ", ".join(f"{k} ({v})" for k, v in meta["skipped_peers"].items()) + ".\n")
    paper = paper_table(results)
    if paper:
        out.write("\n### Paper vs ours: tracking 10, 20 and 30 drones\n\n" + paper + "\n")
    for exp_name, exp in results["experiments"].items():
        out.write(f"\n### {exp['title']}\n\n" + sweep_table(results, exp_name) + "\n")
    peer_runs = [r for r in PEER_SCENARIOS if r in results["runs"] and results["runs"][r]["trackers"]]
    for run_name in peer_runs:
        out.write(f"\n### Trackers side by side: {run_name}\n\n" + peers_table(results, run_name) + "\n")
    return out.getvalue()


def update_docs(path: Path, text: str) -> None:
    """Replace the text between the results markers of a Markdown file (appended if absent)."""
    doc = path.read_text() if path.exists() else ""
    block = f"{DOCS_BEGIN}\n{text.rstrip()}\n{DOCS_END}"
    if DOCS_BEGIN in doc and DOCS_END in doc:
        head, rest = doc.split(DOCS_BEGIN, 1)
        doc = head + block + rest.split(DOCS_END, 1)[1]
    else:
        doc = doc + ("\n" if doc and not doc.endswith("\n") else "") + block + "\n"
    path.write_text(doc)
