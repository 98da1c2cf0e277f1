"""Every rig's point sets grouped by capture time and released in time order (pure, no I/O).

Rigs deliver each frame's points when their own detector and triangulator are done with it, so
one instant arrives from each rig at a different moment and sometimes out of order. A capture
time's group waits until every awaited rig has given its set for that time (or has moved past it:
its frame was lost), or until ``max_wait_s`` after its first set arrived; groups then leave in
capture-time order, because the world tracker's time step must not run backwards. A set for a
time already released is late: counted and dropped.

Sets whose capture times lie within ``tolerance_s`` of a group's time are that instant (cameras
triggered together stamp within a few ms; half a frame interval never joins two frames).

A rig's notice that it lost its frame of an instant (``RigPoints.dropped``) fills that rig's place
in the instant's group, and says nothing of the rig's other frames: a camera that falls behind
announces the frames it skips at once, while the frame before them is still being detected, so a
notice must not count as the rig having moved past that frame (its points would then come late).
A group of notices only carries nothing: it leaves without moving the released time on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .core import RigPoints


@dataclass
class _Group:
    t: float  # capture time of the first set that opened it
    opened: float  # receive clock when it opened, s
    sets: dict[str, RigPoints] = field(default_factory=dict)


class CaptureAligner:
    def __init__(self, tolerance_s: float = 0.02, max_wait_s: float = 0.1) -> None:
        if not 0 < tolerance_s:
            raise ValueError("tolerance_s must be positive")
        self.tolerance_s, self.max_wait_s = tolerance_s, max_wait_s
        self._groups: list[_Group] = []  # by capture time
        self._released_t: float | None = None
        self._newest: dict[str, float] = {}  # rig -> newest capture time it gave points of
        self.late = 0  # sets for an instant already released
        self.duplicates = 0  # a second set of one rig for one instant
        self.incomplete = 0  # groups released by the deadline with an awaited rig missing

    def push(self, points: RigPoints, now: float) -> None:
        t = points.t
        if self._released_t is not None and t <= self._released_t + self.tolerance_s:
            self.late += 1
            return
        if not points.dropped:
            self._newest[points.rig_id] = max(t, self._newest.get(points.rig_id, t))
        group = next((g for g in self._groups if abs(g.t - t) <= self.tolerance_s), None)
        if group is None:
            group = _Group(t, now)
            self._groups.append(group)
            self._groups.sort(key=lambda g: g.t)
        if points.rig_id in group.sets:
            self.duplicates += 1
            return
        group.sets[points.rig_id] = points

    def ready(self, awaited: set[str], now: float) -> list[tuple[float, list[RigPoints]]]:
        """The groups that may go, oldest first, as (time, sets by rig id): each complete for the
        ``awaited`` rigs (a rig with a newer set counts as having passed it) or past its wait."""
        out = []
        while self._groups:
            group = self._groups[0]
            missing = {rig for rig in awaited - group.sets.keys()
                       if self._newest.get(rig, float("-inf")) <= group.t + self.tolerance_s}
            if missing and now - group.opened < self.max_wait_s:
                break
            self.incomplete += bool(missing)
            self._groups.pop(0)
            if not all(s.dropped for s in group.sets.values()):
                self._released_t = group.t
            out.append((group.t, [group.sets[rig] for rig in sorted(group.sets)]))
        return out

    def flush(self) -> list[tuple[float, list[RigPoints]]]:
        """Every group still held, oldest first (at a stop)."""
        return self.ready(set(), float("inf"))

    def __len__(self) -> int:
        return len(self._groups)
