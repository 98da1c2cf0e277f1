"""Detector backends: configuration (one pydantic model per backend), base class and factory.

A backend turns BGR uint8 images into detections (K, 6) float32 rows
``(x1, y1, x2, y2, score, class_id)`` in original image pixels, after NMS, sorted by score.
Backend modules are imported only when a backend of their type is created, so a process that
runs the classical backend never imports onnxruntime.
"""

from __future__ import annotations

import abc
import importlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, model_validator

from swarmtrack_detector.nms import select_detections
from swarmtrack_detector.yolo import Layout


DEFAULT_NMS_IOU = 0.5  # the paper's NMS overlap


class BackendConfigBase(BaseModel):
    """Selection settings shared by every backend."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    # Low by default: the tracker's second association stage feeds on low-score boxes.
    score_threshold: float = Field(0.1, ge=0.0, le=1.0)
    iou_threshold: float | None = Field(DEFAULT_NMS_IOU, ge=0.0, le=1.0)  # NMS overlap
    class_filter: tuple[int, ...] | None = None  # keep only these class ids; None keeps all
    max_detections: int = Field(300, gt=0)
    class_agnostic_nms: bool = False


class ClassicalConfig(BackendConfigBase):
    """Dark blobs on a brighter sky (the paper's first experiment): background subtraction."""

    type: Literal["classical"] = "classical"
    # The background is estimated at 1/downscale resolution: cheaper, and smooth anyway.
    downscale: int = Field(4, ge=1, le=16)
    # Side (full-resolution px) of the closing that erases dark objects from the background
    # estimate; it must exceed the largest drone on screen.
    background_kernel_px: int = Field(161, ge=3)
    # A pixel is foreground when darker than the background by max(min_contrast, noise_sigmas *
    # the image's robust noise sigma) grey levels.
    min_contrast: float = Field(14.0, gt=0)
    noise_sigmas: float = Field(5.0, ge=0)
    # Each blob then grows over pixels within edge_grow_px of it that are darker by
    # max(edge_min_contrast, edge_noise_sigmas * sigma): faint thin parts (rotor discs seen
    # edge-on) then reach the box in both views alike, which steadies the disparity.
    edge_min_contrast: float = Field(8.0, gt=0)
    edge_noise_sigmas: float = Field(3.5, ge=0)
    edge_grow_px: int = Field(6, ge=0, le=64)
    min_area_px: int = Field(9, ge=1)
    max_area_px: int = Field(250_000, ge=1)
    max_aspect_ratio: float = Field(8.0, ge=1.0)
    # A blob's score, times an area term, is its Weber contrast (its 90th-percentile darkness over
    # the grey level of the background behind it), rising linearly from 0 to 1 over
    # score_weber_contrast; where full_score_contrast is set, its contrast in grey levels over
    # full_score_contrast too, whichever is higher. The grey levels alone (the score before,
    # full_score_contrast 100) put drones against the ground (grey ~100, drones ~50) below the
    # tracker's 0.7 to start a track, and scored the ground's dark texture and buildings'
    # windows as high as drones against the sky.
    # benchmarks/classical_scores.py on family members of seeds 2-4, ground or buildings behind:
    # wholly visible drones with a box >= 0.7 0.76 -> 0.91 (ground) and 0.92 -> 0.98
    # (buildings), boxes on no drone >= 0.6 15 / 246 -> 1 and 1253 / 3114 -> 3 ((0.2, 0.5):
    # 31 and 124). On seeds 5 and 6: drones 0.86 -> 0.88 and 0.49 -> 0.60, boxes on no drone
    # 66 / 124 -> 4 and 424 / 715 -> 44. The cost: a faint drone against the bright sky (grey
    # ~130 on ~220, Weber 0.4) scores ~0.4 (0.9 before), and one fainter still is dropped.
    full_score_contrast: float | None = Field(None, gt=0)
    score_weber_contrast: tuple[float, float] | None = (0.3, 0.55)
    # Touching drones merge into one blob; it is split where thresholds at these fractions of
    # its contrast leave several dark cores of >= min_core_fraction of the largest one's area.
    split_merged: bool = True
    core_levels: tuple[float, ...] = (0.55, 0.7, 0.85)
    min_core_fraction: float = Field(0.25, gt=0, le=1)
    # Cores of drones that touch are joined by a thin neck: also try eroding them this many
    # times (3x3) at each level.
    max_core_erosions: int = Field(3, ge=0, le=10)
    # Each part of a split must hold this fraction of the blob (and at least the area that
    # earns a full score), else the blob stays whole.
    # A dense swarm merges several drones into one blob, and one split into two or three parts
    # leaves most of them merged: each part is split again, up to split_rounds rounds. A blob
    # smaller than split_min_area_ratio times the frame's median blob area is not split: against
    # the ground or buildings a single drone's body and motors are separate dark cores.
    # benchmarks/classical_recall.py on family members of seeds 2-4 (wholly visible drones found
    # at IoU 0.5 by a box >= 0.6, and boxes >= 0.6 overlapping no drone):
    # one round with 0.2 found 0.649 / 0.735 / 0.725 / 0.768 of them against sky / clouds / ground
    # / buildings with 41 / 43 / 75 / 208 false boxes; 4 rounds with 0.05 and ratio 1.0 find
    # 0.839 / 0.934 / 0.741 / 0.820 with 7 / 8 / 92 / 179. Without the ratio (0) sky and clouds
    # gain a little more (0.897, 0.943) but ground and buildings lose (0.714, 0.745; 540
    # false boxes in all against 286); 1.2 keeps more false boxes off the buildings (125) but
    # finds 0.762 against the sky. Replayed through the tracker (benchmarks/identity_study.py,
    # the families of seeds 2 and 3) MOTA / IDF1 / HOTA / ID switches went 0.760 / 0.603 / 0.495 / 103.8 -> 0.858 / 0.703 /
    # 0.582 / 82.5 (1.2: 0.844 / 0.689 / 0.568 / 92.4). Reported on seeds 5 and 6: found 0.693 ->
    # 0.814 (every background gained: sky 0.752 -> 0.950, ground 0.744 -> 0.836, buildings 0.470
    # -> 0.503), false boxes 173 -> 132. The cost is time where drones clump: a median 26.9
    # -> 32.6 ms per image over those members (one core, while other work ran).
    min_region_fraction: float = Field(0.05, gt=0, le=0.5)
    split_rounds: int = Field(4, ge=1, le=8)
    split_min_area_ratio: float = Field(1.0, ge=0.0)
    # Centre each box horizontally on its blob's darkness centroid (keeping its width): far
    # steadier between the two views than the extreme pixels are, so disparities (and depths)
    # come out several times more precise.
    centre_on_centroid: bool = True
    class_id: int = Field(0, ge=0)
    class_name: str = "drone"

    @model_validator(mode="after")
    def _consistent(self) -> "ClassicalConfig":
        levels = self.core_levels
        if not levels or any(not 0.0 < lv < 1.0 for lv in levels) or list(levels) != sorted(set(levels)):
            raise ValueError("core_levels must be strictly increasing fractions in (0, 1)")
        if self.score_weber_contrast is not None and not (
                0.0 <= self.score_weber_contrast[0] < self.score_weber_contrast[1]):
            raise ValueError("score_weber_contrast must be (zero, full) with 0 <= zero < full")
        if self.score_weber_contrast is None and self.full_score_contrast is None:
            raise ValueError("set score_weber_contrast or full_score_contrast (or both)")
        if self.min_area_px > self.max_area_px:
            raise ValueError("min_area_px must not exceed max_area_px")
        return self


SHIPPED_MODEL = Path(__file__).resolve().parents[1] / "models" / "drone_yolo6s.onnx"
# The same model quantized to int8 (training/swarmtrack_train/quantize.py): about twice as fast on
# CPUs with VNNI, its own measured AP in its manifest. GPUs run the float model.
SHIPPED_INT8_MODEL = SHIPPED_MODEL.with_name("drone_yolo6s_int8.onnx")


def shipped_model(providers: Sequence[str]) -> Path:
    """The shipped model for a session's execution providers: float on CUDA, int8 on the CPU."""
    if "CUDAExecutionProvider" in providers or not SHIPPED_INT8_MODEL.is_file():
        return SHIPPED_MODEL
    return SHIPPED_INT8_MODEL


class OnnxConfig(BackendConfigBase):
    """A YOLO-family ONNX model run by ONNX Runtime."""

    type: Literal["onnx"] = "onnx"
    # None: swarmtrack's own model, shipped in this package (see training/README.md), in the
    # precision that suits the execution provider (shipped_model: int8 on the CPU, float on CUDA).
    model_path: Path | None = None
    # None: the manifest beside the model (model.json, else model.onnx.json) if there is one.
    manifest_path: Path | None = None
    # Forces the output layout instead of reading it from the manifest or the graph.
    layout: Layout | None = None
    # auto: CUDA when onnxruntime-gpu offers it, else CPU.
    execution_provider: Literal["auto", "cpu", "cuda"] = "auto"
    intra_op_threads: int = Field(0, ge=0)  # 0 lets ONNX Runtime choose (one per physical core)
    # Pool threads that spin between operators answer a few microseconds sooner, but burn the
    # cores that the other stages on the same machine (camera, triangulator, tracker) need.
    allow_spinning: bool = False
    # auto: the manifest's "resize" (native resolution for swarmtrack's model, letterbox otherwise).
    resize: Literal["auto", "letterbox", "native"] = "auto"
    # NMS overlap. None: the manifest's ``nms_iou`` (what the model's metrics were scored with),
    # else DEFAULT_NMS_IOU (the paper's 0.5). score_threshold stays the service's low floor, not
    # the manifest's operating point (see ModelManifest.score_threshold).
    iou_threshold: float | None = Field(None, ge=0.0, le=1.0)


DetectorConfig = Annotated[Union[ClassicalConfig, OnnxConfig], Field(discriminator="type")]
_CONFIG_ADAPTER: TypeAdapter = TypeAdapter(DetectorConfig)

# type -> "module:Class", imported on first use.
_BACKENDS: dict[str, str] = {
    "classical": "swarmtrack_detector.backends.classical:ClassicalBackend",
    "onnx": "swarmtrack_detector.backends.onnx:OnnxBackend",
}


def parse_detector_config(data: Mapping[str, Any]) -> BackendConfigBase:
    """A dict such as ``{"type": "onnx", "model_path": ...}`` -> the matching config model."""
    return _CONFIG_ADAPTER.validate_python(dict(data))


class DetectorBackend(abc.ABC):
    """Base class: subclasses implement :meth:`detect_batch`."""

    def __init__(self, config: BackendConfigBase) -> None:
        self.config = config

    @property
    @abc.abstractmethod
    def class_names(self) -> list[str]:
        """Names indexed by class id."""

    @abc.abstractmethod
    def detect_batch(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        """(H, W, 3) uint8 BGR images -> one (K, 6) float32 detection array each."""

    def detect(self, image: np.ndarray) -> np.ndarray:
        return self.detect_batch([image])[0]

    def detect_pair(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        left_dets, right_dets = self.detect_batch([left, right])
        return left_dets, right_dets

    def warmup(self, image_hw: tuple[int, int] = (800, 800)) -> None:
        """Run once on blank frames so lazy allocations happen before the first real frame."""
        blank = np.full((*image_hw, 3), 200, dtype=np.uint8)
        self.detect_pair(blank, blank.copy())

    def close(self) -> None:  # noqa: B027 - optional hook, a no-op for backends that hold nothing
        """Release resources (sessions, threads); the default has none."""

    @property
    def nms_iou(self) -> float:
        """The NMS overlap this backend runs (a backend may take it from its model's manifest)."""
        return DEFAULT_NMS_IOU if self.config.iou_threshold is None else self.config.iou_threshold

    def _select(
        self, boxes: np.ndarray, scores: np.ndarray, class_ids: np.ndarray, apply_nms: bool = True
    ) -> np.ndarray:
        cfg = self.config
        return select_detections(
            boxes,
            scores,
            class_ids,
            score_threshold=cfg.score_threshold,
            iou_threshold=self.nms_iou,
            class_filter=cfg.class_filter,
            max_detections=cfg.max_detections,
            class_agnostic=cfg.class_agnostic_nms,
            apply_nms=apply_nms,
        )


def backend_class(type_name: str) -> type[DetectorBackend]:
    """Import and return the backend class registered for a config ``type``."""
    try:
        target = _BACKENDS[type_name]
    except KeyError:
        raise ValueError(f"unknown detector backend {type_name!r}; known: {sorted(_BACKENDS)}") from None
    module_name, class_name = target.split(":")
    return getattr(importlib.import_module(module_name), class_name)


def create_backend(config: BackendConfigBase | Mapping[str, Any]) -> DetectorBackend:
    """Build the backend a config (or a plain dict with a ``type`` key) describes."""
    if not isinstance(config, BackendConfigBase):
        config = parse_detector_config(config)
    return backend_class(config.type)(config)


__all__ = [
    "DEFAULT_NMS_IOU",
    "BackendConfigBase",
    "ClassicalConfig",
    "DetectorBackend",
    "DetectorConfig",
    "OnnxConfig",
    "backend_class",
    "create_backend",
    "parse_detector_config",
]
