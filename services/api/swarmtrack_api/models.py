"""Response models of the HTTP API (what /docs shows for each resource)."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field
from swarmtrack_shared.schemas import BoxXYXY, Mat3, Track, TracksMsg, TrackStatusName, Vec3, class_name

from .classes import ObjectClassName


class _Public(BaseModel):
    # "class" is a Python keyword: such fields are named object_class here and "class" on the wire.
    model_config = ConfigDict(extra="forbid", validate_by_name=True, serialize_by_alias=True)


ClassScore = Annotated[float, Field(ge=0.0, le=1.0, description="the class's share of the track's running, "
                                                                 "score-weighted vote of its boxes' classes")]


class ErrorPublic(_Public):
    detail: str = Field(description="what was wrong")


class ValidationIssuePublic(BaseModel):
    """One problem found while validating a request (FastAPI's format; extra keys may appear)."""

    loc: list[str | int] = Field(description="where: e.g. ['query', 'limit']")
    msg: str
    type: str
    input: Any = None


class InvalidRequestPublic(_Public):
    """422: the request's parameters are invalid (each problem listed), or one message."""

    detail: str | list[ValidationIssuePublic]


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
    box_left: BoxXYXY | None = Field(None, description="left-image box (x1, y1, x2, y2, full-resolution "
                                                       "pixels) of this frame's measurement; null when predicted")
    object_class: ObjectClassName = Field(alias="class", description="the track's class: the winner of the vote "
                                                                    "of its boxes' classes")
    class_score: ClassScore

    @classmethod
    def of(cls, message: TracksMsg, track: Track) -> "TrackPublic":
        return cls(id=track.id, rig_id=message.rig_id, status=track.status, predicted=track.predicted,
                   position=track.position, velocity=track.velocity, covariance=track.covariance,
                   age=track.age, hits=track.hits, last_seen_s=track.last_seen_s,
                   updated_at=message.capture_time_s, seq=message.seq, box_left=track.box_left,
                   object_class=class_name(track.class_id), class_score=track.class_score)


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
    object_class: ObjectClassName = Field(alias="class", description="the track's class at this state (states "
                                                                    "stored before classes were known read as drone)")
    class_score: ClassScore

    @classmethod
    def of_row(cls, row: dict) -> "TrackStatePublic":
        return cls(**state_fields(row))


def state_fields(row: dict) -> dict:
    """A history row (store.COLUMNS) -> the fields of TrackStatePublic by their public names,
    covariance rebuilt whole."""
    cxx, cxy, cxz, cyy, cyz, czz = (row[k] for k in ("cxx", "cxy", "cxz", "cyy", "cyz", "czz"))
    return {
        "rig_id": row["rig_id"], "track_id": row["track_id"], "seq": row["seq"], "t": row["t"],
        "status": row["status"], "predicted": bool(row["predicted"]),
        "position": (row["x"], row["y"], row["z"]), "velocity": (row["vx"], row["vy"], row["vz"]),
        "covariance": ((cxx, cxy, cxz), (cxy, cyy, cyz), (cxz, cyz, czz)),
        "age": row["age"], "hits": row["hits"], "last_seen_s": row["last_seen_s"],
        "class": class_name(row["class_id"]), "class_score": row["class_score"],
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
    status: str = Field(description="'ok', or 'degraded' when the bus, the history writer or the history store "
                                    "is down")
    bus_connected: bool
    messages_received: int
    messages_malformed: int
    counters: dict[str, int] = Field(description="every event counter of the service")
    db_rows: int = Field(description="track states stored in the history")
    writer_queued: int = Field(description="TracksMsg waiting for the history writer")
    writer_backlog: int = Field(description="track states the writer holds unstored (most while the history "
                                            "store does not answer)")
    history: str = Field(description="where the history lives (a file, or a server without its password)")
    history_answers: bool = Field(description="whether a history read succeeds now")
    rigs: list[RigHealth]


class ProbePublic(_Public):
    status: str
    checks: dict[str, bool]


# ---- rigs and previews ---------------------------------------------------------------------
class RigPosePublic(_Public):
    """A rig's camera as its camera serves it (``keys.rig``): where it is and what it sees."""

    position_world_m: tuple[float, float, float] = Field(description="the left camera's centre, world frame")
    rotation_world_from_left: tuple[tuple[float, float, float], ...] = Field(
        description="3x3, camera (x right, y down, z forward) to world")
    view_direction: tuple[float, float, float] = Field(description="the optical axis, a unit vector in the world")
    horizontal_fov_deg: float
    vertical_fov_deg: float
    view_corners_world_m: list[tuple[float, float, float]] = Field(
        description="where the image's corners (top-left, top-right, bottom-right, bottom-left) see at 1 m "
                    "along the optical axis: with the position, the view frustum's edges")
    width: int
    height: int
    baseline_m: float


class RigPublic(_Public):
    """One rig seen on the bus and what arrived from it since the service started."""

    rig_id: str
    tracks_messages: int = Field(description="TracksMsg received")
    current_tracks: int = Field(description="tracks in its latest TracksMsg (0 when stale)")
    last_tracks_seq: int | None
    last_tracks_age_s: float | None = Field(description="seconds since the latest TracksMsg arrived")
    stale: bool = Field(description="no TracksMsg within stale_after_s")
    previews: int = Field(description="camera previews received")
    last_preview_seq: int | None
    last_preview_age_s: float | None
    services: int = Field(description="service instances reporting stats for this rig")
    pose: RigPosePublic | None = Field(None, description="the rig's camera pose and field of view, as its camera "
                                                        "serves it; None for a rig without a camera (the fused world)")


class RigsPublic(_Public):
    data: list[RigPublic]
    count: int


class PreviewBoxPublic(_Public):
    box: BoxXYXY = Field(description="x1, y1, x2, y2 in preview pixels")
    score: float
    object_class: ObjectClassName = Field(alias="class", description="the detector's class of the box")


class PreviewTrackPublic(_Public):
    id: int
    status: TrackStatusName
    predicted: bool
    box: BoxXYXY | None = Field(description="left-image box in preview pixels; null without a measurement")
    object_class: ObjectClassName = Field(alias="class", description="the track's class")


class PreviewPublic(_Public):
    """The newest camera preview of a rig (or the kept one of ``?seq=``) and the tracks of that frame."""

    rig_id: str
    seq: int = Field(description="frame of the preview; fetch the image with preview.jpg?seq=")
    capture_time_s: float
    width: int = Field(description="preview image width, pixels")
    height: int
    scale: float = Field(description="preview pixels per full-resolution pixel")
    age_s: float = Field(description="seconds since the preview arrived")
    detections: list[PreviewBoxPublic] = Field(description="left detections of the frame")
    tracks: list[PreviewTrackPublic] | None = Field(description="tracks of the same frame; null while its "
                                                                "TracksMsg has not arrived (or is no longer kept)")


# ---- other services' stats -----------------------------------------------------------------
class LatencyPublic(_Public):
    """Processing time of one stage, from the histogram of the last report interval when it had
    observations, else since the instance started."""

    count: int = Field(description="observations summarised")
    recent: bool = Field(description="true: over the last report interval; false: since start")
    mean_ms: float | None
    p50_ms: float | None
    p95_ms: float | None
    p99_ms: float | None


class ServicePublic(_Public):
    """One service instance, from its latest ServiceStats report."""

    rig_id: str
    service: str
    instance: str
    up: bool = Field(description="a report arrived within down_after_s")
    seq: int = Field(description="number of the latest report")
    uptime_s: float
    report_age_s: float = Field(description="seconds since the latest report arrived")
    counters: dict[str, int] = Field(description="running totals since the instance started")
    gauges: dict[str, int] = Field(description="levels at the report, e.g. tracks.alive")
    rates: dict[str, float] = Field(description="per-second increase of each total over the last report "
                                                "interval; empty after the first report")
    latency: dict[str, LatencyPublic]


class ServicesPublic(_Public):
    data: list[ServicePublic]
    count: int
    up: int = Field(description="instances up")
