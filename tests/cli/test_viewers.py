"""Viewers at the edge: recordings Foxglove decodes, the live Foxglove bridge, Rerun, ROS 2 (rmw_zenoh).

Recordings are read back with the ``mcap`` reader and every channel decoded with its own schema
(jsonschema for JSON, protobuf from the channel's FileDescriptorSet); the bridges run over a
real zenoh router on loopback.
"""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import subprocess
import sys
import time

import cv2
import jsonschema
import numpy as np
import pytest
import xxhash
import zenoh
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap.writer import Writer
from swarmtrack_cli import mcap_io
from swarmtrack_cli.record import Recorder
from swarmtrack_cli.topics import TOPICS, topic_of_key
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import wait_for
from swarmtrack_shared.rig import StereoRig
from swarmtrack_shared.testing import client_session

RIG = "rig0"


def stereo_frame(seq: int) -> tuple[bytes, bytes]:
    left = np.full((48, 64, 3), 200, np.uint8)
    cv2.circle(left, (20 + seq, 24), 5, (30, 30, 30), -1)
    right = np.roll(left, -4, axis=1)
    return schemas.encode_frame({"rig_id": RIG, "seq": seq, "capture_time_s": 10.0 + seq * 0.04}, left, right)


def tracks_msg(seq: int, n: int = 3) -> schemas.TracksMsg:
    t = 10.0 + seq * 0.04
    cov = ((0.01, 0.002, 0.0), (0.002, 0.02, 0.0), (0.0, 0.0, 0.04))
    tracks = [schemas.Track(id=i + 1, status=("confirmed", "tentative", "lost")[i % 3], predicted=i % 3 == 2,
                            position=(0.1 * i + 0.01 * seq, 0.2, 1.0), velocity=(0.5, 0.0, 0.1 * i),
                            covariance=cov, age=seq, hits=seq, last_seen_s=t,
                            box_left=(10.0, 12.0, 20.0, 22.0) if i == 0 else None) for i in range(n)]
    return schemas.TracksMsg(rig_id=RIG, seq=seq, capture_time_s=t, tracks=tracks)


def pipeline_messages(n: int = 3) -> list[tuple[str, bytes, bytes | None]]:
    out = []
    for seq in range(n):
        t = 10.0 + seq * 0.04
        det = schemas.Detection(box=(15.0, 19.0, 25.0, 29.0), score=0.9, disparity_px=4.0)
        out.append((keys.frames(RIG, "det-a"), *stereo_frame(seq)))
        out.append((keys.detections(RIG), *schemas.encode(schemas.DetectionsMsg(
            rig_id=RIG, seq=seq, capture_time_s=t, width=64, height=48, left=[det], right=[det]))))
        out.append((keys.points(RIG), *schemas.encode(schemas.PointsMsg(rig_id=RIG, seq=seq, capture_time_s=t, points=[]))))
        out.append((keys.tracks(RIG), *schemas.encode(tracks_msg(seq, n=3 - seq))))  # a track ends each frame
        out.append((keys.truth(RIG), *schemas.encode(schemas.TruthMsg(rig_id=RIG, seq=seq, capture_time_s=t, drones=[]))))
    out.append((keys.tracks(RIG), b"not json at all", None))  # kept raw, byte-exact
    points, _ = schemas.encode(schemas.PointsMsg(rig_id=RIG, seq=9, capture_time_s=1.0, points=[]))
    # decodes, but its attachment is not the one replay would derive (another producer): kept raw
    out.append((keys.points(RIG), points, b'{"v":1,"type":"points","seq":9,"t":1.0,"producer":"x"}'))
    return out


def protobuf_class(schema):
    files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for proto in files.file:
        pool.Add(proto)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def record_pipeline(endpoint, path, messages):
    rig = StereoRig(rig_id=RIG, width=64, height=48, fx=60.0, fy=60.0, cx=32.0, cy=24.0)
    with client_session(endpoint) as producer, client_session(endpoint) as rec_session:
        queryable = producer.declare_queryable(keys.rig(RIG), lambda q: q.reply(keys.rig(RIG), rig.model_dump_json()))
        recorder = Recorder(rec_session, path, TOPICS, rig=RIG, frames=True, image_rate_hz=0).start()
        time.sleep(0.3)
        publishers = {}
        for key, payload, attachment in messages:
            publisher = publishers.setdefault(key, producer.declare_publisher(key))
            publisher.put(payload, attachment=attachment) if attachment is not None else publisher.put(payload)
            time.sleep(0.005)
        wait_for(lambda: sum(v for k, v in recorder.counters.snapshot().items() if k.startswith("messages.")) >= len(messages), 5.0)
        recorder.stop()
        queryable.undeclare()
        for publisher in publishers.values():
            publisher.undeclare()
    return rig


