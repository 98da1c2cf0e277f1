"""Halmstad drone-vs-bird videos -> YOLO-format folders, split by video.

Source layout (read in place, never copied into the repo): ``V_DRONE_NNN.mp4`` with
``V_DRONE_NNN.csv`` and ``V_BIRD_NNN.mp4/.csv``, labels in the corrected format of
``../shared/data/README.md`` (header ``frame,x,y,w,h``, one row per object, frame 1 = the video's
first frame, an empty box = no object), read by the project's one reader,
:func:`swarmtrack_eval.halmstad.load_halmstad_labels` (its element k = decoded frame k's boxes).
Every drone box of a drone video is a label (V_DRONE_106-108 have two drones in most frames). Bird
videos contain no drone: their frames get empty label files and all their bird boxes go to
``distractors/`` (crop hints for hard negatives).

Output (``out``): ``train/`` (drone and bird videos), ``val/`` (drone videos), ``val_birds/``
(bird videos), each with ``images/``, ``labels/`` and ``distractors/``, plus ``split.json`` listing
the videos of each split and ``data.yaml`` for YOLO tools. Images are named
``<video>_<NNNNN>`` with NNNNN the csv's frame number (1 = first frame). Frames of one video never
appear in two splits: consecutive frames are near-duplicates, so a frame-level split would leak.

CLI: ``python -m swarmtrack_train.halmstad --src ../shared/data/halmstad-drone --out /tmp/halmstad_yolo``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import yaml
from swarmtrack_eval.halmstad import load_halmstad_labels
from tqdm import tqdm

from .datasets import write_yolo_labels, xyxy_to_xywhn

REPO_ROOT = Path(__file__).resolve().parents[2]
# Videos whose labels are wrong in a way that would teach or score the wrong thing: left out after
# the split (so every other video keeps its side) and listed in split.json. None at present: the
# entries for V_DRONE_106-108 ("no box although flyers are in view", "a second flyer never
# labelled") described the old, wrongly decoded csv files; the corrected files label both drones.
KNOWN_BAD_LABELS: dict[str, str] = {}
DEFAULT_SOURCE = REPO_ROOT.parent / "shared" / "data" / "halmstad-drone"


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
) -> tuple[int, int, int]:
    """Write every ``frame_step``-th frame of one video; -> (frames, label boxes, distractor boxes)
    written. Drone videos: every box of a frame is a label; bird videos: every box a distractor."""
    csv_path = video_path.with_suffix(".csv")
    labels = load_halmstad_labels(csv_path)  # labels[k]: (K, 4) xyxy of decoded frame k
    capture = cv2.VideoCapture(str(video_path))
    if not capture.isOpened():
        raise OSError(f"cannot open {video_path}")
    written = n_boxes = n_distractors = 0
    index = -1  # decoded frame index, from 0
    try:
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            index += 1
            if index >= len(labels):
                raise ValueError(f"{video_path} has more frames than {csv_path} has ({len(labels)})")
            if index % frame_step:
                continue
            height, width = frame.shape[:2]
            stem = f"{video_path.stem}_{index + 1:05d}"  # the csv's frame number
            cv2.imwrite(str(out_split / "images" / f"{stem}.jpg"), frame, [cv2.IMWRITE_JPEG_QUALITY, 95])
            boxes_xywhn = xyxy_to_xywhn(labels[index], width, height)  # (K, 4), K = 0 without objects
            target, distractor = (boxes_xywhn, np.zeros((0, 4))) if is_drone_video else (np.zeros((0, 4)), boxes_xywhn)
            write_yolo_labels(out_split / "labels" / f"{stem}.txt", np.zeros(len(target)), target)
            write_yolo_labels(out_split / "distractors" / f"{stem}.txt", np.zeros(len(distractor)), distractor)
            written += 1
            n_boxes += len(target)
            n_distractors += len(distractor)
    finally:
        capture.release()
    if index + 1 != len(labels):
        raise ValueError(f"{video_path} has {index + 1} frames, {csv_path} labels {len(labels)}")
    return written, n_boxes, n_distractors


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
    counts = {split: {"videos": 0, "frames": 0, "boxes": 0, "distractors": 0} for split in ("train", "val", "val_birds")}
    for video in tqdm([v for v in videos if v.stem in assignment], desc="halmstad", unit="video"):
        split = assignment[video.stem]
        frames, n_boxes, n_distractors = convert_video(video, out / split, frame_step, is_drone_video="DRONE" in video.stem)
        counts[split]["videos"] += 1
        counts[split]["frames"] += frames
        counts[split]["boxes"] += n_boxes
        counts[split]["distractors"] += n_distractors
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
    args = parser.parse_args(argv)
    summary = convert_halmstad(args.src, args.out, args.frame_step, args.val_fraction, args.seed)
    print(json.dumps(summary["counts"], indent=1))


if __name__ == "__main__":
    main()
