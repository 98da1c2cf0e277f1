"""Frame-pair sources for real data: video files, image folders, live cameras.

Every stereo source is a :class:`FrameSource`: an iterator of :class:`FramePair` (BGR uint8 left
and right images of the same size), with ``close()`` and context-manager support. Build one from
a config with :func:`open_source`; the config's ``type`` picks the kind:

- ``video_pair``: two video files (left, right), paired by frame index or by timestamp.
- ``side_by_side``: one video whose frames hold left and right halves side by side.
- ``image_folders``: two folders of images, each sorted by name, paired by index or by a
  timestamp parsed from the file name.
- ``live``: two cameras (V4L2 index or device path, or an RTSP/HTTP URL), paired by grab time,
  reconnecting with exponential backoff when a stream drops.

``t_capture_s`` is the media time in seconds for files (the video's timestamp, the timestamp in
the image name, or index / fps) and the wall-clock time (time.time) of the left grab for live
cameras. With ``realtime`` true, file sources are paced to their timestamps; otherwise they run as
fast as they can be read. With ``calibration`` set (a rig file from swarmtrack_camera.calibrate),
pairs come out rectified.

Also here: :class:`VideoSource` (one video, frame by frame) and :func:`load_halmstad_labels`
for the Halmstad drone-detection videos.
"""

from __future__ import annotations

import csv
import logging
import re
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Callable, Iterable, Iterator, Literal, Mapping, TypeVar, Union

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, field_validator, model_validator

from swarmtrack_camera.calibration import CalibrationError, natural_sort_key
from swarmtrack_camera.rectify import Rectifier
from swarmtrack_shared.settings import load_mapping

logger = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
T = TypeVar("T")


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


@dataclass(frozen=True, slots=True)
class Frame:
    index: int  # frame index in the video, from 0
    t_s: float  # media time
    image: np.ndarray  # (H, W, 3) uint8 BGR


