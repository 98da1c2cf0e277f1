"""Message schemas of the data plane, with one strict encode and one strict decode.

Every message is a pydantic model stamped with ``schema_version``. On the wire:
- JSON messages: the body is the model's JSON; the attachment is a small JSON object
  ``{"v": 1, "type": ..., "seq": ..., "t": ..., "producer": ...}`` so that a consumer can
  route or drop a message without parsing the body.
- Stereo frames: the body is the raw bytes of the left then the right image; the attachment is
  the ``FrameHeader`` JSON (metadata rides in the attachment, images never travel as JSON).

Decoding is strict: unknown fields, a wrong version or type, a body that does not match its
attachment or a wrong image size raise ``DecodeError`` with a message saying what was wrong.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from typing import Annotated, ClassVar, Literal, TypeVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

SCHEMA_VERSION = 1

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]
BoxXYXY = tuple[float, float, float, float]
# Rig, service instance and worker ids: each becomes one chunk of a zenoh key (keys.py), so no
# separators, wildcards or '@'. The project's one id pattern.
ID_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"
Id = Annotated[str, Field(pattern=ID_PATTERN)]


# The object classes every stage speaks of; a class_id on the bus is an index into this tuple. The
# detector maps its model's class names onto it (a model naming a class outside it is refused at
# start), so a track's class means the same whichever model found it. Drone first: the class the
# system tracks for, and the default of every class filter (API, analytics, alerts).
OBJECT_CLASSES: tuple[str, ...] = ("drone", "bird", "airplane", "helicopter")
DRONE_CLASS = 0


def class_name(class_id: int) -> str:
    """OBJECT_CLASSES[class_id]; an id outside it is an error naming the known classes."""
    if not 0 <= class_id < len(OBJECT_CLASSES):
        raise ValueError(f"class id {class_id} is not one of {dict(enumerate(OBJECT_CLASSES))}")
    return OBJECT_CLASSES[class_id]


def class_id_of(name: str) -> int:
    """The id of a class name (case-insensitive); an unknown name is an error naming the known ones."""
    try:
        return OBJECT_CLASSES.index(name.strip().lower())
    except ValueError:
        raise ValueError(f"unknown object class {name!r}: known are {', '.join(OBJECT_CLASSES)}") from None


#: The selection of every class, wherever classes are chosen by name (the API's ``?class=``,
#: monocular mode's ``--class``).
ALL_CLASSES = "all"


def class_ids(values: Iterable[str]) -> tuple[int, ...] | None:
    """Class selections (each ``all`` or a comma list of names) -> the sorted class ids they
    select; ``None`` (no filter) for ``all`` or when every class is named. An unknown name is an
    error naming the known ones."""
    ids: set[int] = set()
    for value in values:
        if value == ALL_CLASSES:
            return None
        ids.update(class_id_of(name) for name in value.split(","))
    return None if len(ids) == len(OBJECT_CLASSES) else tuple(sorted(ids))


class DecodeError(ValueError):
    """A message that cannot be decoded; the text says why."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Message(_Strict):
    """Common header of every data-plane message."""

    kind: ClassVar[str] = "message"
    schema_version: Literal[1] = SCHEMA_VERSION
    rig_id: Id
    seq: int = Field(ge=0)
    capture_time_s: float = Field(description="capture time of the frame, seconds (epoch or sim clock)")
    producer: str = Field("", max_length=128, description="service instance that published this")


def carried_header(source: Message, producer: str) -> dict:
    """The header fields a stage's message takes over from the message it was made from.

    Every message of one frame keeps the frame's rig, seq and capture time, so latency and
    ordering can be followed downstream; only the producer changes. Use as
    ``DetectionsMsg(**carried_header(frame_header, instance), left=..., ...)``.
    """
    return {"rig_id": source.rig_id, "seq": source.seq, "capture_time_s": source.capture_time_s,
            "producer": producer}


# ---- frames ---------------------------------------------------------------------------------
class FrameHeader(Message):
    """Metadata of one stereo frame; rides in the attachment of the frame's binary payload."""

    kind: ClassVar[str] = "frame"
    width: int = Field(gt=0, le=16384)
    height: int = Field(gt=0, le=16384)
    encoding: Literal["bgr8", "jpeg"] = "bgr8"
    left_bytes: int = Field(ge=0, description="length of the left image in the payload")
    right_bytes: int = Field(ge=0, description="length of the right image in the payload")


