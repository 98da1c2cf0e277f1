"""A recent snapshot of the tracker's tracks on disk, so a restarted tracker keeps their ids.

One file per rig in the state directory (beside the id ledger, ``ids.py``), rewritten every
``snapshot_interval_s`` by a write to a temporary file and an atomic rename: a crash leaves the
old snapshot or the new one, never half of one. No fsync: the snapshot only helps a restart
within seconds (``snapshot_max_age_s``), which a process crash is and a power cut is not; the
ledger, which must survive both, is fsynced.

At start a snapshot is used only when it is of this rig and fresh enough; a stale, foreign or
unreadable one is logged and ignored (the tracker starts empty; the ledger still keeps new ids
above every id handed out before).
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

from .core import TrackerState

SNAPSHOT_VERSION = 1
log = logging.getLogger("swarmtrack.tracker.snapshot")


@dataclass(frozen=True)
class Snapshot:
    state: TrackerState
    seq: int | None  # the last frame tracked
    written_at: float  # wall clock, s


class SnapshotStore:
    def __init__(self, path: Path, rig_id: str) -> None:
        self.path, self.rig_id = Path(path), rig_id

    @classmethod
    def in_dir(cls, state_dir: Path, rig_id: str) -> "SnapshotStore":
        return cls(Path(state_dir) / f"tracker-state-{rig_id}.json", rig_id)

    def write(self, state: TrackerState, seq: int | None, now: float | None = None) -> None:
        """Replace the snapshot atomically; OSError when the file cannot be written."""
        data = {"version": SNAPSHOT_VERSION, "rig_id": self.rig_id, "seq": seq,
                "written_at": time.time() if now is None else now, "state": state.to_dict()}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps(data))
        os.replace(tmp, self.path)

    def load(self, max_age_s: float, now: float | None = None) -> Snapshot | None:
        """The snapshot if it exists, is readable, of this rig and at most ``max_age_s`` old; else None
        (with a log line saying why). Never raises for a bad file."""
        if not self.path.exists():
            return None
        now = time.time() if now is None else now
        try:
            data = json.loads(self.path.read_text())
            if not isinstance(data, dict) or data.get("version") != SNAPSHOT_VERSION:
                raise ValueError(f"not a version {SNAPSHOT_VERSION} snapshot")
            if data.get("rig_id") != self.rig_id:
                raise ValueError(f"a snapshot of rig {data.get('rig_id')!r}, not {self.rig_id!r}")
            written_at = float(data["written_at"])
            seq = data.get("seq")
            if seq is not None and not isinstance(seq, int):
                raise ValueError("seq must be an integer")
            state = TrackerState.from_dict(data["state"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.warning("ignoring the tracker snapshot %s: %s", self.path, exc)
            return None
        age = now - written_at
        if age > max_age_s or age < -1.0:  # from the future: a clock that jumped back; 1 s of slack
            log.info("ignoring the tracker snapshot %s: written %.1f s ago (snapshot_max_age_s %.1f)",
                     self.path, age, max_age_s)
            return None
        return Snapshot(state, seq, written_at)
