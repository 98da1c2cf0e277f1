"""Detector backends: configuration (one pydantic model per backend), base class and factory.

A backend turns BGR uint8 images into detections (K, 6) float32 rows
``(x1, y1, x2, y2, score, class_id)`` in original image pixels, after NMS, sorted by score.
Backend modules are imported only when a backend of their type is created, so a process that
runs the classical backend never imports onnxruntime.
"""

from __future__ import annotations

import abc
import functools
import importlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, model_validator
from swarmtrack_shared import schemas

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
    # One box per object, of its best class: a drone that a four-class model half takes for a bird
    # is one drone box and not a drone and a bird at one place (the tracker votes on the class).
    class_agnostic_nms: bool = True


class ClassicalConfig(BackendConfigBase):
    """Dark blobs on a brighter sky (the paper's first experiment): background subtraction.

    The measurements behind the tuned defaults, and the commands that repeat them, are in
    docs/tuning-classical.md.
    """

    type: Literal["classical"] = "classical"
    # The sky estimate is made at 1/downscale resolution: cheaper, and the sky is smooth anyway.
    downscale: int = Field(4, ge=1, le=16)
    # Side (full-resolution px) of the closing that erases drones from the sky estimate: above the largest drone.
    background_kernel_px: int = Field(161, ge=3)
    # A seed pixel is darker than the sky by max(min_contrast, noise_sigmas * noise sigma): a floor on a clean sky...
    min_contrast: float = Field(14.0, gt=0)
    # ... and a margin over the image's own (robustly measured) noise on a noisy one.
    noise_sigmas: float = Field(5.0, ge=0)
    # Blobs grow over fainter pixels (edge-on rotor discs), so a box covers the same drone in both views alike...
    edge_min_contrast: float = Field(8.0, gt=0)
    # ... taken above the noise as for seeds, with a lower margin ...
    edge_noise_sigmas: float = Field(3.5, ge=0)
    # ... within this many px of the blob: the faint parts lie next to the body.
    edge_grow_px: int = Field(6, ge=0, le=64)
    # Fewer pixels are noise; a full score needs 4x this area, and so does each part of a split.
    min_area_px: int = Field(9, ge=1)
    # A blob this large is a dark stretch of background, not a drone.
    max_area_px: int = Field(250_000, ge=1)
    # A drone is compact from every side: a more elongated blob is not one.
    max_aspect_ratio: float = Field(8.0, ge=1.0)
    # Also score by absolute contrast (grey levels to a full score; the higher score wins). Off: on its own it put
    # drones against the ground (grey ~100, drones ~50) below the tracker's 0.7 to start a track.
    full_score_contrast: float | None = Field(None, gt=0)
    # Score by Weber contrast (darkness over the grey level behind), 0 -> 1 over this range: fair on every background.
    score_weber_contrast: tuple[float, float] | None = (0.3, 0.55)
    # Touching drones merge into one blob: split it at its dark cores.
    split_merged: bool = True
    # The cores: thresholds at these fractions of the blob's contrast...
    core_levels: tuple[float, ...] = (0.55, 0.7, 0.85)
    # ... each at least this fraction of the largest core's area (smaller ones are a drone's parts) ...
    min_core_fraction: float = Field(0.25, gt=0, le=1)
    # ... also eroded (3x3) up to this many times: cores of touching drones are joined by a thin neck.
    max_core_erosions: int = Field(3, ge=0, le=10)
    # A split part holds at least this fraction of the blob: a dense clump splits into small parts.
    min_region_fraction: float = Field(0.05, gt=0, le=0.5)
    # Each part is split again, this many rounds in all: one split leaves most of a clump merged.
    split_rounds: int = Field(4, ge=1, le=8)
    # No split below this times the frame's median blob area: on ground or buildings a drone's body
    # and motors are separate cores.
    split_min_area_ratio: float = Field(1.0, ge=0.0)
    # Boxes centred on the darkness centroid: far steadier between the views, so disparities come out sharper.
    centre_on_centroid: bool = True
    # The one class this detector reports (an index into schemas.OBJECT_CLASSES): it finds dark
    # blobs, and what it is pointed at decides what they are.
    class_id: int = Field(0, ge=0, lt=len(schemas.OBJECT_CLASSES))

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
    # Fold nested boxes as the manifest's ``nested_overlap`` says (what its metrics were scored
    # with); off: NMS alone.
    merge_nested: bool = True
    # Run the crop classifier the manifest names (its "verifier"), if it names one: it gives each
    # box its class and scales its score (swarmtrack_detector.verifier). Off: the model's own.
    verify: bool = True
    # Run the manifest's second, downscaled pass for large objects (its "large_object_pass"), if
    # it names one (native resolution only). Off: one pass at full resolution.
    large_object_pass: bool = True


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


