"""Halmstad drone / bird / airplane / helicopter videos -> YOLO-format folders, split by video.

Source layout (read in place, never copied into the repo): ``V_<KIND>_NNN.mp4`` with a ``.csv``
beside it, KIND one of DRONE, BIRD, AIRPLANE, HELICOPTER, labels in the corrected format of
``../shared/data/README.md`` (header ``frame,x,y,w,h``, one row per object, frame 1 = the video's
first frame, an empty box = no object), read by the project's one reader,
:func:`swarmtrack_eval.halmstad.load_halmstad_labels` (its element k = decoded frame k's boxes).
Every video holds objects of the class its name says (V_DRONE_106-108 have two drones in most
frames, 18 bird videos several birds).

Two label modes (``classes``):
- ``"four"`` (default): every box is a label of its video's class, ids in :data:`CLASS_NAMES`
  order (drone 0, bird 1, airplane 2, helicopter 3): the detector learns to tell them apart.
- ``"drone"``: the single-class data of the first detector: drone boxes are labels, the other
  classes' boxes go to ``distractors/`` (crop hints for hard negatives), their frames get empty
  label files.

Output (``out``): ``train/`` (every kind), ``val/`` (drone videos), ``val_birds/``,
``val_airplanes/``, ``val_helicopters/``, each with ``images/``, ``labels/`` and ``distractors/``,
plus ``split.json`` listing the videos of each split and ``data.yaml`` for YOLO tools. Images are
named ``<video>_<NNNNN>`` with NNNNN the csv's frame number (1 = first frame). Frames of one video
never appear in two splits: consecutive frames are near-duplicates, so a frame-level split would
leak.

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
from swarmtrack_shared.schemas import OBJECT_CLASSES
from tqdm import tqdm

from .datasets import write_yolo_labels, xyxy_to_xywhn

REPO_ROOT = Path(__file__).resolve().parents[2]
# Videos whose labels are wrong in a way that would teach or score the wrong thing: left out after
# the split (so every other video keeps its side) and listed in split.json. None at present: the
# entries for V_DRONE_106-108 ("no box although flyers are in view", "a second flyer never
# labelled") described the old, wrongly decoded csv files; the corrected files label both drones.
KNOWN_BAD_LABELS: dict[str, str] = {}
DEFAULT_SOURCE = REPO_ROOT.parent / "shared" / "data" / "halmstad-drone"
# The dataset's four classes are the bus's (their ids are its class ids; drone first).
CLASS_NAMES = OBJECT_CLASSES
# Video name kind -> class id. The split draws the kinds in this order: drone and bird videos
# first, so that a seed gives the drone/bird split it gave before airplanes and helicopters came.
KINDS = {name.upper(): class_id for class_id, name in enumerate(CLASS_NAMES)}
VAL_SPLITS = {"DRONE": "val", "BIRD": "val_birds", "AIRPLANE": "val_airplanes", "HELICOPTER": "val_helicopters"}
# A bird video is a flock when some frame holds at least this many birds: flocks are where a
# detector that learnt single birds fails (many small blobs at once), so both sides need some.
FLOCK_MIN_BIRDS = 3
MIN_VAL_FLOCKS = 2


def video_kind(name: str) -> str:
    """'V_BIRD_012' -> 'BIRD'; a name of no known kind is an error naming it."""
    for kind in KINDS:
        if f"_{kind}_" in f"_{name}_":
            return kind
    raise ValueError(f"{name}: not a V_<{'|'.join(KINDS)}>_NNN video")


def is_flock(csv_path: Path) -> bool:
    """Whether some frame of the video's labels holds FLOCK_MIN_BIRDS or more objects."""
    return max((len(boxes) for boxes in load_halmstad_labels(csv_path)), default=0) >= FLOCK_MIN_BIRDS


def split_videos(
    names: list[str], val_fraction: float, seed: int, flocks: set[str] | frozenset[str] = frozenset(),
    min_val_flocks: int = MIN_VAL_FLOCKS,
) -> tuple[list[str], list[str]]:
    """Seeded shuffle of whole videos into (train, val), each kind (drone, bird, airplane,
    helicopter) apart so that both splits hold every kind; at least one video of each kind goes to
    each side when possible. Then, while fewer than ``min_val_flocks`` of the ``flocks`` are on the
    val side and train keeps at least one, a seeded train flock swaps sides with a val non-flock
    bird video (so the val size stays the same)."""
    if not 0 < val_fraction < 1:
        raise ValueError("val_fraction must be in (0, 1)")
    rng = np.random.default_rng(seed)
    train, val = [], []
    for kind in KINDS:
        group = sorted(n for n in names if f"_{kind}_" in f"_{n}")
        if not group:
            continue
        order = [group[i] for i in rng.permutation(len(group))]
        n_val = int(round(val_fraction * len(group)))
        n_val = min(max(n_val, 1), len(group) - 1) if len(group) > 1 else 0
        val += order[:n_val]
        train += order[n_val:]
    while True:
        train_flocks = sorted(n for n in train if n in flocks)
        val_plain_birds = sorted(n for n in val if n not in flocks and video_kind(n) == "BIRD")
        if sum(n in flocks for n in val) >= min_val_flocks or len(train_flocks) < 2 or not val_plain_birds:
            break
        moved, back = train_flocks[rng.integers(len(train_flocks))], val_plain_birds[rng.integers(len(val_plain_birds))]
        train[train.index(moved)], val[val.index(back)] = back, moved
    return sorted(train), sorted(val)


