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
    assert 0.5 < threshold <= 0.9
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
