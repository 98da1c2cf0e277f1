"""The verifier: a second look at each proposed box, by a real crop classifier in ONNX Runtime.

The proposer is the blob detector of swarmtrack_detector.testing (black squares class 0, blue
ones class 1); the verifier built beside it answers the opposite (black: bird, blue: drone,
narrow: background), so every assertion tells whose answer the backend published.
"""

import json

import numpy as np
import pytest

from swarmtrack_detector.backends import OnnxConfig, create_backend
from swarmtrack_detector.nms import iou_one_to_many
from swarmtrack_detector.testing import build_blob_detector, build_swapping_verifier, draw_squares, save_model
from swarmtrack_detector.verifier import box_size_features, crop_windows, verified_scores

DRONE, BIRD = 0, 1  # the bus's class ids (schemas.OBJECT_CLASSES)
VERIFIER = {"file": "verifier.onnx", "class_names": ["background", "drone", "bird"], "crop_px": 16,
            "context": 2.5, "min_window_px": 24, "score_power": 1.0}


def squares_scene():
    boxes = np.array([[60, 60, 100, 100],      # black, 40 px
                      [262, 84, 302, 124],     # blue, 40 px
                      [100, 300, 120, 320]],   # black, 20 px: narrow
                     dtype=np.float32)
    return draw_squares((480, 480), boxes, np.array([False, True, False])), boxes


@pytest.fixture
def model_dir(tmp_path):
    manifest = {"class_names": ["drone", "bird"], "normalisation": {"scale": 1 / 255, "channel_order": "RGB"},
                "input_width": 480, "input_height": 480}
    save_model(build_blob_detector("yolov6", (480, 480), window=48), tmp_path / "proposer.onnx", manifest)
    save_model(build_swapping_verifier(), tmp_path / "verifier.onnx")
    return tmp_path


def with_verifier(model_dir, **changes):
    manifest_path = model_dir / "proposer.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["verifier"] = {**VERIFIER, **changes}
    manifest_path.write_text(json.dumps(manifest))
    return model_dir / "proposer.onnx"


def row_at(dets, box):
    best = int(np.argmax(iou_one_to_many(box, dets[:, :4])))
    assert iou_one_to_many(box, dets[best : best + 1, :4])[0] > 0.8
    return dets[best]


def test_without_a_verifier_the_proposer_classes_stand(model_dir):
    image, boxes = squares_scene()
    dets = create_backend(OnnxConfig(model_path=model_dir / "proposer.onnx")).detect(image)
    assert [row_at(dets, b)[5] for b in boxes] == [DRONE, BIRD, DRONE]


def test_the_verifier_gives_each_box_its_class_and_scales_its_score(model_dir):
    image, boxes = squares_scene()
    plain = create_backend(OnnxConfig(model_path=model_dir / "proposer.onnx", verify=False)).detect(image)
    backend = create_backend(OnnxConfig(model_path=with_verifier(model_dir)))
    assert backend.verifier is not None
    dets = backend.detect(image)
    assert len(dets) == 2, "the narrow square is background: its scaled score falls under the floor"
    black, blue = row_at(dets, boxes[0]), row_at(dets, boxes[1])
    assert (black[5], blue[5]) == (BIRD, DRONE)
    probabilities = backend.verifier.probabilities(image, dets[:, :4])
    for row, proposal in ((black, row_at(plain, boxes[0])), (blue, row_at(plain, boxes[1]))):
        np.testing.assert_allclose(row[:4], proposal[:4])  # the proposer's box, unchanged
        p = probabilities[int(np.argmax(iou_one_to_many(row[:4], dets[:, :4])))].max()
        assert row[4] == pytest.approx(proposal[4] * p, rel=1e-5)
    assert np.all(np.diff(dets[:, 4]) <= 0)


def test_verify_false_and_the_class_filter_apply_to_the_verified_classes(model_dir):
    image, boxes = squares_scene()
    path = with_verifier(model_dir)
    assert create_backend(OnnxConfig(model_path=path, verify=False)).verifier is None
    drones = create_backend(OnnxConfig(model_path=path, class_filter=(DRONE,))).detect(image)
    assert len(drones) == 1 and drones[0, 5] == DRONE
    np.testing.assert_allclose(row_at(drones, boxes[1])[:4], boxes[1], atol=2)  # the blue square


def test_only_the_best_max_crops_boxes_are_verified(model_dir):
    image, _ = squares_scene()
    dets = create_backend(OnnxConfig(model_path=with_verifier(model_dir, max_crops=1))).detect(image)
    assert len(dets) == 1


