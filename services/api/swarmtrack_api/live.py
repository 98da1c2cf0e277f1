"""What the dashboard shows of each rig besides the current tracks: the newest camera previews and
the tracks of the recent frames, so that a preview is drawn with the tracks OF ITS OWN frame.

Previews (one every ~0.5 s) and TracksMsg (25 Hz) arrive on zenoh threads; each update takes a
lock for a dict/deque operation only. A preview usually arrives before the tracks of its frame
(those still have to go through triangulation and tracking), so the lookup is by seq at read time.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass

from swarmtrack_shared.schemas import PreviewHeader, TracksMsg


@dataclass(frozen=True)
class Preview:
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


class _RigFrames:
    def __init__(self, previews_kept: int) -> None:
        self.previews: deque[Preview] = deque(maxlen=previews_kept)
        self.tracks: OrderedDict[int, TracksMsg] = OrderedDict()  # by arrival; seq -> message
        self.tracks_messages = 0
        self.previews_received = 0
        self.last_tracks: tuple[int, float] | None = None  # (seq, monotonic arrival)


class LiveFrames:
    """Per rig: the newest ``previews_kept`` previews and the last ``tracks_frames`` TracksMsg by seq."""

    def __init__(self, previews_kept: int, tracks_frames: int, clock: Callable[[], float] = time.monotonic) -> None:
        if previews_kept < 1 or tracks_frames < 1:
            raise ValueError(f"previews_kept and tracks_frames must be >= 1, got {previews_kept}, {tracks_frames}")
        self._previews_kept = previews_kept
        self._tracks_frames = tracks_frames
        self._clock = clock
        self._lock = threading.Lock()
        self._rigs: dict[str, _RigFrames] = {}

    def _rig(self, rig_id: str) -> _RigFrames:
        rig = self._rigs.get(rig_id)
        if rig is None:
            rig = self._rigs[rig_id] = _RigFrames(self._previews_kept)
        return rig

    def add_tracks(self, message: TracksMsg) -> None:
        now = self._clock()
        with self._lock:
            rig = self._rig(message.rig_id)
            rig.tracks.pop(message.seq, None)  # a repeated seq (restarted tracker) replaces the old frame
            rig.tracks[message.seq] = message
            if len(rig.tracks) > self._tracks_frames:
                rig.tracks.popitem(last=False)
            rig.tracks_messages += 1
            rig.last_tracks = (message.seq, now)

    def add_preview(self, header: PreviewHeader, jpeg: bytes) -> None:
        preview = Preview(header, jpeg, self._clock())
        with self._lock:
            rig = self._rig(header.rig_id)
            rig.previews.append(preview)
            rig.previews_received += 1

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
            return rig.tracks.get(seq) if rig else None

    def age_s(self, monotonic: float) -> float:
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
