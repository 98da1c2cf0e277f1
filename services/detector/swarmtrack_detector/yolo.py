"""YOLO model plumbing: manifest, output-layout detection, letterbox preprocessing, decoding.

Output layouts understood (shapes as exported to ONNX, boxes in network-input pixels):

- ``yolov6``: one output (B, N, 5 + C): cx, cy, w, h, objectness, C class scores. Official
  YOLOv6 exports write objectness = 1; it is multiplied in anyway for YOLOv5-style models.
- ``yolov8``: one output (B, 4 + C, N): cx, cy, w, h, C class scores; no objectness
  (YOLOv8 and YOLO11 exports).
- ``end2end``: NMS inside the graph, four outputs ``num_dets`` (B, 1), ``det_boxes`` (B, K, 4)
  xyxy, ``det_scores`` (B, K), ``det_classes`` (B, K) (YOLOv6 ``--end2end`` for TensorRT).
- ``end2end_ort``: NMS inside the graph, one output (M, 7): batch_index, x1, y1, x2, y2,
  class_id, score (YOLOv6 ``--end2end --max-wh`` for ONNX Runtime).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from swarmtrack_detector.verifier import VerifierManifest

Layout = Literal["yolov6", "yolov8", "end2end", "end2end_ort"]
END2END_OUTPUT_NAMES = ("num_dets", "det_boxes", "det_scores", "det_classes")


class Normalisation(BaseModel):
    """Network input = (pixel * scale - mean) / std, per channel, in ``channel_order``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    scale: float = Field(1.0 / 255.0, gt=0)
    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    std: tuple[float, float, float] = (1.0, 1.0, 1.0)
    channel_order: Literal["RGB", "BGR"] = "RGB"

    @field_validator("std")
    @classmethod
    def _std_positive(cls, value: tuple[float, float, float]) -> tuple[float, float, float]:
        if any(s <= 0 for s in value):
            raise ValueError("std must be positive")
        return value


