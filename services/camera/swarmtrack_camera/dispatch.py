"""Routing of frames to detector workers (pure logic, no I/O).

zenoh pub/sub fans out to every subscriber and has no competing consumers, so the camera routes
each frame explicitly to exactly one live worker. Workers announce themselves with liveliness
tokens; each result (a detections message) acknowledges its frame. A frame goes to the live
worker with the fewest frames in flight (ties: the one that got a frame longest ago), so a faster
worker takes more frames, and a worker that has ``max_in_flight`` unacknowledged frames gets none:
when every worker is busy, the frame is dropped and counted rather than queued (real time wins).
"""

from __future__ import annotations


class Dispatcher:
    def __init__(self, max_in_flight: int = 2, ack_timeout_s: float = 2.0) -> None:
        if max_in_flight < 1:
            raise ValueError("max_in_flight must be >= 1")
        self.max_in_flight, self.ack_timeout_s = max_in_flight, ack_timeout_s
        self._in_flight: dict[str, dict[int, float]] = {}  # worker -> {seq: sent at}
        self._last_sent: dict[str, int] = {}  # worker -> dispatch counter at its last frame
        self._counter = 0
        self.expired = 0  # frames never acknowledged within ack_timeout_s

    @property
    def workers(self) -> list[str]:
        return sorted(self._in_flight)

    def worker_joined(self, worker: str) -> None:
        self._in_flight.setdefault(worker, {})
        self._last_sent.setdefault(worker, -1)

    def worker_left(self, worker: str) -> list[int]:
        """Forget a worker; returns the seqs it still held (lost unless it answers anyway)."""
        self._last_sent.pop(worker, None)
        return sorted(self._in_flight.pop(worker, {}))

    def choose(self, seq: int, now: float) -> str | None:
        """The worker that should detect frame ``seq``, or None when no worker can take it."""
        self._expire(now)
        candidates = [w for w, flight in self._in_flight.items() if len(flight) < self.max_in_flight]
        if not candidates:
            return None
        worker = min(candidates, key=lambda w: (len(self._in_flight[w]), self._last_sent[w], w))
        self._in_flight[worker][seq] = now
        self._counter += 1
        self._last_sent[worker] = self._counter
        return worker

    def acknowledged(self, worker: str, seq: int) -> bool:
        """Record a result; False when the frame was not in flight at that worker."""
        return self._in_flight.get(worker, {}).pop(seq, None) is not None

    def _expire(self, now: float) -> None:
        for flight in self._in_flight.values():
            stale = [seq for seq, sent in flight.items() if now - sent > self.ack_timeout_s]
            for seq in stale:
                del flight[seq]
            self.expired += len(stale)
