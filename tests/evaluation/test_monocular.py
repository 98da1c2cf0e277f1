"""Monocular mode: box matching, the 2D tracker adaptation, and whole runs on real video files
(a generated clip with known boxes, and a real Halmstad drone video when ../shared/data has it)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from swarmtrack_detector.nms import box_iou
from swarmtrack_eval.halmstad import load_halmstad_labels
from swarmtrack_eval.monocular import (
    TrackBoxes,
    TrackEvaluator,
    DetectionEvaluator,
    PixelTracker,
    PixelTrackingConfig,
    box_measurements,
    greedy_match,
    main,
    make_backend,
    run_monocular,
)

REPO_ROOT = Path(__file__).resolve().parents[2]
HALMSTAD = REPO_ROOT.parent / "shared" / "data" / "halmstad-drone"


def test_iou_and_greedy_matching():
    """IoU of equal, half-overlapping and disjoint boxes; greedy matching takes the best pair
    first and uses each box once."""
    a = np.array([[0, 0, 10, 10], [20, 20, 30, 30]], float)
    b = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [100, 100, 110, 110]], float)
    iou = box_iou(a, b)
    assert iou.shape == (2, 3)
    assert iou[0, 0] == pytest.approx(1.0) and iou[0, 1] == pytest.approx(50 / 150) and iou[1].max() == 0
    assert greedy_match(iou, 0.3) == [(0, 0)]
    assert greedy_match(box_iou(b[:2], a[:1]), 0.3) == [(0, 0)]
    assert greedy_match(np.zeros((0, 2)), 0.5) == []


def test_detection_evaluator_counts_duplicates_as_false_positives():
    """Two detections on one label: one true positive, one false positive; a missed label is a
    false negative; the IoU threshold decides what counts as found."""
    evaluator = DetectionEvaluator((0.3, 0.5))
    label = np.array([[0, 0, 10, 10]], float)
    evaluator.add(np.array([[0, 0, 10, 10], [1, 1, 11, 11]], float), label)
    evaluator.add(np.array([[4, 0, 14, 10]], float), label)  # IoU 6/14 = 0.43
    evaluator.add(np.zeros((0, 4)), label)
    loose, strict = evaluator.counts[0.3], evaluator.counts[0.5]
    assert (loose.true_positives, loose.false_positives, loose.false_negatives) == (2, 1, 1)
    assert (strict.true_positives, strict.false_positives, strict.false_negatives) == (1, 2, 2)
    assert loose.precision == pytest.approx(2 / 3) and loose.recall == pytest.approx(2 / 3)


def test_box_measurements_scale_noise_with_box_size():
    """Centres at z = 0 with sigma = max(min, frac * sqrt(w h)), isotropic."""
    config = PixelTrackingConfig(centre_sigma_frac=0.1, min_centre_sigma_px=1.0)
    dets = np.array([[10, 20, 50, 60, 0.9, 0], [0, 0, 4, 4, 0.5, 0]], float)
    positions, covariances, scores = box_measurements(dets, config)
    np.testing.assert_allclose(positions, [[30, 40, 0], [2, 2, 0]])
    np.testing.assert_allclose(covariances[0], 16.0 * np.eye(3))
    np.testing.assert_allclose(covariances[1], np.eye(3))
    np.testing.assert_allclose(scores, [0.9, 0.5])


def test_pixel_tracker_keeps_ids_of_two_moving_boxes():
    """Two boxes crossing the image at 60 px/s keep one id each; the track box follows the box
    and keeps its size through a two-frame gap."""
    tracker = PixelTracker()
    ids_seen = []
    for k in range(40):
        t = k / 30
        first = [100 + 60 * t, 100, 120 + 60 * t, 116, 0.9, 0]
        second = [300 - 60 * t, 200, 330 - 60 * t, 220, 0.9, 0]
        dets = np.array([first, second]) if k not in (20, 21) else np.zeros((0, 6))
        tracks = tracker.update(t, dets)
        confirmed = tracks.ids[tracks.confirmed]
        ids_seen.append(tuple(sorted(confirmed.tolist())))
    assert set(ids_seen[2:20]) == {(1, 2)} and set(ids_seen[22:]) == {(1, 2)}
    box = tracks.boxes[list(tracks.ids).index(1)]
    assert box == pytest.approx([100 + 60 * 39 / 30, 100, 120 + 60 * 39 / 30, 116], abs=2.0)


def write_moving_square(path: Path, labels_path: Path, frames: int = 40) -> list[tuple[float, float, float, float]]:
    """A dark 20x20 square moving right at 3 px/frame over a noisy bright sky (absent from the
    first frame), with a Halmstad-style label file: one row per frame, frame 1 empty."""
    rng = np.random.default_rng(1)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (320, 240))
    boxes = []
    rows = ["frame,x,y,w,h"]
    for k in range(frames):
        image = np.clip(220 + rng.normal(0, 2, (240, 320, 3)), 0, 255).astype(np.uint8)
        x, y = 40 + 3 * k, 100
        if k > 0:
            image[y:y + 20, x:x + 20] = 40
            boxes.append((x, y, x + 20, y + 20))
            rows.append(f"{k + 1},{x},{y},20,20")
        else:
            rows.append(f"{k + 1},,,,")
        writer.write(image)
    writer.release()
    labels_path.write_text("\n".join(rows) + "\n")
    return boxes


def test_run_on_generated_clip_finds_the_square_and_writes_annotations(tmp_path):
    """On a clip whose only object is the labelled square, the classical backend finds it in
    every labelled frame at IoU 0.5, with no false positive, one track id, and the annotated
    video has every frame."""
    video, labels_path = tmp_path / "square.avi", tmp_path / "square.csv"
    boxes = write_moving_square(video, labels_path)
    backend = make_backend("classical")
    report = run_monocular(video, backend, load_halmstad_labels(labels_path), annotated_out=tmp_path / "out.mp4")
    assert report.frames == 40 and report.labelled_frames == len(boxes) == 39
    strict = report.detection["iou=0.5"]
    assert strict["true_positives"] == 39 and strict["false_positives"] == 0 and strict["recall"] == 1.0
    assert report.tracks["distinct_confirmed_ids"] == 1 and report.tracks["id_switches"] == 0
    assert report.tracks["coverage"] > 0.9  # confirmed from the second detection on
    annotated = cv2.VideoCapture(str(tmp_path / "out.mp4"))
    count = 0
    while annotated.read()[0]:
        count += 1
    assert count == 40


def test_cli_with_an_onnx_backend(tmp_path, capsys):
    """``--backend onnx --model`` runs a real ONNX detector (the detector package's test blob
    model) through ONNX Runtime and finds the square in every labelled frame."""
    from swarmtrack_detector.testing import build_blob_detector, save_model

    video, labels_path = tmp_path / "square.avi", tmp_path / "square.csv"
    write_moving_square(video, labels_path)
    model = save_model(build_blob_detector("yolov8"), tmp_path / "blob.onnx")
    assert main([str(video), "--backend", "onnx", "--model", str(model), "--json", str(tmp_path / "r.json")]) == 0
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["backend"] == "onnx" and report["labelled_frames"] == 39
    assert report["detection"]["iou=0.5"]["recall"] == 1.0 and report["detection"]["iou=0.5"]["precision"] == 1.0
    assert "precision" in capsys.readouterr().out


def test_cli_errors_exit_2(tmp_path, capsys):
    """A missing video and a missing ONNX model are reported, exit status 2."""
    assert main([str(tmp_path / "none.mp4")]) == 2
    assert "not found" in capsys.readouterr().err
    video, labels_path = tmp_path / "square.avi", tmp_path / "square.csv"
    write_moving_square(video, labels_path, frames=3)
    assert main([str(video), "--backend", "onnx", "--model", str(tmp_path / "none.onnx")]) == 2
    assert "none.onnx" in capsys.readouterr().err


def test_real_halmstad_drone_video(tmp_path, capsys):
    """The CLI on the first 120 frames of a real drone video: every labelled frame is counted
    once as found or missed, a looser IoU never finds fewer, and the JSON report matches."""
    video = HALMSTAD / "V_DRONE_001.mp4"
    if not video.is_file():
        pytest.skip(f"Halmstad drone data not found at {HALMSTAD} (../shared/data/halmstad-drone)")
    assert main([str(video), "--max-frames", "120", "--json", str(tmp_path / "r.json")]) == 0
    printed = capsys.readouterr().out
    report = json.loads((tmp_path / "r.json").read_text())
    labels = load_halmstad_labels(video.with_suffix(".csv"))
    labelled_frames = sum(1 for k in range(120) if len(labels[k]))
    labelled_boxes = sum(len(labels[k]) for k in range(120))
    assert report["frames"] == 120 and report["labelled_frames"] == labelled_frames
    loose, strict = report["detection"]["iou=0.3"], report["detection"]["iou=0.5"]
    for row in (loose, strict):
        assert row["true_positives"] + row["false_negatives"] == labelled_boxes
        assert row["true_positives"] + row["false_positives"] == report["target_detections"] <= report["detections"]
    assert loose["recall"] >= strict["recall"]
    assert report["detections"] > 0 and "V_DRONE_001.mp4" in printed and "recall" in printed


def _tracks(ids, boxes):
    ids = np.asarray(ids)
    return TrackBoxes(ids, np.ones(len(ids), bool), np.zeros(len(ids), bool), np.asarray(boxes, float).reshape(-1, 4),
                      np.zeros(len(ids), np.int64))


def test_track_evaluator_follows_each_of_two_objects():
    """Two labelled drones (the two-drone videos): each keeps its own covering id, so listing the
    tracks in another order is no switch, and two ids trading drones are two switches."""
    evaluator = TrackEvaluator()
    for k in range(6):
        a, b = [10 + k, 10, 30 + k, 30], [200 - k, 50, 220 - k, 70]
        labels = np.array([a, b], float) if k % 2 == 0 else np.array([b, a], float)  # rows in any order
        if k < 4:
            tracks = _tracks([1, 2], [a, b]) if k % 2 == 0 else _tracks([2, 1], [b, a])
        else:  # from frame 4 the two ids trade drones
            tracks = _tracks([2, 1], [a, b])
        evaluator.add(tracks, labels)
    assert evaluator.covered == evaluator.labelled == 12
    assert evaluator.id_switches == 2 and evaluator.false_tracks == 0


def test_only_the_target_classes_are_scored_and_other_tracks_are_counted_apart(tmp_path):
    """A labelled black square (a drone to the blob model) and an unlabelled blue one (a bird to
    it) fly side by side through a real ONNX model: scoring drones, the bird's boxes are no false
    positives and its track no false track, but it is counted as another class's track; scoring
    every class (``all``), the same boxes and track count against the model."""
    from swarmtrack_detector.testing import build_blob_detector, draw_squares, save_model

    video, labels_path = tmp_path / "pair.avi", tmp_path / "pair.csv"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (384, 320))
    rows = ["frame,x,y,w,h"]
    for k in range(30):
        drone, bird = [40 + 3 * k, 100, 60 + 3 * k, 120], [40 + 3 * k, 220, 60 + 3 * k, 240]
        writer.write(draw_squares((320, 384), np.array([drone, bird]), np.array([False, True])))
        rows.append(f"{k + 1},{drone[0]},{drone[1]},20,20")
    writer.release()
    labels_path.write_text("\n".join(rows) + "\n")
    manifest = {"class_names": ["drone", "bird"], "normalisation": {"scale": 1 / 255, "channel_order": "RGB"},
                "input_width": 384, "input_height": 320}
    model = save_model(build_blob_detector("yolov6"), tmp_path / "blob.onnx", manifest)
    labels = load_halmstad_labels(labels_path)
    reports = {}
    for name, classes in (("drones", (0,)), ("all", None)):
        backend = make_backend("onnx", model)
        reports[name] = run_monocular(video, backend, labels, classes=classes,
                                      annotated_out=tmp_path / f"{name}.mp4")
        backend.close()
    drones, every = reports["drones"], reports["all"]
    assert drones.detections == every.detections == 60  # both squares in every frame
    assert drones.target_detections == 30 and every.target_detections == 60
    assert drones.detection["iou=0.5"]["false_positives"] == 0 and drones.detection["iou=0.5"]["recall"] == 1.0
    assert every.detection["iou=0.5"]["false_positives"] == 30
    assert drones.tracks["false_tracks_per_frame"] == 0.0 and drones.tracks["other_class_tracks_per_frame"] > 0.9
    assert every.tracks["false_tracks_per_frame"] > 0.9 and every.tracks["other_class_tracks_per_frame"] == 0.0
    assert drones.tracks["coverage"] == every.tracks["coverage"] > 0.9
    assert drones.tracks["classes"] == "drone" and every.tracks["classes"] == "all"


def test_parse_classes_reads_names_lists_and_all():
    from swarmtrack_eval.monocular import parse_classes

    assert parse_classes("drone") == (0,) and parse_classes("airplane,bird") == (1, 2)
    assert parse_classes("all") is None
    with pytest.raises(ValueError, match="kite"):
        parse_classes("kite")
