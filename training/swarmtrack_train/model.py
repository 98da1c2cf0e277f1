"""A small YOLOv6-style detector: RepVGG backbone, SimSPPF, one top-down fusion, decoupled head.

Design for small drones on a CPU:
- One output level at stride 8: a 30 cm drone at 9 m is ~20 px at 800 x 800, i.e. 2-3 cells, so no
  downscaling of the input. Context (birds versus drones) comes from a stride-16 stage with SimSPPF
  that is upsampled and added into the stride-8 features (a one-step FPN).
- RepVGG blocks (3x3 + 1x1 + identity branches with BatchNorm) train as multi-branch and fold into
  one 3x3 convolution for export (YOLOv6's structural re-parameterisation), so inference is a
  plain chain of 3x3 convolutions with ReLU that onnxruntime fuses well.
- Anchor-free decoupled head (YOLOv6): separate classification and regression branches; the
  regression predicts distances (left, top, right, bottom) from each cell centre, in strides,
  through a softplus so they stay positive.
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

STRIDE = 8
INPUT_MULTIPLE = 16  # the stride-16 stage is upsampled back onto stride 8


class DetectorConfig(BaseModel):
    """Architecture; stored in checkpoints so a model can be rebuilt exactly."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    num_classes: int = Field(1, ge=1, le=1000)
    # Channels at strides 2, 4, 8, 16.
    widths: tuple[int, int, int, int] = (8, 16, 32, 64)
    # Extra RepVGG blocks at strides 4, 8, 16 (after each stage's downsampling block).
    depths: tuple[int, int, int] = (1, 2, 2)
    head_width: int = Field(32, ge=4)
    # Initial class probability: the classifier starts out predicting "background" everywhere,
    # which keeps the loss of the many negative cells from swamping the first steps.
    prior_probability: float = Field(0.01, gt=0, lt=1)
    # Initial box side in strides from the regression bias (softplus(bias) per side).
    initial_half_size: float = Field(1.5, gt=0)


