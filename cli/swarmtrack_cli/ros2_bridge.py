"""``swarmtrack ros2-bridge``: the tracks as ROS 2 topics that a ROS 2 system on rmw_zenoh receives.

    swarmtrack ros2-bridge [--rig rig0] [--domain 0] [--node swarmtrack_bridge] [--router tcp/127.0.0.1:7447]

Off unless started. It subscribes to a rig's ``TracksMsg`` and publishes, per message, on the same
zenoh network (a ROS 2 node using rmw_zenoh_cpp connects to a router; point it at swarmtrack's,
or this bridge at the ROS router with ``--router``):
- ``/swarmtrack/<rig>/tracks/markers``: ``visualization_msgs/msg/MarkerArray`` in frame ``world``
  (a DELETEALL, then per track a 2-sigma covariance ellipsoid (SPHERE, ns ``tracks``, id = track
  id), its id (TEXT_VIEW_FACING, ``labels``), its velocity (ARROW, ``velocity``, 1 s of travel)
  and its trail (LINE_STRIP, ``trails``)). A drone's markers are in its status colour; any other
  class's are in that class's colour (``geometry.CLASS_COLOURS``), in namespaces prefixed by the
  class (``bird/tracks``, ``bird/labels``, ...; an RViz user unticks them to hide that class) and
  its text names the class (``#7 bird``); and the cameras it shows, each its view frustum
  (LINE_LIST, ns ``rigs``) and its rig id (``rig_labels``): the rig's own camera, or every rig's
  for the fused ``world`` (asked of the cameras on ``keys.rig`` every 5 s);
- ``/swarmtrack/<rig>/tracks/poses``: ``geometry_msgs/msg/PoseArray`` in ``world`` (each pose's x
  axis along the track's velocity; order as in the message).
(A ``-`` in a rig id becomes ``_`` in the ROS names.) ``ros2 topic echo
/swarmtrack/rig0/tracks/poses`` then shows them.

The wire format is rmw_zenoh_cpp's (as in its ``liveliness_utils.cpp`` and
``attachment_helpers.cpp``, ros2/rmw_zenoh, jazzy and later):
- data key ``<domain>/<topic without its leading slash>/<pkg>::msg::dds_::<Type>_/RIHS01_<sha256 hex>``
  (the type hash computed by rosbags, ``hash_rihs01``);
- payload: CDR little-endian with the ``00 01 00 00`` encapsulation header (rosbags ``serialize_cdr``);
- attachment, 33 bytes: ``int64 seq`` (from 1), ``int64 source timestamp ns`` (wall clock at
  publish), then the 16-byte gid as zenoh-ext serialises a byte array (LEB128 length 0x10, the
  bytes), little-endian: what ``zenoh.ext.z_serialize((Int64, Int64, bytes))`` gives;
- liveliness tokens ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP>/<enclave>/<namespace>/
  <node>[/<topic>/<type>/<hash>/<qos>]``, ``/`` in a name replaced by ``%`` (so the root namespace
  and enclave are ``%``); QoS reliable, volatile, keep-last 10, as a default ROS 2 publisher
  advertises it: ``::,10:,:,:,,`` (``qos_to_keyexpr`` leaves out each field equal to rmw_zenoh's
  own default, which is reliable, volatile, keep-last 42, no deadline, lifespan or lease, automatic
  liveliness, so only the depth is written; an empty depth would read as 42);
- gid (``Entity`` in ``liveliness_utils.cpp``): the XXH3-128 of the token's key expression, its low
  64 bits then its high 64 bits, each little-endian, so the gid in every attachment is the one
  ``ros2 topic info -v`` shows.
"""

from __future__ import annotations

import itertools
import logging
import re
import struct
import time
from dataclasses import dataclass

import numpy as np
import xxhash
import zenoh
from rosbags.typesys import Stores, get_typestore

from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters
from swarmtrack_shared.rig_poses import RigPoses

from .geometry import (
    CAMERA_COLOUR,
    WORLD_FRAME,
    Trails,
    ellipsoid,
    frustum_segments,
    is_drone,
    quaternion_x_to,
    seconds_nanoseconds,
    track_colour,
    track_label,
)
from .tap import BusTap