def test_every_channel_of_a_recording_decodes_with_its_schema(router_endpoint, tmp_path):
    path = tmp_path / "run.mcap"
    messages = pipeline_messages()
    record_pipeline(router_endpoint, path, messages)
    decoded: dict[str, list] = {}
    with open(path, "rb") as handle:
        reader = make_reader(handle)
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding in {"json", "protobuf"}, channel.topic
            if channel.message_encoding == "json":
                assert schema.encoding == "jsonschema"
                body = json.loads(message.data)
                jsonschema.validate(body, json.loads(schema.data))
                decoded.setdefault(channel.topic, []).append(body)
            else:
                assert schema.encoding == "protobuf"
                decoded.setdefault(channel.topic, []).append((schema.name, protobuf_class(schema).FromString(message.data)))
    view = lambda name: f"/swarmtrack/{RIG}/{name}"  # noqa: E731
    for name in ("left/image", "right/image"):
        images = decoded[view(name)]
        assert len(images) == 3 and all(s == "foxglove.CompressedImage" and m.format == "jpeg" for s, m in images)
        picture = cv2.imdecode(np.frombuffer(images[0][1].data, np.uint8), cv2.IMREAD_COLOR)
        assert picture.shape == (48, 64, 3)
        assert images[0][1].frame_id == f"{RIG}/{name.split('/')[0]}"
    scenes = decoded[view("tracks/scene")]
    assert [s for s, _ in scenes] == ["foxglove.SceneUpdate"] * 3
    first, second = scenes[0][1], scenes[1][1]
    assert [e.id for e in first.entities] == ["track-1", "track-2", "track-3"]
    assert all(e.frame_id == "world" and len(e.spheres) == 1 and len(e.texts) == 1 for e in first.entities)
    assert first.entities[0].texts[0].text.startswith("#1 confirmed") and len(first.entities[0].arrows) == 1
    assert [d.id for d in second.deletions] == ["track-3"]  # the track that ended
    assert len(second.entities[0].lines[0].points) == 2  # the trail grows
    boxes = decoded[view("left/detections")]
    assert boxes[0][0] == "foxglove.ImageAnnotations" and len(boxes[0][1].points[0].points) == 4
    tf = decoded["/tf"]
    assert {(m.parent_frame_id, m.child_frame_id) for _, m in tf} == {("world", f"{RIG}/left"), (f"{RIG}/left", f"{RIG}/right")}
    assert decoded[view("left/calibration")][0][1].K[0] == 60.0
    assert len(decoded[keys.tracks(RIG)]) == 3 and len(decoded[keys.points(RIG)]) == 3  # plain JSON channels
    assert len(decoded[keys.frames(RIG, "det-a")]) == 3  # raw frames: the envelope decodes too
    assert len(decoded[keys.tracks(RIG) + "/raw"]) == 1 and len(decoded[keys.points(RIG) + "/raw"]) == 1

    # and replay reads back every sample byte for byte, in order, without the views
    stored = list(mcap_io.RecordingReader(path).messages())
    assert [(m.key, m.payload, m.attachment) for m in stored] == messages
    info = mcap_io.RecordingReader(path)
    assert {c.key: c.messages for c in info.channels}[keys.tracks(RIG)] == 4
    assert any(v.kind == "foxglove.SceneUpdate" for v in info.views)