class ConvBNReLU(nn.Sequential):
    def __init__(self, in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1):
        super().__init__(
            nn.Conv2d(in_channels, out_channels, kernel, stride, kernel // 2, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )


def _fold_batchnorm(kernel: torch.Tensor, bn: nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    """conv kernel (O, I, k, k) followed by BN -> (kernel, bias) of one equivalent conv."""
    std = (bn.running_var + bn.eps).sqrt()
    scale = bn.weight / std
    return kernel * scale.reshape(-1, 1, 1, 1), bn.bias - bn.running_mean * scale


class RepConv(nn.Module):
    """RepVGG block: ReLU(BN(conv3x3) + BN(conv1x1) + BN(x)); ``reparameterize`` folds it into
    one 3x3 convolution with bias (exact in eval mode)."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1):
        super().__init__()
        self.in_channels, self.out_channels, self.stride = in_channels, out_channels, stride
        self.conv3 = nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out_channels)
        self.conv1 = nn.Conv2d(in_channels, out_channels, 1, stride, 0, bias=False)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.bn_identity = nn.BatchNorm2d(in_channels) if in_channels == out_channels and stride == 1 else None
        self.fused: nn.Conv2d | None = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.fused is not None:
            return F.relu(self.fused(x))
        y = self.bn3(self.conv3(x)) + self.bn1(self.conv1(x))
        if self.bn_identity is not None:
            y = y + self.bn_identity(x)
        return F.relu(y)

    @torch.no_grad()
    def reparameterize(self) -> None:
        kernel, bias = _fold_batchnorm(self.conv3.weight, self.bn3)
        kernel1, bias1 = _fold_batchnorm(F.pad(self.conv1.weight, [1, 1, 1, 1]), self.bn1)
        kernel, bias = kernel + kernel1, bias + bias1
        if self.bn_identity is not None:
            identity = torch.zeros_like(kernel)
            identity[torch.arange(self.out_channels), torch.arange(self.in_channels), 1, 1] = 1.0
            kernel_id, bias_id = _fold_batchnorm(identity, self.bn_identity)
            kernel, bias = kernel + kernel_id, bias + bias_id
        self.fused = nn.Conv2d(self.in_channels, self.out_channels, 3, self.stride, 1, bias=True)
        self.fused.weight.copy_(kernel)
        self.fused.bias.copy_(bias)
        del self.conv3, self.bn3, self.conv1, self.bn1, self.bn_identity
        self.bn_identity = None


class SimSPPF(nn.Module):
    """YOLOv6's simplified spatial pyramid pooling: three chained 5x5 max-pools (receptive fields
    5, 9, 13 cells) concatenated; cheap context at the coarsest stage."""

    def __init__(self, channels: int):
        super().__init__()
        hidden = channels // 2
        self.reduce = ConvBNReLU(channels, hidden, 1)
        self.pool = nn.MaxPool2d(5, 1, 2)
        self.expand = ConvBNReLU(4 * hidden, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.reduce(x)
        p1 = self.pool(x)
        p2 = self.pool(p1)
        return self.expand(torch.cat([x, p1, p2, self.pool(p2)], dim=1))


class DroneYolo(nn.Module):
    """forward(images (B, 3, H, W) RGB 0..1, H and W multiples of 16) ->
    (class logits (B, N, C), box distances (B, N, 4) raw, grid (h, w)) with N = h * w cells at
    stride 8 in row-major order."""

    def __init__(self, config: DetectorConfig | None = None):
        super().__init__()
        self.config = config = config or DetectorConfig()
        w2, w4, w8, w16 = config.widths
        d4, d8, d16 = config.depths
        self.stem = ConvBNReLU(3, w2, 3, 2)
        self.stage4 = nn.Sequential(RepConv(w2, w4, 2), *[RepConv(w4, w4) for _ in range(d4)])
        self.stage8 = nn.Sequential(RepConv(w4, w8, 2), *[RepConv(w8, w8) for _ in range(d8)])
        self.stage16 = nn.Sequential(
            RepConv(w8, w16, 2), *[RepConv(w16, w16) for _ in range(d16)], SimSPPF(w16)
        )
        self.lateral = ConvBNReLU(w16, w8, 1)
        self.fuse = RepConv(w8, w8)
        hw = config.head_width
        self.head_stem = ConvBNReLU(w8, hw, 1)
        self.cls_branch = ConvBNReLU(hw, hw, 3)
        self.reg_branch = ConvBNReLU(hw, hw, 3)
        self.cls_pred = nn.Conv2d(hw, config.num_classes, 1)
        self.reg_pred = nn.Conv2d(hw, 4, 1)
        nn.init.constant_(self.cls_pred.bias, -math.log((1 - config.prior_probability) / config.prior_probability))
        nn.init.normal_(self.cls_pred.weight, std=0.01)
        nn.init.constant_(self.reg_pred.bias, math.log(math.expm1(config.initial_half_size)))
        nn.init.normal_(self.reg_pred.weight, std=0.01)

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, tuple[int, int]]:
        p8 = self.stage8(self.stage4(self.stem(images)))
        p16 = self.stage16(p8)
        features = self.fuse(p8 + F.interpolate(self.lateral(p16), scale_factor=2.0, mode="nearest"))
        h = self.head_stem(features)
        cls_logits = self.cls_pred(self.cls_branch(h))  # (B, C, gh, gw)
        reg = self.reg_pred(self.reg_branch(h))  # (B, 4, gh, gw)
        grid = (features.shape[2], features.shape[3])
        return cls_logits.flatten(2).transpose(1, 2), reg.flatten(2).transpose(1, 2), grid

    def reparameterize(self) -> "DroneYolo":
        """Fold every RepVGG block into a single conv (call in eval mode, before export)."""
        for module in self.modules():
            if isinstance(module, RepConv) and module.fused is None:
                module.reparameterize()
        return self


@torch.no_grad()
def with_classes(model: DroneYolo, num_classes: int) -> DroneYolo:
    """``model`` with a classifier of ``num_classes`` outputs: every weight kept, the first
    min(old, new) class rows copied, the new rows initialised as a new model's (prior score), so
    a drone-only model becomes the start of a drone / bird / airplane / helicopter one without
    forgetting its drones. The same model back when the count already matches."""
    if num_classes == model.config.num_classes:
        return model
    grown = DroneYolo(model.config.model_copy(update={"num_classes": num_classes}))
    # The loaded model may hold folded RepVGG blocks or calibrated branches: copy it whole and
    # replace only its classifier.
    result = copy.deepcopy(model)
    result.config = grown.config
    kept = min(num_classes, model.config.num_classes)
    grown.cls_pred.weight[:kept] = model.cls_pred.weight[:kept]
    grown.cls_pred.bias[:kept] = model.cls_pred.bias[:kept]
    result.cls_pred = grown.cls_pred
    return result


def make_anchors(grid_h: int, grid_w: int, stride: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """Cell centres (N, 2) as (x, y) input pixels, row-major like the head's flattening."""
    ys = (torch.arange(grid_h, device=device, dtype=dtype) + 0.5) * stride
    xs = (torch.arange(grid_w, device=device, dtype=dtype) + 0.5) * stride
    yy, xx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([xx.reshape(-1), yy.reshape(-1)], dim=1)


def decode_boxes(reg: torch.Tensor, anchors: torch.Tensor, stride: int = STRIDE) -> torch.Tensor:
    """Raw distances (B, N, 4) + anchors (N, 2) -> boxes (B, N, 4) x1, y1, x2, y2 in pixels."""
    distances = F.softplus(reg) * stride
    return torch.cat([anchors - distances[..., :2], anchors + distances[..., 2:]], dim=-1)


class ExportModel(nn.Module):
    """The ONNX graph: images (B, 3, H, W) RGB 0..1 -> (B, N, 5 + C) in the official YOLOv6 layout:
    cx, cy, w, h (input pixels), objectness (always 1: the model is anchor-free), class scores
    (sigmoid)."""

    def __init__(self, model: DroneYolo):
        super().__init__()
        self.model = model

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        cls_logits, reg, (grid_h, grid_w) = self.model(images)
        anchors = make_anchors(grid_h, grid_w, STRIDE, images.device, images.dtype)
        boxes = decode_boxes(reg, anchors)
        centre_size = torch.cat([(boxes[..., :2] + boxes[..., 2:]) / 2, boxes[..., 2:] - boxes[..., :2]], dim=-1)
        objectness = torch.ones_like(cls_logits[..., :1])
        return torch.cat([centre_size, objectness, cls_logits.sigmoid()], dim=-1)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
