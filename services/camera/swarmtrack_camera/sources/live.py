"""Live cameras: two devices or streams, grabbed together, reconnected with backoff."""

from __future__ import annotations

import logging
import time
from typing import Any, Callable, TypeVar

import cv2

from swarmtrack_camera.rectify import Rectifier

from .base import FrameSource, SourceError, SourceOpenError
from .config import BackoffPolicy, LiveStereoConfig

logger = logging.getLogger(__name__)
T = TypeVar("T")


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


