"""The tracker's state as plain data, so a restarted tracker can go on with the same tracks (pure, no I/O).

``Tracker3D.export_state`` returns a ``TrackerState``; ``TrackerState.to_dict`` / ``from_dict``
turn it into JSON-able lists and back (every shape checked); ``Tracker3D.restore_state`` loads
it. The service decides where it is written and whether it is still fresh enough to use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kalman

STATE_VERSION = 1


@dataclass(frozen=True)
class TrackerState:
    """Every live track's filter state and bookkeeping. N = number of live tracks."""

    last_t: float | None  # capture time of the last update, s
    next_id: int
    ids: np.ndarray  # (N,) int64
    status: np.ndarray  # (N,) int8 TrackStatus
    states: np.ndarray  # (N, 6) position, velocity
    state_covs: np.ndarray  # (N, 6, 6)
    ages: np.ndarray  # (N,) frames since birth
    hits: np.ndarray  # (N,) measurements so far
    misses: np.ndarray  # (N,) consecutive frames without a measurement
    last_seen: np.ndarray  # (N,) time of the last measurement, s
    last_measured: np.ndarray  # (N, 3) filtered position at the last measurement

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def to_dict(self) -> dict:
        """JSON-able (floats survive a JSON round trip exactly)."""
        return {"version": STATE_VERSION, "last_t": self.last_t, "next_id": int(self.next_id),
                "ids": self.ids.tolist(), "status": self.status.tolist(), "states": self.states.tolist(),
                "state_covs": self.state_covs.tolist(), "ages": self.ages.tolist(), "hits": self.hits.tolist(),
                "misses": self.misses.tolist(), "last_seen": self.last_seen.tolist(),
                "last_measured": self.last_measured.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> "TrackerState":
        """The inverse of ``to_dict``; ValueError naming what is wrong (a damaged or foreign file)."""
        if not isinstance(data, dict) or data.get("version") != STATE_VERSION:
            raise ValueError(f"not a version {STATE_VERSION} tracker state")
        try:
            ids = np.asarray(data["ids"], dtype=np.int64).reshape(-1)
            n = ids.shape[0]
            state = cls(
                last_t=None if data["last_t"] is None else float(data["last_t"]),
                next_id=int(data["next_id"]),
                ids=ids,
                status=np.asarray(data["status"], dtype=np.int8).reshape(n),
                states=np.asarray(data["states"], dtype=float).reshape(n, kalman.STATE_DIM),
                state_covs=np.asarray(data["state_covs"], dtype=float).reshape(n, kalman.STATE_DIM,
                                                                               kalman.STATE_DIM),
                ages=np.asarray(data["ages"], dtype=np.int64).reshape(n),
                hits=np.asarray(data["hits"], dtype=np.int64).reshape(n),
                misses=np.asarray(data["misses"], dtype=np.int64).reshape(n),
                last_seen=np.asarray(data["last_seen"], dtype=float).reshape(n),
                last_measured=np.asarray(data["last_measured"], dtype=float).reshape(n, 3),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"malformed tracker state: {exc}") from None
        state.validate()
        return state

    def validate(self) -> None:
        if self.last_t is not None and not math.isfinite(self.last_t):
            raise ValueError("last_t must be finite")
        if len(self) and (self.ids.min() < 1 or self.next_id <= self.ids.max()):
            raise ValueError("ids must be >= 1 and below next_id")
        if len(np.unique(self.ids)) != len(self):
            raise ValueError("ids must be unique")
        if not np.all(np.isin(self.status, (0, 1, 2))):
            raise ValueError("unknown track status")
        for name in ("states", "state_covs", "last_seen", "last_measured"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"{name} must be finite")