def raw_pair_bytes(width: int, height: int) -> int:
    """The payload of one raw (bgr8) stereo pair of width x height views."""
    return 2 * width * height * 3


def encode_frame(header_fields: dict, left: np.ndarray, right: np.ndarray, encoding: str = "bgr8",
                 jpeg_quality: int = 90) -> tuple[bytes, bytes]:
    """Stereo pair (H, W, 3) uint8 BGR x2 -> (payload, attachment)."""
    if left.shape != right.shape or left.ndim != 3 or left.shape[2] != 3 or left.dtype != np.uint8:
        raise ValueError(f"left/right must be equal (H, W, 3) uint8 images, got {left.shape} {right.shape}")
    height, width = left.shape[:2]
    if encoding == "bgr8":  # memoryviews: the pair is copied once, into the payload, not once more per view
        left_b, right_b = memoryview(np.ascontiguousarray(left)), memoryview(np.ascontiguousarray(right))
    elif encoding == "jpeg":
        import cv2

        params = [int(cv2.IMWRITE_JPEG_QUALITY), int(jpeg_quality)]
        left_b = memoryview(cv2.imencode(".jpg", left, params)[1])
        right_b = memoryview(cv2.imencode(".jpg", right, params)[1])
    else:
        raise ValueError(f"unknown frame encoding {encoding!r}")
    header = FrameHeader(width=width, height=height, encoding=encoding, left_bytes=left_b.nbytes,
                         right_bytes=right_b.nbytes, **header_fields)
    return b"".join((left_b, right_b)), header.model_dump_json().encode()


def decode_frame(payload: bytes, attachment: bytes | None) -> tuple[FrameHeader, np.ndarray, np.ndarray]:
    """(payload, attachment) -> (header, left (H, W, 3) uint8, right (H, W, 3) uint8)."""
    if not attachment:
        raise DecodeError("frame without attachment: the FrameHeader is missing")
    header = _validate(FrameHeader, attachment)
    if len(payload) != header.left_bytes + header.right_bytes:
        raise DecodeError(f"frame payload is {len(payload)} bytes, header says "
                          f"{header.left_bytes} + {header.right_bytes}")
    view = memoryview(payload)  # slices of a view share the payload: no copy of the 1.9 MB images
    left_b, right_b = view[: header.left_bytes], view[header.left_bytes:]
    shape = (header.height, header.width, 3)
    if header.encoding == "bgr8":
        expected = header.width * header.height * 3
        if header.left_bytes != expected or header.right_bytes != expected:
            raise DecodeError(f"bgr8 frame of {header.width}x{header.height} needs {expected} bytes a view")
        left = np.frombuffer(left_b, np.uint8).reshape(shape)
        right = np.frombuffer(right_b, np.uint8).reshape(shape)
    else:
        import cv2

        left = cv2.imdecode(np.frombuffer(left_b, np.uint8), cv2.IMREAD_COLOR)
        right = cv2.imdecode(np.frombuffer(right_b, np.uint8), cv2.IMREAD_COLOR)
        if left is None or right is None or left.shape != shape or right.shape != shape:
            raise DecodeError("jpeg frame does not decode to the size its header states")
    return header, left, right


class FrameDroppedMsg(Message):
    """Frame ``seq`` was captured but will not be detected: no detections, points or tracks follow
    (a late result of a frame announced ``worker_lost`` or ``ack_timeout`` is dropped as late)."""

    kind: ClassVar[str] = "dropped"
    reason: Literal["no_detector", "worker_lost", "ack_timeout", "camera_behind"] = Field(
        description="no_detector: every detector was busy (or none was there); worker_lost: the detector it "
        "was sent to died (its liveliness token went) without answering; ack_timeout: never answered within "
        "the camera's ack_timeout_s; camera_behind: a simulated rig that fell a frame interval behind its "
        "frame clock skipped it (not rendered), as a camera does not send the past late")


# ---- detections -----------------------------------------------------------------------------
class Detection(_Strict):
    """One box in image pixels (x1, y1, x2, y2), after NMS."""

    box: BoxXYXY
    score: float = Field(ge=0.0, le=1.0)
    class_id: int = Field(0, ge=0, lt=len(OBJECT_CLASSES), description="index into OBJECT_CLASSES")
    disparity_px: float | None = Field(
        None, description="left boxes only: sub-pixel disparity of the object, matched along the right "
        "image's rows by the detector (None: not measured)")