def test_format_1_recordings_are_still_read(tmp_path):
    path = tmp_path / "old.mcap"
    messages = pipeline_messages(2)
    with open(path, "wb") as handle:
        writer = Writer(handle)
        writer.start(profile=mcap_io.PROFILE, library="swarmtrack")
        schema = writer.register_schema("tracks", "jsonschema", b"{}")
        channels = {}
        for i, (key, payload, attachment) in enumerate(messages):
            topic = topic_of_key(key)
            if key not in channels:
                channels[key] = writer.register_channel(key, mcap_io.MESSAGE_ENCODING, schema, {"key": key, "topic": topic})
            writer.add_message(channels[key], log_time=1000 + i, data=mcap_io.pack(payload, attachment), publish_time=0)
        writer.add_metadata(mcap_io.RIGS_METADATA, {})
        writer.finish()
    reader = mcap_io.RecordingReader(path)
    assert [(m.key, m.payload, m.attachment) for m in reader.messages()] == messages
    assert not reader.views


def test_views_are_skipped_by_no_views(router_endpoint, tmp_path):
    path = tmp_path / "plain.mcap"
    with client_session(router_endpoint) as producer, client_session(router_endpoint) as session:
        recorder = Recorder(session, path, ["tracks"], rig=RIG, views=False).start()
        time.sleep(0.3)
        producer.put(keys.tracks(RIG), *schemas.encode(tracks_msg(0))[:1], attachment=schemas.encode(tracks_msg(0))[1])
        wait_for(lambda: recorder.counters.get("messages.tracks") >= 1, 5.0)
        recorder.stop()
    assert mcap_io.RecordingReader(path).views == []


# ---- live Foxglove bridge --------------------------------------------------------------------
@pytest.mark.parametrize("subprotocols", [["foxglove.sdk.v1", "foxglove.websocket.v1"], ["foxglove.websocket.v1"]])
def test_foxglove_bridge_serves_a_scene_update_from_bus_tracks(router_endpoint, subprotocols):
    """Also for a client that offers only the ws-protocol spec's name (``@foxglove/ws-protocol``,
    older Lichtblick and Foxglove Studio): foxglove-sdk's server alone answered it with HTTP 400."""
    import websockets
    from swarmtrack_cli.foxglove_bridge import FoxgloveBridge

    with pytest.raises(ValueError, match="allow_remote"):
        FoxgloveBridge(None, host="0.0.0.0")
    with client_session(router_endpoint) as producer, client_session(router_endpoint) as session:
        bridge = FoxgloveBridge(session, rig=RIG, port=0).start()
        try:
            time.sleep(0.3)
            publisher = producer.declare_publisher(keys.tracks(RIG))

            async def receive_scene():
                url = f"ws://127.0.0.1:{bridge.port}"
                async with websockets.connect(url, subprotocols=subprotocols) as ws:
                    assert ws.subprotocol == subprotocols[0]
                    channels, seq, deadline = {}, 0, time.monotonic() + 10.0
                    while time.monotonic() < deadline:
                        publisher.put(*schemas.encode(tracks_msg(seq))[:1], attachment=schemas.encode(tracks_msg(seq))[1])
                        seq += 1
                        try:
                            raw = await asyncio.wait_for(ws.recv(), 0.2)
                        except asyncio.TimeoutError:
                            continue
                        if isinstance(raw, str):
                            msg = json.loads(raw)
                            if msg.get("op") == "advertise":
                                for channel in msg["channels"]:
                                    channels[channel["id"]] = channel
                                    if channel["topic"] == f"/swarmtrack/{RIG}/tracks/scene":
                                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                            {"id": 7, "channelId": channel["id"]}]}))
                            continue
                        opcode, subscription = raw[0], struct.unpack_from("<I", raw, 1)[0]
                        if opcode == 1 and subscription == 7:
                            scene = next(c for c in channels.values() if c["topic"].endswith("tracks/scene"))
                            return scene, raw[13:]
                    raise AssertionError("no scene update arrived")

            channel, payload = asyncio.run(receive_scene())
            assert channel["schemaName"] == "foxglove.SceneUpdate" and channel["encoding"] == "protobuf"
            schema = type("S", (), {"name": channel["schemaName"], "data": base64.b64decode(channel["schema"])})
            scene = protobuf_class(schema).FromString(payload)
            assert [e.id for e in scene.entities] == ["track-1", "track-2", "track-3"]
            assert scene.entities[0].frame_id == "world" and scene.entities[0].texts[0].text.startswith("#1")
            publisher.undeclare()
        finally:
            bridge.stop()


