"""Response models of the HTTP API (what /docs shows for each resource)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field
from swarmtrack_shared.schemas import Mat3, Track, TracksMsg, TrackStatusName, Vec3


class _Public(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ErrorPublic(_Public):
    detail: str = Field(description="what was wrong")


class TrackPublic(_Public):
    """One current track, world frame (metres, m/s, m^2)."""

    id: int = Field(description="track id, unique within its rig")
    rig_id: str
    status: TrackStatusName
    predicted: bool = Field(description="no measurement in the latest frame: position is a prediction")
    position: Vec3
    velocity: Vec3
    covariance: Mat3 = Field(description="position covariance, m^2")
    age: int = Field(description="frames since the track was born")
    hits: int = Field(description="frames with a measurement")
    last_seen_s: float = Field(description="capture time of the last measurement")
    updated_at: float = Field(description="capture time of the frame this state belongs to")
    seq: int = Field(description="sequence number of that frame's TracksMsg")

    @classmethod
    def of(cls, message: TracksMsg, track: Track) -> "TrackPublic":
        return cls(id=track.id, rig_id=message.rig_id, status=track.status, predicted=track.predicted,
                   position=track.position, velocity=track.velocity, covariance=track.covariance,
                   age=track.age, hits=track.hits, last_seen_s=track.last_seen_s,
                   updated_at=message.capture_time_s, seq=message.seq)


class TracksPublic(_Public):
    data: list[TrackPublic]
    count: int


class TrackStatePublic(_Public):
    """One stored state of a track (a history row)."""

    rig_id: str
    track_id: int
    seq: int
    t: float = Field(description="capture time of the frame")
    status: TrackStatusName
    predicted: bool
    position: Vec3
    velocity: Vec3
    covariance: Mat3
    age: int
    hits: int
    last_seen_s: float

    @classmethod
    def of_row(cls, row: dict) -> "TrackStatePublic":
        return cls(**state_fields(row))


def state_fields(row: dict) -> dict:
    """A history row (store.COLUMNS) -> the fields of TrackStatePublic, covariance rebuilt whole."""
    cxx, cxy, cxz, cyy, cyz, czz = (row[k] for k in ("cxx", "cxy", "cxz", "cyy", "cyz", "czz"))
    return {
        "rig_id": row["rig_id"], "track_id": row["track_id"], "seq": row["seq"], "t": row["t"],
        "status": row["status"], "predicted": bool(row["predicted"]),
        "position": (row["x"], row["y"], row["z"]), "velocity": (row["vx"], row["vy"], row["vz"]),
        "covariance": ((cxx, cxy, cxz), (cxy, cyy, cyz), (cxz, cyz, czz)),
        "age": row["age"], "hits": row["hits"], "last_seen_s": row["last_seen_s"],
    }


class HistoryPage(_Public):
    data: list[TrackStatePublic] = Field(description="states in capture-time order")
    count: int = Field(description="states in this page")
    next: str | None = Field(description="pass as ?cursor= for the next page; null on the last page")


class RigHealth(_Public):
    rig_id: str
    seq: int = Field(description="seq of the latest TracksMsg")
    tracks: int
    last_message_age_s: float = Field(description="seconds since the latest TracksMsg arrived")
    stale: bool


class HealthPublic(_Public):
    status: str = Field(description="'ok', or 'degraded' when the bus or the history writer is down")
    bus_connected: bool
    messages_received: int
    messages_malformed: int
    counters: dict[str, int] = Field(description="every event counter of the service")
    db_rows: int = Field(description="track states stored in the history")
    writer_queued: int = Field(description="TracksMsg waiting for the history writer")
    rigs: list[RigHealth]


class ProbePublic(_Public):
    status: str
    checks: dict[str, bool]