class DetectionsMsg(Message):
    """Detections of both views of one stereo frame."""

    kind: ClassVar[str] = "detections"
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    left: list[Detection]
    right: list[Detection]
    detect_ms: float = Field(0.0, ge=0.0, description="time the detector spent on this pair")


# ---- 3D points ------------------------------------------------------------------------------
class Point3D(_Strict):
    """One triangulated object: world position in metres and its covariance (m^2)."""

    position: Vec3
    covariance: Mat3
    score: float = Field(ge=0.0, le=1.0)
    class_id: int = Field(0, ge=0, lt=len(OBJECT_CLASSES), description="the pair's class (OBJECT_CLASSES): "
                          "the left box's, or the right box's where that one scores higher")
    disparity_px: float
    left_box: BoxXYXY
    right_box: BoxXYXY


class PointsMsg(Message):
    """Triangulated points of one frame, in the world frame."""

    kind: ClassVar[str] = "points"
    points: list[Point3D]
    unmatched_left: int = Field(0, ge=0)
    unmatched_right: int = Field(0, ge=0)


# ---- tracks ---------------------------------------------------------------------------------
TrackStatusName = Literal["tentative", "confirmed", "lost"]


class Track(_Strict):
    """One track's state at the frame's capture time (world frame)."""

    id: int = Field(ge=1)
    status: TrackStatusName
    predicted: bool = Field(description="no measurement this frame: position is the filter's prediction")
    position: Vec3
    velocity: Vec3
    covariance: Mat3
    age: int = Field(ge=0, description="frames since the track was born")
    hits: int = Field(ge=0, description="frames with a measurement")
    last_seen_s: float = Field(description="capture time of the last measurement")
    box_left: BoxXYXY | None = Field(None, description="left-image box of this frame's measurement, if any")
    class_id: int = Field(0, ge=0, lt=len(OBJECT_CLASSES), description="the track's class (OBJECT_CLASSES): "
                          "the winner of the running, score-weighted vote of its measurements' classes")
    class_score: float = Field(1.0, ge=0.0, le=1.0, description="the winning class's share of that vote")


class TracksMsg(Message):
    kind: ClassVar[str] = "tracks"
    tracks: list[Track]


# ---- ground truth ---------------------------------------------------------------------------
class TruthDrone(_Strict):
    id: int = Field(ge=1)
    position: Vec3
    velocity: Vec3
    box_left: BoxXYXY | None
    box_right: BoxXYXY | None
    visible_left: float = Field(ge=0.0, le=1.0)
    visible_right: float = Field(ge=0.0, le=1.0)


class TruthMsg(Message):
    """Simulator ground truth for one frame (world frame)."""

    kind: ClassVar[str] = "truth"
    drones: list[TruthDrone]


# ---- swarm analytics -------------------------------------------------------------------------
class CloseApproach(_Strict):
    """Two tracks predicted (constant velocity) to come within the alert separation."""

    track_a: int
    track_b: int
    time_to_closest_s: float = Field(ge=0, description="from the frame's capture time")
    closest_distance_m: float = Field(ge=0)
    distance_now_m: float = Field(ge=0)


class SwarmAnalyticsMsg(Message):
    """Swarm figures of the confirmed tracks of frame ``seq`` (world frame)."""

    kind: ClassVar[str] = "analytics"
    count: int = Field(ge=0)
    centroid: Vec3 | None
    extent: Vec3 | None = Field(description="axis-aligned bounding box size, m")
    density_per_m3: float | None = Field(description="count / bounding-box volume; None when the box is flat")
    mean_nearest_neighbour_m: float | None
    polarisation: float | None = Field(description="|mean unit velocity|: 1 aligned, ~0 disordered")
    separation_m: float = Field(gt=0, description="alert distance used")
    horizon_s: float = Field(ge=0, description="prediction horizon used")
    close_approaches: list[CloseApproach]


# ---- preview and service health ------------------------------------------------------------
class PreviewHeader(Message):
    """Attachment of a preview JPEG: the left image of frame ``seq``, scaled by ``scale``."""

    kind: ClassVar[str] = "preview"
    width: int = Field(gt=0, description="preview image width (pixels)")
    height: int = Field(gt=0)
    scale: float = Field(gt=0, le=1, description="preview pixels per full-resolution pixel")
    detections: list[Detection] = Field(description="left detections, full-resolution pixels")