class LargeObjectPass(BaseModel):
    """A second pass of the whole frame, downscaled, for objects larger than the model learnt."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    scale: float = Field(gt=0.0, lt=1.0, description="the second pass's frame scale")
    # Boxes of the second pass whose longer side (full-resolution px) is under this are left to the
    # full-resolution pass, which places small objects better.
    min_px: float = Field(gt=0.0)


class ModelManifest(BaseModel):
    """Optional JSON file next to a model (``<model>.json``) describing how to feed and read it.

    Every field may be left out: the input size then comes from the graph, the layout is
    detected from the graph's outputs and the normalisation is YOLO's usual RGB / 255. Other keys
    (metrics, provenance, checksums: a model package's documentation) are ignored here.
    """

    model_config = ConfigDict(extra="ignore", frozen=True)

    input_width: int | None = Field(None, gt=0, le=8192)
    input_height: int | None = Field(None, gt=0, le=8192)
    normalisation: Normalisation = Normalisation()
    layout: Layout | None = None
    class_names: list[str] | None = None
    pad_value: int = Field(114, ge=0, le=255)
    # "letterbox": fit every frame into input_width x input_height (fixed-size exports).
    # "native": run frames at their own resolution, padded bottom/right to ``size_multiple`` (a
    # fully convolutional graph trained at native scale: resizing a 640 x 512 video to 800 x 800
    # changes the drones' apparent size and costs precision).
    resize: Literal["letterbox", "native"] = "letterbox"
    size_multiple: int = Field(32, gt=0, le=256)
    # The NMS overlap the model was scored with; the ONNX backend runs it unless its config sets
    # ``iou_threshold``. None (no manifest, or a manifest without it): the paper's 0.5.
    nms_iou: float | None = Field(None, ge=0.0, le=1.0)
    # After NMS, fold a box into a better one of its class that covers this much of the smaller
    # of the two (nms.merge_nested: a loose box around a tight one is one object). None: off.
    nested_overlap: float | None = Field(None, gt=0.0, le=1.0)
    # The operating point that the published precision / recall were measured at. The detector
    # does NOT filter at it: the service keeps its config's low floor (0.1) because the tracker's
    # ByteTrack second stage feeds on the low-score boxes; consumers that want the reported
    # precision drop detections scoring below it.
    score_threshold: float | None = Field(None, ge=0.0, le=1.0)
    # A second look at every box (swarmtrack_detector.verifier); None: the model's own classes.
    verifier: VerifierManifest | None = None
    # Native-resolution models only: the frame is also run at ``scale``, and that pass's boxes of
    # at least ``min_px`` join the full pass's before NMS (a drone close to the camera is bigger
    # than any the model was trained on). None: one pass.
    large_object_pass: LargeObjectPass | None = None

    @classmethod
    def load(cls, path: str | Path) -> "ModelManifest":
        return cls.model_validate(json.loads(Path(path).read_text()))


# ---- letterbox ----------------------------------------------------------------------------
@dataclass(frozen=True)
class LetterboxTransform:
    """Maps boxes between an original image and its letterboxed network input."""

    scale: float  # network pixels per original pixel
    pad_x: int  # left padding in network pixels
    pad_y: int  # top padding in network pixels
    original_width: int
    original_height: int

    def to_input(self, boxes: np.ndarray) -> np.ndarray:
        """(N, 4) xyxy original pixels -> network-input pixels."""
        boxes = np.asarray(boxes, dtype=np.float32).reshape(-1, 4)
        offset = np.array([self.pad_x, self.pad_y, self.pad_x, self.pad_y], dtype=np.float32)
        return boxes * self.scale + offset

    def to_original(self, boxes: np.ndarray) -> np.ndarray:
        """(N, 4) xyxy network-input pixels -> original pixels, clipped to the image."""
        boxes = np.asarray(boxes, dtype=np.float32).reshape(-1, 4)
        offset = np.array([self.pad_x, self.pad_y, self.pad_x, self.pad_y], dtype=np.float32)
        out = (boxes - offset) / self.scale
        np.clip(out[:, 0::2], 0.0, self.original_width, out=out[:, 0::2])
        np.clip(out[:, 1::2], 0.0, self.original_height, out=out[:, 1::2])
        return out


def letterbox_transform(image_hw: tuple[int, int], input_hw: tuple[int, int]) -> LetterboxTransform:
    """The aspect-keeping resize + centred padding that fits ``image_hw`` into ``input_hw``."""
    height, width = image_hw
    in_h, in_w = input_hw
    scale = min(in_h / height, in_w / width)
    resized_w, resized_h = round(width * scale), round(height * scale)
    return LetterboxTransform(
        scale=scale,
        pad_x=(in_w - resized_w) // 2,
        pad_y=(in_h - resized_h) // 2,
        original_width=width,
        original_height=height,
    )


def letterbox(
    image: np.ndarray, input_hw: tuple[int, int], pad_value: int = 114
) -> tuple[np.ndarray, LetterboxTransform]:
    """(H, W, 3) uint8 -> ((in_h, in_w, 3) uint8 letterboxed, transform)."""
    transform = letterbox_transform(image.shape[:2], input_hw)
    in_h, in_w = input_hw
    resized_w = round(image.shape[1] * transform.scale)
    resized_h = round(image.shape[0] * transform.scale)
    if (resized_w, resized_h) != (image.shape[1], image.shape[0]):
        interpolation = cv2.INTER_AREA if transform.scale < 1 else cv2.INTER_LINEAR
        image = cv2.resize(image, (resized_w, resized_h), interpolation=interpolation)
    padded = cv2.copyMakeBorder(
        image,
        transform.pad_y,
        in_h - resized_h - transform.pad_y,
        transform.pad_x,
        in_w - resized_w - transform.pad_x,
        cv2.BORDER_CONSTANT,
        value=(pad_value, pad_value, pad_value),
    )
    return padded, transform


def native_input_hw(images: Sequence[np.ndarray], multiple: int) -> tuple[int, int]:
    """Smallest (H, W), multiples of ``multiple``, that hold every image of a batch unscaled."""
    height = max(image.shape[0] for image in images)
    width = max(image.shape[1] for image in images)
    return -(-height // multiple) * multiple, -(-width // multiple) * multiple


def pad_native(image: np.ndarray, input_hw: tuple[int, int], pad_value: int = 114) -> tuple[np.ndarray, LetterboxTransform]:
    """(H, W, 3) uint8 -> unscaled image padded bottom/right to ``input_hw``, and its (identity) transform."""
    in_h, in_w = input_hw
    height, width = image.shape[:2]
    padded = cv2.copyMakeBorder(
        image, 0, in_h - height, 0, in_w - width, cv2.BORDER_CONSTANT, value=(pad_value, pad_value, pad_value)
    )
    return padded, LetterboxTransform(scale=1.0, pad_x=0, pad_y=0, original_width=width, original_height=height)


def preprocess(
    images: Sequence[np.ndarray],
    input_hw: tuple[int, int] | None,
    normalisation: Normalisation,
    pad_value: int = 114,
    size_multiple: int = 32,
) -> tuple[np.ndarray, list[LetterboxTransform]]:
    """BGR uint8 images -> (B, 3, in_h, in_w) float32 network batch and one transform each.
    ``input_hw=None``: native resolution, padded to the batch's ``size_multiple`` size."""
    letterboxed, transforms = [], []
    for image in images:
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"expected (H, W, 3) uint8 BGR, got {image.shape} {image.dtype}")
    native_hw = native_input_hw(images, size_multiple) if input_hw is None else None
    for image in images:
        if native_hw is not None:
            padded, transform = pad_native(image, native_hw, pad_value)
        else:
            padded, transform = letterbox(image, input_hw, pad_value)
        letterboxed.append(padded)
        transforms.append(transform)
    batch = np.stack(letterboxed)  # (B, H, W, 3) BGR
    if normalisation.channel_order == "RGB":
        batch = batch[..., ::-1]
    gain = np.float32(normalisation.scale) / np.asarray(normalisation.std, dtype=np.float32)  # (3,)
    bias = np.asarray(normalisation.mean, dtype=np.float32) / np.asarray(normalisation.std, dtype=np.float32)
    # Transpose first so the arithmetic writes straight into a contiguous NCHW array.
    nchw = np.ascontiguousarray(batch.transpose(0, 3, 1, 2), dtype=np.float32)  # (B, 3, H, W)
    nchw *= gain[None, :, None, None]
    nchw -= bias[None, :, None, None]
    return nchw, transforms