def convert_video(
    video_path: Path, out_split: Path, frame_step: int, class_id: int | None
) -> tuple[int, int, int]:
    """Write every ``frame_step``-th frame of one video; -> (frames, label boxes, distractor boxes)
    written. With a ``class_id`` every box of a frame is a label of that class; with None every box
    is a distractor (a look-alike that is never a target)."""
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
            none = np.zeros((0, 4))
            target, distractor = (boxes_xywhn, none) if class_id is not None else (none, boxes_xywhn)
            write_yolo_labels(out_split / "labels" / f"{stem}.txt", np.full(len(target), class_id or 0), target)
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
    classes: str = "four",
) -> dict:
    """Convert the whole folder; -> the split summary that is also written to ``split.json``.
    ``exclude`` (video stem -> reason; default KNOWN_BAD_LABELS) is split as usual, then dropped.
    ``classes``: "four" (every kind a class) or "drone" (the others as distractors)."""
    exclude = KNOWN_BAD_LABELS if exclude is None else exclude
    if frame_step < 1:
        raise ValueError("frame_step must be >= 1")
    if classes not in ("four", "drone"):
        raise ValueError(f"classes must be 'four' or 'drone', not {classes!r}")
    videos = sorted(p for p in source.glob("V_*.mp4") if p.with_suffix(".csv").is_file())
    if not videos:
        raise FileNotFoundError(f"no V_*.mp4 with a .csv beside it in {source}")
    flocks = {v.stem for v in videos if video_kind(v.stem) == "BIRD" and is_flock(v.with_suffix(".csv"))}
    train, val = split_videos([v.stem for v in videos], val_fraction, seed, flocks)
    assignment = {name: "train" for name in train}
    assignment.update({name: VAL_SPLITS[video_kind(name)] for name in val})
    excluded = {name: {"split": assignment.pop(name), "reason": exclude[name]} for name in sorted(exclude) if name in assignment}
    splits = ("train", *VAL_SPLITS.values())
    for split in splits:
        for sub in ("images", "labels", "distractors"):
            (out / split / sub).mkdir(parents=True, exist_ok=True)
    counts = {split: {"videos": 0, "frames": 0, "boxes": 0, "distractors": 0} for split in splits}
    for video in tqdm([v for v in videos if v.stem in assignment], desc="halmstad", unit="video"):
        split = assignment[video.stem]
        class_id = KINDS[video_kind(video.stem)]
        if classes == "drone" and class_id != 0:
            class_id = None
        frames, n_boxes, n_distractors = convert_video(video, out / split, frame_step, class_id)
        counts[split]["videos"] += 1
        counts[split]["frames"] += frames
        counts[split]["boxes"] += n_boxes
        counts[split]["distractors"] += n_distractors
    names = list(CLASS_NAMES) if classes == "four" else ["drone"]
    summary = {
        "source": str(source),
        "frame_step": frame_step,
        "val_fraction": val_fraction,
        "seed": seed,
        "classes": names,
        "flocks": sorted(flocks),
        "counts": counts,
        "videos": {split: sorted(n for n, s in assignment.items() if s == split) for split in counts},
        "excluded": excluded,
    }
    (out / "split.json").write_text(json.dumps(summary, indent=1))
    (out / "data.yaml").write_text(
        yaml.safe_dump({"path": str(out), "train": "train", "val": "val", "names": dict(enumerate(names))})
    )
    return summary


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--src", type=Path, default=DEFAULT_SOURCE)
    parser.add_argument("--out", type=Path, default=Path("/tmp/halmstad_yolo"))
    parser.add_argument("--frame-step", type=int, default=3, help="keep every n-th frame")
    parser.add_argument("--val-fraction", type=float, default=0.2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--classes", choices=["four", "drone"], default="four",
                        help="four: drone, bird, airplane, helicopter labels; drone: the others as distractors")
    args = parser.parse_args(argv)
    summary = convert_halmstad(args.src, args.out, args.frame_step, args.val_fraction, args.seed, classes=args.classes)
    print(json.dumps(summary["counts"], indent=1))


if __name__ == "__main__":
    main()
