"""Figures like the paper's, as small PNGs (matplotlib Agg), from a results document only.

- ``tracking_per_frame.png``: mean 3D error and its std per frame for 10, 20 and 30 drones
  (the paper's Figs. 11-13, one frame per "iteration");
- ``sweep_<experiment>.png``: box plot of every matched 3D error per point, beside the detection
  rate, MOTA and IDF1 per point (the paper's Figs. 16-26);
- ``peers.png``: mean 3D error (values above the bars, like the paper's Fig. 28), MOTA / IDF1 /
  HOTA and per-frame cost of every tracker on the same 10-drone recording;
- ``peers_hota.png``: HOTA of every tracker on each scenario of the peer comparison.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .report import BUS, peer_runs, scored_points, tracker_rows  # noqa: E402

DPI = 80  # keeps every PNG well under 200 KB
SWEEPS = ("angle", "distance", "count", "density")


def _nan(values):
    return [float("nan") if v is None else v for v in values]


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def tracking_per_frame(results: dict, out: Path) -> Path | None:
    if "tracking" not in results["experiments"]:
        return None
    fig, (ax_mean, ax_std) = plt.subplots(1, 2, figsize=(10, 3.6))
    for point, run in scored_points(results, "tracking"):
        frame = run["bus"]["per_frame"]
        ax_mean.plot(frame["seq"], [v * 100 for v in _nan(frame["mean_error_m"])], lw=1, label=point["label"])
        ax_std.plot(frame["seq"], [v * 100 for v in _nan(frame["std_error_m"])], lw=1, label=point["label"])
    ax_mean.set(title="(a) mean 3D error per frame", xlabel="frame", ylabel="error (cm)")
    ax_std.set(title="(b) standard deviation per frame", xlabel="frame", ylabel="std (cm)")
    for ax in (ax_mean, ax_std):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _save(fig, out / "tracking_per_frame.png")


def sweep(results: dict, exp_name: str, out: Path) -> Path | None:
    exp = results["experiments"].get(exp_name)
    if not exp:
        return None
    points = scored_points(results, exp_name)
    runs = [run for _, run in points]
    labels = [point["label"] for point, _ in points]
    stats = []
    for label, run in zip(labels, runs):
        box = run["bus"]["error_box"]
        if box["n"]:
            stats.append({"label": label, **{k: box[k] * 100 for k in ("med", "q1", "q3", "whislo", "whishi", "mean")},
                          "fliers": []})
    fig, (ax_box, ax_rate) = plt.subplots(1, 2, figsize=(10, 3.6))
    if stats:
        ax_box.bxp(stats, showmeans=True, showfliers=False)
    floors = [run["floor"]["depth_sigma_m"] for run in runs if run["bus"]["error_box"]["n"]]
    ax_box.plot(range(1, len(floors) + 1), [v * 100 if v is not None else float("nan") for v in floors], "k_",
                ms=18, label="depth noise floor")
    ax_box.set(title=f"3D error: {exp['title'].lower()}", xlabel=exp["x_label"], ylabel="error (cm)")
    ax_box.legend(fontsize=8)
    x = range(len(labels))
    for key, name in (("detection_rate", "detection rate"), ("mota", "MOTA"), ("idf1", "IDF1")):
        values = [run["bus"][key] if key == "detection_rate" else run["bus"]["mot"][key] for run in runs]
        ax_rate.plot(x, _nan(values), "o-", label=name)
    ax_rate.set_xticks(list(x), labels)
    ax_rate.set(title="tracking quality", xlabel=exp["x_label"], ylim=(min(0, ax_rate.get_ylim()[0]), 1.05))
    for ax in (ax_box, ax_rate):
        ax.grid(alpha=0.3)
    ax_rate.legend(fontsize=8)
    return _save(fig, out / f"sweep_{exp_name}.png")


def peers(results: dict, out: Path, run_name: str = "tracking_10") -> Path | None:
    run = results["runs"].get(run_name)
    if not run or not run["trackers"]:
        return None
    rows = tracker_rows(run)
    names = [name for name, _ in rows]
    fig, (ax_err, ax_mot, ax_cost) = plt.subplots(1, 3, figsize=(13, 3.8))
    errors = [score["mean_error_m"] * 100 if score["mean_error_m"] is not None else 0 for _, score in rows]
    bars = ax_err.bar(names, errors, color=["C3" if n in (BUS, "ours") else "C0" for n in names])
    ax_err.bar_label(bars, fmt="%.1f", fontsize=7)
    ax_err.set(title=f"mean 3D error, {run_name}", ylabel="error (cm)")
    width = 0.27
    for i, key in enumerate(("mota", "idf1", "hota")):
        ax_mot.bar([j + (i - 1) * width for j in range(len(rows))], _nan([s["mot"][key] for _, s in rows]),
                   width, label=key.upper())
    ax_mot.set_xticks(range(len(rows)), names)
    ax_mot.set(title="MOT metrics (3D)", ylim=(0, 1.05))
    ax_mot.legend(fontsize=8, ncol=3)
    timed = [(n, s["ms_per_frame"]) for n, s in rows if s["ms_per_frame"] is not None]
    bars = ax_cost.bar([n for n, _ in timed], [v for _, v in timed], color="C2")
    ax_cost.bar_label(bars, fmt="%.2f", fontsize=7)
    ax_cost.set(title="tracking cost (in-process)", ylabel="ms per frame")
    for ax in (ax_err, ax_mot, ax_cost):
        ax.tick_params(axis="x", labelrotation=40, labelsize=8)
        ax.grid(alpha=0.3, axis="y")
    return _save(fig, out / "peers.png")


def peers_hota(results: dict, out: Path) -> Path | None:
    runs = peer_runs(results)
    if not runs:
        return None
    names = [name for name, _ in tracker_rows(results["runs"][runs[0]])]
    fig, ax = plt.subplots(figsize=(10, 3.6))
    width = 0.8 / len(runs)
    for i, run_name in enumerate(runs):
        scores = dict(tracker_rows(results["runs"][run_name]))
        ax.bar([j + (i - (len(runs) - 1) / 2) * width for j in range(len(names))],
               _nan([scores[n]["mot"]["hota"] if n in scores else None for n in names]), width, label=run_name)
    ax.set_xticks(range(len(names)), names)
    ax.set(title="HOTA per tracker and scenario (same recorded points)", ylabel="HOTA", ylim=(0, 1.05))
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8, ncol=len(runs))
    return _save(fig, out / "peers_hota.png")


def all_plots(results: dict, out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    made = [tracking_per_frame(results, out), peers(results, out), peers_hota(results, out)]
    made += [sweep(results, name, out) for name in SWEEPS]
    return [p for p in made if p is not None]
