"""The Halmstad drone-detection dataset's labels: the project's one reader.

Format (``../shared/data/README.md``, corrected 2026-12-17): a CSV with the header
``frame,x,y,w,h`` and one row per labelled object; ``frame`` counts from 1 (frame 1 is the video's
first frame), (x, y) is the box's top-left corner in pixels. A frame with no object has one row
with an empty box (``17,,,,``); a frame with several objects has one row per object. The rows
cover exactly the video's frames, in order.

Here frames are indexed from 0, as video readers count them: label index k belongs to the k-th
frame a reader returns (``cv2.VideoCapture``, :class:`swarmtrack_eval.mono_video.VideoSource`).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

HEADER = ["frame", "x", "y", "w", "h"]


class LabelFileError(ValueError):
    """A label file is missing or not in the Halmstad format; the message names file and line."""


def load_halmstad_labels(csv_path: str | Path) -> list[np.ndarray]:
    """Labels per frame: element k holds frame k's boxes, (K, 4) float64 x1, y1, x2, y2 pixels.

    A frame without objects gets a (0, 4) array. Frame numbers must run 1, 2, ... without gaps
    (several rows may share one), so the list has one entry per video frame.
    """
    csv_path = Path(csv_path)
    if not csv_path.is_file():
        raise LabelFileError(f"label file not found: {csv_path}")
    frames: list[list[tuple[float, float, float, float]]] = []
    empty_marked: set[int] = set()  # frames given an empty row: they may hold no box as well
    with csv_path.open(newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None or [h.strip().lower() for h in header] != HEADER:
            raise LabelFileError(f"{csv_path}: expected header frame,x,y,w,h, got {header}")
        for line_number, row in enumerate(reader, start=2):
            if not row:
                continue
            if len(row) != 5:
                raise LabelFileError(f"{csv_path}:{line_number}: expected 5 fields, got {len(row)}")
            try:
                frame = int(row[0])
            except ValueError as exc:
                raise LabelFileError(f"{csv_path}:{line_number}: bad frame number {row[0]!r}") from exc
            if frame == len(frames):  # another object of the frame just read
                pass
            elif frame == len(frames) + 1:
                frames.append([])
            else:
                raise LabelFileError(
                    f"{csv_path}:{line_number}: frame {frame} follows frame {len(frames)} (frames run 1, 2, ...)"
                )
            index = frame - 1
            fields = [value.strip() for value in row[1:]]
            if all(value == "" for value in fields):
                if frames[index] or index in empty_marked:
                    raise LabelFileError(f"{csv_path}:{line_number}: empty row for frame {frame}, which has other rows")
                empty_marked.add(index)
                continue
            if index in empty_marked:
                raise LabelFileError(f"{csv_path}:{line_number}: frame {frame} was marked empty, then given a box")
            try:
                x, y, w, h = (float(value) for value in fields)
            except ValueError as exc:
                raise LabelFileError(f"{csv_path}:{line_number}: incomplete box {row}") from exc
            if w <= 0 or h <= 0:
                raise LabelFileError(f"{csv_path}:{line_number}: box of size {w} x {h}")
            frames[index].append((x, y, x + w, y + h))
    return [np.asarray(boxes, dtype=np.float64).reshape(-1, 4) for boxes in frames]
