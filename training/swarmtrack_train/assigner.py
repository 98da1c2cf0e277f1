"""Task-aligned assigner (TOOD / YOLOv6 TAL), adapted to small objects on a single stride.

For every ground-truth box, candidate cells are those whose centre lies inside the box, plus the
cell nearest to the box centre (a box smaller than a stride may contain no cell centre at all).
Each candidate gets the alignment metric ``score ** alpha * IoU ** beta`` (predicted score of the
gt class, IoU of the predicted box with the gt); the ``topk`` best are positives. A cell claimed
by several boxes goes to the one it overlaps most. Soft class targets are the alignment metric
normalised per box so that its best cell gets either that box's best IoU (``score_target="iou"``,
YOLOv6's recipe: a localisation-aware score) or 1 (``"aligned"``: the score is a confidence that a
target is there, ranked among a box's cells by alignment). With loosely drawn labels (the real
videos: a ~30 px box around a few-pixel drone) the best IoU reachable differs from video to video,
so IoU targets make scores incomparable across videos: one threshold then keeps most drones of one
video and few of another.
"""

from __future__ import annotations

from typing import Literal

import torch

ScoreTarget = Literal["iou", "aligned"]


def pairwise_iou(boxes_a: torch.Tensor, boxes_b: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    """(..., M, 4) x (..., N, 4) xyxy -> (..., M, N) IoU."""
    a = boxes_a.unsqueeze(-2)  # (..., M, 1, 4)
    b = boxes_b.unsqueeze(-3)  # (..., 1, N, 4)
    inter_w = (torch.minimum(a[..., 2], b[..., 2]) - torch.maximum(a[..., 0], b[..., 0])).clamp(min=0)
    inter_h = (torch.minimum(a[..., 3], b[..., 3]) - torch.maximum(a[..., 1], b[..., 1])).clamp(min=0)
    inter = inter_w * inter_h
    area_a = ((a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])).clamp(min=0)
    area_b = ((b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])).clamp(min=0)
    return inter / (area_a + area_b - inter + eps)


class TaskAlignedAssigner:
    def __init__(
        self, topk: int = 10, alpha: float = 1.0, beta: float = 6.0, eps: float = 1e-9, score_target: ScoreTarget = "iou"
    ):
        if topk < 1 or alpha < 0 or beta < 0:
            raise ValueError("topk >= 1, alpha >= 0, beta >= 0")
        if score_target not in ("iou", "aligned"):
            raise ValueError(f"score_target must be 'iou' or 'aligned', not {score_target!r}")
        self.topk, self.alpha, self.beta, self.eps = topk, alpha, beta, eps
        self.score_target = score_target

    @torch.no_grad()
    def __call__(
        self,
        pred_scores: torch.Tensor,  # (B, N, C) sigmoid scores
        pred_boxes: torch.Tensor,  # (B, N, 4) xyxy pixels
        anchors: torch.Tensor,  # (N, 2) cell centres, pixels
        gt_labels: torch.Tensor,  # (B, M) int64
        gt_boxes: torch.Tensor,  # (B, M, 4) xyxy pixels
        gt_valid: torch.Tensor,  # (B, M) bool: padding rows are False
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> (target_labels (B, N), target_boxes (B, N, 4), target_scores (B, N, C), fg (B, N))."""
        batch, cells, classes = pred_scores.shape
        device = pred_scores.device
        if gt_boxes.shape[1] == 0:
            return (
                torch.zeros((batch, cells), dtype=torch.long, device=device),
                torch.zeros((batch, cells, 4), device=device),
                torch.zeros((batch, cells, classes), device=device),
                torch.zeros((batch, cells), dtype=torch.bool, device=device),
            )
        candidates = self._candidates(anchors, gt_boxes) & gt_valid.unsqueeze(-1)  # (B, M, N)
        ious = pairwise_iou(gt_boxes, pred_boxes)  # (B, M, N)
        label_index = gt_labels.clamp(min=0).unsqueeze(-1).expand(-1, -1, cells)  # (B, M, N)
        scores = pred_scores.transpose(1, 2).gather(1, label_index)  # (B, M, N)
        metric = scores.pow(self.alpha) * ious.pow(self.beta) * candidates
        # Tiny tie-break so that, when every metric is ~0 early in training, candidates still win
        # the top-k over cells outside the box.
        ranked = metric + candidates * self.eps
        k = min(self.topk, cells)
        topk_index = ranked.topk(k, dim=-1).indices  # (B, M, k)
        in_topk = torch.zeros_like(candidates).scatter_(-1, topk_index, True)
        positive = in_topk & candidates  # (B, M, N)

        # A cell assigned to several boxes keeps only the box it overlaps most.
        claimed = positive.sum(1)  # (B, N)
        if (claimed > 1).any():
            best_gt = (ious * positive).argmax(1)  # (B, N)
            best_one_hot = torch.zeros_like(positive).scatter_(1, best_gt.unsqueeze(1), True)
            positive = torch.where((claimed > 1).unsqueeze(1), best_one_hot & positive, positive)
        fg = positive.any(1)  # (B, N)
        gt_index = positive.float().argmax(1)  # (B, N)

        target_labels = gt_labels.gather(1, gt_index).clamp(min=0)  # (B, N)
        target_boxes = gt_boxes.gather(1, gt_index.unsqueeze(-1).expand(-1, -1, 4))  # (B, N, 4)

        metric = metric * positive
        max_metric = metric.amax(-1, keepdim=True)  # (B, M, 1)
        if self.score_target == "iou":
            peak = (ious * positive).amax(-1, keepdim=True)  # (B, M, 1): the box's best IoU
        else:
            peak = positive.any(-1, keepdim=True).float()  # (B, M, 1): 1
        # A relative guard, not "+ eps": a loose box's metric (IoU ** 6 of an early prediction)
        # can be ~1e-8, where an added 1e-9 would shrink its targets by a tenth.
        normalised = (metric * peak / max_metric.clamp(min=1e-30)).amax(1)  # (B, N)
        target_scores = torch.zeros((batch, cells, classes), device=device)
        target_scores.scatter_(-1, target_labels.unsqueeze(-1), normalised.unsqueeze(-1))
        target_scores = target_scores * fg.unsqueeze(-1)
        return target_labels, target_boxes, target_scores, fg

    @staticmethod
    def _candidates(anchors: torch.Tensor, gt_boxes: torch.Tensor) -> torch.Tensor:
        """(B, M, N) bool: cell centre inside the box, or the cell nearest to the box centre."""
        x, y = anchors[:, 0], anchors[:, 1]  # (N,)
        inside = (
            (x > gt_boxes[..., 0:1])
            & (x < gt_boxes[..., 2:3])
            & (y > gt_boxes[..., 1:2])
            & (y < gt_boxes[..., 3:4])
        )
        centres = (gt_boxes[..., :2] + gt_boxes[..., 2:]) / 2  # (B, M, 2)
        distance = (anchors.unsqueeze(0).unsqueeze(0) - centres.unsqueeze(2)).pow(2).sum(-1)  # (B, M, N)
        nearest = torch.zeros_like(inside).scatter_(-1, distance.argmin(-1, keepdim=True), True)
        return inside | nearest
