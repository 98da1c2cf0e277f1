"""``swarmtrack rerun``: the swarm in Rerun (rerun-sdk), from the live bus or from a recording.

    swarmtrack rerun --out run.rrd [--rig rig0] [--router tcp/127.0.0.1:7447] [--duration S]
    swarmtrack rerun --connect rerun+http://127.0.0.1:9876/proxy      # a running viewer (`rerun`)
    swarmtrack rerun --out run.rrd --recording run.mcap               # convert a recording

What is logged (timelines ``capture_time`` (the frame's capture time: a timestamp, or for a
clock that does not count from the Unix epoch, as a simulator's may, a duration) and ``seq``):
- ``world``: the rig model's world, Z up;
- ``world/tracks``: every track's position (``Points3D``, labelled ``#<id>`` and coloured by status
  for a drone, ``#<id> <class>`` in the class's colour for any other class: ``geometry.CLASS_COLOURS``),
  ``world/tracks/covariance`` (2-sigma ``Ellipsoids3D``), ``world/tracks/velocity`` (``Arrows3D``,
  1 s of travel), ``world/tracks/trails`` (``LineStrips3D``, the last positions of each track);
- ``world/<rig>/left`` and ``world/<rig>/right``: each camera's pose (``Transform3D``) and
  ``Pinhole`` (the rig's intrinsics, OpenCV's x right / y down / z forward), its image
  (``.../image``, ``EncodedImage`` JPEG) and its detections (``.../image/detections``, ``Boxes2D``
  labelled by score, a non-drone's also by class, and coloured as the tracks are).
A viewer address must be on loopback unless ``--allow-remote``.
"""

from __future__ import annotations

import logging
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import rerun as rr

from swarmtrack_shared import schemas
from swarmtrack_shared.net import is_loopback
from swarmtrack_shared.rig import StereoRig

from .geometry import (
    DETECTION_COLOUR,
    Trails,
    detection_colour,
    detection_label,
    ellipsoid,
    frame_jpegs,
    is_drone,
    track_colour,
    track_label,
)
from .mcap_io import RecordingReader

log = logging.getLogger("swarmtrack.viewers")
APPLICATION_ID = "swarmtrack"
DEFAULT_VIEWER = "rerun+http://127.0.0.1:9876/proxy"
RERUN_TOPICS = ("frames", "detections", "tracks")


def _rgb(colour: tuple[float, float, float]) -> list[int]:
    return [int(round(255 * c)) for c in colour]


# Capture times from here on (2001-09-09) are read as Unix-epoch seconds.
EPOCH_CLOCK_FROM_S = 1e9


