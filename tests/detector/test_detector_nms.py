"""NMS and detection selection."""

import numpy as np
import pytest

from swarmtrack_detector.nms import batched_nms, box_iou, merge_nested, nms, select_detections


def random_boxes(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    # Clustered boxes so that many overlap at all IoU levels.
    centres = rng.uniform(0, 200, (n // 5 + 1, 2))[rng.integers(0, n // 5 + 1, n)] + rng.normal(0, 8, (n, 2))
    sizes = rng.uniform(5, 40, (n, 2))
    boxes = np.concatenate([centres - sizes / 2, centres + sizes / 2], axis=1)
    return boxes, rng.uniform(0, 1, n)


def greedy_nms_reference(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> list[int]:
    """The textbook loop: keep the best, drop what overlaps it by IoU > threshold, repeat."""
    order = np.argsort(-scores, kind="stable")
    keep = []
    while order.size:
        best, order = order[0], order[1:]
        keep.append(int(best))
        order = order[box_iou(boxes[best], boxes[order])[0] <= iou_threshold]
    return keep


@pytest.mark.parametrize("iou_threshold", [0.3, 0.5, 0.7])
def test_nms_keeps_what_the_greedy_rule_keeps_on_random_boxes(iou_threshold):
    """The same boxes, in the same score order, as the textbook greedy loop (ties included)."""
    rng = np.random.default_rng(int(iou_threshold * 10))
    for _ in range(20):
        boxes, scores = random_boxes(rng, 150)
        scores[rng.integers(0, len(scores), 20)] = 0.5  # ties: input order decides
        scores[:3] = 0.0  # zero scores are candidates too
        ours = nms(boxes, scores, iou_threshold)
        assert ours.tolist() == greedy_nms_reference(boxes, scores, iou_threshold)
        assert np.all(np.diff(scores[ours]) <= 0)


def test_nms_default_threshold_is_half():
    """IoU exactly 0.5 is kept (suppression needs IoU > 0.5); just above 0.5 is suppressed."""
    reference = [0.0, 0.0, 10.0, 10.0]
    iou_half = [0.0, 0.0, 10.0, 5.0]  # IoU 50 / 100
    iou_above_half = [0.0, 0.0, 10.0, 5.1]  # IoU 51 / 100
    scores = np.array([0.9, 0.8])
    assert nms(np.array([reference, iou_half]), scores).tolist() == [0, 1]
    assert nms(np.array([reference, iou_above_half]), scores).tolist() == [0]


def test_nms_empty_and_validation():
    """No boxes give no indices; mismatched inputs and bad thresholds raise."""
    assert nms(np.zeros((0, 4)), np.zeros(0)).shape == (0,)
    with pytest.raises(ValueError):
        nms(np.zeros((2, 4)), np.zeros(3))
    with pytest.raises(ValueError):
        nms(np.zeros((1, 4)), np.zeros(1), iou_threshold=1.5)


def test_batched_nms_keeps_overlapping_boxes_of_different_classes():
    """Identical boxes of two classes both survive per-class NMS; same-class duplicates do not."""
    boxes = np.array([[10, 10, 50, 50], [10, 10, 50, 50], [11, 11, 51, 51]], dtype=float)
    scores = np.array([0.9, 0.8, 0.7])
    kept = batched_nms(boxes, scores, np.array([0, 1, 0]))
    assert kept.tolist() == [0, 1]


def test_select_detections_threshold_filter_cap():
    """Score threshold, class filter and max_detections apply; rows are (x1,y1,x2,y2,score,cls)."""
    boxes = np.array([[0, 0, 10, 10], [100, 0, 110, 10], [200, 0, 210, 10], [300, 0, 310, 10]], dtype=float)
    scores = np.array([0.05, 0.9, 0.5, 0.7])
    classes = np.array([0, 0, 1, 0])
    dets = select_detections(boxes, scores, classes, score_threshold=0.1, iou_threshold=0.5)
    assert dets.dtype == np.float32 and dets.shape == (3, 6)
    assert dets[:, 4].tolist() == pytest.approx([0.9, 0.7, 0.5])
    assert dets[0].tolist() == pytest.approx([100, 0, 110, 10, 0.9, 0])
    only_zero = select_detections(boxes, scores, classes, score_threshold=0.1, iou_threshold=0.5, class_filter=[0])
    assert set(only_zero[:, 5].tolist()) == {0.0} and len(only_zero) == 2
    capped = select_detections(boxes, scores, classes, score_threshold=0.0, iou_threshold=0.5, max_detections=2)
    assert capped[:, 4].tolist() == pytest.approx([0.9, 0.7])


def test_a_loose_box_around_a_tight_one_folds_into_it():
    """The Halmstad failure: a tight box (0.7) and a loose one around it (0.4), IoU 0.48, both
    survive NMS 0.5; merged they are one row at the better score, its corners the score-weighted
    mean. A box of the same class that only touches, and a nested box of another class, stay."""
    rows = np.array([[379, 250, 403, 267, 0.7, 0], [376, 246, 409, 272, 0.4, 0],
                     [400, 265, 430, 290, 0.3, 0], [380, 251, 402, 266, 0.2, 1]], np.float32)
    assert box_iou(rows[0, :4], rows[1, :4])[0, 0] < 0.5
    merged = merge_nested(rows, 0.8)
    assert merged.shape == (3, 6)
    expected = (0.7 * rows[0, :4] + 0.4 * rows[1, :4]) / 1.1
    np.testing.assert_allclose(merged[0, :4], expected, rtol=1e-6)
    assert merged[0, 4] == pytest.approx(0.7) and merged[0, 5] == 0
    np.testing.assert_array_equal(merged[1:], rows[2:])
    # class-agnostic: the other class's nested box folds in too
    assert merge_nested(rows, 0.8, class_agnostic=True).shape == (2, 6)
    # nothing folds where nothing nests (the loose box moved away)
    far = rows.copy()
    far[1, :4] += 100
    np.testing.assert_array_equal(merge_nested(far, 0.8), far)
    # a part of a larger object (a rotor inside a close drone's box: 3 times smaller) stays
    part = np.array([[100, 100, 160, 160, 0.8, 0], [110, 110, 140, 140, 0.5, 0]], np.float32)
    np.testing.assert_array_equal(merge_nested(part, 0.8), part)
    assert merge_nested(part, 0.8, max_area_ratio=4.0).shape == (1, 6)


def test_merge_nested_is_one_pass_in_score_order():
    """A box folded into the best one is not a head itself: the boxes nested in it but not in the
    best stay for later heads. Empty and one-row inputs pass through; the overlap is checked."""
    rows = np.array([[0, 0, 20, 20, 0.9, 0], [6, 6, 26, 26, 0.8, 0], [7, 7, 20, 20, 0.5, 0],
                     [12, 12, 26, 26, 0.4, 0]], np.float32)
    merged = merge_nested(rows, 0.8)
    # row 2 lies inside both row 0 and row 1: it folds into row 0 (the first head); row 1 does not
    # nest in row 0 (coverage 196 / 400), so it heads its own group with row 3
    assert merged.shape == (2, 6)
    np.testing.assert_allclose(merged[0, :4], (0.9 * rows[0, :4] + 0.5 * rows[2, :4]) / 1.4, rtol=1e-6)
    np.testing.assert_allclose(merged[1, :4], (0.8 * rows[1, :4] + 0.4 * rows[3, :4]) / 1.2, rtol=1e-6)
    assert merge_nested(rows[:1], 0.8).shape == (1, 6)
    assert merge_nested(np.zeros((0, 6), np.float32), 0.8).shape == (0, 6)
    with pytest.raises(ValueError, match="min_overlap"):
        merge_nested(rows, 0.0)
    # in the selection: after NMS and the cap
    picked = select_detections(rows[:, :4], rows[:, 4], rows[:, 5], score_threshold=0.1, iou_threshold=0.5,
                               nested_overlap=0.8)
    np.testing.assert_allclose(picked, merged, rtol=1e-6)
