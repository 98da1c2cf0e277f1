"""File sources: two videos, one side-by-side video, two image folders."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from swarmtrack_camera.calibration import natural_sort_key
from swarmtrack_camera.rectify import Rectifier

from .base import FrameSizeError, FrameSource, SourceError, SourceOpenError
from .config import ImageFoldersConfig, SideBySideVideoConfig, VideoPairConfig
from .timing import TimestampPairer

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


# ---- files --------------------------------------------------------------------------------
def open_video_file(path: Path) -> cv2.VideoCapture:
    if not path.is_file():
        raise SourceOpenError(f"video file not found: {path}")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise SourceOpenError(f"cannot open video {path} (not a video, or an unsupported codec)")
    return capture


def capture_size(capture: cv2.VideoCapture) -> tuple[int, int]:
    return int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))


def video_frames(capture: cv2.VideoCapture, path: Path) -> Iterator[tuple[float, np.ndarray]]:
    """(media time s, frame) until the end; a video with no readable frame is an error."""
    delivered = 0
    while True:
        ok, frame = capture.read()
        if not ok:
            if delivered == 0:
                raise SourceOpenError(f"video {path} has no readable frames")
            return
        delivered += 1
        yield capture.get(cv2.CAP_PROP_POS_MSEC) / 1000.0, frame


def _check_calibration_size(rectifier: Rectifier | None, size: tuple[int, int], what: str) -> None:
    if rectifier is not None and size != rectifier.image_size:
        raise FrameSizeError(
            f"{what} is {size[0]}x{size[1]} but the calibration is for "
            f"{rectifier.image_size[0]}x{rectifier.image_size[1]}"
        )


class VideoPairSource(FrameSource):
    """Two video files, left and right."""

    def __init__(self, config: VideoPairConfig, rectifier: Rectifier | None = None, **kwargs):
        super().__init__(config.realtime, rectifier, **kwargs)
        self.config = config
        self._left = open_video_file(config.left)
        try:
            self._right = open_video_file(config.right)
        except SourceError:
            self._left.release()
            raise
        left_size, right_size = capture_size(self._left), capture_size(self._right)
        if left_size != right_size:
            self._release()
            raise FrameSizeError(
                f"left video {config.left} is {left_size[0]}x{left_size[1]} but right video "
                f"{config.right} is {right_size[0]}x{right_size[1]}"
            )
        _check_calibration_size(rectifier, left_size, f"video {config.left}")
        left_frames = video_frames(self._left, config.left)
        right_frames = video_frames(self._right, config.right)
        if config.pairing == "index":
            self._pairs = zip(left_frames, right_frames)
        else:
            self.pairer = TimestampPairer(config.tolerance_s)
            self._pairs = self.pairer.pair(left_frames, right_frames)

    def _read(self):
        pair = next(self._pairs, None)
        if pair is None:
            return None
        (t_left, left), (_, right) = pair
        return t_left, left, right

    def _release(self) -> None:
        self._left.release()
        self._right.release()


def split_side_by_side(frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, 2W, C) frame -> its (H, W, C) left and right halves (views, no copy)."""
    width = frame.shape[1]
    if width % 2:
        raise FrameSizeError(f"side-by-side frame has an odd width {width}; the halves would differ")
    half = width // 2
    return frame[:, :half], frame[:, half:]


class SideBySideVideoSource(FrameSource):
    """One video; the left half of each frame is the left image, the right half the right one."""

    def __init__(self, config: SideBySideVideoConfig, rectifier: Rectifier | None = None, **kwargs):
        super().__init__(config.realtime, rectifier, **kwargs)
        self.config = config
        self._capture = open_video_file(config.path)
        width, height = capture_size(self._capture)
        _check_calibration_size(rectifier, (width // 2, height), f"each half of {config.path}")
        self._frames = video_frames(self._capture, config.path)

    def _read(self):
        item = next(self._frames, None)
        if item is None:
            return None
        t_s, frame = item
        return (t_s, *split_side_by_side(frame))

    def _release(self) -> None:
        self._capture.release()


def _list_images(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise SourceOpenError(f"image folder not found: {folder}")
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    if not files:
        raise SourceOpenError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {folder}")
    return sorted(files, key=natural_sort_key)


def timestamp_from_name(path: Path, pattern: re.Pattern, unit_s: float) -> float:
    """The last match of ``pattern`` in the file stem, in seconds."""
    matches = pattern.findall(path.stem)
    if not matches:
        raise SourceError(f"no timestamp matching {pattern.pattern!r} in file name {path.name}")
    last = matches[-1]
    text = last if isinstance(last, str) else last[0]  # findall gives tuples with several groups
    return float(text) * unit_s


class ImageFolderSource(FrameSource):
    """Two folders of images, sorted by name (numbers in names sort by value)."""

    def __init__(self, config: ImageFoldersConfig, rectifier: Rectifier | None = None, **kwargs):
        super().__init__(config.realtime, rectifier, **kwargs)
        self.config = config
        left_files, right_files = _list_images(config.left_dir), _list_images(config.right_dir)
        if config.pairing == "index":
            if len(left_files) != len(right_files):
                raise SourceError(
                    f"{len(left_files)} left images but {len(right_files)} right images; "
                    "pair by timestamp if frames were dropped"
                )
            self._pairs = (
                ((index / config.fps, a), (index / config.fps, b))
                for index, (a, b) in enumerate(zip(left_files, right_files))
            )
        else:
            pattern = re.compile(config.timestamp_regex)

            def timed(files: list[Path]) -> list[tuple[float, Path]]:
                return sorted(((timestamp_from_name(f, pattern, config.timestamp_unit_s), f) for f in files),
                              key=lambda item: item[0])

            self.pairer = TimestampPairer(config.tolerance_s)
            self._pairs = self.pairer.pair(timed(left_files), timed(right_files))

    def _read(self):
        pair = next(self._pairs, None)
        if pair is None:
            return None
        (t_left, left_path), (_, right_path) = pair
        return t_left, _read_image(left_path), _read_image(right_path)

    def _release(self) -> None:
        self._pairs = iter(())


def _read_image(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise SourceOpenError(f"cannot read image {path}")
    return image


