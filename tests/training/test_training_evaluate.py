"""Metrics: COCO AP through pycocotools, matching, threshold picking, post-processing."""

import pytest

pytest.importorskip("torch")
pytest.importorskip("pycocotools")

import numpy as np  # noqa: E402

from swarmtrack_train.evaluate import (  # noqa: E402
    GroundTruth,
    coco_average_precision,
    match_detections,
    pick_threshold,
    precision_recall_at,
)
from swarmtrack_train.postprocess import Detections, postprocess  # noqa: E402


def _dets(boxes, scores):
    return Detections(np.asarray(boxes, np.float32).reshape(-1, 4), np.asarray(scores, np.float32), np.zeros(len(scores), np.int64))


def _truth(boxes):
    return GroundTruth(np.asarray(boxes, np.float32).reshape(-1, 4), np.zeros(len(boxes), np.int64))


def test_perfect_detections_score_ap_one_and_loose_boxes_only_at_low_iou():
    """A box with IoU ~0.4 to its target counts at IoU 0.3 but not at 0.5."""
    truths = [_truth([[0, 0, 20, 20]]), _truth([[50, 50, 70, 70]])]
    perfect = [_dets([[0, 0, 20, 20]], [0.9]), _dets([[50, 50, 70, 70]], [0.8])]
    assert coco_average_precision(perfect, truths, (0.3, 0.5)) == pytest.approx({0.3: 1.0, 0.5: 1.0})
    loose = [_dets([[0, 0, 20, 20]], [0.9]), _dets([[50, 50, 80, 76]], [0.8])]  # IoU = 400/780
    ap = coco_average_precision(loose, truths, (0.3, 0.5))
    assert ap[0.3] == pytest.approx(1.0) and ap[0.5] == pytest.approx(1.0)
    looser = [_dets([[0, 0, 20, 20]], [0.9]), _dets([[50, 50, 80, 80]], [0.8])]  # IoU = 400/900
    ap = coco_average_precision(looser, truths, (0.3, 0.5))
    assert ap[0.3] == pytest.approx(1.0) and ap[0.5] < 0.6


def test_precision_recall_and_threshold_picking():
    """A false positive on a target-free frame costs precision; the picked threshold drops it."""
    truths = [_truth([[0, 0, 20, 20]]), _truth([])]
    dets = [_dets([[1, 1, 20, 20], [40, 40, 60, 60]], [0.9, 0.2]), _dets([[5, 5, 25, 25]], [0.5])]
    scores, tp, n_truth = match_detections(dets, truths, 0.3)
    assert n_truth == 1 and int(tp.sum()) == 1 and len(scores) == 3
    assert precision_recall_at(scores, tp, n_truth, 0.1) == pytest.approx((1 / 3, 1.0))
    threshold = pick_threshold(scores, tp, n_truth, min_precision=0.9)
    assert threshold == pytest.approx(0.9)  # the lowest score at which precision is still >= 0.9
    assert precision_recall_at(scores, tp, n_truth, threshold) == pytest.approx((1.0, 1.0))


def test_postprocess_decodes_centre_size_and_suppresses_duplicates():
    """Two overlapping rows collapse to the higher-scored one; low scores are dropped."""
    rows = np.array(
        [[10, 10, 8, 8, 1, 0.9], [11, 10, 8, 8, 1, 0.8], [50, 50, 10, 10, 1, 0.7], [80, 80, 4, 4, 1, 0.01]],
        dtype=np.float32,
    )
    out = postprocess(rows, score_threshold=0.1, iou_threshold=0.45)
    np.testing.assert_allclose(out.boxes_xyxy, [[6, 6, 14, 14], [45, 45, 55, 55]])
    np.testing.assert_allclose(out.scores, [0.9, 0.7])