class LatencyHistogram(_Strict):
    """Cumulative counts of processing times per upper bound (Prometheus' histogram layout)."""

    bounds_ms: tuple[float, ...]
    counts: tuple[int, ...] = Field(description="observations <= each bound, cumulative")
    count: int = Field(ge=0)
    sum_ms: float = Field(ge=0)


class ServiceStats(Message):
    """Counters and latency histograms of one service instance since it started.

    ``seq`` numbers the reports; ``capture_time_s`` is the wall time of the report.
    """

    kind: ClassVar[str] = "stats"
    service: Id
    uptime_s: float = Field(ge=0)
    counters: dict[str, int]
    latency: dict[str, LatencyHistogram] = Field(default_factory=dict)


# ---- one encode, one decode -----------------------------------------------------------------
M = TypeVar("M", bound=Message)
JSON_MESSAGES: dict[str, type[Message]] = {
    cls.kind: cls for cls in (DetectionsMsg, PointsMsg, TracksMsg, TruthMsg, ServiceStats, SwarmAnalyticsMsg,
                              FrameDroppedMsg)
}


def encode(msg: Message) -> tuple[bytes, bytes]:
    """Message -> (payload JSON bytes, attachment JSON bytes)."""
    if type(msg).kind not in JSON_MESSAGES:
        raise TypeError(f"{type(msg).__name__} is not a JSON data-plane message")
    return msg.model_dump_json().encode(), json_attachment(msg.schema_version, msg.kind, msg.seq,
                                                           msg.capture_time_s, msg.producer)


def json_attachment(version, kind: str, seq, capture_time_s, producer) -> bytes:
    """The attachment ``encode`` gives a JSON message: ``{"v", "type", "seq", "t", "producer"}``
    as compact JSON. A recording rebuilds it from a stored body's fields, whatever their values."""
    meta = {"v": version, "type": kind, "seq": seq, "t": capture_time_s, "producer": producer}
    return json.dumps(meta, separators=(",", ":")).encode()


def decode(cls: type[M], payload: bytes, attachment: bytes | None) -> M:
    """(payload, attachment) -> a ``cls`` message; raises DecodeError on anything malformed."""
    if not attachment:
        raise DecodeError(f"{cls.kind} message without attachment")
    try:
        meta = json.loads(attachment)
    except (ValueError, UnicodeDecodeError) as exc:
        raise DecodeError(f"attachment is not JSON: {exc}") from None
    if not isinstance(meta, dict):
        raise DecodeError("attachment must be a JSON object")
    if meta.get("v") != SCHEMA_VERSION:
        raise DecodeError(f"unsupported schema version {meta.get('v')!r} (this build reads {SCHEMA_VERSION})")
    if meta.get("type") != cls.kind:
        raise DecodeError(f"expected a {cls.kind} message, attachment says {meta.get('type')!r}")
    msg = _validate(cls, payload)
    if meta.get("seq") != msg.seq:
        raise DecodeError(f"attachment seq {meta.get('seq')!r} does not match body seq {msg.seq}")
    return msg


def encode_preview(header_fields: dict, left: "np.ndarray", detections: list[Detection], max_width: int = 640,
                   quality: int = 70) -> tuple[bytes, bytes]:
    """Left image (H, W, 3) uint8 BGR -> (JPEG payload, PreviewHeader attachment), downscaled."""
    import cv2

    scale = min(1.0, max_width / left.shape[1])
    small = cv2.resize(left, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else left
    jpeg = cv2.imencode(".jpg", small, [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])[1].tobytes()
    header = PreviewHeader(width=small.shape[1], height=small.shape[0], scale=scale, detections=detections,
                           **header_fields)
    return jpeg, header.model_dump_json().encode()


def decode_preview(payload: bytes, attachment: bytes | None) -> tuple[PreviewHeader, bytes]:
    """(payload, attachment) -> (header, JPEG bytes); the JPEG is checked for its magic bytes only."""
    if not attachment:
        raise DecodeError("preview without attachment: the PreviewHeader is missing")
    header = _validate(PreviewHeader, attachment)
    if not payload.startswith(b"\xff\xd8"):
        raise DecodeError("preview payload is not a JPEG image")
    return header, payload


def _validate(cls: type[M], raw: bytes) -> M:
    try:
        return cls.model_validate_json(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "<body>"
        raise DecodeError(f"invalid {cls.kind}: {where}: {first['msg']} ({exc.error_count()} error(s))") from None
