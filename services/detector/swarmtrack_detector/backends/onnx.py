"""ONNX Runtime backend for YOLO-family detectors (YOLOv6, YOLOv8/YOLO11, end-to-end exports).

onnxruntime is imported in the constructor only, so importing this module stays cheap.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from swarmtrack_shared import schemas

from swarmtrack_detector.backends import DEFAULT_NMS_IOU, DetectorBackend, OnnxConfig, shipped_model
from swarmtrack_detector.verifier import CropVerifier
from swarmtrack_detector.yolo import (
    END2END_OUTPUT_NAMES,
    LargeObjectPass,
    Layout,
    ModelManifest,
    decode_outputs,
    detect_layout,
    preprocess,
)

log = logging.getLogger(__name__)
# Images of one run at most: a stereo pair, or ROI mode's tiles (equal sizes, so no padding is wasted).
MAX_DYNAMIC_BATCH = 32


def find_manifest(model_path: Path) -> Path | None:
    """``model.json`` or ``model.onnx.json`` beside the model, whichever exists first."""
    for candidate in (model_path.with_suffix(".json"), model_path.with_name(model_path.name + ".json")):
        if candidate.is_file():
            return candidate
    return None


def choose_providers(requested: str, available: Sequence[str]) -> list[str]:
    """Execution providers to ask for, best first; CPU always closes the list as a fallback."""
    if requested == "cuda" and "CUDAExecutionProvider" not in available:
        raise RuntimeError(
            "execution_provider='cuda' but this onnxruntime has no CUDAExecutionProvider "
            f"(available: {list(available)}); install onnxruntime-gpu"
        )
    if requested in ("cuda", "auto") and "CUDAExecutionProvider" in available:
        return ["CUDAExecutionProvider", "CPUExecutionProvider"]
    return ["CPUExecutionProvider"]


def resolve_model_path(config: OnnxConfig, available: Sequence[str] | None = None) -> Path:
    """The model file a config runs: its ``model_path``, else the shipped model in the precision
    that suits the providers it gets (``available``: ONNX Runtime's, by default)."""
    if config.model_path is not None:
        return Path(config.model_path)
    if available is None:
        import onnxruntime as ort

        available = ort.get_available_providers()
    return shipped_model(choose_providers(config.execution_provider, available))


class OnnxBackend(DetectorBackend):
    """Letterbox (or native size, padded) -> ONNX Runtime session -> layout decoding -> NMS -> original-image pixels."""

    config: OnnxConfig

    def __init__(self, config: OnnxConfig) -> None:
        super().__init__(config)
        import onnxruntime as ort

        providers = choose_providers(config.execution_provider, ort.get_available_providers())
        model_path = resolve_model_path(config, ort.get_available_providers())
        if not model_path.is_file():
            raise FileNotFoundError(f"ONNX model not found: {model_path}")
        self.model_path = model_path
        manifest_path = config.manifest_path or find_manifest(model_path)
        self.manifest = ModelManifest.load(manifest_path) if manifest_path else ModelManifest()

        options = ort.SessionOptions()
        options.intra_op_num_threads = config.intra_op_threads
        options.add_session_config_entry("session.intra_op.allow_spinning", "1" if config.allow_spinning else "0")
        # One graph at a time: inter-op parallelism only adds thread contention here.
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        self._session = ort.InferenceSession(str(model_path), options, providers=providers)
        self.providers: list[str] = self._session.get_providers()
        if config.execution_provider == "cuda" and "CUDAExecutionProvider" not in self.providers:
            raise RuntimeError("CUDAExecutionProvider failed to initialise (no usable GPU?)")

        model_input = self._session.get_inputs()[0]
        if len(model_input.shape) != 4:
            raise ValueError(f"expected an NCHW image input, got shape {model_input.shape}")
        self._input_name = model_input.name
        self._input_dtype = np.float16 if model_input.type == "tensor(float16)" else np.float32
        batch_dim, _, graph_h, graph_w = model_input.shape
        # A dynamic batch takes the stereo pair (or ROI mode's tiles) in one run; a fixed batch of 1 one at a time.
        self._max_batch = (MAX_DYNAMIC_BATCH if not isinstance(batch_dim, int)
                           else max(1, min(batch_dim, MAX_DYNAMIC_BATCH)))
        self._fixed_batch = batch_dim if isinstance(batch_dim, int) else None
        in_h = self.manifest.input_height or (graph_h if isinstance(graph_h, int) else None)
        in_w = self.manifest.input_width or (graph_w if isinstance(graph_w, int) else None)
        if in_h is None or in_w is None:
            raise ValueError("the model's input size is dynamic: give input_width/height in its manifest")
        self.input_hw: tuple[int, int] = (in_h, in_w)
        self.resize = self.manifest.resize if config.resize == "auto" else config.resize
        if self.resize == "native" and (isinstance(graph_h, int) or isinstance(graph_w, int)):
            raise ValueError(
                f"resize='native' needs a graph with dynamic height and width, this one takes {graph_h}x{graph_w}"
            )

        outputs = self._session.get_outputs()
        self._output_names = [o.name for o in outputs]
        num_classes = len(self.manifest.class_names) if self.manifest.class_names else None
        self.layout: Layout | None = (
            config.layout
            or self.manifest.layout
            or detect_layout(self._output_names, [o.shape for o in outputs], num_classes)
        )
        self._num_classes = num_classes
        self._set_output_order()
        self.verifier: CropVerifier | None = None
        if config.verify and self.manifest.verifier is not None:
            bus_ids = {name: index for index, name in enumerate(schemas.OBJECT_CLASSES)}
            self.verifier = CropVerifier(self.manifest.verifier, model_path.parent, bus_ids)
        log.info(
            "ONNX model %s: input %s (%s), layout %s, NMS IoU %s, nested %s, score floor %s, providers %s, verifier %s, "
            "large-object pass %s",
            model_path, self.input_hw, self.resize, self.layout, self.nms_iou, self.nested_overlap, config.score_threshold,
            self.providers,
            self.verifier.path if self.verifier else None, self.large_object_pass,
        )

    @property
    def nms_iou(self) -> float:
        """The config's ``iou_threshold`` if set, else the manifest's ``nms_iou`` (what the model's
        published metrics were scored with), else the paper's 0.5."""
        if self.config.iou_threshold is not None:
            return self.config.iou_threshold
        return DEFAULT_NMS_IOU if self.manifest.nms_iou is None else self.manifest.nms_iou

    @property
    def nested_overlap(self) -> float | None:
        """The manifest's ``nested_overlap`` unless the config turns the merge off."""
        return self.manifest.nested_overlap if self.config.merge_nested else None

    def _set_output_order(self) -> None:
        # End-to-end outputs are read by name where the export names them (order may differ).
        if self.layout == "end2end" and set(END2END_OUTPUT_NAMES) <= set(self._output_names):
            self._run_outputs: list[str] = list(END2END_OUTPUT_NAMES)
        else:
            self._run_outputs = self._output_names

    @property
    def class_names(self) -> list[str]:
        if self.manifest.class_names:
            return list(self.manifest.class_names)
        return [str(i) for i in range(self._num_classes or 1)]

    def _run(self, batch: np.ndarray) -> list[np.ndarray]:
        if self._fixed_batch is not None and batch.shape[0] < self._fixed_batch:
            # A fixed batch larger than what we have: fill the rest with the first image.
            filler = np.repeat(batch[:1], self._fixed_batch - batch.shape[0], axis=0)
            batch = np.concatenate([batch, filler])
        outputs = self._session.run(self._run_outputs, {self._input_name: batch.astype(self._input_dtype, copy=False)})
        if self.layout is None:
            # Symbolic output dimensions: decide from the first concrete shapes.
            self.layout = detect_layout(self._run_outputs, [o.shape for o in outputs], self._num_classes)
            if self.layout is None:
                raise ValueError(f"cannot tell the output layout from shapes {[o.shape for o in outputs]}")
            self._set_output_order()
        return outputs

    def detect_batch(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        return self._detect_batch(images, verify=True, large=self.large_object_pass)

    def propose_batch(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        """The model's boxes without the verifier (ROI tiles: it looks at the merged boxes in the
        frame) and without the large-object pass (each tile is cut at the scale its drones need)."""
        return self._detect_batch(images, verify=False, large=None)

    def verify_frame(self, image: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return rows if self.verifier is None else self._verified(image, rows)

    @property
    def large_object_pass(self) -> LargeObjectPass | None:
        """The manifest's second, downscaled pass, unless the config turns it off or the model is
        letterboxed (every frame is then resized to the input anyway)."""
        if not self.config.large_object_pass or self.resize != "native":
            return None
        return self.manifest.large_object_pass

    def _candidates(self, images: Sequence[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, bool]]:
        """One pass of the model: per image, (boxes (N, 4) in its pixels, scores, class ids,
        whether the graph did the NMS)."""
        batch, transforms = preprocess(
            images, None if self.resize == "native" else self.input_hw, self.manifest.normalisation,
            self.manifest.pad_value, self.manifest.size_multiple,
        )
        outputs = self._run(batch)
        assert self.layout is not None
        # Outputs may cover padding items of a fixed batch: decode only the real ones.
        candidates = decode_outputs(outputs, self.layout, self._fixed_batch or len(images), self.config.score_threshold)
        return [(transform.to_original(cand.boxes), cand.scores, cand.class_ids, cand.nms_done)
                for cand, transform in zip(candidates[: len(images)], transforms)]

    def _large_candidates(self, images: Sequence[np.ndarray], large: LargeObjectPass):
        """The downscaled pass: per image its boxes of at least ``large.min_px``, in the image's pixels."""
        small = [cv2.resize(image, (max(1, round(image.shape[1] * large.scale)), max(1, round(image.shape[0] * large.scale))),
                            interpolation=cv2.INTER_AREA) for image in images]
        out = []
        for image, small_image, (boxes, scores, class_ids, nms_done) in zip(images, small, self._candidates(small)):
            boxes = boxes * np.array([image.shape[1] / small_image.shape[1], image.shape[0] / small_image.shape[0]] * 2,
                                     dtype=np.float32)
            big = np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]) >= large.min_px
            out.append((boxes[big], scores[big], class_ids[big], nms_done))
        return out

    def _detect_batch(self, images: Sequence[np.ndarray], verify: bool, large: LargeObjectPass | None
                      ) -> list[np.ndarray]:
        results: list[np.ndarray] = []
        for start in range(0, len(images), self._max_batch):
            chunk = images[start : start + self._max_batch]
            passes = [self._candidates(chunk)]
            if large is not None:
                passes.append(self._large_candidates(chunk, large))
            for image, *found in zip(chunk, *passes):
                boxes, scores, class_ids = (np.concatenate([f[i] for f in found]) for i in range(3))
                # The passes' boxes of one object overlap: one NMS over both (the graph's own NMS, if
                # it has one, saw one pass only).
                rows = self._select(boxes, scores, class_ids, apply_nms=len(found) > 1 or not found[0][3],
                                    filter_classes=self.verifier is None)
                results.append(rows if self.verifier is None or not verify else self._verified(image, rows))
        return results

    def _verified(self, image: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """The verifier's classes and scores for a frame's selected boxes; the score floor and the
        class filter (bus class ids, here) apply to what it answers."""
        rows = self.verifier.verify(image, rows)
        keep = rows[:, 4] >= self.config.score_threshold
        if self.config.class_filter is not None:
            keep &= np.isin(rows[:, 5], np.asarray(self.config.class_filter))
        return rows[keep]

    def close(self) -> None:
        self._session = None
        self.verifier = None
