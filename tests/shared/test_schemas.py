"""Message schemas: one strict encode/decode, every message stamped with the version."""

import json

import numpy as np
import pytest

from swarmtrack_shared import schemas

EYE = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def sample_messages():
    det = schemas.Detection(box=(1, 2, 3, 4), score=0.9)
    point = schemas.Point3D(position=(0, 1, 2), covariance=EYE, score=0.8, disparity_px=12.5,
                            left_box=(1, 2, 3, 4), right_box=(0, 2, 2, 4))
    track = schemas.Track(id=7, status="lost", predicted=True, position=(1, 2, 3), velocity=(0, 0, 1),
                          covariance=EYE, age=10, hits=8, last_seen_s=3.5)
    drone = schemas.TruthDrone(id=1, position=(0, 0, 0), velocity=(0, 0, 0), box_left=None,
                               box_right=(1, 2, 3, 4), visible_left=0.0, visible_right=1.0)
    common = dict(rig_id="rig0", seq=42, capture_time_s=1.25, producer="test")
    return [
        schemas.DetectionsMsg(width=800, height=800, left=[det], right=[], **common),
        schemas.PointsMsg(points=[point], unmatched_left=1, **common),
        schemas.TracksMsg(tracks=[track], **common),
        schemas.TruthMsg(drones=[drone], **common),
        schemas.FrameDroppedMsg(reason="no_detector", **common),
    ]


@pytest.mark.parametrize("msg", sample_messages(), ids=lambda m: m.kind)
def test_round_trip_and_version_stamp(msg):
    payload, attachment = schemas.encode(msg)
    meta = json.loads(attachment)
    assert meta["v"] == schemas.SCHEMA_VERSION and meta["type"] == msg.kind and meta["seq"] == 42
    assert json.loads(payload)["schema_version"] == schemas.SCHEMA_VERSION
    assert schemas.decode(type(msg), payload, attachment) == msg
    assert attachment == schemas.json_attachment(msg.schema_version, msg.kind, msg.seq, msg.capture_time_s,
                                                 msg.producer) == (
        b'{"v":1,"type":"%s","seq":42,"t":1.25,"producer":"test"}' % msg.kind.encode())


@pytest.mark.parametrize("msg", sample_messages(), ids=lambda m: m.kind)
def test_decode_rejects_malformed(msg):
    payload, attachment = schemas.encode(msg)
    cls = type(msg)
    body = json.loads(payload)
    bad_cases = {
        "no attachment": (payload, None),
        "attachment not json": (payload, b"\xff"),
        "wrong version": (payload, attachment.replace(b'"v":1', b'"v":2')),
        "trailing bytes": (payload + b"xx", attachment),
        "unknown field": (json.dumps({**body, "surprise": 1}).encode(), attachment),
        "wrong body version": (json.dumps({**body, "schema_version": 2}).encode(), attachment),
        "seq mismatch": (json.dumps({**body, "seq": 43}).encode(), attachment),
    }
    for name, (p, a) in bad_cases.items():
        with pytest.raises(schemas.DecodeError):
            schemas.decode(cls, p, a)
        assert name  # the loop ran for every case
    other = next(m for m in sample_messages() if type(m) is not cls)
    with pytest.raises(schemas.DecodeError, match="expected"):
        schemas.decode(cls, *schemas.encode(other))


def test_frame_round_trip_raw_and_jpeg():
    rng = np.random.default_rng(0)
    left = rng.integers(0, 255, (40, 60, 3), dtype=np.uint8)
    right = rng.integers(0, 255, (40, 60, 3), dtype=np.uint8)
    fields = dict(rig_id="rig0", seq=3, capture_time_s=0.1, producer="cam")
    payload, attachment = schemas.encode_frame(fields, left, right)
    header, l2, r2 = schemas.decode_frame(payload, attachment)
    assert header.width == 60 and header.height == 40 and header.schema_version == schemas.SCHEMA_VERSION
    assert np.array_equal(l2, left) and np.array_equal(r2, right)
    smooth = np.full((40, 60, 3), 120, np.uint8)
    payload, attachment = schemas.encode_frame(fields, smooth, smooth, encoding="jpeg")
    header, l3, _ = schemas.decode_frame(payload, attachment)
    assert header.encoding == "jpeg" and np.abs(l3.astype(int) - 120).max() <= 2


def test_frame_decode_rejects_size_mismatch():
    img = np.zeros((10, 10, 3), np.uint8)
    payload, attachment = schemas.encode_frame(dict(rig_id="r", seq=0, capture_time_s=0.0), img, img)
    with pytest.raises(schemas.DecodeError, match="payload"):
        schemas.decode_frame(payload[:-1], attachment)
    with pytest.raises(schemas.DecodeError, match="attachment"):
        schemas.decode_frame(payload, None)
    with pytest.raises(schemas.DecodeError):
        schemas.decode_frame(payload, attachment.replace(b'"width":10', b'"width":11'))


def test_encode_rejects_mismatched_images():
    with pytest.raises(ValueError):
        schemas.encode_frame(dict(rig_id="r", seq=0, capture_time_s=0.0),
                             np.zeros((10, 10, 3), np.uint8), np.zeros((10, 11, 3), np.uint8))