# ---- Rerun ---------------------------------------------------------------------------------
def test_rerun_writes_an_rrd_that_reads_back(tmp_path):
    rr = pytest.importorskip("rerun")
    from swarmtrack_cli.rerun_log import RerunLogger, open_stream

    path = tmp_path / "run.rrd"
    stream = open_stream(out=path)
    logger = RerunLogger(stream)
    logger.set_rig(StereoRig(rig_id=RIG, width=64, height=48, fx=60.0, fy=60.0, cx=32.0, cy=24.0))
    for key, payload, attachment in pipeline_messages():
        logger.handle(topic_of_key(key), key, 0, payload, attachment)
    stream.flush()
    stream.disconnect()
    assert logger.undecodable == 1
    chunks = rr.chunk.RrdReader(path).stream().to_chunks()
    paths = {c.entity_path for c in chunks}
    for entity in ("/world/tracks", "/world/tracks/trails", "/world/tracks/covariance", "/world/tracks/velocity",
                   f"/world/{RIG}/left", f"/world/{RIG}/left/image", f"/world/{RIG}/right/image",
                   f"/world/{RIG}/left/image/detections"):
        assert entity in paths, (entity, sorted(paths))
    columns = " ".join(str(c.to_record_batch().schema) for c in chunks if c.entity_path == "/world/tracks")
    assert "Points3D" in columns and "capture_time" in columns
    with pytest.raises(ValueError, match="loopback"):
        open_stream(connect="rerun+http://192.0.2.1:9876/proxy")