# ---- configs ------------------------------------------------------------------------------
class BackoffPolicy(BaseModel):
    """Reopen tries for a dropped stream: waits initial, initial*factor, ... capped at max_delay."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    max_attempts: int = Field(5, ge=1, le=1000)
    initial_delay_s: float = Field(0.5, gt=0)
    factor: float = Field(2.0, ge=1.0)
    max_delay_s: float = Field(8.0, gt=0)

    @model_validator(mode="after")
    def _cap_not_below_start(self) -> "BackoffPolicy":
        if self.max_delay_s < self.initial_delay_s:
            raise ValueError("max_delay_s must be >= initial_delay_s")
        return self

    def delay_s(self, failures: int) -> float:
        """Wait after the ``failures``-th consecutive failed try (counted from 0)."""
        return min(self.max_delay_s, self.initial_delay_s * self.factor**failures)

    def delays(self) -> list[float]:
        """All waits of one reconnection episode (one fewer than the tries)."""
        return [self.delay_s(k) for k in range(self.max_attempts - 1)]


class _SourceConfigBase(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    # Rig file (swarmtrack_camera.calibrate output); when set, pairs are rectified.
    calibration: Path | None = None


class _FileSourceConfig(_SourceConfigBase):
    realtime: bool = False


class VideoPairConfig(_FileSourceConfig):
    type: Literal["video_pair"] = "video_pair"
    left: Path
    right: Path
    pairing: Literal["index", "timestamp"] = "index"
    tolerance_s: float = Field(0.010, ge=0)


class SideBySideVideoConfig(_FileSourceConfig):
    type: Literal["side_by_side"] = "side_by_side"
    path: Path


class ImageFoldersConfig(_FileSourceConfig):
    type: Literal["image_folders"] = "image_folders"
    left_dir: Path
    right_dir: Path
    pairing: Literal["index", "timestamp"] = "index"
    tolerance_s: float = Field(0.010, ge=0)
    # The timestamp is the last match of this regex in the file stem, times timestamp_unit_s.
    timestamp_regex: str = r"\d+(?:\.\d+)?"
    timestamp_unit_s: float = Field(1.0, gt=0)
    # Frame rate for index pairing: sets t_capture_s = index / fps and the realtime pace.
    fps: float = Field(25.0, gt=0)

    @field_validator("timestamp_regex")
    @classmethod
    def _regex_compiles(cls, value: str) -> str:
        try:
            re.compile(value)
        except re.error as exc:
            raise ValueError(f"invalid regex: {exc}") from exc
        return value


class LiveStereoConfig(_SourceConfigBase):
    type: Literal["live"] = "live"
    left: int | str  # V4L2 index, device path, or RTSP/HTTP URL
    right: int | str
    # Frames whose grab times differ by more than this are not paired; the older one is dropped.
    tolerance_s: float = Field(0.020, gt=0)
    max_resync_grabs: int = Field(10, ge=0)
    open_timeout_s: float = Field(5.0, gt=0)
    read_timeout_s: float = Field(5.0, gt=0)
    frame_width: int | None = Field(None, gt=0)
    frame_height: int | None = Field(None, gt=0)
    fps: float | None = Field(None, gt=0)
    reconnect: BackoffPolicy = BackoffPolicy()

    @field_validator("left", "right")
    @classmethod
    def _digits_mean_device_index(cls, value: int | str) -> int | str:
        # JSON/YAML/CLI often carry the device index as a string; "0" is camera 0, not a file.
        if isinstance(value, str) and value.strip().isdigit():
            return int(value)
        if isinstance(value, int) and value < 0:
            raise ValueError("device index must be >= 0")
        return value


SourceConfig = Annotated[
    Union[VideoPairConfig, SideBySideVideoConfig, ImageFoldersConfig, LiveStereoConfig],
    Field(discriminator="type"),
]
_SOURCE_CONFIG_ADAPTER: TypeAdapter = TypeAdapter(SourceConfig)


def parse_source_config(data: Mapping[str, Any]) -> SourceConfig:
    return _SOURCE_CONFIG_ADAPTER.validate_python(data)


def load_source_config(path: str | Path) -> SourceConfig:
    """A source config from a JSON or YAML file."""
    path = Path(path)
    if not path.is_file():
        raise SourceOpenError(f"source config not found: {path}")
    data = load_mapping(path)
    return parse_source_config(data)


# ---- pure logic: pairing, retrying, pacing ------------------------------------------------
class TimestampPairer:
    """Pairs two time-sorted streams of (t, item) whose times differ by at most ``tolerance_s``.

    An item with no partner in tolerance is dropped (and counted). When an item is within
    tolerance of the other stream's item but the earlier stream's next item is closer still, the
    earlier item is dropped instead, so a pair is always the nearest match.
    """

    def __init__(self, tolerance_s: float):
        if tolerance_s < 0:
            raise ValueError("tolerance_s must be >= 0")
        self.tolerance_s = tolerance_s
        self.dropped_left = 0
        self.dropped_right = 0

    def pair(
        self, left: Iterable[tuple[float, Any]], right: Iterable[tuple[float, Any]]
    ) -> Iterator[tuple[tuple[float, Any], tuple[float, Any]]]:
        left_stream, right_stream = _Peekable(left), _Peekable(right)
        while left_stream.peek() is not None and right_stream.peek() is not None:
            a, b = left_stream.peek(), right_stream.peek()
            gap = abs(a[0] - b[0])
            if gap <= self.tolerance_s:
                earlier, other, side = (left_stream, b, "left") if a[0] <= b[0] else (right_stream, a, "right")
                following = earlier.peek(1)
                if following is not None and abs(following[0] - other[0]) < gap:
                    earlier.advance()
                    self._count_drop(side)
                    continue
                left_stream.advance()
                right_stream.advance()
                yield a, b
            elif a[0] < b[0]:
                left_stream.advance()
                self._count_drop("left")
            else:
                right_stream.advance()
                self._count_drop("right")

    def _count_drop(self, side: str) -> None:
        if side == "left":
            self.dropped_left += 1
        else:
            self.dropped_right += 1


class _Peekable:
    def __init__(self, items: Iterable):
        self._iterator = iter(items)
        self._buffer: list = []

    def peek(self, ahead: int = 0):
        while len(self._buffer) <= ahead:
            item = next(self._iterator, None)
            if item is None:
                return None
            self._buffer.append(item)
        return self._buffer[ahead]

    def advance(self) -> None:
        if self.peek() is not None:
            self._buffer.pop(0)


def retry_with_backoff(
    attempt: Callable[[], T | None],
    policy: BackoffPolicy,
    sleep: Callable[[float], None] = time.sleep,
    what: str = "stream",
) -> T:
    """Call ``attempt`` until it returns non-None, sleeping policy.delays() between tries.

    Raises SourceOpenError after ``policy.max_attempts`` failed tries.
    """
    for failures in range(policy.max_attempts):
        result = attempt()
        if result is not None:
            return result
        if failures + 1 < policy.max_attempts:
            delay = policy.delay_s(failures)
            logger.warning("cannot open %s (try %d/%d); retrying in %.2f s", what, failures + 1,
                           policy.max_attempts, delay)
            sleep(delay)
    raise SourceOpenError(f"cannot open {what} after {policy.max_attempts} attempts")


class _Pacer:
    """Sleeps so that media timestamps are delivered at the wall-clock rate they describe."""

    def __init__(self, enabled: bool, clock: Callable[[], float], sleep: Callable[[float], None]):
        self.enabled = enabled
        self._clock = clock
        self._sleep = sleep
        self._origin: tuple[float, float] | None = None  # (wall time, media time) of the first frame

    def wait_for(self, t_media_s: float) -> None:
        if not self.enabled:
            return
        now = self._clock()
        if self._origin is None:
            self._origin = (now, t_media_s)
            return
        delay = self._origin[0] + (t_media_s - self._origin[1]) - now
        if delay > 0:
            self._sleep(delay)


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
        self._pacer = _Pacer(realtime, clock, sleep)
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


# ---- files --------------------------------------------------------------------------------
def _open_video_file(path: Path) -> cv2.VideoCapture:
    if not path.is_file():
        raise SourceOpenError(f"video file not found: {path}")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise SourceOpenError(f"cannot open video {path} (not a video, or an unsupported codec)")
    return capture


def _capture_size(capture: cv2.VideoCapture) -> tuple[int, int]:
    return int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))


def _video_frames(capture: cv2.VideoCapture, path: Path) -> Iterator[tuple[float, np.ndarray]]:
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
        self._left = _open_video_file(config.left)
        try:
            self._right = _open_video_file(config.right)
        except SourceError:
            self._left.release()
            raise
        left_size, right_size = _capture_size(self._left), _capture_size(self._right)
        if left_size != right_size:
            self._release()
            raise FrameSizeError(
                f"left video {config.left} is {left_size[0]}x{left_size[1]} but right video "
                f"{config.right} is {right_size[0]}x{right_size[1]}"
            )
        _check_calibration_size(rectifier, left_size, f"video {config.left}")
        left_frames = _video_frames(self._left, config.left)
        right_frames = _video_frames(self._right, config.right)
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
        self._capture = _open_video_file(config.path)
        width, height = _capture_size(self._capture)
        _check_calibration_size(rectifier, (width // 2, height), f"each half of {config.path}")
        self._frames = _video_frames(self._capture, config.path)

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


# ---- live cameras -------------------------------------------------------------------------
def open_capture(source: int | str, config: LiveStereoConfig) -> cv2.VideoCapture:
    """A cv2.VideoCapture for a device index/path or a stream URL (may be un-opened)."""
    if isinstance(source, str) and "://" in source:
        # Without timeouts FFmpeg can block for a long time on a dead stream.
        params = [
            cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(config.open_timeout_s * 1000),
            cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(config.read_timeout_s * 1000),
        ]
        capture = cv2.VideoCapture(source, cv2.CAP_FFMPEG, params)
    else:
        capture = cv2.VideoCapture(source)
    if capture.isOpened():
        requests = (
            (cv2.CAP_PROP_FRAME_WIDTH, config.frame_width),
            (cv2.CAP_PROP_FRAME_HEIGHT, config.frame_height),
            (cv2.CAP_PROP_FPS, config.fps),
        )
        for prop, value in requests:
            if value is not None:
                capture.set(prop, value)
        # Keep the driver queue short so a grab returns a fresh frame, not a stale one.
        capture.set(cv2.CAP_PROP_BUFFERSIZE, 1)
    return capture


class LiveStereoSource(FrameSource):
    """Two live cameras. Both are grabbed (cheap, no decode) before either is decoded, so the pair
    is as close in time as the cameras allow; a grab too far from the other side's is dropped.

    A stream that stops delivering is released and reopened under ``config.reconnect``;
    SourceOpenError when every try of an episode fails.
    """

    def __init__(
        self,
        config: LiveStereoConfig,
        rectifier: Rectifier | None = None,
        capture_factory: Callable[[int | str], Any] | None = None,
        clock: Callable[[], float] = time.time,
        sleep: Callable[[float], None] = time.sleep,
    ):
        super().__init__(False, rectifier, clock=clock, sleep=sleep)
        self.config = config
        self._factory = capture_factory or (lambda source: open_capture(source, config))
        self._clock = clock
        self._sleep = sleep
        self.reconnects = {"left": 0, "right": 0}
        self.dropped = {"left": 0, "right": 0}
        self._captures: dict[str, Any] = {}
        try:
            for side in ("left", "right"):
                self._captures[side] = self._open(side)
        except SourceError:
            self._release()
            raise

    def _source(self, side: str) -> int | str:
        return self.config.left if side == "left" else self.config.right

    def _open(self, side: str):
        source = self._source(side)

        def attempt():
            capture = self._factory(source)
            if capture is not None and capture.isOpened():
                return capture
            if capture is not None:
                capture.release()
            return None

        return retry_with_backoff(attempt, self.config.reconnect, self._sleep, f"{side} camera {source!r}")

    def _reconnect(self, side: str) -> None:
        logger.warning("%s camera %r stopped delivering frames; reconnecting", side, self._source(side))
        self._captures[side].release()
        self.reconnects[side] += 1
        self._captures[side] = self._open(side)

    def _grab(self, side: str) -> float:
        """Grab the next frame of one side (reconnecting if needed); its grab time."""
        for _ in range(self.config.reconnect.max_attempts):
            if self._captures[side].grab():
                return self._clock()
            self._reconnect(side)
        raise SourceOpenError(f"{side} camera {self._source(side)!r} opens but delivers no frames")

    def _read(self):
        for _ in range(self.config.reconnect.max_attempts):
            t_left, t_right = self._grab("left"), self._grab("right")
            resyncs = 0
            while abs(t_left - t_right) > self.config.tolerance_s:
                if resyncs == self.config.max_resync_grabs:
                    raise SourceError(
                        f"cameras not in sync: grabs {abs(t_left - t_right) * 1000:.1f} ms apart after "
                        f"{resyncs} re-grabs (tolerance {self.config.tolerance_s * 1000:.1f} ms)"
                    )
                resyncs += 1
                if t_left < t_right:
                    self.dropped["left"] += 1
                    t_left = self._grab("left")
                else:
                    self.dropped["right"] += 1
                    t_right = self._grab("right")
            ok_left, left = self._captures["left"].retrieve()
            ok_right, right = self._captures["right"].retrieve()
            if ok_left and ok_right:
                return t_left, left, right
            for side, ok in (("left", ok_left), ("right", ok_right)):
                if not ok:
                    self._reconnect(side)
        raise SourceOpenError("cameras grab frames but cannot decode them")

    def _release(self) -> None:
        for capture in self._captures.values():
            capture.release()


# ---- construction -------------------------------------------------------------------------
def open_source(config: SourceConfig | Mapping[str, Any]) -> FrameSource:
    """Open the source a config describes (a config model or a dict with ``type``)."""
    if isinstance(config, Mapping):
        config = parse_source_config(config)
    rectifier = None
    if config.calibration is not None:
        try:
            rectifier = Rectifier.from_file(config.calibration)
        except CalibrationError as exc:
            raise SourceOpenError(str(exc)) from exc
    if isinstance(config, VideoPairConfig):
        return VideoPairSource(config, rectifier)
    if isinstance(config, SideBySideVideoConfig):
        return SideBySideVideoSource(config, rectifier)
    if isinstance(config, ImageFoldersConfig):
        return ImageFolderSource(config, rectifier)
    if isinstance(config, LiveStereoConfig):
        return LiveStereoSource(config, rectifier)
    raise TypeError(f"unknown source config {type(config).__name__}")


# ---- monocular video and the Halmstad drone dataset ---------------------------------------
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
        self._capture = _open_video_file(self.path)
        self.fps = float(self._capture.get(cv2.CAP_PROP_FPS))
        self.size = _capture_size(self._capture)  # (width, height)
        self._frames = _video_frames(self._capture, self.path)
        self._pacer = _Pacer(realtime, clock, sleep)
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


Box = tuple[float, float, float, float]  # (x1, y1, x2, y2) pixels


def load_halmstad_labels(csv_path: str | Path) -> dict[int, Box | None]:
    """Halmstad drone-dataset labels: frame index (from 0) -> (x1, y1, x2, y2) or None (no target).

    The CSV has a header ``frame,x,y,w,h``, frames counted from 1, (x, y) the box's top-left
    corner. The dataset lists one more frame than its videos hold, so the last key has no frame;
    callers iterate over the video and look its frames up.
    """
    csv_path = Path(csv_path)
    if not csv_path.is_file():
        raise SourceOpenError(f"label file not found: {csv_path}")
    labels: dict[int, Box | None] = {}
    with csv_path.open(newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None or [h.strip().lower() for h in header] != ["frame", "x", "y", "w", "h"]:
            raise ValueError(f"{csv_path}: expected header frame,x,y,w,h, got {header}")
        for line_number, row in enumerate(reader, start=2):
            if len(row) != 5:
                raise ValueError(f"{csv_path}:{line_number}: expected 5 fields, got {len(row)}")
            frame_index = int(row[0]) - 1
            if frame_index < 0 or frame_index in labels:
                raise ValueError(f"{csv_path}:{line_number}: bad or repeated frame number {row[0]}")
            fields = [value.strip() for value in row[1:]]
            if all(value == "" for value in fields):
                labels[frame_index] = None
                continue
            try:
                x, y, w, h = (float(value) for value in fields)
            except ValueError as exc:
                raise ValueError(f"{csv_path}:{line_number}: incomplete box {row}") from exc
            labels[frame_index] = (x, y, x + w, y + h)
    return labels
