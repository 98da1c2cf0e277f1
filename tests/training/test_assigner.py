"""Task-aligned assigner on toy grids."""

import pytest

torch = pytest.importorskip("torch")

from swarmtrack_train.assigner import TaskAlignedAssigner, pairwise_iou  # noqa: E402
from swarmtrack_train.model import make_anchors  # noqa: E402


def _grid(n=8):
    return make_anchors(n, n, 8)  # (64, 2) centres at 4, 12, ..., 60


def _assign(gt_boxes, pred_boxes=None, topk=10, scores=None):
    anchors = _grid()
    n = len(anchors)
    pred_boxes = pred_boxes if pred_boxes is not None else torch.cat([anchors - 8, anchors + 8], 1)[None]
    scores = scores if scores is not None else torch.full((1, n, 1), 0.5)
    gt = torch.tensor(gt_boxes, dtype=torch.float32)[None]
    labels = torch.zeros((1, gt.shape[1]), dtype=torch.long)
    valid = torch.ones((1, gt.shape[1]), dtype=torch.bool)
    return anchors, TaskAlignedAssigner(topk=topk)(scores, pred_boxes, anchors, labels, gt, valid)


def test_positives_are_the_cells_inside_a_box_and_targets_are_iou_normalised():
    """A 24 px box covering 3 x 3 cell centres gets those 9 cells; the best target equals the best IoU."""
    anchors, (_, target_boxes, target_scores, fg) = _assign([[18.0, 18.0, 42.0, 42.0]])
    inside = (anchors[:, 0] > 18) & (anchors[:, 0] < 42) & (anchors[:, 1] > 18) & (anchors[:, 1] < 42)
    assert int(inside.sum()) == 9
    assert torch.equal(fg[0], inside)
    assert torch.allclose(target_boxes[0, fg[0]], torch.tensor([18.0, 18.0, 42.0, 42.0]))
    pred = torch.cat([anchors - 8, anchors + 8], 1)
    best_iou = pairwise_iou(torch.tensor([[18.0, 18.0, 42.0, 42.0]]), pred[inside]).max()
    assert torch.isclose(target_scores[0, :, 0].max(), best_iou, atol=1e-5)
    assert float(target_scores[0, ~fg[0]].abs().sum()) == 0.0


def test_topk_keeps_the_best_aligned_cells():
    """With topk=2 only the two cells whose predictions overlap the box most are positive."""
    anchors = _grid()
    pred = torch.cat([anchors - 1, anchors + 1], 1)[None].clone()  # tiny boxes: IoU ~0
    box = torch.tensor([18.0, 18.0, 42.0, 42.0])
    chosen = [27, 36]  # two cells inside the box
    pred[0, chosen] = box
    _, (_, _, _, fg) = _assign([box.tolist()], pred_boxes=pred, topk=2)
    assert sorted(torch.nonzero(fg[0]).flatten().tolist()) == chosen


def test_box_smaller_than_a_stride_still_gets_its_nearest_cell():
    """A 4 px box between cell centres contains none of them; the nearest cell is positive."""
    anchors, (_, _, _, fg) = _assign([[13.0, 13.0, 17.0, 17.0]])
    assert int(fg.sum()) == 1
    centre = torch.tensor([15.0, 15.0])
    nearest = int((anchors - centre).pow(2).sum(1).argmin())
    assert bool(fg[0, nearest])


def test_a_cell_claimed_by_two_boxes_goes_to_the_one_it_overlaps_most():
    """Overlapping boxes never share a positive; each box keeps some positives."""
    anchors, (labels, target_boxes, _, fg) = _assign([[10.0, 10.0, 40.0, 40.0], [20.0, 20.0, 50.0, 50.0]])
    assert int(fg.sum()) > 0
    matched = target_boxes[0, fg[0]]
    assert {tuple(b.tolist()) for b in matched} == {(10.0, 10.0, 40.0, 40.0), (20.0, 20.0, 50.0, 50.0)}
    pred = torch.cat([anchors - 8, anchors + 8], 1)
    gts = torch.tensor([[10.0, 10.0, 40.0, 40.0], [20.0, 20.0, 50.0, 50.0]])
    ious = pairwise_iou(gts, pred)  # (2, N)
    for cell in torch.nonzero(fg[0]).flatten():
        chosen = 0 if torch.equal(target_boxes[0, cell], gts[0]) else 1
        assert ious[chosen, cell] >= ious[1 - chosen, cell] - 1e-6 or not (
            (anchors[cell] > gts[1 - chosen, :2]).all() and (anchors[cell] < gts[1 - chosen, 2:]).all()
        )


def test_no_ground_truth_gives_no_positives():
    """An empty image (or padding-only rows) yields all-background targets."""
    anchors = _grid()
    out = TaskAlignedAssigner()(
        torch.rand(2, len(anchors), 1), torch.rand(2, len(anchors), 4), anchors,
        torch.zeros((2, 0), dtype=torch.long), torch.zeros((2, 0, 4)), torch.zeros((2, 0), dtype=torch.bool),
    )
    assert not out[3].any() and float(out[2].sum()) == 0.0


def test_aligned_targets_give_the_best_cell_of_every_box_a_full_score():
    """score_target="aligned": each box's best cell gets 1 however loose the box (with "iou" it
    would get the box's best IoU, which differs between a tight and a loose box)."""
    anchors = _grid()
    pred = torch.cat([anchors - 4, anchors + 4], 1)[None]  # 8 px predictions everywhere
    gt = torch.tensor([[[10.0, 10.0, 20.0, 20.0], [30.0, 30.0, 62.0, 62.0]]])  # tight-ish, loose
    labels, valid = torch.zeros((1, 2), dtype=torch.long), torch.ones((1, 2), dtype=torch.bool)
    scores = torch.full((1, len(anchors), 1), 0.5)
    results = {}
    for target in ("iou", "aligned"):
        _, boxes, target_scores, fg = TaskAlignedAssigner(score_target=target)(scores, pred, anchors, labels, gt, valid)
        results[target] = [float(target_scores[0, (boxes[0] == gt[0, m]).all(1) & fg[0], 0].max()) for m in range(2)]
    assert results["aligned"] == pytest.approx([1.0, 1.0], abs=1e-5)
    assert results["iou"][1] < 0.2 < results["iou"][0] < 1.0  # the loose box's best IoU is small


def test_unknown_score_target_is_refused():
    with pytest.raises(ValueError, match="score_target"):
        TaskAlignedAssigner(score_target="binary")