log = logging.getLogger("swarmtrack.viewers")
ADMIN_SPACE = "@ros2_lv"
DEFAULT_QOS = "::,10:,:,:,,"  # rmw_qos_profile_default: differs from rmw_zenoh's defaults in depth only
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def mangle(name: str) -> str:
    return name.replace("/", "%")


def dds_type_name(ros_type: str) -> str:
    """``visualization_msgs/msg/MarkerArray`` -> ``visualization_msgs::msg::dds_::MarkerArray_``."""
    package, kind, name = ros_type.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def type_hash(ros_type: str) -> str:
    return TYPESTORE.hash_rihs01(ros_type)


def topic_key(domain: int, topic: str, ros_type: str) -> str:
    return f"{domain}/{topic.strip('/')}/{dds_type_name(ros_type)}/{type_hash(ros_type)}"


def node_token(domain: int, zid: str, node_id: int, node: str, namespace: str = "/", enclave: str = "/") -> str:
    return f"{ADMIN_SPACE}/{domain}/{zid}/{node_id}/{node_id}/NN/{mangle(enclave)}/{mangle(namespace)}/{node}"


def publisher_token(domain: int, zid: str, node_id: int, entity_id: int, node: str, topic: str, ros_type: str,
                    namespace: str = "/", enclave: str = "/", qos: str = DEFAULT_QOS) -> str:
    return (f"{ADMIN_SPACE}/{domain}/{zid}/{node_id}/{entity_id}/MP/{mangle(enclave)}/{mangle(namespace)}/{node}/"
            f"{mangle(topic)}/{dds_type_name(ros_type)}/{type_hash(ros_type)}/{qos}")


def entity_gid(token_key: str) -> bytes:
    """rmw_zenoh's gid of the entity whose liveliness token is ``token_key``: XXH3-128 of the
    key, ``low64`` then ``high64`` as a little-endian machine lays them (the 128-bit value, little-endian)."""
    return xxhash.xxh3_128_intdigest(token_key.encode()).to_bytes(16, "little")


