"""The tracker's state: one table of per-track arrays, and its saved part as plain data (pure, no I/O).

``Tracker3D`` keeps its tracks in a ``TrackTable`` whose columns are ``TRACK_COLUMNS`` (and its
motion model's own). ``Tracker3D.export_state`` returns a ``TrackerState``, the saved columns;
``TrackerState.to_dict`` / ``from_dict`` turn it into JSON-able lists and back (every shape
checked); ``Tracker3D.restore_state`` loads it. The service decides where it is written and
whether it is still fresh enough to use.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from swarmtrack_shared.schemas import DRONE_CLASS, OBJECT_CLASSES

from . import kalman

STATE_VERSION = 1


@dataclass(frozen=True)
class Column:
    """One per-track array: its shape after the track axis, its dtype, what a new track gets when
    ``TrackTable.extend`` is not given a value, and whether ``TrackerState`` saves it (a restored
    track starts an unsaved column at its fill)."""

    shape: tuple[int, ...] = ()
    dtype: type = float
    fill: float | tuple[float, ...] = 0.0  # a tuple: one row of a vector column
    saved: bool = True
    # Saved, but a file written before the column came has none: its tracks start at the fill.
    added_later: bool = False


# Every per-track array of Tracker3D. A new one is one line here: the table's select, extend
# and empty, and the saved state (when saved), carry it.
TRACK_COLUMNS: Mapping[str, Column] = {
    "ids": Column(dtype=np.int64),
    "status": Column(dtype=np.int8),  # TrackStatus
    "states": Column((kalman.STATE_DIM,)),  # position, velocity
    "state_covs": Column((kalman.STATE_DIM, kalman.STATE_DIM)),
    "ages": Column(dtype=np.int64),  # frames since birth
    "hits": Column(dtype=np.int64, fill=1),  # measurements so far
    "misses": Column(dtype=np.int64),  # consecutive frames without a measurement
    "last_seen": Column(),  # time of the last measurement, s
    "last_measured": Column((3,)),  # filtered position at the last measurement
    # Decayed, score-weighted votes of the classes of its measurements (schemas.OBJECT_CLASSES):
    # the track's class is the winner. A track restored from a state saved without it is a drone.
    "class_votes": Column((len(OBJECT_CLASSES),), fill=tuple(float(c == DRONE_CLASS) for c in range(len(OBJECT_CLASSES))),
                          added_later=True),
    # Not saved: a restored track starts from the configured process noise.
    "nis": Column(fill=3.0, saved=False),  # smoothed normalised innovation squared (3 dof, mean 3)
    "accel_scale": Column(fill=1.0, saved=False),  # factor on accel_std (adaptive process noise)
}


class TrackTable:
    """Per-track arrays, one row per track, each an attribute named as its column
    (``tracks.states``: (N, 6)). Rows are tracks in id order; ``select`` and ``extend`` return
    new tables, and the arrays may be replaced or written in place between them."""

    def __init__(self, columns: Mapping[str, Column], arrays: Mapping[str, np.ndarray]) -> None:
        """``arrays``: one per column, by its name."""
        if arrays.keys() != columns.keys():
            raise ValueError(f"arrays {sorted(arrays)} for columns {sorted(columns)}")
        self.columns = columns
        vars(self).update(arrays)

    @classmethod
    def empty(cls, columns: Mapping[str, Column] = TRACK_COLUMNS) -> TrackTable:
        return cls(columns, {name: np.empty((0, *c.shape), dtype=c.dtype) for name, c in columns.items()})

    def __len__(self) -> int:
        return self.ids.shape[0]  # every track has an id

    def select(self, rows: np.ndarray) -> TrackTable:
        """The tracks ``rows`` (a (N,) bool mask or indices), copied."""
        return self.select_extend(rows, 0)

    def extend(self, count: int, **values) -> TrackTable:
        """This table with ``count`` tracks appended: each column from ``values`` ((count, *shape),
        or one value for all) or else its fill."""
        return self if count == 0 and not values else self.select_extend(None, count, **values)

    def select_extend(self, rows: np.ndarray | None, count: int, **values) -> TrackTable:
        """``select(rows).extend(count, **values)`` (rows None: all), copying each column once:
        at ten thousand tracks every copy of the table is about a millisecond."""
        if unknown := set(values) - set(self.columns):
            raise ValueError(f"no such columns: {sorted(unknown)}")
        if rows is not None and np.asarray(rows).dtype == bool:
            rows = np.flatnonzero(rows)  # once, not once per column
        arrays = vars(self)
        return TrackTable(self.columns, {name: _appended(arrays[name], column, values.get(name), count, rows)
                                         for name, column in self.columns.items()})

    def saved(self) -> TrackTable:
        """The saved columns only, copied."""
        columns = saved_columns(self.columns)
        return TrackTable(columns, {name: getattr(self, name).copy() for name in columns})


def _appended(array: np.ndarray, column: Column, value, count: int, rows: np.ndarray | None = None) -> np.ndarray:
    """``array`` (its ``rows``, indices; None: all) with ``count`` rows of ``column`` after it:
    ``value`` ((count, *shape), or one value for all; None: the column's fill)."""
    kept = array.shape[0] if rows is None else len(rows)
    out = np.empty((kept + count, *column.shape), dtype=column.dtype)
    # np.take: a few times faster than fancy indexing for rows of a few entries.
    out[:kept] = array if rows is None else np.take(array, rows, axis=0)
    if count:
        out[kept:] = column.fill if value is None else value
    return out


def saved_columns(columns: Mapping[str, Column]) -> dict[str, Column]:
    return {name: c for name, c in columns.items() if c.saved}


@dataclass(frozen=True)
class TrackerState:
    """Every live track's filter state and bookkeeping: the saved columns of the track table."""

    last_t: float | None  # capture time of the last update, s
    next_id: int
    tracks: TrackTable  # the saved columns (TrackTable.saved)

    def __len__(self) -> int:
        return len(self.tracks)

    def to_dict(self) -> dict:
        """JSON-able (floats survive a JSON round trip exactly)."""
        return {"version": STATE_VERSION, "last_t": self.last_t, "next_id": int(self.next_id),
                **{name: getattr(self.tracks, name).tolist() for name in self.tracks.columns}}

    @classmethod
    def from_dict(cls, data: dict, columns: Mapping[str, Column] = TRACK_COLUMNS) -> TrackerState:
        """The inverse of ``to_dict`` for a table of ``columns`` (its saved ones); ValueError naming
        what is wrong (a damaged or foreign file)."""
        if not isinstance(data, dict) or data.get("version") != STATE_VERSION:
            raise ValueError(f"not a version {STATE_VERSION} tracker state")
        saved = saved_columns(columns)
        try:
            n = np.asarray(data["ids"]).reshape(-1).shape[0]
            # A column added later and missing from the file starts at its fill, as a restored
            # track's unsaved columns do: an upgrade keeps the tracks.
            tracks = TrackTable(saved, {
                name: _appended(np.empty((0, *c.shape), c.dtype), c, None, n) if c.added_later and name not in data
                else np.asarray(data[name], dtype=c.dtype).reshape(n, *c.shape)
                for name, c in saved.items()})
            state = cls(last_t=None if data["last_t"] is None else float(data["last_t"]),
                        next_id=int(data["next_id"]), tracks=tracks)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"malformed tracker state: {exc}") from None
        state.validate()
        return state

    def validate(self) -> None:
        ids = self.tracks.ids
        if self.last_t is not None and not math.isfinite(self.last_t):
            raise ValueError("last_t must be finite")
        if len(self) and (ids.min() < 1 or self.next_id <= ids.max()):
            raise ValueError("ids must be >= 1 and below next_id")
        if len(np.unique(ids)) != len(self):
            raise ValueError("ids must be unique")
        if not np.all(np.isin(self.tracks.status, (0, 1, 2))):
            raise ValueError("unknown track status")
        for name, column in self.tracks.columns.items():
            if np.issubdtype(column.dtype, np.floating) and not np.all(np.isfinite(getattr(self.tracks, name))):
                raise ValueError(f"{name} must be finite")