# ---- layout detection ---------------------------------------------------------------------
def _known(dim) -> int | None:
    return dim if isinstance(dim, int) and dim > 0 else None


def detect_layout(
    output_names: Sequence[str],
    output_shapes: Sequence[Sequence],
    num_classes: int | None = None,
) -> Layout | None:
    """Guess a layout from the graph's outputs; None when symbolic dimensions leave it open.

    Shapes may hold strings or None for symbolic dimensions (as ONNX Runtime reports them);
    call again with the concrete shapes of a first inference in that case.
    """
    names = tuple(output_names)
    if set(END2END_OUTPUT_NAMES) <= set(names):
        return "end2end"
    shapes = [tuple(shape) for shape in output_shapes]
    if len(shapes) == 4 and [len(s) for s in shapes] == [2, 3, 2, 2] and _known(shapes[1][2]) == 4:
        return "end2end"
    first = shapes[0]
    if len(first) == 2 and _known(first[1]) == 7:
        return "end2end_ort"
    if len(first) != 3:
        raise ValueError(f"unrecognised detector output shapes {shapes}")
    rows, cols = _known(first[1]), _known(first[2])
    if num_classes is not None:
        if cols == 5 + num_classes and rows != 4 + num_classes:
            return "yolov6"
        if rows == 4 + num_classes and cols != 5 + num_classes:
            return "yolov8"
    if rows is not None and cols is not None:
        # Anchors (thousands) outnumber channels (a few plus classes) in every real export.
        return "yolov8" if rows < cols else "yolov6"
    if rows is not None and rows < 128:
        return "yolov8"
    if cols is not None and cols < 128:
        return "yolov6"
    return None