def attachment(seq: int, timestamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's per-sample attachment (33 bytes)."""
    if len(gid) != 16:
        raise ValueError("a gid has 16 bytes")
    return struct.pack("<qq", seq, timestamp_ns) + b"\x10" + gid


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    if len(data) != 33 or data[16] != 0x10:
        raise ValueError(f"not an rmw_zenoh attachment ({len(data)} bytes)")
    seq, stamp = struct.unpack_from("<qq", data)
    return seq, stamp, bytes(data[17:])


def ros_name_token(value: str) -> str:
    """A rig id as one ROS name token (letters, digits, _; not starting with a digit)."""
    token = re.sub(r"[^A-Za-z0-9_]", "_", value)
    return token if token[:1].isalpha() else f"r{token}"


@dataclass
class _Publisher:
    topic: str
    ros_type: str
    token: zenoh.LivelinessToken
    publisher: zenoh.Publisher
    gid: bytes
    seq: itertools.count


# ---- messages -------------------------------------------------------------------------------
def _msg(name: str):
    return TYPESTORE.types[name]


def _stamp(seconds: float):
    sec, nanosec = seconds_nanoseconds(seconds)
    return _msg("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec)


def _header(msg: schemas.TracksMsg):
    return _msg("std_msgs/msg/Header")(stamp=_stamp(msg.capture_time_s), frame_id=WORLD_FRAME)


def _point(p):
    return _msg("geometry_msgs/msg/Point")(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _pose(p, q=(0.0, 0.0, 0.0, 1.0)):
    quaternion = _msg("geometry_msgs/msg/Quaternion")(x=q[0], y=q[1], z=q[2], w=q[3])
    return _msg("geometry_msgs/msg/Pose")(position=_point(p), orientation=quaternion)


def _marker(header, ns: str, marker_id: int, kind: int, action: int = 0, pose=None, scale=(1.0, 1.0, 1.0),
            colour=(1.0, 1.0, 1.0, 1.0), points=(), text: str = ""):
    Marker = _msg("visualization_msgs/msg/Marker")
    return Marker(
        header=header, ns=ns, id=marker_id, type=kind, action=action, pose=pose or _pose((0.0, 0.0, 0.0)),
        scale=_msg("geometry_msgs/msg/Vector3")(x=scale[0], y=scale[1], z=scale[2]),
        color=_msg("std_msgs/msg/ColorRGBA")(r=colour[0], g=colour[1], b=colour[2], a=colour[3]),
        lifetime=_msg("builtin_interfaces/msg/Duration")(sec=0, nanosec=0), frame_locked=False,
        points=list(points), colors=[], texture_resource="",
        texture=_msg("sensor_msgs/msg/CompressedImage")(header=header, format="", data=np.zeros(0, np.uint8)),
        uv_coordinates=[], text=text, mesh_resource="",
        mesh_file=_msg("visualization_msgs/msg/MeshFile")(filename="", data=np.zeros(0, np.uint8)),
        mesh_use_embedded_materials=False)


def shown_rigs(rig_id: str, rigs: dict) -> list:
    """The cameras a rig's picture shows: its own, or, for a rig with no camera (the fused world),
    every rig's, by id."""
    if rig_id in rigs:
        return [rigs[rig_id]]
    return [rigs[r] for r in sorted(rigs)]


def marker_array(msg: schemas.TracksMsg, trails: dict[int, list], rigs: dict | None = None):
    """A ``visualization_msgs/msg/MarkerArray`` of one frame's tracks, and of the cameras it shows
    (``rigs``: rig id -> ``StereoRig``; ``shown_rigs``)."""
    Marker = _msg("visualization_msgs/msg/Marker")
    header = _header(msg)
    markers = [_marker(header, "", 0, Marker.SPHERE, action=Marker.DELETEALL)]
    for track in msg.tracks:
        r, g, b = track_colour(track)
        # a drone's namespaces are the parts' own names (as before classes); any other class's are
        # prefixed by it, so an RViz user hides one class alone
        prefix = "" if is_drone(track.class_id) else f"{schemas.class_name(track.class_id)}/"
        quaternion, size = ellipsoid(track.covariance)
        markers.append(_marker(header, f"{prefix}tracks", track.id, Marker.SPHERE, pose=_pose(track.position, quaternion),
                               scale=tuple(max(s, 1e-3) for s in size), colour=(r, g, b, 0.4)))
        above = (track.position[0], track.position[1], track.position[2] + 0.12)
        markers.append(_marker(header, f"{prefix}labels", track.id, Marker.TEXT_VIEW_FACING, pose=_pose(above),
                               scale=(0.0, 0.0, 0.08), colour=(r, g, b, 1.0), text=track_label(track)))
        tip = np.asarray(track.position) + np.asarray(track.velocity)
        markers.append(_marker(header, f"{prefix}velocity", track.id, Marker.ARROW, scale=(0.01, 0.03, 0.05),
                               colour=(r, g, b, 1.0), points=(_point(track.position), _point(tip))))
        markers.append(_marker(header, f"{prefix}trails", track.id, Marker.LINE_STRIP, scale=(0.01, 0.0, 0.0),
                               colour=(r, g, b, 0.8), points=[_point(p) for p in trails.get(track.id, [])]))
    for index, rig in enumerate(shown_rigs(msg.rig_id, rigs or {})):
        segments = frustum_segments(rig)
        markers.append(_marker(header, "rigs", index, Marker.LINE_LIST, scale=(0.01, 0.0, 0.0),
                               colour=(*CAMERA_COLOUR, 0.7), points=[_point(p) for p in segments.reshape(-1, 3)]))
        above = rig.t_world_from_left + (0.0, 0.0, 0.12)
        markers.append(_marker(header, "rig_labels", index, Marker.TEXT_VIEW_FACING, pose=_pose(above),
                               scale=(0.0, 0.0, 0.08), colour=(*CAMERA_COLOUR, 1.0), text=rig.rig_id))
    return _msg(MARKER_ARRAY)(markers=markers)


def pose_array(msg: schemas.TracksMsg):
    """A ``geometry_msgs/msg/PoseArray``: each track's position, its x axis along its velocity."""
    return _msg(POSE_ARRAY)(header=_header(msg),
                            poses=[_pose(t.position, quaternion_x_to(t.velocity)) for t in msg.tracks])


# ---- the bridge -------------------------------------------------------------------------------
class Ros2Bridge:
    """Tracks of one rig (or, with ``'*'``, of every rig, publishers made at a rig's first message)
    -> rmw_zenoh topics, with a node and one publisher liveliness token per topic."""

    def __init__(self, session: zenoh.Session, rig: str = "rig0", domain: int = 0, node: str = "swarmtrack_bridge",
                 namespace: str = "/", trail_length: int = 50, rig_poses_interval_s: float = 5.0) -> None:
        if not 0 <= domain <= 232:
            raise ValueError("a ROS domain id is 0..232")
        if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", node):
            raise ValueError(f"{node!r} is not a ROS node name")
        if not re.fullmatch(r"/|(/[A-Za-z][A-Za-z0-9_]*)+", namespace):
            raise ValueError(f"{namespace!r} is not an absolute ROS namespace")
        self.session, self.rig, self.domain, self.node, self.namespace = session, rig, domain, node, namespace
        self.zid = str(session.info.zid())
        self.node_id = 0
        self._entity_ids = itertools.count(1)
        self.trails = Trails(trail_length)
        self._publishers: dict[tuple[str, str], _Publisher] = {}
        self._node_token: zenoh.LivelinessToken | None = None
        self._tap = BusTap(session, ["tracks"], self._on_sample, rig=rig)
        # The cameras' poses for the rig markers: every rig's (the world view shows them all).
        self.rig_poses = RigPoses([keys.any_rig(keys.rig)], rig_poses_interval_s, Counters())
        self.published = 0
        self.undecodable = 0

    def topics(self, rig_id: str) -> dict[str, str]:
        """ROS topic name -> ROS type, for one rig."""
        base = f"{self.namespace.rstrip('/')}/swarmtrack/{ros_name_token(rig_id)}/tracks"
        return {f"{base}/markers": MARKER_ARRAY, f"{base}/poses": POSE_ARRAY}

    def start(self) -> "Ros2Bridge":
        self._node_token = self.session.liveliness().declare_token(
            node_token(self.domain, self.zid, self.node_id, self.node, self.namespace))
        if self.rig != "*":
            self._declare(self.rig)
        self._tap.start()
        self.rig_poses.start(self.session)
        log.info("ROS 2 bridge (rmw_zenoh, domain %d): %s", self.domain, ", ".join(
            t for (rig, t) in self._publishers))
        return self

    def __enter__(self) -> "Ros2Bridge":
        return self.start()

    def __exit__(self, *exc_info) -> None:
        self.stop()

    def _declare(self, rig_id: str) -> None:
        for topic, ros_type in self.topics(rig_id).items():
            if (rig_id, topic) in self._publishers:
                continue
            token_key = publisher_token(self.domain, self.zid, self.node_id, next(self._entity_ids), self.node,
                                        topic, ros_type, self.namespace)
            publisher = self.session.declare_publisher(topic_key(self.domain, topic, ros_type),
                                                       congestion_control=zenoh.CongestionControl.BLOCK,
                                                       reliability=zenoh.Reliability.RELIABLE)
            self._publishers[(rig_id, topic)] = _Publisher(
                topic, ros_type, self.session.liveliness().declare_token(token_key), publisher,
                entity_gid(token_key), itertools.count(1))

    def _on_sample(self, topic: str, key: str, receive_ns: int, payload: bytes, attachment_bytes: bytes | None) -> None:
        try:
            msg = schemas.decode(schemas.TracksMsg, payload, attachment_bytes)
        except schemas.DecodeError:
            self.undecodable += 1
            return
        self._declare(msg.rig_id)
        trails, _ = self.trails.update(msg)
        messages = {MARKER_ARRAY: marker_array(msg, trails, self.rig_poses.rigs()), POSE_ARRAY: pose_array(msg)}
        for (rig_id, _topic), pub in self._publishers.items():
            if rig_id != msg.rig_id:
                continue
            data = bytes(TYPESTORE.serialize_cdr(messages[pub.ros_type], pub.ros_type))
            pub.publisher.put(data, attachment=attachment(next(pub.seq), time.time_ns(), pub.gid))
        self.published += 1

    def stop(self) -> None:
        self._tap.stop()
        self.rig_poses.stop()
        for pub in self._publishers.values():
            pub.token.undeclare()
            pub.publisher.undeclare()
        self._publishers.clear()
        if self._node_token is not None:
            self._node_token.undeclare()
            self._node_token = None