def test_postprocess_is_class_aware_clips_to_the_image_and_matches_the_detector():
    """Overlapping boxes of two classes both stay; boxes are clipped to (height, width); the result
    equals the detector service's own decode + selection on the same rows."""
    from swarmtrack_detector.nms import select_detections
    from swarmtrack_detector.yolo import decode_dense

    rows = np.array(
        [[10, 10, 8, 8, 1, 0.9, 0.1], [11, 10, 8, 8, 1, 0.1, 0.8], [98, 50, 10, 10, 1, 0.7, 0.0],
         [11, 11, 8, 8, 1, 0.85, 0.0]],
        dtype=np.float32,
    )
    out = postprocess(rows, score_threshold=0.1, iou_threshold=0.45, image_size=(80, 100))
    np.testing.assert_allclose(out.boxes_xyxy, [[6, 6, 14, 14], [7, 6, 15, 14], [93, 45, 100, 55]])
    np.testing.assert_allclose(out.scores, [0.9, 0.8, 0.7])
    assert out.classes.tolist() == [0, 1, 0] and out.classes.dtype == np.int64
    unclipped = postprocess(rows, score_threshold=0.1, iou_threshold=0.45)
    candidates = decode_dense(rows, "yolov6", 0.1)
    expected = select_detections(candidates.boxes, candidates.scores, candidates.class_ids,
                                 score_threshold=0.1, iou_threshold=0.45, max_detections=300)
    np.testing.assert_array_equal(unclipped.boxes_xyxy, expected[:, :4])
    np.testing.assert_array_equal(unclipped.scores, expected[:, 4])


def test_postprocess_caps_candidates_and_detections():
    """Only the best ``max_candidates`` rows enter NMS, at most ``max_detections`` come out; no rows, no detections."""
    rows = np.zeros((20, 6), np.float32)
    rows[:, 0] = np.arange(20) * 20 + 10  # disjoint boxes along x
    rows[:, 1:4] = [10, 8, 8]
    rows[:, 4] = 1
    rows[:, 5] = np.linspace(0.2, 0.9, 20)
    capped = postprocess(rows, score_threshold=0.1, max_candidates=5)
    np.testing.assert_allclose(capped.scores, rows[::-1, 5][:5])
    assert len(postprocess(rows, score_threshold=0.1, max_detections=3).scores) == 3
    none = postprocess(rows, score_threshold=0.95)
    assert none.boxes_xyxy.shape == (0, 4) and none.scores.shape == (0,) and none.classes.shape == (0,)


def test_match_detections_uses_the_detector_box_iou():
    """Matching at IoU 0.5 follows swarmtrack_detector.nms.box_iou exactly (a box of IoU 0.5 counts)."""
    from swarmtrack_detector.nms import box_iou

    truth, det = [[0, 0, 20, 10]], [[0, 0, 10, 10]]  # IoU exactly 0.5
    assert box_iou(np.asarray(det, float), np.asarray(truth, float))[0, 0] == pytest.approx(0.5)
    _, tp, _ = match_detections([_dets(det, [0.9])], [_truth(truth)], 0.5)
    assert tp.tolist() == [True]


def test_evaluate_and_train_do_not_import_each_other(tmp_path):
    """Checkpoints live in their own module: evaluate (and export) need no train, and a saved
    checkpoint loads back into the same weights."""
    import subprocess
    import sys

    import torch

    from swarmtrack_train.checkpoint import load_checkpoint, save_checkpoint
    from swarmtrack_train.model import DetectorConfig, DroneYolo

    code = ("import sys, swarmtrack_train.evaluate, swarmtrack_train.export, swarmtrack_train.audit; "
            "assert 'swarmtrack_train.train' not in sys.modules, 'train imported'")
    subprocess.run([sys.executable, "-c", code], check=True)
    model = DroneYolo(DetectorConfig(num_classes=2)).eval()
    save_checkpoint(tmp_path / "m.pt", model, {"epoch": 3})
    loaded, extra = load_checkpoint(tmp_path / "m.pt")
    assert extra == {"epoch": 3} and loaded.config == model.config and not loaded.training
    for name, value in model.state_dict().items():
        assert torch.equal(value, loaded.state_dict()[name]), name


def test_threshold_rule_takes_the_lowest_score_still_precise_enough():
    """Highest recall at precision >= 0.75: with hits at 0.9, 0.8, 0.6 and misses at 0.7, 0.5 the
    precision is 1, 1, 2/3, 3/4, 3/5 going down, so 0.6 is picked (not 0.8, where it first dips)."""
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.5])
    tp = np.array([True, True, False, True, False])
    assert pick_threshold(scores, tp, 4, 0.75) == pytest.approx(0.6)
    assert precision_recall_at(scores, tp, 4, 0.6) == pytest.approx((0.75, 0.75))
    assert pick_threshold(scores, tp, 4, 0.99) == pytest.approx(0.8)


