"""Routing of frames to detector workers (pure logic, no I/O).

zenoh pub/sub fans out to every subscriber and has no competing consumers, so the camera routes
each frame explicitly to exactly one live worker. Workers announce themselves with liveliness
tokens; each result (a detections message) acknowledges its frame. A frame goes to the live
worker with the fewest frames in flight (ties: the one that got a frame longest ago), so a faster
worker takes more frames, and a worker that has ``max_in_flight`` unacknowledged frames gets none:
when every worker is busy, the frame is dropped and counted rather than queued (real time wins).

A frame sent but never answered is never silently lost: when its worker's token goes, the frames
it held wait ``leave_grace_s`` for a late answer (a worker that leaves cleanly withdraws its token
first, then finishes what it holds), and a frame unanswered after ``ack_timeout_s`` expires;
either way ``take_lost`` hands it out once, with the reason, for the camera to count and announce
as dropped (so the tracker goes past it). A result that comes after that is refused.
"""

from __future__ import annotations


WORKER_LOST, ACK_TIMEOUT = "worker_lost", "ack_timeout"  # FrameDroppedMsg reasons
CAMERA_BEHIND = "camera_behind"  # the camera's own: a simulated rig behind its frame clock


class Dispatcher:
    def __init__(self, max_in_flight: int = 2, ack_timeout_s: float = 2.0, leave_grace_s: float = 0.5) -> None:
        if max_in_flight < 1:
            raise ValueError("max_in_flight must be >= 1")
        if leave_grace_s < 0:
            raise ValueError("leave_grace_s must be >= 0")
        self.max_in_flight, self.ack_timeout_s, self.leave_grace_s = max_in_flight, ack_timeout_s, leave_grace_s
        self._in_flight: dict[str, dict[int, float]] = {}  # worker -> {seq: sent at}
        self._last_sent: dict[str, int] = {}  # worker -> dispatch counter at its last frame
        # Frames held by a worker that left: seq -> (worker, deadline of a late answer; None: not
        # yet known, set at the next call that tells the time).
        self._orphaned: dict[int, tuple[str, float | None]] = {}
        self._lost: list[tuple[int, str]] = []  # (seq, reason) not yet taken by take_lost
        self._counter = 0
        self.expired = 0  # frames never acknowledged within ack_timeout_s
        self.lost_with_worker = 0  # frames whose worker left and never answered them
        self.answered_after_leave = 0  # frames a worker finished after withdrawing its token

    @property
    def workers(self) -> list[str]:
        return sorted(self._in_flight)

    def outstanding(self) -> int:
        """Frames sent and not yet settled: neither acknowledged nor handed out by ``take_lost``."""
        return sum(map(len, self._in_flight.values())) + len(self._orphaned) + len(self._lost)

    def worker_joined(self, worker: str) -> None:
        self._in_flight.setdefault(worker, {})
        self._last_sent.setdefault(worker, -1)

    def worker_left(self, worker: str, now: float | None = None) -> list[int]:
        """Forget a worker; returns the seqs it still held. They are lost unless it answers them
        within ``leave_grace_s`` of ``now``; ``take_lost`` hands out the ones it does not."""
        self._last_sent.pop(worker, None)
        held = sorted(self._in_flight.pop(worker, {}))
        deadline = None if now is None else now + self.leave_grace_s
        for seq in held:
            self._orphaned[seq] = (worker, deadline)
        return held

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
        """Record a result; False when the frame was not in flight at that worker (e.g. it was
        already handed out as lost)."""
        if self._in_flight.get(worker, {}).pop(seq, None) is not None:
            return True
        if self._orphaned.get(seq, (None,))[0] == worker:
            del self._orphaned[seq]
            self.answered_after_leave += 1
            return True
        return False

    def take_lost(self, now: float) -> list[tuple[int, str]]:
        """Frames that will get no result, each once: (seq, ``WORKER_LOST`` or ``ACK_TIMEOUT``), by seq."""
        self._expire(now)
        for seq, (worker, deadline) in list(self._orphaned.items()):
            if deadline is None:
                self._orphaned[seq] = (worker, now + self.leave_grace_s)
            elif now >= deadline:
                del self._orphaned[seq]
                self.lost_with_worker += 1
                self._lost.append((seq, WORKER_LOST))
        lost, self._lost = sorted(self._lost), []
        return lost

    def _expire(self, now: float) -> None:
        for flight in self._in_flight.values():
            stale = [seq for seq, sent in flight.items() if now - sent > self.ack_timeout_s]
            for seq in stale:
                del flight[seq]
                self._lost.append((seq, ACK_TIMEOUT))
            self.expired += len(stale)
