"""What every stereo source shares: its errors, the FramePair it yields and the FrameSource interface."""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable

import numpy as np

from swarmtrack_camera.rectify import Rectifier

from .timing import Pacer


# ---- errors -------------------------------------------------------------------------------
class SourceError(RuntimeError):
    """A frame source cannot deliver usable frames."""


class SourceOpenError(SourceError):
    """A file, folder, device or stream is missing or cannot be opened or read."""


class FrameSizeError(SourceError):
    """Left and right frames differ in size, or the frames do not fit the calibration."""


@dataclass(frozen=True, slots=True)
class FramePair:
    seq: int  # 0, 1, 2, ... in delivery order
    t_capture_s: float
    left: np.ndarray  # (H, W, 3) uint8 BGR
    right: np.ndarray  # (H, W, 3) uint8 BGR


# ---- the interface ------------------------------------------------------------------------
class FrameSource(ABC):
    """Iterator of FramePair; subclasses implement ``_read`` and ``_release``."""

    def __init__(
        self,
        realtime: bool = False,
        rectifier: Rectifier | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.rectifier = rectifier
        self._pacer = Pacer(realtime, clock, sleep)
        self._seq = 0
        self._closed = False

    @abstractmethod
    def _read(self) -> tuple[float, np.ndarray, np.ndarray] | None:
        """The next (t_capture_s, left, right), or None at the end."""

    @abstractmethod
    def _release(self) -> None:
        """Free files, captures and devices."""

    def __iter__(self) -> "FrameSource":
        return self

    def __next__(self) -> FramePair:
        if self._closed:
            raise StopIteration
        raw = self._read()
        if raw is None:
            self.close()
            raise StopIteration
        t_capture_s, left, right = raw
        if left.shape != right.shape:
            raise FrameSizeError(
                f"left frame is {_describe(left)} but right frame is {_describe(right)} (pair {self._seq})"
            )
        if self.rectifier is not None:
            width, height = self.rectifier.image_size
            if left.shape[:2] != (height, width):
                raise FrameSizeError(
                    f"frames are {left.shape[1]}x{left.shape[0]} but the calibration is for {width}x{height}"
                )
            left, right = self.rectifier.rectify(left, right)
        self._pacer.wait_for(t_capture_s)
        pair = FramePair(self._seq, t_capture_s, left, right)
        self._seq += 1
        return pair

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._release()

    def __enter__(self) -> "FrameSource":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


def _describe(image: np.ndarray) -> str:
    channels = 1 if image.ndim == 2 else image.shape[2]
    return f"{image.shape[1]}x{image.shape[0]}x{channels}"


