"""Reordering by sequence number within a bounded window (pure logic, no I/O).

Several detector instances share one frame stream, so their results arrive out of order.
Stages whose state depends on order (the tracker) put messages back in ``seq`` order: an item is
held until every earlier seq has arrived, the window is full, or the oldest held item has waited
``timeout_s``; then the gap is skipped. The first seq is not known, so the first item waits for
the window or the timeout too (once per start). An item older than what was already released is late and
is dropped (counted), since releasing it would run time backwards.

A seq known never to come (the camera announced it dropped the frame) is marked ``gone``: the
buffer goes past it at once instead of waiting for it, so a dropped frame costs no latency.
"""

from __future__ import annotations

import heapq
from typing import Generic, TypeVar

T = TypeVar("T")


class ReorderBuffer(Generic[T]):
    def __init__(self, window: int = 8, timeout_s: float = 0.25) -> None:
        if window < 1:
            raise ValueError("window must be >= 1")
        if timeout_s < 0:
            raise ValueError("timeout_s must be >= 0")
        self.window, self.timeout_s = window, timeout_s
        self._heap: list[tuple[int, float, T]] = []  # (seq, arrival time, item)
        self._next: int | None = None  # the seq expected next
        self.late = 0  # items dropped because a later seq was already released
        self.duplicates = 0
        self.skipped = 0  # seqs given up on (gaps) after waiting
        self.gone_skipped = 0  # seqs gone past without waiting: announced as never coming
        self._gone: set[int] = set()  # seqs announced as never coming, not yet reached

    def push(self, seq: int, item: T, now: float) -> list[T]:
        """Add an item that arrived at ``now``; returns the items now releasable, in order."""
        if self._next is not None and seq < self._next:
            self.late += 1
            return self.poll(now)
        if any(s == seq for s, _, _ in self._heap):
            self.duplicates += 1
            return self.poll(now)
        heapq.heappush(self._heap, (seq, now, item))
        return self.poll(now)

    def gone(self, seq: int, now: float) -> list[T]:
        """Seq ``seq`` will never arrive (e.g. the camera dropped that frame): do not wait for it.
        Returns the items now releasable, in order."""
        if self._next is None or seq >= self._next:
            self._gone.add(seq)
            if len(self._gone) > 64 * self.window:  # announcements far ahead of anything: keep it bounded
                self._gone.discard(min(self._gone))
        return self.poll(now)

    def _pass_gone(self) -> None:
        if self._next is None or not self._gone:
            return
        while self._next in self._gone:
            self._gone.discard(self._next)
            self.gone_skipped += 1
            self._next += 1
        if self._gone and min(self._gone) < self._next:
            self._gone = {s for s in self._gone if s >= self._next}

    def poll(self, now: float) -> list[T]:
        """Release what is due without new input (call periodically so a gap cannot stall)."""
        released: list[T] = []
        self._pass_gone()
        while self._heap:
            seq, arrived, item = self._heap[0]
            # The first item waits like any other: with several detectors, frame 1's result can
            # come before frame 0's, and releasing it at once would make frame 0 late (lost).
            in_order = seq == self._next
            overdue = len(self._heap) > self.window or now - min(a for _, a, _ in self._heap) >= self.timeout_s
            if not (in_order or overdue):
                break
            heapq.heappop(self._heap)
            if self._next is not None and seq > self._next:
                self.skipped += seq - self._next
                self._gone = {s for s in self._gone if s > seq}
            self._next = seq + 1
            released.append(item)
            self._pass_gone()
        return released

    def __len__(self) -> int:
        return len(self._heap)
