"""Per-video audit: the label checks on drawn images, and the CLI with the shipped model."""

import json
from pathlib import Path

import pytest

pytest.importorskip("torch")
pytest.importorskip("pycocotools")
pytest.importorskip("onnxruntime")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from swarmtrack_train.audit import (  # noqa: E402
    audit_videos,
    centre_aligned_iou,
    label_size_jumps,
    main,
    object_share,
    video_of,
)
from swarmtrack_train.datasets import YoloFolder  # noqa: E402
from swarmtrack_train.evaluate import GroundTruth  # noqa: E402
from swarmtrack_train.postprocess import Detections  # noqa: E402

MODEL = Path(__file__).parents[2] / "services/detector/swarmtrack_detector/models/drone_yolo6s.onnx"
SIZE = (96, 128)  # (height, width)


def sky_with_object(x0: int, y0: int, w: int, h: int) -> np.ndarray:
    image = np.full((*SIZE, 3), 200, np.uint8)
    image[y0:y0 + h, x0:x0 + w] = 40
    return image


def write_frame(root: Path, name: str, image: np.ndarray, boxes_xyxy: list) -> None:
    (root / "images").mkdir(parents=True, exist_ok=True)
    (root / "labels").mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(root / "images" / f"{name}.png"), image)
    height, width = image.shape[:2]
    lines = [f"0 {(x0 + x1) / 2 / width} {(y0 + y1) / 2 / height} {(x1 - x0) / width} {(y1 - y0) / height}"
             for x0, y0, x1, y1 in boxes_xyxy]
    (root / "labels" / f"{name}.txt").write_text("\n".join(lines))


def test_video_names_and_centre_aligned_iou():
    assert video_of("/x/V_DRONE_011_00042.jpg") == ("V_DRONE_011", 42)
    assert video_of("frame.png") == ("frame", 0)
    a = np.array([0, 0, 10, 10.0])
    assert centre_aligned_iou(a, a + 50) == pytest.approx(1.0)  # same size elsewhere
    assert centre_aligned_iou(a, np.array([0, 0, 20, 10.0])) == pytest.approx(0.5)


def test_label_size_jumps_count_only_single_box_neighbours():
    box = np.array([[0, 0, 10, 10.0]])
    grown = np.array([[0, 0, 14, 14.0]])  # centre-aligned IoU 100/196 < 0.7
    assert label_size_jumps([box, box, grown, grown]) == pytest.approx(1 / 3)
    assert label_size_jumps([box, grown]) == 1.0
    assert np.isnan(label_size_jumps([box, np.zeros((0, 4)), grown]))  # a gap is no pair
    assert np.isnan(label_size_jumps([box]))


def test_object_share_tells_tight_from_loose_labels_and_skips_clutter():
    image = cv2.cvtColor(sky_with_object(60, 40, 8, 8), cv2.COLOR_BGR2GRAY)
    assert object_share(image, np.array([60, 40, 68, 48.0])) == pytest.approx(1.0)
    assert object_share(image, np.array([48, 28, 80, 60.0])) == pytest.approx(64 / 1024)
    assert object_share(image, np.array([0, 0, 20, 20.0])) is None  # nothing stands out
    cluttered = np.random.default_rng(0).integers(0, 255, SIZE, dtype=np.uint8)
    assert object_share(cluttered, np.array([48, 28, 80, 60.0])) is None


def test_audit_rows_per_video_with_hand_made_detections(tmp_path):
    """Video a: a loose label (4 x the object's size) and detections equal to it: AP 1 at both
    IoUs, size ratio 1, object share 1/16. Video b: a tight label and detections 1.6 x its size
    (IoU 0.39): found at IoU 0.3, not at 0.5."""
    boxes = {"a": [48, 28, 80, 60], "b": [60, 40, 68, 48]}
    for video, box in boxes.items():
        for frame in range(3):
            write_frame(tmp_path, f"{video}_{frame:05d}", sky_with_object(60, 40, 8, 8), [box])
    folder = YoloFolder(tmp_path)
    truths = [GroundTruth(item.boxes_xyxy, item.classes) for item in folder.items]
    detections = []
    for item in folder.items:
        x0, y0, x1, y1 = item.boxes_xyxy[0]
        if video_of(item.path)[0] == "b":  # 1.6 x as wide, as high: IoU 1/2.56 ~ 0.39
            cx, cy, w, h = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) * 1.6, (y1 - y0) * 1.6
            x0, y0, x1, y1 = cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2
        detections.append(Detections(np.array([[x0, y0, x1, y1]], np.float32), np.array([0.9], np.float32),
                                     np.zeros(1, np.int64)))
    rows = {row["video"]: row for row in audit_videos(folder, detections, truths, threshold=0.5, sample_every=1)}
    assert set(rows) == {"a", "b"}
    a, b = rows["a"], rows["b"]
    assert a["ap30"] == pytest.approx(1.0) and a["ap50"] == pytest.approx(1.0)
    assert b["ap30"] == pytest.approx(1.0) and b["ap50"] == pytest.approx(0.0)
    assert a["width_ratio"] == pytest.approx(1.0) and b["height_ratio"] == pytest.approx(1.6, rel=1e-3)
    assert a["precision"] == pytest.approx(1.0) and a["recall"] == pytest.approx(1.0)
    assert a["label_size_jumps"] == 0.0
    assert a["object_share"] == pytest.approx(64 / 1024) and b["object_share"] == pytest.approx(1.0)
    assert a["object_share_frames"] == 3


def test_cli_with_the_shipped_model_writes_table_json_and_montage(tmp_path, capsys):
    data = tmp_path / "data"
    for video in ("V_A", "V_B"):
        for frame in range(2):
            write_frame(data, f"{video}_{frame:05d}", sky_with_object(60, 40, 12, 8), [[56, 36, 76, 52]])
    main(["--model", str(MODEL), "--data", str(data), "--json", str(tmp_path / "a.json"),
          "--montage", str(tmp_path / "m.png"), "--montage-videos", "V_A", "V_B"])
    printed = capsys.readouterr().out
    assert "| V_A |" in printed and "| V_B |" in printed
    manifest = json.loads(MODEL.with_suffix(".json").read_text())
    assert f"score threshold {manifest['score_threshold']}" in printed
    rows = json.loads((tmp_path / "a.json").read_text())
    assert [r["video"] for r in rows] == ["V_A", "V_B"] and all(r["frames"] == 2 for r in rows)
    montage = cv2.imread(str(tmp_path / "m.png"))
    assert montage.shape == (2 * 200, 6 * 200, 3)
    with pytest.raises(ValueError, match="no labelled frame of video 'V_C'"):
        main(["--model", str(MODEL), "--data", str(data), "--montage", str(tmp_path / "n.png"),
              "--montage-videos", "V_C"])