def object_class_lut(names: Sequence[str]) -> np.ndarray | None:
    """(N,) int64: model class index -> the bus's class id (schemas.OBJECT_CLASSES); None when
    the model names no class (its names are its indices, as a model without a manifest reports):
    its indices are then the bus's ids. A name of that vocabulary maps to its id (any case); any
    other name is refused: the system would not know what it tracks."""
    if all(name == str(index) for index, name in enumerate(names)):
        return None
    lut = []
    for index, name in enumerate(names):
        if name.strip().lower() not in schemas.OBJECT_CLASSES:
            raise ValueError(f"the model's class {index} is {name!r}; class_names (its manifest) must be among "
                             f"{', '.join(schemas.OBJECT_CLASSES)}")
        lut.append(schemas.class_id_of(name))
    return np.asarray(lut, dtype=np.int64)


class DetectorBackend(abc.ABC):
    """Base class: subclasses implement :meth:`detect_batch`. Every backend's rows carry the bus's
    class ids (schemas.OBJECT_CLASSES), mapped from its model's class names in :meth:`_select`."""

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

    def propose_batch(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        """The boxes of parts of a frame (ROI mode's tiles), before any look at the whole frame:
        :meth:`verify_frame` takes them, merged, in the frame's pixels. The default is
        :meth:`detect_batch` (a backend with no second look)."""
        return self.detect_batch(images)

    def verify_frame(self, image: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """The final rows of a frame from the merged proposals of its parts (the default: as they are)."""
        return rows

    def detect_pair(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        left_dets, right_dets = self.detect_batch([left, right])
        return left_dets, right_dets

    def warmup(self, image_hw: tuple[int, int] = (800, 800)) -> None:
        """Run once on blank frames so lazy allocations happen before the first real frame."""
        blank = np.full((*image_hw, 3), 200, dtype=np.uint8)
        self.detect_pair(blank, blank.copy())

    def close(self) -> None:  # noqa: B027 - optional hook, a no-op for backends that hold nothing
        """Release resources (sessions, threads); the default has none."""

    @functools.cached_property
    def _class_lut(self) -> np.ndarray | None:
        # Looked up at the first frame (warm-up): a subclass knows its class names once built.
        return object_class_lut(self.class_names)

    @property
    def nms_iou(self) -> float:
        """The NMS overlap this backend runs (a backend may take it from its model's manifest)."""
        return DEFAULT_NMS_IOU if self.config.iou_threshold is None else self.config.iou_threshold

    @property
    def nested_overlap(self) -> float | None:
        """The overlap at which nested boxes fold into one after NMS (nms.merge_nested); None: not."""
        return None

    def _select(
        self, boxes: np.ndarray, scores: np.ndarray, class_ids: np.ndarray, apply_nms: bool = True,
        filter_classes: bool = True,
    ) -> np.ndarray:
        cfg = self.config
        rows = select_detections(
            boxes,
            scores,
            class_ids,
            score_threshold=cfg.score_threshold,
            iou_threshold=self.nms_iou,
            class_filter=cfg.class_filter if filter_classes else None,
            max_detections=cfg.max_detections,
            class_agnostic=cfg.class_agnostic_nms,
            apply_nms=apply_nms,
            nested_overlap=self.nested_overlap,
        )
        if self._class_lut is not None:
            rows[:, 5] = self._class_lut[rows[:, 5].astype(np.int64)]
        return rows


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
