"""Tables from a results document (the dict ``run.run_experiments`` returns, saved as results.json).

Everything here reads only that document, so tables and plots can be rebuilt from a saved
results.json without running the pipeline again (``python -m swarmtrack_eval report``).

A point lists its runs, one per seed (``runs``; documents from before ``--seeds`` name only its
``run``). With several seeds a table cell is the mean over the seeds ± their standard deviation
(sample std), e.g. ``0.95 ± 0.01``; with one it is that run's value. The plots show each point's
first run (the scenario file's own seed).
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import statistics
from pathlib import Path

from .experiments import PEER_SCENARIOS

# The paper's figures (section 4.5): mean 3D error and its sigma, in metres.
PAPER_TRACKING = {10: (0.068, 0.025), 20: (0.097, 0.02), 30: (1.376, 0.659)}
BUS = "ours (bus)"

CSV_FIELDS = ("experiment", "value", "label", "scenario", "run", "seed", "tracker", "frames_scored", "mean_error_m",
              "std_error_m", "detection_rate", "false_tracks_per_frame", "mota", "motp_m", "idf1", "hota", "deta",
              "assa", "id_switches", "fragmentations", "false_positives", "misses", "ms_per_frame",
              "ms_per_frame_p95", "depth_floor_m", "nominal_depth_floor_m", "disparity_sigma_px", "frames_sent",
              "frames_detected", "realtime_factor")


def run_names(point: dict) -> list[str]:
    """The runs of one point, one per seed (the first with the scenario file's own seed)."""
    return list(point.get("runs") or [point["run"]])


def scored_point_runs(results: dict, exp_name: str) -> list[tuple[dict, list[dict]]]:
    """(point, its runs that did not fail) of an experiment, leaving out points with none."""
    out = []
    for point in results["experiments"][exp_name]["points"]:
        runs = [results["runs"][name] for name in run_names(point) if name in results["runs"]]
        if runs:
            out.append((point, runs))
    return out


def scored_points(results: dict, exp_name: str) -> list[tuple[dict, dict]]:
    """(point, first run) of an experiment, leaving out points whose runs all failed (the plots)."""
    return [(point, runs[0]) for point, runs in scored_point_runs(results, exp_name)]


def peer_runs(results: dict) -> list[str]:
    """The runs whose peers are compared side by side (documents before ``--scenario``: PEER_SCENARIOS)."""
    names = results["meta"].get("peer_scenarios", PEER_SCENARIOS)
    return [r for r in names if r in results["runs"] and results["runs"][r]["trackers"]]


def seed_runs(results: dict, run_name: str) -> list[dict]:
    """Every seed's run of the scenario that ``run_name`` (its first run) belongs to."""
    for exp in results["experiments"].values():
        for point in exp["points"]:
            names = run_names(point)
            if names[0] == run_name:
                return [results["runs"][n] for n in names if n in results["runs"]]
    return [results["runs"][run_name]]


def tracker_rows(run: dict) -> list[tuple[str, dict]]:
    """(name, score) for our bus tracks then every in-process tracker of one run."""
    return [(BUS, run["bus"])] + list(run["trackers"].items())


def csv_rows(results: dict) -> list[dict]:
    rows = []
    for exp_name in results["experiments"]:
        for point, name, run in ((p, n, results["runs"][n]) for p, _ in scored_point_runs(results, exp_name)
                                 for n in run_names(p) if n in results["runs"]):
            for tracker, score in tracker_rows(run):
                mot = score["mot"]
                rows.append({
                    "experiment": exp_name, "value": point["value"], "label": point["label"],
                    "scenario": point["scenario"], "run": name, "seed": run.get("seed"), "tracker": tracker,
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


def in_cm(value) -> str:
    """Metres as centimetres to 0.1 ("-" for no value)."""
    return "-" if value is None or value != value else f"{value * 100:.1f}"


def decimals(value, digits: int = 3) -> str:
    """A metric to ``digits`` decimals ("-" for no value)."""
    return "-" if value is None or value != value else f"{value:.{digits}f}"


def _count(value) -> str:
    return f"{value:.0f}" if float(value).is_integer() else f"{value:.1f}"


def mean_std(values: list, fmt=decimals) -> str:
    """One run's value, or the mean over several seeds ± their standard deviation."""
    finite = [v for v in values if v is not None and v == v]
    if not finite:
        return "-"
    if len(values) == 1:
        return fmt(finite[0])
    spread = statistics.stdev(finite) if len(finite) > 1 else 0.0
    return f"{fmt(statistics.fmean(finite))} ± {fmt(spread)}"


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def paper_table(results: dict) -> str | None:
    if "tracking" not in results["experiments"]:
        return None
    rows = []
    for point, runs in scored_point_runs(results, "tracking"):
        n = int(point["value"])
        paper = PAPER_TRACKING.get(n, (None, None))
        bus = [run["bus"] for run in runs]
        rows.append([str(n), in_cm(paper[0]), in_cm(paper[1]), mean_std([b["mean_error_m"] for b in bus], in_cm),
                     mean_std([b["std_error_m"] for b in bus], in_cm), mean_std([b["detection_rate"] for b in bus]),
                     mean_std([b["mot"]["mota"] for b in bus]), mean_std([b["mot"]["idf1"] for b in bus]),
                     mean_std([b["mot"]["hota"] for b in bus]),
                     mean_std([run["floor"]["depth_sigma_m"] for run in runs], in_cm)])
    return markdown_table(["drones", "paper mean (cm)", "paper sigma (cm)", "ours mean (cm)", "ours std (cm)",
                   "detection rate", "MOTA", "IDF1", "HOTA", "depth noise floor (cm)"], rows)


def _score_cells(scores: list[dict]) -> list[str]:
    """3D error mean and std, detection rate, MOTA, MOTP, IDF1, ID switches, fragmentations, HOTA."""
    mots = [s["mot"] for s in scores]
    return [mean_std([s["mean_error_m"] for s in scores], in_cm), mean_std([s["std_error_m"] for s in scores], in_cm),
            mean_std([s["detection_rate"] for s in scores]), mean_std([m["mota"] for m in mots]),
            mean_std([m["motp"] for m in mots], in_cm), mean_std([m["idf1"] for m in mots]),
            mean_std([m["id_switches"] for m in mots], _count),
            mean_std([m["fragmentations"] for m in mots], _count),
            mean_std([m["hota"] for m in mots])]


def sweep_table(results: dict, exp_name: str) -> str:
    exp = results["experiments"][exp_name]
    rows = []
    for point, runs in scored_point_runs(results, exp_name):
        floors = [run["floor"] for run in runs]
        rows.append([point["label"], *_score_cells([run["bus"] for run in runs]),
                     f"{mean_std([f['depth_sigma_m'] for f in floors], in_cm)} "
                     f"({mean_std([f['disparity_sigma_px'] for f in floors], lambda v: decimals(v, 2))} px)",
                     mean_std([f["nominal_depth_sigma_m"] for f in floors], in_cm),
                     mean_std([run["frames_sent"] - run["frames_detected"] for run in runs], _count)])
    return markdown_table([exp["x_label"], "3D error mean (cm)", "3D error std (cm)", "detection rate", "MOTA",
                   "MOTP (cm)", "IDF1", "ID sw.", "frag.", "HOTA", "floor, measured sigma_d (cm)",
                   "floor, nominal (cm)", "frames dropped"], rows)


def peers_table(results: dict, run_name: str) -> str:
    runs = seed_runs(results, run_name)
    rows = []
    for tracker, _ in tracker_rows(runs[0]):
        scores = [dict(tracker_rows(run))[tracker] for run in runs if tracker in dict(tracker_rows(run))]
        cells = _score_cells(scores)
        mots = [s["mot"] for s in scores]
        timed = [s["ms_per_frame"] for s in scores if s["ms_per_frame"] is not None]
        cost = f"{statistics.fmean(timed):.2f}" if timed else "-"
        rows.append([tracker, *cells, mean_std([m["deta"] for m in mots]), mean_std([m["assa"] for m in mots]), cost])
    return markdown_table(["tracker", "3D error mean (cm)", "3D error std (cm)", "detection rate", "MOTA", "MOTP (cm)",
                   "IDF1", "ID sw.", "frag.", "HOTA", "DetA", "AssA", "ms/frame"], rows)


OURS = ("ours", "ours-confirmed")  # our in-process trackers; every other tracker of a run is a peer
FAMILY_METRICS = (("MOTA", "mota", 1), ("IDF1", "idf1", 1), ("HOTA", "hota", 1), ("ID sw.", "id_switches", -1))


def family_table(results: dict, exp_name: str) -> str | None:
    """Each tracker's mean ± std over a family's members of MOTA, IDF1, HOTA and ID switches (a member
    with several seeds counts with its seeds' mean), and on how many members ours (the bus tracks)
    is at least as good as the best peer: higher MOTA / IDF1 / HOTA, fewer ID switches."""
    members = []  # per member: tracker -> metric -> value
    for _, runs in scored_point_runs(results, exp_name):
        by_tracker: dict[str, dict[str, float]] = {}
        for tracker, _ in tracker_rows(runs[0]):
            mots = [dict(tracker_rows(run))[tracker]["mot"] for run in runs if tracker in dict(tracker_rows(run))]
            by_tracker[tracker] = {key: _mean([m[key] for m in mots]) for _, key, _ in FAMILY_METRICS}
        members.append(by_tracker)
    if not members:
        return None
    trackers = list(members[0])
    rows = [[t] + [mean_std([m[t][key] for m in members if t in m], _count if key == "id_switches" else decimals)
                   for _, key, _ in FAMILY_METRICS] for t in trackers]
    wins = []
    for _, key, sign in FAMILY_METRICS:
        won = 0
        for m in members:
            peers = [sign * v[key] for t, v in m.items() if t != BUS and t not in OURS and v[key] is not None]
            ours = m[BUS][key]
            won += bool(peers) and ours is not None and sign * ours >= max(peers)
        wins.append(f"{won} / {len(members)}")
    rows.append(["members where ours >= the best peer"] + wins)
    return markdown_table(["tracker"] + [label for label, _, _ in FAMILY_METRICS], rows)


def _mean(values: list) -> float | None:
    finite = [v for v in values if v is not None and v == v]
    return statistics.fmean(finite) if finite else None


def detector_text(meta: dict) -> str:
    """The detector a document's runs used. Documents from before ``--backend`` ran the classical one."""
    backend = meta.get("backend", "classical")
    if backend != "onnx":
        return "classical detector"
    model = meta.get("model") or {}
    path = model.get("path", "the shipped model")
    return f"ONNX detector ({path}{', shipped' if model.get('shipped') else ''})"


def markdown(results: dict) -> str:
    meta = results["meta"]
    out = io.StringIO()
    out.write(f"Run {meta['created']} on {meta['machine']} (python {meta['python']}): {meta['frames_per_run']} "
              f"frames per scenario at speed {meta['speed']}, gate {meta['gate_m']} m, first "
              f"{meta['warmup_frames']} tracked frames skipped, {detector_text(meta)}, {meta['wall_s']:.0f} s in all"
              f"{' (quick form)' if meta['quick'] else ''}.\n")
    if meta.get("seeds", 1) > 1:
        first = meta.get("first_seed")
        which = ("its file's seed and the next ones" if first is None
                 else f"{first} to {first + meta['seeds'] - 1}, in place of the files' own")
        shown = "the file's seed" if first is None else f"seed {first}"
        out.write(f"Every scenario ran with {meta['seeds']} seeds ({which}): a cell is the "
                  f"mean over the seeds ± their standard deviation; the plots show {shown}.\n")
    for name, why in results.get("failed", {}).items():
        out.write(f"Run {name} FAILED and is left out: {why.splitlines()[0][:300]}\n")
    if meta["skipped_peers"]:
        out.write("Peers left out: " + ", ".join(f"{k} ({v})" for k, v in meta["skipped_peers"].items()) + ".\n")
    paper = paper_table(results)
    if paper:
        out.write("\n### Paper vs ours: tracking 10, 20 and 30 drones\n\n" + paper + "\n")
    for exp_name, exp in results["experiments"].items():
        out.write(f"\n### {exp['title']}\n\n" + sweep_table(results, exp_name) + "\n")
    for exp_name in meta.get("families", ()):
        table = family_table(results, exp_name)
        if table:
            out.write(f"\n### Over the family: {results['experiments'][exp_name]['title']}\n\n"
                      "Mean ± std over the members; the last row counts the members where ours (the bus "
                      "tracks) is at least as good as the best peer (ID switches: no more).\n\n" + table + "\n")
    for run_name in peer_runs(results):
        out.write(f"\n### Trackers side by side: {run_name}\n\n" + peers_table(results, run_name) + "\n")
    return out.getvalue()