def test_the_onnx_model_is_scored_through_the_service_backend():
    """Guards issue 16: the scorer's detections are the detector service's own (same backend,
    manifest NMS 0.5, floor 0.1), and a torch model goes through the same selection at 0.5."""
    from swarmtrack_detector.backends import SHIPPED_MODEL, OnnxConfig, create_backend

    from swarmtrack_train.evaluate import SERVICE_SCORE_FLOOR, ServiceDetector, TorchPredictor
    from swarmtrack_train.model import DroneYolo

    rng = np.random.default_rng(1)
    image = np.clip(rng.normal(170, 25, (128, 160, 3)), 0, 255).astype(np.uint8)
    image[50:62, 70:90] = 20
    detector = ServiceDetector(SHIPPED_MODEL, threads=1)
    assert detector.nms_iou == 0.5 and SERVICE_SCORE_FLOOR == OnnxConfig().score_threshold == 0.1
    service = create_backend(OnnxConfig(model_path=SHIPPED_MODEL, execution_provider="cpu",
                                        intra_op_threads=1)).detect(image)
    found = detector.detect(image)
    np.testing.assert_array_equal(found.boxes_xyxy, service[:, :4])
    np.testing.assert_array_equal(found.scores, service[:, 4])
    assert ServiceDetector(SHIPPED_MODEL, threads=1, nms_iou=0.3).nms_iou == 0.3
    torch_predictor = TorchPredictor(DroneYolo().eval())
    assert torch_predictor.nms_iou == 0.5 and torch_predictor.score_floor == 0.1
    assert (torch_predictor.detect(image).scores >= 0.1).all()


def test_calibration_and_test_halves_split_whole_videos_of_every_kind():
    """Seeded, disjoint, every video once, every kind in both halves."""
    from swarmtrack_train.score import split_calibration_test

    videos = {"drone": [f"V_DRONE_{i:03d}" for i in range(18)], "bird": [f"V_BIRD_{i:03d}" for i in range(8)],
              "airplane": [f"V_AIRPLANE_{i:03d}" for i in range(10)], "helicopter": [f"V_HELICOPTER_{i:03d}" for i in range(10)]}
    halves = split_calibration_test(videos, seed=0)
    assert halves == split_calibration_test({k: list(reversed(v)) for k, v in videos.items()}, seed=0)
    cal, test = set(halves["calibration"]), set(halves["test"])
    assert not cal & test and cal | test == {n for v in videos.values() for n in v}
    for half in (cal, test):
        assert [sum(f"_{k.upper()}_" in n for n in half) for k in videos] == [9, 4, 5, 5]
    assert halves != split_calibration_test(videos, seed=1)


def test_validation_videos_are_the_converters_val_side(tmp_path):
    """The scored videos are exactly those the converter writes to its val folders."""
    from swarmtrack_train.halmstad import VAL_SPLITS, convert_halmstad
    from swarmtrack_train.score import validation_videos

    from tests.training.test_halmstad import write_halmstad_video

    for kind in ("DRONE", "BIRD", "AIRPLANE", "HELICOPTER"):
        for i in range(4):
            write_halmstad_video(tmp_path, f"V_{kind}_{i:03d}", 1, {1: "2,4,6,8"})
    summary = convert_halmstad(tmp_path, tmp_path / "out", frame_step=1, val_fraction=0.3, seed=0)
    videos = validation_videos(tmp_path, val_fraction=0.3, seed=0)
    assert [videos[k.lower()] for k in VAL_SPLITS] == [summary["videos"][s] for s in VAL_SPLITS.values()]


def _frames(video, scores, box, class_id=0, truth=True):
    from swarmtrack_train.postprocess import Detections

    for i, score in enumerate(scores):
        found = score is not None
        video.frames.append(i)
        video.detections.append(Detections(box if found else np.zeros((0, 4), np.float32),
                                           np.array([score] if found else [], np.float32), np.full(int(found), class_id, np.int64)))
        video.truths.append(GroundTruth(box, np.full(1, 0 if video.kind == "drone" else 1, np.int64)) if truth
                            else GroundTruth(np.zeros((0, 4), np.float32), np.zeros(0, np.int64)))
    return video


