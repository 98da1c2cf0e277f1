"""Viewer-side pictures of bus samples: Foxglove's well-known messages, built at the edge.

One ``ViewBuilder`` turns the samples of the data plane into the messages Foxglove draws
(protobuf-encoded with the schemas ``foxglove-sdk`` carries); the recorder writes them into the
MCAP file beside the samples and ``swarmtrack foxglove`` sends the same ones live, so a file and
the live bridge show the same topics:

| view topic | schema | from |
|---|---|---|
| ``/swarmtrack/<rig>/left/image``, ``.../right/image`` | ``foxglove.CompressedImage`` (JPEG) | frames |
| ``/swarmtrack/<rig>/left/calibration``, ``.../right/calibration`` | ``foxglove.CameraCalibration`` | frames + rig |
| ``/tf`` | ``foxglove.FrameTransform`` (world -> ``<rig>/left`` -> ``<rig>/right``) | frames + rig |
| ``/swarmtrack/<rig>/left/detections``, ``.../right/detections`` | ``foxglove.ImageAnnotations`` (boxes, scores) | detections |
| ``/swarmtrack/<rig>/left/tracks`` | ``foxglove.ImageAnnotations`` (track boxes and ids) | tracks |
| ``/swarmtrack/<rig>/tracks/scene`` | ``foxglove.SceneUpdate`` in ``world`` (per track: 2-sigma covariance ellipsoid, id label, velocity arrow, trail) | tracks |

A drone is drawn in its status colour (its boxes blue) and labelled by id (``#7``, a box by its
score); any other object class in that class's muted colour, its class in the label (``#7 bird``,
``bird 0.91``): ``geometry.CLASS_COLOURS``.

Frames: ``world`` (the rig model's world, Z up), ``<rig>/left`` and ``<rig>/right`` (optical:
x right, y down, z forward). The geometry (ellipsoids, trails, quaternions, colours, JPEG) is
``geometry``'s, which the Rerun and ROS 2 bridges share. No service imports this module.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from foxglove import Schema
from foxglove.messages import (
    ArrowPrimitive,
    CameraCalibration,
    Color,
    CompressedImage,
    FrameTransform,
    ImageAnnotations,
    LinePrimitive,
    LinePrimitiveLineType,
    Point2,
    Point3,
    PointsAnnotation,
    PointsAnnotationType,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    TextAnnotation,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from swarmtrack_shared import schemas
from swarmtrack_shared.rig import StereoRig

from .geometry import (
    WORLD_FRAME,
    Trails,
    detection_colour,
    detection_label,
    ellipsoid,
    frame_jpegs,
    quaternion_from_matrix,
    quaternion_x_to,
    seconds_nanoseconds,
    track_colour,
    track_label,
)

TF_TOPIC = "/tf"
VIEW_ENCODING = "protobuf"


def camera_frame(rig_id: str, view: str) -> str:
    return f"{rig_id}/{view}"


def view_topic(rig_id: str, name: str) -> str:
    """``view_topic('rig0', 'tracks/scene')`` -> ``/swarmtrack/rig0/tracks/scene``."""
    return f"/swarmtrack/{rig_id}/{name}"


@dataclass(frozen=True, slots=True)
class ViewMessage:
    """One message for a viewer: its topic, its schema and its encoded bytes."""

    topic: str
    schema: Schema
    data: bytes
    message_encoding: str = VIEW_ENCODING


def timestamp(seconds: float) -> Timestamp:
    sec, nsec = seconds_nanoseconds(seconds)
    return Timestamp(sec=sec, nsec=nsec)


def _colour(rgb: tuple[float, float, float], alpha: float = 1.0) -> Color:
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=alpha)


def _box_points(box) -> list[Point2]:
    x1, y1, x2, y2 = box
    return [Point2(x=x1, y=y1), Point2(x=x2, y=y1), Point2(x=x2, y=y2), Point2(x=x1, y=y2)]


# ---- the builder ---------------------------------------------------------------------------
class ViewBuilder:
    """Bus samples -> Foxglove messages (see the module's table). Not thread-safe: one thread
    feeds it (the recorder's writer, the bridge's worker).

    A sample that does not decode strictly gives no view (and is counted in ``undecodable``):
    the recording keeps its bytes all the same.
    """

    def __init__(self, trail_length: int = 50, jpeg_quality: int = 85) -> None:
        self.trails = Trails(trail_length)
        self.jpeg_quality = jpeg_quality
        self.rigs: dict[str, StereoRig] = {}
        self.undecodable = 0

    def set_rig(self, rig: StereoRig) -> None:
        self.rigs[rig.rig_id] = rig

    @staticmethod
    def view_channels(rig_id: str, topics: Iterable[str]) -> list[tuple[str, Schema]]:
        """(view topic, schema) of every view the bus ``topics`` of one rig give (for advertising
        them before the first sample)."""
        out: list[tuple[str, Schema]] = []
        if "frames" in topics:
            out += [(view_topic(rig_id, f"{v}/image"), CompressedImage.get_schema()) for v in ("left", "right")]
            out += [(view_topic(rig_id, f"{v}/calibration"), CameraCalibration.get_schema()) for v in ("left", "right")]
            out.append((TF_TOPIC, FrameTransform.get_schema()))
        if "detections" in topics:
            out += [(view_topic(rig_id, f"{v}/detections"), ImageAnnotations.get_schema()) for v in ("left", "right")]
        if "tracks" in topics:
            out += [(view_topic(rig_id, "tracks/scene"), SceneUpdate.get_schema()),
                    (view_topic(rig_id, "left/tracks"), ImageAnnotations.get_schema())]
        return out

    def views(self, topic: str, payload: bytes, attachment: bytes | None) -> list[ViewMessage]:
        try:
            if topic == "frames":
                return self.frame_views(*schemas.decode_frame(payload, attachment), payload=payload)
            if topic == "detections":
                return self.detection_views(schemas.decode(schemas.DetectionsMsg, payload, attachment))
            if topic == "tracks":
                return self.track_views(schemas.decode(schemas.TracksMsg, payload, attachment))
        except schemas.DecodeError:
            self.undecodable += 1
        return []

    # frames: images, calibrations, transforms
    def frame_views(self, header: schemas.FrameHeader, left: np.ndarray, right: np.ndarray,
                    payload: bytes | None = None) -> list[ViewMessage]:
        stamp = timestamp(header.capture_time_s)
        out = []
        for view, data in zip(("left", "right"), frame_jpegs(header, left, right, payload, self.jpeg_quality)):
            msg = CompressedImage(timestamp=stamp, frame_id=camera_frame(header.rig_id, view), data=data, format="jpeg")
            out.append(ViewMessage(view_topic(header.rig_id, f"{view}/image"), CompressedImage.get_schema(), msg.encode()))
        rig = self.rigs.get(header.rig_id)
        if rig is not None:
            out.extend(self.rig_views(rig, header.capture_time_s))
        return out

    def rig_views(self, rig: StereoRig, capture_time_s: float) -> list[ViewMessage]:
        """The rig's pose (world -> left -> right) and both cameras' calibrations."""
        stamp = timestamp(capture_time_s)
        qx, qy, qz, qw = quaternion_from_matrix(rig.R_world_from_left)
        tx, ty, tz = (float(v) for v in rig.t_world_from_left)
        left, right = camera_frame(rig.rig_id, "left"), camera_frame(rig.rig_id, "right")
        transforms = [
            FrameTransform(timestamp=stamp, parent_frame_id=WORLD_FRAME, child_frame_id=left,
                           translation=Vector3(x=tx, y=ty, z=tz), rotation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
            FrameTransform(timestamp=stamp, parent_frame_id=left, child_frame_id=right,
                           translation=Vector3(x=rig.baseline_m, y=0.0, z=0.0),
                           rotation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
        ]
        out = [ViewMessage(TF_TOPIC, FrameTransform.get_schema(), t.encode()) for t in transforms]
        k = [rig.fx, 0.0, rig.cx, 0.0, rig.fy, rig.cy, 0.0, 0.0, 1.0]
        for view, tx_p in (("left", 0.0), ("right", -rig.fx * rig.baseline_m)):
            calibration = CameraCalibration(
                timestamp=stamp, frame_id=camera_frame(rig.rig_id, view), width=rig.width, height=rig.height,
                distortion_model="plumb_bob", D=[0.0] * 5, K=k, R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                P=[rig.fx, 0.0, rig.cx, tx_p, 0.0, rig.fy, rig.cy, 0.0, 0.0, 0.0, 1.0, 0.0])
            out.append(ViewMessage(view_topic(rig.rig_id, f"{view}/calibration"), CameraCalibration.get_schema(),
                                   calibration.encode()))
        return out

    # detections: boxes on both images
    def detection_views(self, msg: schemas.DetectionsMsg) -> list[ViewMessage]:
        stamp = timestamp(msg.capture_time_s)
        out = []
        for view, boxes in (("left", msg.left), ("right", msg.right)):
            annotations = ImageAnnotations(
                timestamp=stamp,
                points=[PointsAnnotation(timestamp=stamp, type=PointsAnnotationType.LineLoop, points=_box_points(d.box),
                                         outline_color=_colour(detection_colour(d.class_id)), thickness=2.0)
                        for d in boxes],
                texts=[TextAnnotation(timestamp=stamp, position=Point2(x=d.box[0], y=max(d.box[1] - 4.0, 0.0)),
                                      text=detection_label(d), font_size=12.0,
                                      text_color=_colour(detection_colour(d.class_id)),
                                      background_color=_colour((0.0, 0.0, 0.0), 0.5))
                       for d in boxes])
            out.append(ViewMessage(view_topic(msg.rig_id, f"{view}/detections"), ImageAnnotations.get_schema(),
                                   annotations.encode()))
        return out

    # tracks: the 3D scene and the ids on the left image
    def track_views(self, msg: schemas.TracksMsg) -> list[ViewMessage]:
        stamp = timestamp(msg.capture_time_s)
        trails, gone = self.trails.update(msg)
        entities = [self._track_entity(stamp, track, trails[track.id]) for track in msg.tracks]
        deletions = [SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletionType.MatchingId, id=f"track-{i}")
                     for i in gone]
        scene = SceneUpdate(deletions=deletions, entities=entities)
        boxed = [t for t in msg.tracks if t.box_left is not None]
        labels = ImageAnnotations(
            timestamp=stamp,
            points=[PointsAnnotation(timestamp=stamp, type=PointsAnnotationType.LineLoop, points=_box_points(t.box_left),
                                     outline_color=_colour(track_colour(t)), thickness=2.0) for t in boxed],
            texts=[TextAnnotation(timestamp=stamp, position=Point2(x=t.box_left[0], y=t.box_left[3] + 14.0),
                                  text=track_label(t), font_size=14.0, text_color=_colour(track_colour(t)),
                                  background_color=_colour((0.0, 0.0, 0.0), 0.5)) for t in boxed])
        return [ViewMessage(view_topic(msg.rig_id, "tracks/scene"), SceneUpdate.get_schema(), scene.encode()),
                ViewMessage(view_topic(msg.rig_id, "left/tracks"), ImageAnnotations.get_schema(), labels.encode())]

    @staticmethod
    def _track_entity(stamp: Timestamp, track: schemas.Track, trail: Iterable) -> SceneEntity:
        colour = track_colour(track)
        x, y, z = track.position
        (qx, qy, qz, qw), size = ellipsoid(track.covariance)
        sphere = SpherePrimitive(pose=Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
                                 size=Vector3(x=size[0], y=size[1], z=size[2]), color=_colour(colour, 0.35))
        text = TextPrimitive(pose=Pose(position=Vector3(x=x, y=y, z=z + 0.12), orientation=Quaternion(w=1.0)),
                             billboard=True, font_size=14.0, scale_invariant=True, color=_colour(colour),
                             text=f"{track_label(track)} {track.status}{' (predicted)' if track.predicted else ''}")
        arrows = []
        v = np.asarray(track.velocity, dtype=float)
        speed = float(np.linalg.norm(v))
        if speed > 1e-6:  # the arrow points along +x of its pose: rotate x onto v; 1 s of travel long
            ax, ay, az, aw = quaternion_x_to(v)
            orientation = Quaternion(x=ax, y=ay, z=az, w=aw)
            head = min(0.05, 0.3 * speed)
            arrows.append(ArrowPrimitive(pose=Pose(position=Vector3(x=x, y=y, z=z), orientation=orientation),
                                         shaft_length=max(speed - head, 0.0), shaft_diameter=0.01, head_length=head,
                                         head_diameter=0.03, color=_colour(colour)))
        lines = [LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=Pose(orientation=Quaternion(w=1.0)),
                               thickness=2.0, scale_invariant=True, points=[Point3(x=p[0], y=p[1], z=p[2]) for p in trail],
                               color=_colour(colour, 0.8))]
        return SceneEntity(timestamp=stamp, frame_id=WORLD_FRAME, id=f"track-{track.id}", spheres=[sphere],
                           texts=[text], arrows=arrows, lines=lines)
