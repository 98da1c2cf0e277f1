"""Halmstad drone-vs-bird videos -> YOLO-format folders, split by video.

Source layout (read in place, never copied into the repo): ``V_DRONE_NNN.mp4`` with
``V_DRONE_NNN.csv`` rows ``frame,x,y,w,h`` (frame numbers from 1, x/y the box's top-left corner in
pixels, empty fields = no target; the csv has one row more than the video has frames), and
``V_BIRD_NNN.mp4/.csv`` with bird boxes: bird videos contain no drone, so their frames get empty
label files and the bird boxes go to ``distractors/`` (crop hints for hard negatives).

Output (``out``): ``train/`` (drone and bird videos), ``val/`` (drone videos), ``val_birds/``
(bird videos), each with ``images/``, ``labels/`` and ``distractors/``, plus ``split.json`` listing
the videos of each split and ``data.yaml`` for YOLO tools. Frames of one video never appear in two
splits: consecutive frames are near-duplicates, so a frame-level split would leak.

CLI: ``python -m swarmtrack_train.halmstad --src ../shared/data/halmstad-drone --out /tmp/halmstad_yolo``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import yaml
from tqdm import tqdm

from .datasets import write_yolo_labels, xyxy_to_xywhn

REPO_ROOT = Path(__file__).resolve().parents[2]
# Videos whose labels are wrong in a way that would teach or score the wrong thing. They are left
# out after the split (so every other video keeps its side) and listed in split.json.
# V_DRONE_106-108 are one scene: flying objects in view throughout, boxes in 88 of 915 frames.
KNOWN_BAD_LABELS = {
    "V_DRONE_106": "no box in any frame although flying objects are in view (the scene of V_DRONE_108)",
    "V_DRONE_107": "no box in any frame although flying objects are in view (the scene of V_DRONE_108)",
    "V_DRONE_108": "a second flying object, never labelled, in almost every frame; the labelled drone "
    "appears only in the last ~90 frames",
}
DEFAULT_SOURCE = REPO_ROOT.parent / "shared" / "data" / "halmstad-drone"


def read_halmstad_boxes(csv_path: Path) -> dict[int, np.ndarray]:
    """csv -> {frame number (from 1): (4,) x1, y1, x2, y2 pixels}; frames without a box are absent."""
    boxes: dict[int, np.ndarray] = {}
    lines = csv_path.read_text().splitlines()
    if not lines or not lines[0].lower().startswith("frame"):
        raise ValueError(f"{csv_path}: expected a 'frame,x,y,w,h' header")
    for line in lines[1:]:
        fields = [f.strip() for f in line.split(",")]
        if not fields or not fields[0]:
            continue
        if len(fields) != 5:
            raise ValueError(f"{csv_path}: bad row {line!r}")
        if any(f == "" for f in fields[1:]):
            continue
        x, y, w, h = (float(f) for f in fields[1:])
        if w > 0 and h > 0:
            boxes[int(fields[0])] = np.array([x, y, x + w, y + h])
    return boxes


def split_videos(names: list[str], val_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """Seeded shuffle of whole videos into (train, val); drone and bird videos are split apart so
    both splits hold both kinds. At least one video of each kind goes to each side when possible."""
    if not 0 < val_fraction < 1:
        raise ValueError("val_fraction must be in (0, 1)")
    rng = np.random.default_rng(seed)
    train, val = [], []
    for kind in ("DRONE", "BIRD"):
        group = sorted(n for n in names if f"_{kind}_" in f"_{n}")
        if not group:
            continue
        order = [group[i] for i in rng.permutation(len(group))]
        n_val = int(round(val_fraction * len(group)))
        n_val = min(max(n_val, 1), len(group) - 1) if len(group) > 1 else 0
        val += order[:n_val]
        train += order[n_val:]
    return sorted(train), sorted(val)


def convert_video(
    video_path: Path, out_split: Path, frame_step: int, is_drone_video: bool
) -> tuple[int, int]:
    """Write every ``frame_step``-th frame of one video; -> (frames written, boxes written)."""
    boxes = read_halmstad_boxes(video_path.with_suffix(".csv"))
    capture = cv2.VideoCapture(str(video_path))
    if not capture.isOpened():
        raise OSError(f"cannot open {video_path}")
    written = n_boxes = 0
    frame_number = 0
    try:
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            frame_number += 1  # csv frames count from 1
            if (frame_number - 1) % frame_step:
                continue
            height, width = frame.shape[:2]
            stem = f"{video_path.stem}_{frame_number:05d}"
            cv2.imwrite(str(out_split / "images" / f"{stem}.jpg"), frame, [cv2.IMWRITE_JPEG_QUALITY, 95])
            box = boxes.get(frame_number)
            boxes_xywhn = np.zeros((0, 4)) if box is None else xyxy_to_xywhn(box[None], width, height)
            target, distractor = (boxes_xywhn, np.zeros((0, 4))) if is_drone_video else (np.zeros((0, 4)), boxes_xywhn)
            write_yolo_labels(out_split / "labels" / f"{stem}.txt", np.zeros(len(target)), target)
            write_yolo_labels(out_split / "distractors" / f"{stem}.txt", np.zeros(len(distractor)), distractor)
            written += 1
            n_boxes += len(target)
    finally:
        capture.release()
    return written, n_boxes


def convert_halmstad(
    source: Path,
    out: Path,
    frame_step: int = 3,
    val_fraction: float = 0.2,
    seed: int = 0,
    exclude: dict[str, str] | None = None,
) -> dict:
    """Convert the whole folder; -> the split summary that is also written to ``split.json``.
    ``exclude`` (video stem -> reason; default KNOWN_BAD_LABELS) is split as usual, then dropped."""
    exclude = KNOWN_BAD_LABELS if exclude is None else exclude
    if frame_step < 1:
        raise ValueError("frame_step must be >= 1")
    videos = sorted(p for p in source.glob("V_*.mp4") if p.with_suffix(".csv").is_file())
    if not videos:
        raise FileNotFoundError(f"no V_*.mp4 with a .csv beside it in {source}")
    train, val = split_videos([v.stem for v in videos], val_fraction, seed)
    assignment = {name: "train" for name in train}
    assignment.update({name: "val" if "DRONE" in name else "val_birds" for name in val})
    excluded = {name: {"split": assignment.pop(name), "reason": exclude[name]} for name in sorted(exclude) if name in assignment}
    for split in ("train", "val", "val_birds"):
        for sub in ("images", "labels", "distractors"):
            (out / split / sub).mkdir(parents=True, exist_ok=True)
    counts = {split: {"videos": 0, "frames": 0, "boxes": 0} for split in ("train", "val", "val_birds")}
    for video in tqdm([v for v in videos if v.stem in assignment], desc="halmstad", unit="video"):
        split = assignment[video.stem]
        frames, n_boxes = convert_video(video, out / split, frame_step, is_drone_video="DRONE" in video.stem)
        counts[split]["videos"] += 1
        counts[split]["frames"] += frames
        counts[split]["boxes"] += n_boxes
    summary = {
        "source": str(source),
        "frame_step": frame_step,
        "val_fraction": val_fraction,
        "seed": seed,
        "counts": counts,
        "videos": {split: sorted(n for n, s in assignment.items() if s == split) for split in counts},
        "excluded": excluded,
    }
    (out / "split.json").write_text(json.dumps(summary, indent=1))
    (out / "data.yaml").write_text(
        yaml.safe_dump({"path": str(out), "train": "train", "val": "val", "names": {0: "drone"}})
    )
    return summary


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--src", type=Path, default=DEFAULT_SOURCE)
    parser.add_argument("--out", type=Path, default=Path("/tmp/halmstad_yolo"))
    parser.add_argument("--frame-step", type=int, default=3, help="keep every n-th frame")
    parser.add_argument("--val-fraction", type=float, default=0.2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--keep-bad-labels", nargs="*", default=None, metavar="VIDEO",
                        help=f"convert these known mislabelled videos too (no names: all of {', '.join(KNOWN_BAD_LABELS)})")
    args = parser.parse_args(argv)
    keep = set(KNOWN_BAD_LABELS) if args.keep_bad_labels == [] else set(args.keep_bad_labels or ())
    if unknown := keep - set(KNOWN_BAD_LABELS):
        parser.error(f"--keep-bad-labels: not a known mislabelled video: {', '.join(sorted(unknown))}")
    exclude = {name: why for name, why in KNOWN_BAD_LABELS.items() if name not in keep}
    summary = convert_halmstad(args.src, args.out, args.frame_step, args.val_fraction, args.seed, exclude)
    print(json.dumps(summary["counts"], indent=1))


if __name__ == "__main__":
    main()
