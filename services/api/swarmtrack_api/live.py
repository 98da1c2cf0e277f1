"""What the API knows of each rig right now, in memory: the current tracks (the newest TracksMsg),
the tracks of the recent frames by seq, the newest camera previews and what arrived when.

A preview is drawn with the tracks OF ITS OWN frame: it usually arrives before them (they still
have to go through triangulation and tracking), so the lookup is by seq at read time.

TracksMsg (25 Hz) and previews (one every ~0.5 s) arrive on zenoh threads; every update takes the
one lock for a few dict/deque operations only, so those threads are never held up.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass

from swarmtrack_shared.schemas import PreviewHeader, Track, TracksMsg


@dataclass(frozen=True)
class RigSnapshot:
    """The current TracksMsg of one rig and when it arrived (monotonic receive clock)."""

    message: TracksMsg
    received_monotonic: float


@dataclass(frozen=True)
class Preview:
    """One frame's downscaled left image from a detector, and when it arrived (monotonic receive clock)."""

    header: PreviewHeader
    jpeg: bytes
    received_monotonic: float


@dataclass(frozen=True)
class RigActivity:
    """What arrived from one rig: message counts and the newest seq and arrival of each kind."""

    tracks_messages: int
    last_tracks_seq: int | None
    last_tracks_monotonic: float | None
    previews: int
    last_preview_seq: int | None
    last_preview_monotonic: float | None


_REPLAY_WINDOW_S = 2.0  # an older message within this of the newest is a replay, not a restarted clock


class _Rig:
    def __init__(self, previews_kept: int) -> None:
        self.current: RigSnapshot | None = None
        self.frames: OrderedDict[int, TracksMsg] = OrderedDict()  # by arrival; seq -> message
        self.previews: deque[Preview] = deque(maxlen=previews_kept)
        self.tracks_messages = 0
        self.previews_received = 0
        self.last_tracks: tuple[int, float] | None = None  # (seq, monotonic arrival) of the newest arrival


class LiveState:
    """Per rig: the current TracksMsg, the last ``tracks_frames`` TracksMsg by seq and the newest
    ``previews_kept`` previews. A rig silent for ``stale_after_s`` has no current tracks."""

    def __init__(self, stale_after_s: float | None, previews_kept: int, tracks_frames: int,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if previews_kept < 1 or tracks_frames < 1:
            raise ValueError(f"previews_kept and tracks_frames must be >= 1, got {previews_kept}, {tracks_frames}")
        self._stale_after_s = stale_after_s
        self._previews_kept = previews_kept
        self._tracks_frames = tracks_frames
        self._clock = clock
        self._lock = threading.Lock()
        self._rigs: dict[str, _Rig] = {}

    def _rig(self, rig_id: str) -> _Rig:
        rig = self._rigs.get(rig_id)
        if rig is None:
            rig = self._rigs[rig_id] = _Rig(self._previews_kept)
        return rig

    # ---- updates (zenoh threads) ----
    def add_tracks(self, message: TracksMsg) -> None:
        """Keep ``message`` among the recent frames, and as the rig's current one unless it is older
        (capture time) than the current, fresh one: history replayed after an outage comes before or
        among the live messages. A stale current one is always replaced (a camera restarted with an
        earlier clock)."""
        now = self._clock()
        with self._lock:
            rig = self._rig(message.rig_id)
            current = rig.current
            if (current is None or message.capture_time_s >= current.message.capture_time_s
                    or now - current.received_monotonic >= _REPLAY_WINDOW_S):
                rig.current = RigSnapshot(message, now)
            rig.frames.pop(message.seq, None)  # a repeated seq (restarted tracker) replaces the old frame
            rig.frames[message.seq] = message
            if len(rig.frames) > self._tracks_frames:
                rig.frames.popitem(last=False)
            rig.tracks_messages += 1
            rig.last_tracks = (message.seq, now)

    def add_preview(self, header: PreviewHeader, jpeg: bytes) -> None:
        preview = Preview(header, jpeg, self._clock())
        with self._lock:
            rig = self._rig(header.rig_id)
            rig.previews.append(preview)
            rig.previews_received += 1

    # ---- current tracks ----
    def current(self, include_stale: bool = False) -> dict[str, RigSnapshot]:
        """Rig id -> its current snapshot, sorted by rig id; rigs silent for ``stale_after_s`` are
        left out unless ``include_stale``."""
        with self._lock:
            snapshots = {rig_id: rig.current for rig_id, rig in self._rigs.items() if rig.current is not None}
        if not include_stale:
            snapshots = {rig: snap for rig, snap in snapshots.items() if not self.is_stale(snap)}
        return dict(sorted(snapshots.items()))

    def is_stale(self, snapshot: RigSnapshot) -> bool:
        return self._stale_after_s is not None and self.age_s(snapshot.received_monotonic) > self._stale_after_s

    def find(self, track_id: int) -> list[tuple[TracksMsg, Track]]:
        """Every (message, track) with this id among the fresh rigs (ids are unique per rig only)."""
        found = []
        for snapshot in self.current().values():
            for track in snapshot.message.tracks:
                if track.id == track_id:
                    found.append((snapshot.message, track))
        return found

    # ---- recent frames and previews ----
    def preview(self, rig_id: str, seq: int | None = None) -> Preview | None:
        """The newest preview of the rig, or the kept one of frame ``seq``; ``None`` if there is none."""
        with self._lock:
            rig = self._rigs.get(rig_id)
            previews = list(rig.previews) if rig else []
        for preview in reversed(previews):
            if seq is None or preview.header.seq == seq:
                return preview
        return None

    def tracks_at(self, rig_id: str, seq: int) -> TracksMsg | None:
        """The TracksMsg of frame ``seq`` if it arrived and is still among the kept frames."""
        with self._lock:
            rig = self._rigs.get(rig_id)
            return rig.frames.get(seq) if rig else None

    def age_s(self, monotonic: float) -> float:
        """Seconds since an arrival stamped ``monotonic`` (a snapshot's, a preview's)."""
        return self._clock() - monotonic

    def activity(self) -> dict[str, RigActivity]:
        """Rig id -> what arrived from it, sorted by rig id."""
        with self._lock:
            rigs = {rig_id: RigActivity(
                tracks_messages=rig.tracks_messages,
                last_tracks_seq=rig.last_tracks[0] if rig.last_tracks else None,
                last_tracks_monotonic=rig.last_tracks[1] if rig.last_tracks else None,
                previews=rig.previews_received,
                last_preview_seq=rig.previews[-1].header.seq if rig.previews else None,
                last_preview_monotonic=rig.previews[-1].received_monotonic if rig.previews else None,
            ) for rig_id, rig in self._rigs.items()}
        return dict(sorted(rigs.items()))