# ---- decoding -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Candidates:
    """Decoded boxes of one image before selection; ``nms_done`` for end-to-end models."""

    boxes: np.ndarray  # (N, 4) xyxy, network-input pixels
    scores: np.ndarray  # (N,)
    class_ids: np.ndarray  # (N,)
    nms_done: bool


def _xywh_to_xyxy(xywh: np.ndarray) -> np.ndarray:
    half = xywh[:, 2:4] * 0.5
    return np.concatenate([xywh[:, 0:2] - half, xywh[:, 0:2] + half], axis=1)


def decode_dense(predictions: np.ndarray, layout: Layout, score_threshold: float) -> Candidates:
    """One image's dense predictions -> candidates with score >= ``score_threshold``.

    ``predictions``: (N, 5 + C) for yolov6, (4 + C, N) for yolov8 (one batch item).
    """
    if layout == "yolov6":
        pred = predictions  # (N, 5 + C)
        class_scores = pred[:, 5:] * pred[:, 4:5]  # (N, C)
    elif layout == "yolov8":
        pred = predictions.T  # (N, 4 + C)
        class_scores = pred[:, 4:]  # (N, C)
    else:
        raise ValueError(f"{layout} is not a dense layout")
    if class_scores.shape[1] == 0:
        raise ValueError(f"{layout} output has no class columns: shape {predictions.shape}")
    class_ids = np.argmax(class_scores, axis=1)  # (N,)
    scores = class_scores[np.arange(class_scores.shape[0]), class_ids]
    # Threshold before the box arithmetic: most anchors are background.
    keep = scores >= score_threshold
    boxes = _xywh_to_xyxy(pred[keep, 0:4].astype(np.float32))
    return Candidates(boxes, scores[keep].astype(np.float32), class_ids[keep], nms_done=False)


def decode_outputs(
    outputs: Sequence[np.ndarray], layout: Layout, batch_size: int, score_threshold: float
) -> list[Candidates]:
    """Raw session outputs for a batch -> candidates per image, in network-input pixels."""
    if layout in ("yolov6", "yolov8"):
        dense = outputs[0]
        if dense.ndim != 3 or dense.shape[0] != batch_size:
            raise ValueError(f"{layout} output of shape {dense.shape} for a batch of {batch_size}")
        return [decode_dense(dense[b], layout, score_threshold) for b in range(batch_size)]
    if layout == "end2end":
        num_dets, det_boxes, det_scores, det_classes = outputs
        result = []
        for b in range(batch_size):
            count = int(np.asarray(num_dets).reshape(batch_size, -1)[b, 0])
            result.append(
                Candidates(
                    det_boxes[b, :count].astype(np.float32),
                    det_scores[b, :count].astype(np.float32),
                    det_classes[b, :count].astype(np.int64),
                    nms_done=True,
                )
            )
        return result
    if layout == "end2end_ort":
        rows = np.asarray(outputs[0], dtype=np.float32).reshape(-1, 7)  # (M, 7)
        batch_index = np.rint(rows[:, 0]).astype(np.int64)
        return [
            Candidates(
                rows[batch_index == b, 1:5],
                rows[batch_index == b, 6],
                np.rint(rows[batch_index == b, 5]).astype(np.int64),
                nms_done=True,
            )
            for b in range(batch_size)
        ]
    raise ValueError(f"unknown layout {layout}")
