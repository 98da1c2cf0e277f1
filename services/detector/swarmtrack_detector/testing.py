"""Test fixtures that need no trained weights: tiny real ONNX detectors and drawn drone scenes.

:func:`build_blob_detector` makes an ONNX graph that really detects dark blobs: it pools the
dark-pixel mask and its first and second moments over sliding windows, so every window that
fully contains a blob predicts that blob's exact box (centroid, and size from the variance).
Windows that cut a blob score 0, and the several windows around each blob give duplicate boxes
for NMS to remove. A pixel is dark when its red and green are; dark pixels with a bright blue
channel belong to class 1, the others to class 0, so a blue blob fed in the wrong channel
order is not found at all. The graph writes its predictions in any of the layouts in
:mod:`swarmtrack_detector.yolo`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from swarmtrack_detector.backends import DetectorBackend
from swarmtrack_detector.yolo import Layout

DARK_LEVEL = 0.35  # a pixel is "dark" when its red and green are below this (0..1 input)
BLUE_LEVEL = 0.5  # a dark pixel whose blue channel exceeds this is class 1
END2END_TOP_K = 50
NUM_CLASSES = 2


class _GraphBuilder:
    """Collects nodes and initialisers with unique names."""

    def __init__(self) -> None:
        self.nodes: list[onnx.NodeProto] = []
        self.initializers: list[onnx.TensorProto] = []
        self._count = 0

    def const(self, value, dtype=np.float32) -> str:
        name = f"c{len(self.initializers)}"
        self.initializers.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    def op(self, op_type: str, *inputs: str, output: str | None = None, **attrs) -> str:
        self._count += 1
        out = output or f"t{self._count}_{op_type}"
        self.nodes.append(helper.make_node(op_type, list(inputs), [out], **attrs))
        return out


def build_blob_detector(
    layout: Layout,
    input_hw: tuple[int, int] = (320, 384),
    dynamic_batch: bool = True,
    window: int = 40,
    stride: int = 8,
    score_gain: float = 8.0,
    nms_iou: float = 0.5,
    nms_score: float = 0.05,
) -> onnx.ModelProto:
    """A real ONNX dark-blob detector with input ``images`` (B, 3, H, W) RGB in [0, 1].

    Blobs up to ``window - 3`` input pixels wide are found exactly; score = clip(dark fraction
    of the window * score_gain, 0, 1), zeroed when the box touches the window's edge. The
    end-to-end layouts run ONNX NonMaxSuppression inside the graph (``end2end`` with batch 1,
    as TensorRT-style exports are).
    """
    if layout == "end2end" and dynamic_batch:
        raise ValueError("the end2end layout is built with a fixed batch of 1")
    in_h, in_w = input_hw
    grid_h, grid_w = (in_h - window) // stride + 1, (in_w - window) // stride + 1
    g = _GraphBuilder()

    # Dark mask and its moments, stacked on the channel axis so one pooling does all.
    red_green = g.op("Slice", "images", g.const([0], np.int64), g.const([2], np.int64), g.const([1], np.int64))
    brightest = g.op("ReduceMax", red_green, axes=[1], keepdims=1)  # (B, 1, H, W)
    dark = g.op("Cast", g.op("Less", brightest, g.const(DARK_LEVEL)), to=TensorProto.FLOAT)
    blue = g.op("Slice", "images", g.const([2], np.int64), g.const([3], np.int64), g.const([1], np.int64))
    blue_dark = g.op("Mul", dark, g.op("Cast", g.op("Greater", blue, g.const(BLUE_LEVEL)), to=TensorProto.FLOAT))
    cols = (np.arange(in_w, dtype=np.float32) + 0.5)[None, None, None, :]  # pixel centres
    rows = (np.arange(in_h, dtype=np.float32) + 0.5)[None, None, :, None]
    x_map = g.const(np.broadcast_to(cols, (1, 1, in_h, in_w)))
    y_map = g.const(np.broadcast_to(rows, (1, 1, in_h, in_w)))
    dark_x = g.op("Mul", dark, x_map)
    dark_y = g.op("Mul", dark, y_map)
    stacked = g.op(
        "Concat", dark, dark_x, dark_y, g.op("Mul", dark_x, x_map), g.op("Mul", dark_y, y_map), blue_dark, axis=1
    )
    pooled = g.op("AveragePool", stacked, kernel_shape=[window, window], strides=[stride, stride])  # (B, 6, gh, gw)

    def channel(i: int) -> str:
        return g.op("Slice", pooled, g.const([i], np.int64), g.const([i + 1], np.int64), g.const([1], np.int64))

    mass = channel(0)
    safe_mass = g.op("Max", mass, g.const(1e-6))
    cx = g.op("Div", channel(1), safe_mass)
    cy = g.op("Div", channel(2), safe_mass)
    # A run of n pixels has variance (n^2 - 1) / 12, so n = sqrt(12 var + 1).
    twelve, one = g.const(12.0), g.const(1.0)
    var_x = g.op("Sub", g.op("Div", channel(3), safe_mass), g.op("Mul", cx, cx))
    var_y = g.op("Sub", g.op("Div", channel(4), safe_mass), g.op("Mul", cy, cy))
    w = g.op("Sqrt", g.op("Relu", g.op("Add", g.op("Mul", var_x, twelve), one)))
    h = g.op("Sqrt", g.op("Relu", g.op("Add", g.op("Mul", var_y, twelve), one)))
    half = g.const(0.5)
    x1, x2 = g.op("Sub", cx, g.op("Mul", w, half)), g.op("Add", cx, g.op("Mul", w, half))
    y1, y2 = g.op("Sub", cy, g.op("Mul", h, half)), g.op("Add", cy, g.op("Mul", h, half))

    # Distance from the box to its window's border: a box touching it was cut by the window.
    win_x0 = (np.arange(grid_w, dtype=np.float32) * stride)[None, None, None, :]
    win_y0 = (np.arange(grid_h, dtype=np.float32) * stride)[None, None, :, None]
    margin = g.op(
        "Min",
        g.op("Sub", x1, g.const(win_x0)),
        g.op("Sub", g.const(win_x0 + window), x2),
        g.op("Sub", y1, g.const(win_y0)),
        g.op("Sub", g.const(win_y0 + window), y2),
    )
    # Cut boxes sit on the border up to float error; a margin of 1.5 px or more scores fully.
    inside = g.op("Clip", g.op("Sub", margin, g.const(0.5)), g.const(0.0), g.const(1.0))
    score = g.op("Mul", inside, g.op("Clip", g.op("Mul", mass, g.const(score_gain)), g.const(0.0), g.const(1.0)))
    blue_fraction = g.op("Div", channel(5), safe_mass)
    cls1 = g.op("Mul", score, blue_fraction)
    cls0 = g.op("Sub", score, cls1)

    def flat(*channels: str) -> str:  # (B, k, gh, gw) pieces -> (B, k, N)
        return g.op("Reshape", g.op("Concat", *channels, axis=1), g.const([0, len(channels), -1], np.int64))

    if layout == "yolov8":
        g.op("Identity", flat(cx, cy, w, h, cls0, cls1), output="output0")
        outputs = [helper.make_tensor_value_info("output0", TensorProto.FLOAT, ["batch", 4 + NUM_CLASSES, "anchors"])]
    elif layout == "yolov6":
        objectness = g.op("Add", g.op("Mul", cx, g.const(0.0)), one)  # official exports: 1
        g.op("Transpose", flat(cx, cy, w, h, objectness, cls0, cls1), perm=[0, 2, 1], output="outputs")
        outputs = [helper.make_tensor_value_info("outputs", TensorProto.FLOAT, ["batch", "anchors", 5 + NUM_CLASSES])]
    else:
        boxes_xyxy = g.op("Transpose", flat(x1, y1, x2, y2), perm=[0, 2, 1])  # (B, N, 4)
        boxes_xywh = g.op("Transpose", flat(cx, cy, w, h), perm=[0, 2, 1])  # (B, N, 4)
        class_scores = flat(cls0, cls1)  # (B, C, N)
        selected = g.op(
            "NonMaxSuppression",
            boxes_xywh,
            class_scores,
            g.const([END2END_TOP_K], np.int64),
            g.const([nms_iou]),
            g.const([nms_score]),
            center_point_box=1,
        )  # (M, 3): batch, class, anchor
        picked_boxes = g.op(
            "GatherND", boxes_xyxy, g.op("Gather", selected, g.const([0, 2], np.int64), axis=1)
        )  # (M, 4)
        picked_scores = g.op("GatherND", class_scores, selected)  # (M,)
        picked_class = g.op("Gather", selected, g.const(1, np.int64), axis=1)  # (M,)
        if layout == "end2end_ort":
            batch_col = g.op("Cast", g.op("Gather", selected, g.const([0], np.int64), axis=1), to=TensorProto.FLOAT)
            class_col = g.op("Cast", g.op("Unsqueeze", picked_class, g.const([1], np.int64)), to=TensorProto.FLOAT)
            score_col = g.op("Unsqueeze", picked_scores, g.const([1], np.int64))
            g.op("Concat", batch_col, picked_boxes, class_col, score_col, axis=1, output="outputs")
            outputs = [helper.make_tensor_value_info("outputs", TensorProto.FLOAT, ["detections", 7])]
        elif layout == "end2end":
            k = END2END_TOP_K
            top_k = g.const([k], np.int64)
            zero = g.const([0], np.int64)

            def pad_to_k(values: str, filler: np.ndarray, name: str) -> None:
                padded = g.op("Concat", values, g.const(filler, filler.dtype), axis=0)
                g.op("Unsqueeze", g.op("Slice", padded, zero, top_k, zero), zero, output=name)

            pad_to_k(picked_boxes, np.zeros((k, 4), np.float32), "det_boxes")
            pad_to_k(picked_scores, np.zeros(k, np.float32), "det_scores")
            pad_to_k(g.op("Cast", picked_class, to=TensorProto.INT32), np.zeros(k, np.int32), "det_classes")
            count = g.op("Min", g.op("Shape", picked_scores), top_k)
            g.op("Cast", g.op("Reshape", count, g.const([1, 1], np.int64)), to=TensorProto.INT32, output="num_dets")
            outputs = [
                helper.make_tensor_value_info("num_dets", TensorProto.INT32, [1, 1]),
                helper.make_tensor_value_info("det_boxes", TensorProto.FLOAT, [1, k, 4]),
                helper.make_tensor_value_info("det_scores", TensorProto.FLOAT, [1, k]),
                helper.make_tensor_value_info("det_classes", TensorProto.INT32, [1, k]),
            ]
        else:
            raise ValueError(f"unknown layout {layout}")

    batch_dim = "batch" if dynamic_batch else 1
    images = helper.make_tensor_value_info("images", TensorProto.FLOAT, [batch_dim, 3, in_h, in_w])
    graph = helper.make_graph(g.nodes, f"blob_detector_{layout}", [images], outputs, g.initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="swarmtrack-testing")
    model.ir_version = 8  # readable by every onnxruntime that supports opset 17
    onnx.checker.check_model(model)
    return model


def build_swapping_verifier() -> onnx.ModelProto:
    """A real ONNX verifier (inputs ``windows`` (N, 3, S, S) RGB in [0, 1] and ``sizes`` (N, 2)
    log2 px; output ``probabilities`` over background / drone / bird) that answers the opposite
    of :func:`build_blob_detector`: a black square is a "bird", a blue one a "drone", and a box
    under 32 px wide "background". A linear softmax over the window's mean colour and the box's
    size, so a test can tell the verifier's answer from the proposer's."""
    g = _GraphBuilder()
    pooled = g.op("Flatten", g.op("ReduceMean", "windows", axes=[2, 3], keepdims=1), axis=1)  # (N, 3) R, G, B
    features = g.op("Concat", pooled, "sizes", axis=1)  # (N, 5) R, G, B, log2 w, log2 h
    weights = np.array([[100, -160, -40],   # red: low where a square darkens the window
                        [0, 0, 0],
                        [0, 60, -60],       # blue above red: a blue square
                        [-40, 0, 0],        # narrow boxes are background
                        [0, 0, 0]], dtype=np.float32)
    logits = g.op("Add", g.op("MatMul", features, g.const(weights)), g.const([115.0, 81.0, 85.0]))
    g.op("Softmax", logits, output="probabilities", axis=1)
    graph = helper.make_graph(
        g.nodes, "swapping_verifier",
        [helper.make_tensor_value_info("windows", TensorProto.FLOAT, ["N", 3, "S", "S"]),
         helper.make_tensor_value_info("sizes", TensorProto.FLOAT, ["N", 2])],
        [helper.make_tensor_value_info("probabilities", TensorProto.FLOAT, ["N", 3])],
        g.initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)], producer_name="swarmtrack-testing")
    model.ir_version = 8
    return model


def save_model(model: onnx.ModelProto, path: str | Path, manifest: dict | None = None) -> Path:
    """Write ``model`` to ``path`` and, if given, its manifest to the same name with ``.json``."""
    path = Path(path)
    onnx.save(model, str(path))
    if manifest is not None:
        path.with_suffix(".json").write_text(json.dumps(manifest))
    return path


def draw_squares(
    image_hw: tuple[int, int],
    boxes: np.ndarray,
    blue: np.ndarray | None = None,
    background: int = 235,
) -> np.ndarray:
    """A flat bright BGR image with filled dark squares at ``boxes`` (N, 4) integer xyxy.

    ``blue[i]`` True paints box i dark blue (class 1 of the blob detector), else black.
    """
    image = np.full((*image_hw, 3), background, dtype=np.uint8)
    for i, (x1, y1, x2, y2) in enumerate(np.asarray(boxes, dtype=int)):
        colour = (200, 0, 0) if blue is not None and blue[i] else (0, 0, 0)
        image[y1:y2, x1:x2] = colour
    return image


def sky_background(rng: np.random.Generator, image_hw: tuple[int, int], noise_sigma: float = 3.0) -> np.ndarray:
    """A BGR sky: vertical gradient from pale blue to near white, a soft blotch, sensor noise."""
    height, width = image_hw
    t = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None, None]
    top = np.array(rng.uniform([200, 160, 120], [235, 200, 170]), dtype=np.float32)
    bottom = np.array(rng.uniform([235, 225, 215], [250, 245, 240]), dtype=np.float32)
    sky = np.broadcast_to(top * (1 - t) + bottom * t, (height, width, 3)).copy()
    # A broad brightness blotch (cloud-like) so the background is not a pure gradient.
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    cx, cy, radius = rng.uniform(0, width), rng.uniform(0, height), rng.uniform(0.2, 0.5) * max(height, width)
    sky += (12.0 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * radius**2)))[..., None]
    sky += rng.normal(0.0, noise_sigma, sky.shape).astype(np.float32)
    return np.clip(sky, 0, 255).astype(np.uint8)


def draw_quadcopter(image: np.ndarray, centre: tuple[float, float], span_px: float, grey: int) -> np.ndarray:
    """Draw a dark quadcopter seen from the front-ish (body, arms, rotors); returns its xyxy box."""
    mask = np.zeros(image.shape[:2], dtype=np.uint8)
    cx, cy = centre
    half = span_px / 2.0
    rotor_r = max(1, int(round(span_px * 0.14)))
    arm = max(1, int(round(span_px * 0.06)))
    tips = [(cx - half + rotor_r, cy - half * 0.35), (cx + half - rotor_r, cy - half * 0.35)]
    body_w, body_h = span_px * 0.32, span_px * 0.22
    cv2.rectangle(
        mask, (int(cx - body_w / 2), int(cy - body_h / 2)), (int(cx + body_w / 2), int(cy + body_h / 2)), 255, -1
    )
    for tx, ty in tips:
        cv2.line(mask, (int(cx), int(cy)), (int(tx), int(ty)), 255, arm)
        cv2.ellipse(mask, (int(tx), int(ty)), (rotor_r, max(1, rotor_r // 3)), 0, 0, 360, 255, -1)
    legs = max(1, int(span_px * 0.18))
    cv2.line(mask, (int(cx - body_w / 3), int(cy)), (int(cx - body_w / 2), int(cy + legs)), 255, arm)
    cv2.line(mask, (int(cx + body_w / 3), int(cy)), (int(cx + body_w / 2), int(cy + legs)), 255, arm)
    ys, xs = np.nonzero(mask)
    colour = np.array([grey, grey, grey + 5], dtype=np.uint8)
    image[ys, xs] = colour
    return np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=np.float32)


def drone_scene(
    rng: np.random.Generator,
    image_hw: tuple[int, int] = (800, 800),
    n_drones: int = 10,
    span_range_px: tuple[float, float] = (20.0, 90.0),
    grey_range: tuple[int, int] = (25, 90),
    noise_sigma: float = 3.0,
) -> tuple[np.ndarray, np.ndarray]:
    """A drawn sky with non-overlapping dark quadcopters -> (BGR image, truth boxes (N, 4) xyxy)."""
    image = sky_background(rng, image_hw, noise_sigma=0.0)
    height, width = image_hw
    placed: list[tuple[np.ndarray, float]] = []
    boxes: list[np.ndarray] = []
    attempts = 0
    while len(boxes) < n_drones:
        attempts += 1
        if attempts > 1000:
            raise RuntimeError("could not place the drones without overlap")
        span = rng.uniform(*span_range_px)
        centre = np.array([rng.uniform(span, width - span), rng.uniform(span, height - span)])
        if any(np.linalg.norm(centre - c) < (span + s) * 0.75 for c, s in placed):
            continue
        placed.append((centre, span))
        boxes.append(draw_quadcopter(image, (float(centre[0]), float(centre[1])), span, int(rng.integers(*grey_range))))
    noisy = image.astype(np.float32) + rng.normal(0.0, noise_sigma, image.shape).astype(np.float32)
    return np.clip(noisy, 0, 255).astype(np.uint8), np.stack(boxes)



class FixedLatencyBackend(DetectorBackend):
    """A stand-in for a remote GPU: every call takes ``latency_s`` (sleeping, so it costs no CPU) and
    finds nothing. For scale-out benchmarks (benchmarks/bench_scaleout.py), which put it in the
    backend registry in place of a real backend inside their detector processes."""

    latency_s = 0.080

    @property
    def class_names(self) -> list[str]:
        return ["drone"]

    def detect_batch(self, images) -> list[np.ndarray]:
        time.sleep(self.latency_s)  # one batched call per stereo pair (or left image)
        return [np.zeros((0, 6), np.float32) for _ in images]

    def warmup(self, image_hw: tuple[int, int] = (800, 800)) -> None:
        """Nothing to warm up."""