# ---- ROS 2 over zenoh -------------------------------------------------------------------------
def test_ros2_bridge_publishes_rmw_zenoh_topics(router_endpoint):
    """Token and gid as rmw_zenoh makes them: a default publisher's QoS writes its depth (an empty
    one reads as rmw_zenoh's 42), and the gid is XXH3-128 of the token (it was BLAKE2b, so
    ``ros2 topic info -v`` showed other gids than the samples carried)."""
    from swarmtrack_cli import ros2_bridge as ros

    assert xxhash.xxh3_128_hexdigest(b"") == "99aa06d3014798d86001c324468d497f"  # xxHash's known vector

    hash_markers = ros.TYPESTORE.hash_rihs01("visualization_msgs/msg/MarkerArray")
    assert ros.TYPESTORE.hash_rihs01("std_msgs/msg/String") == (
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")  # as rmw_zenoh's docs show
    with client_session(router_endpoint) as producer, client_session(router_endpoint) as ros_side:
        received = []
        sub = ros_side.declare_subscriber("0/swarmtrack/rig0/tracks/**", lambda s: received.append(
            (str(s.key_expr), s.payload.to_bytes(), s.attachment.to_bytes())))
        with client_session(router_endpoint) as bridge_session, ros.Ros2Bridge(bridge_session, rig=RIG) as bridge:
            zid = str(bridge_session.info.zid())
            tokens: list[str] = []
            wait_for(lambda: bool(tokens.extend(str(r.ok.key_expr) for r in ros_side.liveliness().get("@ros2_lv/0/**")
                                                if r.ok is not None) or len(set(tokens)) >= 3), 5.0)
            assert f"@ros2_lv/0/{zid}/0/0/NN/%/%/swarmtrack_bridge" in tokens
            assert (f"@ros2_lv/0/{zid}/0/1/MP/%/%/swarmtrack_bridge/%swarmtrack%rig0%tracks%markers/"
                    f"visualization_msgs::msg::dds_::MarkerArray_/{hash_markers}/::,10:,:,:,,") in tokens
            assert any("/MP/%/%/swarmtrack_bridge/%swarmtrack%rig0%tracks%poses/geometry_msgs::msg::dds_::PoseArray_/"
                       "RIHS01_" in t for t in tokens)
            time.sleep(0.3)
            payload, attachment = schemas.encode(tracks_msg(0))
            producer.put(keys.tracks(RIG), payload, attachment=attachment)
            producer.put(keys.tracks(RIG), b"junk", attachment=b"{}")
            payload, attachment = schemas.encode(tracks_msg(1, n=2))
            producer.put(keys.tracks(RIG), payload, attachment=attachment)
            assert wait_for(lambda: len(received) >= 4, 5.0)
            assert bridge.undecodable == 1
        sub.undeclare()
    by_key: dict[str, list] = {}
    for key, data, extra in received:
        by_key.setdefault(key, []).append((data, extra))
    markers_key = f"0/swarmtrack/rig0/tracks/markers/visualization_msgs::msg::dds_::MarkerArray_/{hash_markers}"
    assert set(by_key) == {markers_key, "0/swarmtrack/rig0/tracks/poses/geometry_msgs::msg::dds_::PoseArray_/"
                           + ros.TYPESTORE.hash_rihs01("geometry_msgs/msg/PoseArray")}
    gids = set()
    for key, samples in by_key.items():
        topic_part = "%" + key.split("/", 1)[1].rsplit("/", 2)[0].replace("/", "%")
        token = next(t for t in tokens if f"/{topic_part}/" in t)
        for n, (data, extra) in enumerate(samples, start=1):
            assert data[:4] == b"\x00\x01\x00\x00"  # CDR little-endian
            seq, stamp, gid = ros.parse_attachment(extra)
            assert seq == n and abs(stamp - time.time_ns()) < 60e9
            assert extra == zenoh.ext.z_serialize((zenoh.ext.Int64(seq), zenoh.ext.Int64(stamp), gid)).to_bytes()
            # rmw_zenoh: XXH3-128 of the token, low64 then high64, little-endian; xxhash's digest
            # is the canonical big-endian form, so byte-reversed
            assert gid == xxhash.xxh3_128_digest(token.encode())[::-1]
            gids.add(gid)
    assert len(gids) == 2  # one per publisher
    markers = ros.TYPESTORE.deserialize_cdr(by_key[markers_key][0][0], "visualization_msgs/msg/MarkerArray").markers
    assert markers[0].action == 3  # DELETEALL, then the tracks
    spheres = [m for m in markers if m.ns == "tracks"]
    assert [m.id for m in spheres] == [1, 2, 3] and spheres[0].header.frame_id == "world"
    assert spheres[0].header.stamp.sec == 10 and spheres[0].scale.z > spheres[0].scale.x  # 2-sigma along z
    assert [m.text for m in markers if m.ns == "labels"] == ["#1", "#2", "#3"]
    poses_key = next(k for k in by_key if "PoseArray" in k)
    poses = ros.TYPESTORE.deserialize_cdr(by_key[poses_key][1][0], "geometry_msgs/msg/PoseArray")
    assert poses.header.frame_id == "world" and len(poses.poses) == 2
    assert poses.poses[0].position.x == pytest.approx(0.01)


def test_ros2_bridge_draws_each_cameras_view_for_the_world_and_its_own_for_a_rig(router_endpoint):
    """Issue 29: with the cameras' poses asked on the bus (keys.rig), the world's markers carry every
    rig's view frustum and id, a rig's only its own; each frustum's far corners project onto the
    image corners, and its edges start at the camera."""
    from swarmtrack_cli import ros2_bridge as ros
    from swarmtrack_shared import bus

    cameras = {r.rig_id: r for r in (StereoRig.looking_at(3.0, 0.0, 10.0, rig_id="rig0"),
                                     StereoRig.looking_at(4.0, 90.0, 10.0, rig_id="rig1"))}
    with client_session(router_endpoint) as producer, client_session(router_endpoint) as ros_side:
        received: dict[str, bytes] = {}
        sub = ros_side.declare_subscriber("0/swarmtrack/**", lambda s: received.__setitem__(
            str(s.key_expr).split("/")[2], s.payload.to_bytes()) if "MarkerArray" in str(s.key_expr) else None)
        served = [bus.declare_rig_queryable(producer, rig) for rig in cameras.values()]
        with client_session(router_endpoint) as bridge_session, \
                ros.Ros2Bridge(bridge_session, rig="*", rig_poses_interval_s=0.2) as bridge:
            assert wait_for(lambda: len(bridge.rig_poses.rigs()) == 2, 10.0)
            time.sleep(0.3)
            for rig_id in ("world", "rig1"):
                payload, attachment = schemas.encode(tracks_msg(0).model_copy(update={"rig_id": rig_id}))
                producer.put(keys.tracks(rig_id), payload, attachment=attachment)
            assert wait_for(lambda: {"world", "rig1"} <= set(received), 5.0), received.keys()
        for queryable in served:
            queryable.undeclare()
        sub.undeclare()
    drawn = {}
    for rig_id, data in received.items():
        markers = ros.TYPESTORE.deserialize_cdr(data, ros.MARKER_ARRAY).markers
        drawn[rig_id] = ([m for m in markers if m.ns == "rigs"], [m.text for m in markers if m.ns == "rig_labels"])
    assert drawn["world"][1] == ["rig0", "rig1"] and drawn["rig1"][1] == ["rig1"]
    for rig_id, frustum in zip(("rig0", "rig1"), drawn["world"][0]):
        rig = cameras[rig_id]
        assert frustum.type == frustum.LINE_LIST and frustum.header.frame_id == "world"
        points = np.array([[p.x, p.y, p.z] for p in frustum.points]).reshape(8, 2, 3)
        assert points[:4, 0] == pytest.approx(np.repeat(rig.t_world_from_left[None], 4, 0))  # edges from the camera
        uv, _, depth = rig.project(points[:4, 1])
        assert uv == pytest.approx(np.array([[0, 0], [800, 0], [800, 800], [0, 800]]), abs=1e-6)
        assert np.all(depth > np.linalg.norm(rig.t_world_from_left))  # out past the swarm's centre
        assert points[4:, 0] == pytest.approx(points[:4, 1])  # the far rectangle through those corners


# ---- object classes ---------------------------------------------------------------------------
def classed_tracks_msg(seq: int = 0) -> schemas.TracksMsg:
    """A confirmed drone (#1) beside a confirmed bird (#2), both boxed, and a tentative airplane (#3):
    the tracker fills class_id from its boxes' vote; set by hand here."""
    t = 10.0 + seq * 0.04
    cov = ((0.01, 0.0, 0.0), (0.0, 0.02, 0.0), (0.0, 0.0, 0.04))
    tracks = [schemas.Track(id=i, status=status, predicted=False, position=(0.1 * i, 0.2, 1.0), velocity=(0.5, 0.0, 0.0),
                            covariance=cov, age=seq, hits=seq, last_seen_s=t, class_id=class_id, class_score=0.8,
                            box_left=(10.0 * i, 12.0, 10.0 * i + 8.0, 22.0) if i < 3 else None)
              for i, status, class_id in ((1, "confirmed", 0), (2, "confirmed", 1), (3, "tentative", 2))]
    return schemas.TracksMsg(rig_id=RIG, seq=seq, capture_time_s=t, tracks=tracks)


def classed_detections_msg() -> schemas.DetectionsMsg:
    boxes = [schemas.Detection(box=(15.0, 19.0, 25.0, 29.0), score=0.9),
             schemas.Detection(box=(35.0, 19.0, 45.0, 29.0), score=0.8, class_id=1)]
    return schemas.DetectionsMsg(rig_id=RIG, seq=0, capture_time_s=10.0, width=64, height=48, left=boxes, right=[])


def rgb(colour) -> tuple[float, float, float]:
    return (colour.r, colour.g, colour.b)


def test_every_object_class_but_the_drone_has_its_own_colour():
    """Guards a class added to OBJECT_CLASSES without a colour (every viewer would fail on its
    first track), and a class colour that could be mistaken for a status or a drone box."""
    from swarmtrack_cli.geometry import CLASS_COLOURS, DETECTION_COLOUR, STATUS_COLOURS

    assert set(CLASS_COLOURS) == set(schemas.OBJECT_CLASSES) - {schemas.class_name(schemas.DRONE_CLASS)}
    drawn = [*CLASS_COLOURS.values(), *STATUS_COLOURS.values(), DETECTION_COLOUR]
    assert all(np.abs(np.subtract(a, b)).max() > 0.15 for i, a in enumerate(drawn) for b in drawn[i + 1:])


def test_foxglove_draws_a_bird_in_its_class_colour_and_names_it():
    from swarmtrack_cli.geometry import CLASS_COLOURS, DETECTION_COLOUR, STATUS_COLOURS
    from swarmtrack_cli.views import ViewBuilder

    builder = ViewBuilder()
    decoded = {v.topic: protobuf_class(v.schema).FromString(v.data) for v in builder.track_views(classed_tracks_msg())}
    scene = decoded[f"/swarmtrack/{RIG}/tracks/scene"]
    drone, bird, airplane = scene.entities
    assert drone.texts[0].text == "#1 confirmed" and rgb(drone.spheres[0].color) == STATUS_COLOURS["confirmed"]
    assert bird.texts[0].text == "#2 bird confirmed"
    assert airplane.texts[0].text == "#3 airplane tentative"
    for entity, colour in ((bird, CLASS_COLOURS["bird"]), (airplane, CLASS_COLOURS["airplane"])):
        assert {rgb(entity.spheres[0].color), rgb(entity.texts[0].color), rgb(entity.arrows[0].color),
                rgb(entity.lines[0].color)} == {colour}
    image = decoded[f"/swarmtrack/{RIG}/left/tracks"]
    assert [t.text for t in image.texts] == ["#1", "#2 bird"]
    assert [rgb(p.outline_color) for p in image.points] == [STATUS_COLOURS["confirmed"], CLASS_COLOURS["bird"]]

    left = next(v for v in builder.detection_views(classed_detections_msg()) if v.topic.endswith("left/detections"))
    boxes = protobuf_class(left.schema).FromString(left.data)
    assert [t.text for t in boxes.texts] == ["0.90", "bird 0.80"]
    assert [rgb(p.outline_color) for p in boxes.points] == [DETECTION_COLOUR, CLASS_COLOURS["bird"]]
    assert [rgb(t.text_color) for t in boxes.texts] == [DETECTION_COLOUR, CLASS_COLOURS["bird"]]


def test_rerun_logs_a_bird_in_its_class_colour_and_names_it(tmp_path):
    rr = pytest.importorskip("rerun")
    from swarmtrack_cli.geometry import CLASS_COLOURS, DETECTION_COLOUR, STATUS_COLOURS
    from swarmtrack_cli.rerun_log import RerunLogger, open_stream

    path = tmp_path / "classes.rrd"
    stream = open_stream(out=path)
    logger = RerunLogger(stream)
    for topic, msg in (("tracks", classed_tracks_msg()), ("detections", classed_detections_msg())):
        logger.handle(topic, "", 0, *schemas.encode(msg))
    stream.flush()
    stream.disconnect()
    columns = {}
    for chunk in rr.chunk.RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        columns.update({(chunk.entity_path, n): batch.column(n).to_pylist()[0] for n in batch.schema.names})
    rgba = lambda colour: (round(255 * colour[0]) << 24) | (round(255 * colour[1]) << 16) | (round(255 * colour[2]) << 8) | 255  # noqa: E731
    assert columns[("/world/tracks", "Points3D:labels")] == ["#1", "#2 bird", "#3 airplane"]
    assert columns[("/world/tracks", "Points3D:colors")] == [
        rgba(STATUS_COLOURS["confirmed"]), rgba(CLASS_COLOURS["bird"]), rgba(CLASS_COLOURS["airplane"])]
    assert columns[("/world/tracks/trails", "LineStrips3D:labels")] == ["#1", "#2 bird", "#3 airplane"]
    boxes = f"/world/{RIG}/left/image/detections"
    assert columns[(boxes, "Boxes2D:labels")] == ["0.90", "bird 0.80"]
    assert columns[(boxes, "Boxes2D:colors")] == [rgba(DETECTION_COLOUR), rgba(CLASS_COLOURS["bird"])]


def test_ros2_markers_put_a_bird_in_its_own_namespaces_and_name_it():
    """An RViz user hides non-drones by unticking their namespaces: a bird's markers must not share
    the drones' ones (``tracks``, ``labels``, ...)."""
    from swarmtrack_cli import ros2_bridge as ros
    from swarmtrack_cli.geometry import CLASS_COLOURS, STATUS_COLOURS, Trails

    msg = classed_tracks_msg()
    trails, _ = Trails().update(msg)
    data = bytes(ros.TYPESTORE.serialize_cdr(ros.marker_array(msg, trails), ros.MARKER_ARRAY))
    markers = ros.TYPESTORE.deserialize_cdr(data, ros.MARKER_ARRAY).markers[1:]  # after the DELETEALL
    by_track = {}
    for marker in markers:
        by_track.setdefault(marker.id, []).append(marker)
    assert [m.ns for m in by_track[1]] == ["tracks", "labels", "velocity", "trails"]
    assert [m.ns for m in by_track[2]] == ["bird/tracks", "bird/labels", "bird/velocity", "bird/trails"]
    assert [m.ns for m in by_track[3]] == ["airplane/tracks", "airplane/labels", "airplane/velocity", "airplane/trails"]
    assert [m.text for m in markers if m.type == m.TEXT_VIEW_FACING] == ["#1", "#2 bird", "#3 airplane"]
    for track_id, colour in ((1, STATUS_COLOURS["confirmed"]), (2, CLASS_COLOURS["bird"]), (3, CLASS_COLOURS["airplane"])):
        assert [rgb(m.color) for m in by_track[track_id]] == [pytest.approx(colour, abs=1e-6)] * 4  # float32


# ---- the commands ----------------------------------------------------------------------------
def test_rerun_and_ros2_bridges_load_without_foxglove():
    """Each viewer's SDK stays in its own module: the Rerun and ROS 2 bridges take the shared
    geometry from ``geometry``, so neither loads foxglove-sdk (nor does the ROS 2 bridge load Rerun)."""
    pytest.importorskip("rerun")
    code = ("import sys, swarmtrack_cli.ros2_bridge; ros2 = {'foxglove', 'rerun'} & set(sys.modules); "
            "import swarmtrack_cli.rerun_log; print(sorted(ros2), 'foxglove' in sys.modules)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["[]", "False"]


def test_viewer_commands(router_endpoint, tmp_path, capsys):
    from swarmtrack_cli.launcher import main

    path = tmp_path / "run.mcap"
    record_pipeline(router_endpoint, path, pipeline_messages(2))
    assert main(["foxglove", "--host", "0.0.0.0", "--router", router_endpoint]) == 2
    assert "--allow-remote" in capsys.readouterr().err
    assert main(["foxglove", "--port", "0", "--duration", "0.3", "--router", router_endpoint]) == 0
    assert "ws://127.0.0.1:" in capsys.readouterr().out
    assert main(["ros2-bridge", "--duration", "0.2", "--router", router_endpoint]) == 0
    assert "/swarmtrack/rig0/tracks/markers" in capsys.readouterr().out
    assert main(["ros2-bridge", "--domain", "999", "--router", router_endpoint]) == 2
    pytest.importorskip("rerun")
    out = tmp_path / "run.rrd"
    assert main(["rerun", "--out", str(out), "--recording", str(path)]) == 0
    assert out.stat().st_size > 0 and "logged 7 message(s)" in capsys.readouterr().out  # 2 of each, 1 junk
    assert main(["info", str(path)]) == 0
    assert "foxglove.SceneUpdate" in capsys.readouterr().out


@pytest.mark.parametrize(("capture_time_s", "kind"), [(1_798_000_000.25, "timestamp"), (12.5, "duration")])
def test_rerun_capture_time_is_a_timestamp_for_epoch_clocks(tmp_path, capture_time_s, kind):
    """Epoch capture times go on a timestamp timeline (a duration read "20810 days 12:23:27" in the
    viewer); a clock from 0 stays a duration. Read back with rerun-sdk's own reader."""
    rr = pytest.importorskip("rerun")
    import pyarrow as pa

    from swarmtrack_cli.rerun_log import RerunLogger, open_stream

    path = tmp_path / "t.rrd"
    stream = open_stream(out=path)
    logger = RerunLogger(stream)
    msg = schemas.TracksMsg(rig_id=RIG, seq=3, capture_time_s=capture_time_s, producer="test", tracks=[])
    logger.handle("tracks", "k", 0, *schemas.encode(msg))
    stream.flush()
    stream.disconnect()
    fields = [f for c in rr.chunk.RrdReader(path).stream().to_chunks()
              for f in c.to_record_batch().schema if f.name == "capture_time"]
    assert fields, "no capture_time column"
    expected = pa.types.is_timestamp if kind == "timestamp" else pa.types.is_duration
    assert all(expected(f.type) for f in fields), [str(f.type) for f in fields]
