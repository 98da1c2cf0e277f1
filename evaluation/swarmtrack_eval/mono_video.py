"""One video file, frame by frame: the monocular evaluation's source (the services need stereo pairs)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
from swarmtrack_camera.sources.files import capture_size, open_video_file, video_frames
from swarmtrack_camera.sources.timing import Pacer


@dataclass(frozen=True, slots=True)
class Frame:
    index: int  # frame index in the video, from 0
    t_s: float  # media time
    image: np.ndarray  # (H, W, 3) uint8 BGR


class VideoSource:
    """One video file, frame by frame (iterator of Frame), optionally paced to its timestamps."""

    def __init__(
        self,
        path: str | Path,
        realtime: bool = False,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.path = Path(path)
        self._capture = open_video_file(self.path)
        self.fps = float(self._capture.get(cv2.CAP_PROP_FPS))
        self.size = capture_size(self._capture)  # (width, height)
        self._frames = video_frames(self._capture, self.path)
        self._pacer = Pacer(realtime, clock, sleep)
        self._index = 0

    def __iter__(self) -> "VideoSource":
        return self

    def __next__(self) -> Frame:
        item = next(self._frames, None)
        if item is None:
            self.close()
            raise StopIteration
        t_s, image = item
        self._pacer.wait_for(t_s)
        frame = Frame(self._index, t_s, image)
        self._index += 1
        return frame

    def close(self) -> None:
        self._capture.release()
        self._frames = iter(())

    def __enter__(self) -> "VideoSource":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