class RerunLogger:
    """Bus samples -> one ``rr.RecordingStream`` (one thread feeds it)."""

    def __init__(self, stream: rr.RecordingStream, trail_length: int = 50, jpeg_quality: int = 85) -> None:
        self.stream, self.trails, self.jpeg_quality = stream, Trails(trail_length), jpeg_quality
        self.rigs: dict[str, StereoRig] = {}
        self.undecodable = 0
        self._capture_kind: str | None = None  # "timestamp" or "duration", fixed by the first message
        stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def set_rig(self, rig: StereoRig) -> None:
        """Both cameras as pinhole cameras at their poses (static: a rig does not move)."""
        self.rigs[rig.rig_id] = rig
        r, t = rig.R_world_from_left, rig.t_world_from_left
        k = rig.K
        for view, position in (("left", t), ("right", t + r @ np.array([rig.baseline_m, 0.0, 0.0]))):
            path = f"world/{rig.rig_id}/{view}"
            self.stream.log(path, rr.Transform3D(translation=position, mat3x3=r), static=True)
            self.stream.log(path, rr.Pinhole(image_from_camera=k, resolution=[rig.width, rig.height],
                                             camera_xyz=rr.ViewCoordinates.RDF), static=True)

    def handle(self, topic: str, key: str, receive_ns: int, payload: bytes, attachment: bytes | None) -> None:
        try:
            if topic == "frames":
                self._frame(*schemas.decode_frame(payload, attachment), payload)
            elif topic == "detections":
                self._detections(schemas.decode(schemas.DetectionsMsg, payload, attachment))
            elif topic == "tracks":
                self._tracks(schemas.decode(schemas.TracksMsg, payload, attachment))
        except schemas.DecodeError:
            self.undecodable += 1

    def _at(self, msg: schemas.Message) -> None:
        if self._capture_kind is None:
            # A Rerun timeline keeps its first type; epoch seconds shown as a duration read
            # "20810 days 12:23:27", so they are a timestamp, and a clock from 0 a duration.
            self._capture_kind = "timestamp" if msg.capture_time_s >= EPOCH_CLOCK_FROM_S else "duration"
        self.stream.set_time("capture_time", **{self._capture_kind: float(msg.capture_time_s)})
        self.stream.set_time("seq", sequence=int(msg.seq))

    def _frame(self, header: schemas.FrameHeader, left: np.ndarray, right: np.ndarray, payload: bytes) -> None:
        self._at(header)
        for view, data in zip(("left", "right"), frame_jpegs(header, left, right, payload, self.jpeg_quality)):
            self.stream.log(f"world/{header.rig_id}/{view}/image", rr.EncodedImage(contents=data, media_type="image/jpeg"))

    def _detections(self, msg: schemas.DetectionsMsg) -> None:
        self._at(msg)
        for view, boxes in (("left", msg.left), ("right", msg.right)):
            array = np.array([d.box for d in boxes], dtype=np.float32).reshape(-1, 4)
            # drone boxes only: the one colour of them all, logged once, as before classes
            colours = (_rgb(DETECTION_COLOUR) if all(is_drone(d.class_id) for d in boxes)
                       else [_rgb(detection_colour(d.class_id)) for d in boxes])
            self.stream.log(f"world/{msg.rig_id}/{view}/image/detections",
                            rr.Boxes2D(array=array, array_format=rr.Box2DFormat.XYXY,
                                       labels=[detection_label(d) for d in boxes], colors=colours))

    def _tracks(self, msg: schemas.TracksMsg) -> None:
        self._at(msg)
        trails, _ = self.trails.update(msg)
        tracks = msg.tracks
        positions = np.array([t.position for t in tracks], dtype=np.float32).reshape(-1, 3)
        colours = [_rgb(track_colour(t)) for t in tracks]
        labels = [track_label(t) for t in tracks]
        self.stream.log("world/tracks", rr.Points3D(positions, labels=labels, colors=colours, radii=0.03,
                                                    class_ids=[t.id for t in tracks]))
        shapes = [ellipsoid(t.covariance) for t in tracks]
        self.stream.log("world/tracks/covariance", rr.Ellipsoids3D(
            centers=positions, half_sizes=[[d / 2.0 for d in size] for _, size in shapes],
            quaternions=[q for q, _ in shapes], colors=colours))
        self.stream.log("world/tracks/velocity", rr.Arrows3D(
            origins=positions, vectors=np.array([t.velocity for t in tracks], dtype=np.float32).reshape(-1, 3),
            colors=colours))
        self.stream.log("world/tracks/trails", rr.LineStrips3D([trails[t.id] for t in tracks], colors=colours,
                                                               labels=labels))


def open_stream(out: str | Path | None = None, connect: str | None = None,
                allow_remote: bool = False) -> rr.RecordingStream:
    """A recording stream that writes ``out`` (an .rrd file) or sends to the viewer at ``connect``."""
    if (out is None) == (connect is None):
        raise ValueError("give exactly one of an .rrd file to write or a viewer address to connect to")
    stream = rr.RecordingStream(APPLICATION_ID)
    if out is not None:
        stream.save(str(out))
    else:
        host = urlparse(connect).hostname or ""
        if not is_loopback(host) and not allow_remote:
            raise ValueError(f"viewer address {connect!r} is not on loopback; add --allow-remote to send there")
        stream.connect_grpc(connect)
    return stream


def convert_recording(recording: str | Path, stream: rr.RecordingStream, trail_length: int = 50) -> int:
    """Log a recording's frames, detections and tracks (and its rigs); -> messages logged."""
    reader = RecordingReader(recording)
    logger = RerunLogger(stream, trail_length=trail_length)
    for rig_json in reader.rigs.values():
        logger.set_rig(StereoRig.model_validate_json(rig_json))
    count = 0
    topics = [t for t in RERUN_TOPICS if any(c.topic == t for c in reader.channels)]
    for message in (reader.messages(topics) if topics else ()):
        logger.handle(message.topic, message.key, message.receive_time_ns, message.payload, message.attachment)
        count += 1
    return count
