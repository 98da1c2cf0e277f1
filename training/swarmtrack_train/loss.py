"""Detection loss: varifocal classification + GIoU box loss on task-aligned positives (YOLOv6).

Positives are rare (a drone covers a handful of the 1600 cells of a 320 px crop), so:
- Varifocal loss (VFL): negatives are down-weighted by ``alpha * p ** gamma`` (easy background
  stops contributing), positives are weighted by their soft (task-aligned) target.
- Both terms are divided by the sum of the soft targets, so the loss scale does not depend on how
  many cells happen to be positive. YOLOv6 divides by the batch's sum; the default here divides
  each image by its own sum and averages images, so a real frame with one drone weighs as much
  as a synthetic frame with thirty (with the batch sum, a 30-drone synthetic crop carries ~30x
  the weight of a one-drone real crop, and the real data is learnt much more slowly when mixed).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from .assigner import ScoreTarget, TaskAlignedAssigner
from .model import STRIDE, decode_boxes, make_anchors


class LossConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    class_weight: float = Field(1.0, ge=0)
    box_weight: float = Field(2.5, ge=0)  # YOLOv6's iou weight
    vfl_alpha: float = Field(0.75, ge=0)
    vfl_gamma: float = Field(2.0, ge=0)
    topk: int = Field(10, ge=1)
    align_alpha: float = Field(1.0, ge=0)
    align_beta: float = Field(6.0, ge=0)
    normalise: Literal["image", "batch"] = "image"
    score_target: ScoreTarget = "iou"  # see assigner.py: "aligned" for loosely labelled data


def giou(boxes_a: torch.Tensor, boxes_b: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Element-wise generalised IoU of (K, 4) xyxy boxes -> (K,)."""
    inter_w = (torch.minimum(boxes_a[:, 2], boxes_b[:, 2]) - torch.maximum(boxes_a[:, 0], boxes_b[:, 0])).clamp(min=0)
    inter_h = (torch.minimum(boxes_a[:, 3], boxes_b[:, 3]) - torch.maximum(boxes_a[:, 1], boxes_b[:, 1])).clamp(min=0)
    inter = inter_w * inter_h
    area_a = (boxes_a[:, 2] - boxes_a[:, 0]) * (boxes_a[:, 3] - boxes_a[:, 1])
    area_b = (boxes_b[:, 2] - boxes_b[:, 0]) * (boxes_b[:, 3] - boxes_b[:, 1])
    union = area_a + area_b - inter + eps
    enclose_w = torch.maximum(boxes_a[:, 2], boxes_b[:, 2]) - torch.minimum(boxes_a[:, 0], boxes_b[:, 0])
    enclose_h = torch.maximum(boxes_a[:, 3], boxes_b[:, 3]) - torch.minimum(boxes_a[:, 1], boxes_b[:, 1])
    enclose = enclose_w * enclose_h + eps
    return inter / union - (enclose - union) / enclose


def varifocal_loss(
    logits: torch.Tensor, target_scores: torch.Tensor, alpha: float, gamma: float
) -> torch.Tensor:
    """VFL per image, summed over cells and classes: (B, N, C) -> (B,). Targets are soft scores in
    [0, 1], 0 for negatives."""
    scores = logits.sigmoid()
    positive = (target_scores > 0).float()
    weight = alpha * scores.pow(gamma) * (1 - positive) + target_scores * positive
    bce = F.binary_cross_entropy_with_logits(logits, target_scores, reduction="none")
    return (bce * weight).sum((1, 2))


def targets_to_padded(
    targets: torch.Tensor, batch_size: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(T, 6) rows batch index, class, x1, y1, x2, y2 -> labels (B, M), boxes (B, M, 4), valid (B, M)."""
    counts = torch.bincount(targets[:, 0].long(), minlength=batch_size) if len(targets) else torch.zeros(batch_size, dtype=torch.long)
    most = int(counts.max()) if batch_size else 0
    labels = torch.zeros((batch_size, most), dtype=torch.long)
    boxes = torch.zeros((batch_size, most, 4))
    valid = torch.zeros((batch_size, most), dtype=torch.bool)
    for b in range(batch_size):
        rows = targets[targets[:, 0] == b]
        labels[b, : len(rows)] = rows[:, 1].long()
        boxes[b, : len(rows)] = rows[:, 2:6]
        valid[b, : len(rows)] = True
    return labels, boxes, valid


class DetectionLoss:
    def __init__(self, config: LossConfig | None = None):
        self.config = config = config or LossConfig()
        self.assigner = TaskAlignedAssigner(config.topk, config.align_alpha, config.align_beta, score_target=config.score_target)

    def __call__(
        self,
        cls_logits: torch.Tensor,  # (B, N, C)
        reg: torch.Tensor,  # (B, N, 4) raw distances
        grid: tuple[int, int],
        targets: torch.Tensor,  # (T, 6)
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """-> (total loss, {"cls", "box", "positives"} for logging)."""
        cfg = self.config
        anchors = make_anchors(grid[0], grid[1], STRIDE, cls_logits.device, cls_logits.dtype)
        pred_boxes = decode_boxes(reg, anchors)  # (B, N, 4)
        labels, boxes, valid = targets_to_padded(targets, cls_logits.shape[0])
        _, target_boxes, target_scores, fg = self.assigner(
            cls_logits.detach().sigmoid(), pred_boxes.detach(), anchors, labels, boxes, valid
        )
        vfl = varifocal_loss(cls_logits, target_scores, cfg.vfl_alpha, cfg.vfl_gamma)  # (B,)
        batch, cells = fg.shape
        box_weight = target_scores.sum(-1) * fg  # (B, N), zero off the positives
        box_terms = (1 - giou(pred_boxes.reshape(-1, 4), target_boxes.reshape(-1, 4))).reshape(batch, cells)
        box = (box_terms * box_weight).sum(1)  # (B,)
        if cfg.normalise == "image":
            per_image = target_scores.sum((1, 2)).clamp(min=1.0)  # (B,)
            loss_cls, loss_box = (vfl / per_image).mean(), (box / per_image).mean()
        else:
            total_sum = target_scores.sum().clamp(min=1.0)
            loss_cls, loss_box = vfl.sum() / total_sum, box.sum() / total_sum
        total = cfg.class_weight * loss_cls + cfg.box_weight * loss_box
        return total, {"cls": float(loss_cls.detach()), "box": float(loss_box.detach()), "positives": int(fg.sum())}