def test_a_manifest_naming_a_missing_verifier_or_foreign_classes_is_refused(model_dir):
    (model_dir / "verifier.onnx").rename(model_dir / "elsewhere.onnx")
    with pytest.raises(FileNotFoundError, match="verifier"):
        create_backend(OnnxConfig(model_path=with_verifier(model_dir)))
    with pytest.raises(ValueError, match="kite"):
        create_backend(OnnxConfig(model_path=with_verifier(
            model_dir, file="elsewhere.onnx", class_names=["background", "drone", "kite"])))
    with pytest.raises(ValueError, match="background"):
        create_backend(OnnxConfig(model_path=with_verifier(
            model_dir, file="elsewhere.onnx", class_names=["drone", "bird", "airplane"])))


def test_windows_are_centred_squares_with_edges_repeated_off_the_image():
    image = np.zeros((100, 100, 3), dtype=np.uint8)
    image[:, 50:] = 255  # right half white
    windows = crop_windows(image, np.array([[45, 40, 55, 60], [0, 0, 4, 4]]), crop_px=20, context=2.0,
                           min_window_px=24)
    centred, corner = windows
    assert centred.shape == (20, 20, 3)
    # 40 px window centred on x = 50: left half black, right half white.
    assert centred[:, :9].max() == 0 and centred[:, 11:].min() == 255
    # 24 px window at the corner: off-image pixels repeat the black edge.
    assert corner.max() == 0


def test_size_features_and_the_verified_score():
    np.testing.assert_allclose(box_size_features(np.array([[0, 0, 32, 8]])), [[5.0, 3.0]])
    np.testing.assert_allclose(verified_scores(np.array([0.8, 1.0]), np.array([0.25, 0.0]), 0.5), [0.4, 0.0])
    np.testing.assert_allclose(verified_scores(np.array([0.3]), np.array([0.9]), 0.0), [0.3])
    # The two questions apart: p(drone) 0.4 of p(an object) 0.5 -> p(drone | object) 0.8;
    # 0.8 ** 1 * 0.5 ** 0 = 0.8 of the proposal; equal powers give the one-power score.
    proposal, p_drone, p_object = np.array([1.0]), np.array([0.4]), np.array([0.5])
    np.testing.assert_allclose(verified_scores(proposal, p_drone, 1.0, p_object, 0.0), [0.8], rtol=1e-6)
    np.testing.assert_allclose(verified_scores(proposal, p_drone, 1.0, p_object, 2.0), [0.2], rtol=1e-6)
    np.testing.assert_allclose(verified_scores(proposal, p_drone, 0.5, p_object, 0.5),
                               verified_scores(proposal, p_drone, 0.5), rtol=1e-6)


def test_boxes_under_min_score_keep_the_proposer_class_and_score(model_dir):
    image, boxes = squares_scene()
    # Scores by dark fraction alone (gain 1): the 40 px squares about 0.7, the 20 px one about 0.2.
    manifest = json.loads((model_dir / "proposer.json").read_text())
    save_model(build_blob_detector("yolov6", (480, 480), window=48, score_gain=1.0), model_dir / "proposer.onnx", manifest)
    plain = create_backend(OnnxConfig(model_path=model_dir / "proposer.onnx", verify=False)).detect(image)
    narrow = row_at(plain, boxes[2])
    assert 0.1 < narrow[4] < 0.5 < row_at(plain, boxes[0])[4]
    dets = create_backend(OnnxConfig(model_path=with_verifier(model_dir, min_score=0.5))).detect(image)
    np.testing.assert_array_equal(row_at(dets, boxes[2]), narrow)  # unverified: not dropped as background
    assert (row_at(dets, boxes[0])[5], row_at(dets, boxes[1])[5]) == (BIRD, DRONE)  # verified


def test_the_shipped_models_name_the_shipped_verifier_by_its_checksum():
    """Fails when the verifier file is replaced without exporting it again (its manifests' entries)."""
    import hashlib

    from swarmtrack_detector.backends import SHIPPED_INT8_MODEL, SHIPPED_MODEL

    entries = [json.loads(model.with_suffix(".json").read_text())["verifier"] for model in (SHIPPED_MODEL, SHIPPED_INT8_MODEL)]
    assert entries[0] == entries[1]
    verifier_file = SHIPPED_MODEL.parent / entries[0]["file"]
    assert hashlib.sha256(verifier_file.read_bytes()).hexdigest() == entries[0]["sha256"]
    backend = create_backend(OnnxConfig(model_path=SHIPPED_INT8_MODEL, intra_op_threads=1))
    assert backend.verifier is not None and backend.verifier.path == verifier_file
