"""Camera previews over the real bus: the newest JPEG per rig, served with the tracks OF ITS OWN
frame (not the newest tracks), and /api/v1/rigs (the kept-frames ring on its own: test_api_live.py)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import wait_for

from swarmtrack_api.app import create_app

pytestmark = pytest.mark.timeout(60)


def test_preview_is_served_with_the_tracks_of_its_frame(api_settings, publisher, make_track, make_tracks_msg,
                                                        make_image):
    """The JSON gives the preview's frame, detections and that frame's track boxes in preview
    pixels; the JPEG is the detector's image of the same seq; later tracks do not leak in."""
    image = make_image(800, 800)
    detections = [schemas.Detection(box=(100.0, 200.0, 140.0, 230.0), score=0.9),
                  schemas.Detection(box=(400.0, 400.0, 480.0, 440.0), score=0.7)]
    with TestClient(create_app(api_settings())) as client:
        before = client.get("/api/v1/rigs/rig0/preview")
        before_jpg = client.get("/api/v1/rigs/rig0/preview.jpg")
        publisher.wait_matched("rig0")
        publisher.wait_matched_key(keys.preview("rig0"))
        header = publisher.publish_preview("rig0", 10, 0.4, image, detections)
        assert wait_for(lambda: client.get("/api/v1/rigs/rig0/preview").status_code == 200, 15.0)
        pending = client.get("/api/v1/rigs/rig0/preview").json()
        track = make_track(3, position=(0.1, 0.2, 0.3)).model_copy(update={"box_left": (100.0, 200.0, 140.0, 230.0)})
        predicted = make_track(4, predicted=True)
        publisher.publish(make_tracks_msg("rig0", 10, 0.4, [predicted, track]))
        publisher.publish(make_tracks_msg("rig0", 11, 0.44, [make_track(9)]))  # a later frame
        # No tracks at all until the first message lands: check the list before indexing it.
        assert wait_for(lambda: [t["seq"] for t in client.get("/api/v1/tracks").json()["data"]][:1] == [11], 15.0)
        meta = client.get("/api/v1/rigs/rig0/preview").json()
        jpg = client.get("/api/v1/rigs/rig0/preview.jpg")
        by_seq = client.get("/api/v1/rigs/rig0/preview.jpg", params={"seq": 10})
        missing_seq = client.get("/api/v1/rigs/rig0/preview", params={"seq": 9})
        current = client.get("/api/v1/tracks").json()["data"][0]
    assert before.status_code == 404 and before_jpg.status_code == 404 and "rig0" in before.json()["detail"]
    assert pending["tracks"] is None  # the frame's tracks had not arrived yet
    assert (meta["seq"], meta["width"], meta["height"], meta["scale"]) == (10, 640, 640, 0.8) == \
        (header.seq, header.width, header.height, header.scale)
    assert [d["box"] for d in meta["detections"]] == [pytest.approx([80.0, 160.0, 112.0, 184.0]),
                                                      pytest.approx([320.0, 320.0, 384.0, 352.0])]
    assert [(t["id"], t["predicted"]) for t in meta["tracks"]] == [(3, False), (4, True)]
    assert meta["tracks"][0]["box"] == pytest.approx([80.0, 160.0, 112.0, 184.0]) and meta["tracks"][1]["box"] is None
    assert jpg.headers["content-type"] == "image/jpeg" and jpg.headers["x-preview-seq"] == "10"
    assert jpg.content == by_seq.content
    decoded = cv2.imdecode(np.frombuffer(jpg.content, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (640, 640, 3)
    expected = cv2.resize(image, (640, 640), interpolation=cv2.INTER_AREA).astype(float)
    assert np.abs(decoded.astype(float) - expected).mean() < 4.0  # the same picture, up to JPEG loss
    assert missing_seq.status_code == 404
    assert current["box_left"] is None and current["id"] == 9  # /tracks carries box_left too


def test_malformed_previews_are_counted_and_rigs_listed(api_settings, publisher, make_track, make_tracks_msg,
                                                        make_image):
    """Previews without header, with a bad header or a non-JPEG body are counted as malformed and
    dropped; /api/v1/rigs lists each rig with what it sent."""
    with TestClient(create_app(api_settings())) as client:
        publisher.wait_matched("rig0")
        publisher.wait_matched_key(keys.preview("rig1"))
        good = publisher.publish_preview("rig1", 3, 0.12, make_image(320, 240), [])
        attachment = good.model_dump_json().encode()
        publisher.put(keys.preview("rig1"), b"\xff\xd8jpeg", None)
        publisher.put(keys.preview("rig1"), b"\xff\xd8jpeg", attachment.replace(b'"scale":1.0', b'"scale":2.0'))
        publisher.put(keys.preview("rig1"), b"GIF89a", attachment)
        for seq in range(3):
            publisher.publish(make_tracks_msg("rig0", seq, seq * 0.04, [make_track(1), make_track(2)]))
        assert wait_for(lambda: client.get("/health").json()["counters"].get("preview.malformed") == 3, 15.0)
        assert wait_for(lambda: client.get("/api/v1/rigs").json()["count"] == 2, 15.0)
        assert wait_for(lambda: client.get("/api/v1/rigs").json()["data"][0]["tracks_messages"] == 3, 15.0)
        rigs = {r["rig_id"]: r for r in client.get("/api/v1/rigs").json()["data"]}
        preview = client.get("/api/v1/rigs/rig1/preview").json()
        bad_rig = client.get("/api/v1/rigs/no such rig/preview")
    assert good.scale == 1.0 and (preview["seq"], preview["width"], preview["height"]) == (3, 320, 240)
    assert (rigs["rig0"]["current_tracks"], rigs["rig0"]["last_tracks_seq"], rigs["rig0"]["previews"]) == (2, 2, 0)
    assert rigs["rig0"]["stale"] is False and rigs["rig0"]["last_preview_seq"] is None
    assert (rigs["rig1"]["previews"], rigs["rig1"]["last_preview_seq"], rigs["rig1"]["tracks_messages"]) == (1, 3, 0)
    assert rigs["rig1"]["stale"] is True and rigs["rig1"]["last_tracks_age_s"] is None
    assert bad_rig.status_code == 422
