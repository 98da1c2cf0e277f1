"""Pure logic of sources: pairing two timestamped streams, pacing to media time."""

from __future__ import annotations

from typing import Any, Callable, Iterable, Iterator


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


class Pacer:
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


