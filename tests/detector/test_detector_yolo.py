"""Letterbox, preprocessing and output-layout detection (swarmtrack_detector.yolo)."""

import numpy as np
import pytest

from swarmtrack_detector.yolo import (
    Normalisation,
    decode_dense,
    detect_layout,
    letterbox,
    letterbox_transform,
    preprocess,
)


@pytest.mark.parametrize(
    "image_hw,input_hw",
    [((600, 800), (320, 384)), ((800, 800), (640, 640)), ((480, 640), (640, 640)), ((720, 300), (256, 320))],
)
def test_letterbox_round_trip(image_hw, input_hw):
    """Boxes mapped to the network input and back come back unchanged."""
    rng = np.random.default_rng(0)
    transform = letterbox_transform(image_hw, input_hw)
    h, w = image_hw
    xy1 = rng.uniform(0, 0.8, (50, 2)) * [w, h]
    boxes = np.concatenate([xy1, xy1 + rng.uniform(1, 0.2 * min(h, w), (50, 2))], axis=1)
    boxes = np.minimum(boxes, [w, h, w, h]).astype(np.float32)
    np.testing.assert_allclose(transform.to_original(transform.to_input(boxes)), boxes, atol=1e-3)


def test_letterbox_places_content_where_the_transform_says():
    """A dark square drawn in the original appears at transform.to_input(box); padding is 114."""
    image = np.full((600, 800, 3), 230, dtype=np.uint8)
    image[100:200, 300:420] = 0
    padded, transform = letterbox(image, (320, 384))
    assert padded.shape == (320, 384, 3)
    assert transform.scale == pytest.approx(0.48) and (transform.pad_x, transform.pad_y) == (0, 16)
    x1, y1, x2, y2 = transform.to_input(np.array([[300, 100, 420, 200]]))[0]
    inside = padded[int(y1) + 1 : int(y2) - 1, int(x1) + 1 : int(x2) - 1]
    assert inside.max() < 10
    assert np.all(padded[: transform.pad_y] == 114) and np.all(padded[-transform.pad_y :] == 114)
    assert padded[int(y2) + 3, int(x1) + 5, 0] > 200  # just below the square: sky again


def test_preprocess_applies_channel_order_and_normalisation():
    """(pixel * scale - mean) / std per channel, RGB order, NCHW float32."""
    image = np.zeros((64, 64, 3), dtype=np.uint8)
    image[...] = (10, 20, 30)  # BGR
    norm = Normalisation(mean=(0.1, 0.2, 0.3), std=(0.5, 0.25, 0.5), channel_order="RGB")
    batch, transforms = preprocess([image, image], (64, 64), norm)
    assert batch.shape == (2, 3, 64, 64) and batch.dtype == np.float32
    expected = [(30 / 255 - 0.1) / 0.5, (20 / 255 - 0.2) / 0.25, (10 / 255 - 0.3) / 0.5]
    np.testing.assert_allclose(batch[1, :, 5, 5], expected, rtol=1e-5)
    bgr, _ = preprocess([image], (64, 64), Normalisation(channel_order="BGR"))
    np.testing.assert_allclose(bgr[0, :, 0, 0], [10 / 255, 20 / 255, 30 / 255], rtol=1e-5)
    with pytest.raises(ValueError):
        preprocess([image[..., 0]], (64, 64), norm)


@pytest.mark.parametrize(
    "names,shapes,num_classes,expected",
    [
        (["outputs"], [[1, 8400, 85]], None, "yolov6"),
        (["output0"], [[1, 84, 8400]], None, "yolov8"),
        (["output0"], [[1, 5, 8400]], 1, "yolov8"),
        (["outputs"], [[1, 8400, 6]], 1, "yolov6"),
        (["output0"], [["batch", 6, "anchors"]], None, "yolov8"),
        (["outputs"], [["batch", "anchors", 7]], None, "yolov6"),
        (
            ["num_dets", "det_boxes", "det_scores", "det_classes"],
            [[1, 1], [1, 100, 4], [1, 100], [1, 100]],
            None,
            "end2end",
        ),
        (["a", "b", "c", "d"], [[1, 1], [1, 100, 4], [1, 100], [1, 100]], None, "end2end"),
        (["outputs"], [["n", 7]], None, "end2end_ort"),
        (["out"], [["b", "x", "y"]], None, None),
    ],
)
def test_detect_layout(names, shapes, num_classes, expected):
    """Shapes of real YOLOv6 / YOLOv8 / end-to-end exports map to their layout; an all-symbolic
    output is left undecided for the first inference to settle."""
    assert detect_layout(names, shapes, num_classes) == expected


def test_decode_dense_layouts_agree():
    """The same predictions in yolov6 (with objectness) and yolov8 layouts decode identically."""
    rng = np.random.default_rng(1)
    n, c = 500, 3
    xywh = np.concatenate([rng.uniform(0, 600, (n, 2)), rng.uniform(5, 50, (n, 2))], axis=1)
    cls = rng.uniform(0, 1, (n, c)) ** 4
    v8 = decode_dense(np.concatenate([xywh, cls], axis=1).T, "yolov8", 0.2)
    objectness = rng.uniform(0.5, 1.0, (n, 1))
    v6 = decode_dense(np.concatenate([xywh, objectness, cls / objectness], axis=1), "yolov6", 0.2)
    np.testing.assert_allclose(v6.boxes, v8.boxes, rtol=1e-5)
    np.testing.assert_allclose(v6.scores, v8.scores, rtol=1e-5)
    assert np.array_equal(v6.class_ids, v8.class_ids)
    assert v8.scores.min() >= 0.2 and len(v8.scores) == int((cls.max(1) >= 0.2).sum())
    np.testing.assert_allclose(v8.boxes[:, 2:] - v8.boxes[:, :2], xywh[cls.max(1) >= 0.2, 2:], rtol=1e-5)