def test_each_split_reports_its_own_recall_at_the_minimum_precision():
    """A split's own best operating point counts non-drone frames as negatives: 10 of 11 drones
    found at scores 0.9 .. 0.45 would give precision 1 down to 0.45, but two bird frames with a
    false drone at 0.6 each keep precision below 0.9 under 0.65 (6 / 7 ... 10 / 12): 6 drones,
    recall 6 / 11. A bird box called a bird is no false drone."""
    from swarmtrack_train.score import VideoScore, split_metrics

    box = np.array([[10, 10, 30, 30]], np.float32)
    drone = _frames(VideoScore("V_DRONE_001", "drone"), [0.9, 0.85, 0.8, 0.75, 0.7, 0.65, 0.55, 0.5, 0.47, 0.45, None], box)
    bird = _frames(VideoScore("V_BIRD_001", "bird"), [0.6, 0.6], box)
    called_a_bird = _frames(VideoScore("V_BIRD_002", "bird"), [0.99, 0.99], box, class_id=1)
    m = split_metrics([drone, bird, called_a_bird], threshold=0.5, min_precision=0.9)
    assert m["own_threshold_at_min_precision"] == pytest.approx(0.65)
    assert m["own_recall_iou30"] == pytest.approx(6 / 11, abs=1e-4) and m["own_precision_iou30_with_negatives"] == 1.0
    assert m["recall_iou30"] == pytest.approx(8 / 11, abs=1e-4)
    birds = m["classes"]["bird"]
    assert birds["false_drones_per_frame"] == 0.5 and birds["worst_video_false_drones_per_frame"] == 1.0
    assert birds["frames_with_a_false_drone"] == 2 and birds["ap50"] == pytest.approx(0.5, abs=0.01)
    assert m["false_drones_per_bird_frame"] == 0.5
    assert split_metrics([drone], threshold=0.5)["own_recall_iou30"] == pytest.approx(10 / 11, abs=1e-4)  # no birds


def test_false_drones_count_drone_boxes_on_frames_without_drones_only():
    """A bird called a bird is no false drone; a drone box on a drone frame is none either; a
    drone box below the threshold is not counted; per-class AP is the class itself."""
    from swarmtrack_train.evaluate import coco_ap_by_class, false_drones_per_frame
    from swarmtrack_train.postprocess import Detections

    box = np.array([[10, 10, 30, 30]], np.float32)

    def dets(score, class_id):
        return Detections(box, np.array([score], np.float32), np.array([class_id], np.int64))

    bird = GroundTruth(box, np.array([1]))
    drone = GroundTruth(box, np.array([0]))
    detections = [dets(0.9, 1), dets(0.8, 0), dets(0.2, 0), dets(0.9, 0)]
    truths = [bird, bird, bird, drone]
    assert false_drones_per_frame(detections, truths, threshold=0.5) == pytest.approx(1 / 3)
    assert np.isnan(false_drones_per_frame(detections[3:], truths[3:], threshold=0.5))
    ap = coco_ap_by_class(detections, truths, (0.5,))
    assert set(ap) == {0, 1} and ap[1][0.5] == pytest.approx(1 / 3, abs=0.02) and ap[0][0.5] == pytest.approx(1.0)


def test_the_false_drone_cap_lifts_the_threshold_above_one_videos_excess():
    """20 airplane frames at 0.05 false drones a frame allow one false drone: with false drones
    at 0.8, 0.7 and 0.6 the threshold must lie above 0.7 (0.7001), so that only the 0.8 one
    counts; a video called by its own class, a drone video and a video within the cap set no
    bound; and the cap counts the video's frames, not its boxes."""
    from swarmtrack_train.score import VideoScore, false_drone_cap, split_metrics

    box = np.array([[10, 10, 30, 30]], np.float32)
    airliner = _frames(VideoScore("V_AIRPLANE_001", "airplane"), [0.8, 0.7, 0.6, *[None] * 17], box)
    called_an_airplane = _frames(VideoScore("V_AIRPLANE_002", "airplane"), [0.99] * 20, box, class_id=2)
    within = _frames(VideoScore("V_HELICOPTER_001", "helicopter"), [0.95, *[None] * 19], box)
    drone = _frames(VideoScore("V_DRONE_001", "drone"), [0.99] * 20, box)
    cap = false_drone_cap([airliner, called_an_airplane, within, drone], max_per_frame=0.05)
    assert cap == pytest.approx(0.7001)
    at_cap = split_metrics([drone, airliner], threshold=cap)["classes"]["airplane"]
    assert at_cap["worst_video_false_drones_per_frame"] == pytest.approx(0.05)
    assert false_drone_cap([called_an_airplane, within, drone], max_per_frame=0.05) == 0.0
    assert false_drone_cap([airliner], max_per_frame=0.15) == 0.0  # three allowed in 20 frames
