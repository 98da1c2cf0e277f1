"""YOLO folders and training crops."""

import pytest

torch = pytest.importorskip("torch")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402

from swarmtrack_train.datasets import (  # noqa: E402
    AugmentConfig,
    TrainCrops,
    YoloFolder,
    collate_crops,
    list_images,
    read_yolo_labels,
    write_yolo_labels,
    xywhn_to_xyxy,
    xyxy_to_xywhn,
)


def test_box_conversions_round_trip_and_clip():
    """xyxy -> xywhn -> xyxy is exact inside the image; parts outside are clipped."""
    boxes = np.array([[10.0, 20.0, 50.0, 40.0]])
    np.testing.assert_allclose(xywhn_to_xyxy(xyxy_to_xywhn(boxes, 100, 80), 100, 80), boxes)
    np.testing.assert_allclose(xyxy_to_xywhn(np.array([[-10.0, 0.0, 10.0, 80.0]]), 100, 80), [[0.05, 0.5, 0.1, 1.0]])


def test_label_files_read_boxes_polygons_and_missing_files(tmp_path):
    """Box lines are read as is, polygon lines become their bounding box, no file means no object."""
    path = tmp_path / "a.txt"
    path.write_text("0 0.5 0.5 0.2 0.4\n1 0.1 0.1 0.3 0.1 0.3 0.5 0.1 0.5\n")
    classes, boxes = read_yolo_labels(path)
    assert classes.tolist() == [0, 1]
    np.testing.assert_allclose(boxes[1], [0.2, 0.3, 0.2, 0.4])
    assert read_yolo_labels(tmp_path / "missing.txt")[1].shape == (0, 4)
    write_yolo_labels(tmp_path / "b.txt", np.array([0]), np.array([[0.5, 0.5, 0.1, 0.1]]))
    assert read_yolo_labels(tmp_path / "b.txt")[0].tolist() == [0]


def _dataset(root, n=3, size=(96, 128)):
    """Black images with one white square each; label files beside them in the YOLO layout."""
    for i in range(n):
        image = np.zeros((*size, 3), np.uint8)
        x0, y0 = 20 + 10 * i, 30
        image[y0 : y0 + 24, x0 : x0 + 24] = 255
        (root / "images" / "train").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / "images" / "train" / f"{i}.png"), image)
        write_yolo_labels(root / "labels" / "train" / f"{i}.txt", np.array([0]),
                          xyxy_to_xywhn(np.array([[x0, y0, x0 + 24, y0 + 24]]), size[1], size[0]))


def test_user_yolo_layouts_load(tmp_path):
    """A plain folder, nested images/<split>/ folders and a data.yaml all give the same images."""
    _dataset(tmp_path)
    (tmp_path / "data.yaml").write_text(yaml.safe_dump({"path": ".", "train": "images/train", "names": ["drone"]}))
    assert list_images(tmp_path) == list_images(tmp_path / "data.yaml", "train")
    folder = YoloFolder(tmp_path)
    assert len(folder) == 3 and (folder.items[0].width, folder.items[0].height) == (128, 96)
    np.testing.assert_allclose(folder.items[1].boxes_xyxy, [[30, 30, 54, 54]], atol=1e-4)


def test_training_crops_keep_boxes_on_their_objects(tmp_path):
    """After scaling, cropping, mosaic and flips, every target box still frames a white square."""
    _dataset(tmp_path)
    config = AugmentConfig(crop_size=64, hsv_gain=(0, 0, 0), blur_probability=0, mosaic_probability=0.5,
                           focus_probability=1.0, min_visible_fraction=0.99)
    crops = TrainCrops([YoloFolder(tmp_path)], config=config, samples_per_epoch=60)
    torch.manual_seed(0)  # the crop sampler draws its numpy seeds from torch's generator
    n_boxes = 0
    for index in range(60):
        image, targets = crops[index]
        grey = image.float().mean(0).numpy()
        for _, x1, y1, x2, y2 in targets.numpy():
            inner = grey[int(np.ceil(y1)) + 1 : int(y2) - 1, int(np.ceil(x1)) + 1 : int(x2) - 1]
            assert inner.size and inner.mean() > 200
            n_boxes += 1
    assert n_boxes >= 15  # boxes do survive the augmentation
    images, rows = collate_crops([crops[0], crops[1]])
    assert images.shape == (2, 3, 64, 64) and float(images.max()) <= 1.0 and rows.shape[1] == 6
