"""The table of training runs: accuracy against CPU-minutes, one row per validation of each run.

Reads each run folder's ``results.jsonl`` (one record per epoch, written by ``train.py``) and the
arguments its ``last.pt`` was saved with, and prints a markdown table: the run, its model (widths,
depths, head width, parameters, start), the CPU-minutes spent so far, and the validation numbers
at that point (drone AP@0.5 on the drone videos, AP@0.5 of the other classes as themselves, and
false drones per frame on the bird, airplane and helicopter videos at the run's picked threshold).
Validation samples ``--val-images`` images of each folder, so these are for comparing runs; the
published numbers come from ``swarmtrack_train.score``.

CLI: ``python -m swarmtrack_train.runs /tmp/runs27/pilot_* [--every 2] [--json runs.json]``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .checkpoint import load_checkpoint
from .halmstad import CLASS_NAMES, VAL_SPLITS
from .model import count_parameters

# The val folders of the other classes, by class name (the converter's names for them).
NEGATIVE_FOLDERS = {kind.lower(): folder for kind, folder in VAL_SPLITS.items() if kind != "DRONE"}


def _short(path: str) -> str:
    return "/".join(Path(path).parts[-2:])


def run_rows(folder: Path, every: int = 1) -> list[dict]:
    """One dict per validated epoch of one run (every ``every``-th, and always the last)."""
    records = [json.loads(line) for line in (folder / "results.jsonl").read_text().splitlines() if line.strip()]
    args = _run_args(folder)
    start = "from scratch"
    if args.get("init_onnx"):
        start = f"fine-tuned from {Path(args['init_onnx']).name}"
    elif args.get("resume_weights"):
        start = f"fine-tuned from {args['resume_weights']}"
    drone_folder = _short(args["val"][0]) if args.get("val") else None
    rows = []
    for i, record in enumerate(records):
        if i % every and i != len(records) - 1:
            continue
        val = record.get("val", {})
        row = {
            "run": folder.name, "start": start, "widths": args.get("widths"), "depths": args.get("depths"),
            "head_width": args.get("head_width"), "parameters": args.get("parameters"),
            "epoch": record["epoch"], "cpu_minutes": record.get("cpu_minutes"), "minutes": record["minutes"],
            "drone_ap50": val.get(drone_folder, {}).get("ap50") if drone_folder else None,
        }
        for kind, name in NEGATIVE_FOLDERS.items():
            metrics = next((m for f, m in val.items() if f.endswith(name)), {})
            class_ap = metrics.get("ap50_by_class", {}).get(str(CLASS_NAMES.index(kind)))
            row[f"{kind}_ap50"] = class_ap
            row[f"{kind}_false_drones"] = metrics.get("false_drones_per_frame")
        rows.append(row)
    return rows


def _run_args(folder: Path) -> dict:
    """The run's command-line arguments, with its model's architecture and parameter count (the
    checkpoint's config: a run fine-tuned from ONNX takes its architecture from the file)."""
    model, extra = load_checkpoint(folder / "last.pt")
    config = model.config
    return dict(extra.get("args", {})) | {"widths": list(config.widths), "depths": list(config.depths),
                                          "head_width": config.head_width, "parameters": count_parameters(model)}


def _cell(value, digits: int = 3) -> str:
    if value is None:
        return "-"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def markdown(rows: list[dict]) -> str:
    header = ["run", "model (widths / depths / head)", "start", "parameters", "epoch", "CPU-min", "drone AP@0.5",
              "bird / airplane / helicopter AP@0.5", "false drones per frame: bird / airplane / helicopter"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        model = f"{'-'.join(map(str, r['widths'] or []))} / {'-'.join(map(str, r['depths'] or []))} / {r['head_width']}"
        lines.append("| " + " | ".join([
            r["run"], model, r["start"], _cell(r["parameters"]), str(r["epoch"]), _cell(r["cpu_minutes"], 1),
            _cell(r["drone_ap50"]),
            " / ".join(_cell(r[f"{k}_ap50"]) for k in NEGATIVE_FOLDERS),
            " / ".join(_cell(r[f"{k}_false_drones"]) for k in NEGATIVE_FOLDERS),
        ]) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="run folders (train.py --out)")
    parser.add_argument("--every", type=int, default=1, help="every n-th validation of each run (and its last)")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows as JSON")
    args = parser.parse_args(argv)
    rows = [row for folder in args.runs for row in run_rows(folder, args.every)]
    print(markdown(rows))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
