"""ONNX backend end to end: real ONNX Runtime sessions on small real detector graphs.

The graphs (swarmtrack_detector.testing.build_blob_detector) find dark squares from the image
content, so these tests check preprocessing, the letterbox mapping, each output layout's
decoding and the NMS together against squares drawn at known places.
"""

import json

import numpy as np
import pytest

from swarmtrack_detector.backends import OnnxConfig, create_backend
from swarmtrack_detector.backends.onnx import OnnxBackend, choose_providers
from swarmtrack_detector.nms import iou_one_to_many
from swarmtrack_detector.testing import build_blob_detector, draw_squares, save_model

INPUT_HW = (320, 384)  # network input (H, W); differs in aspect from the images below
MANIFEST = {"class_names": ["drone", "bird"], "normalisation": {"scale": 1 / 255, "channel_order": "RGB"}}


def scene(rng: np.random.Generator, image_hw=(600, 800)):
    """Dark squares (some blue) on a grid with gaps wider than the detector's window."""
    h, w = image_hw
    boxes, blue = [], []
    for y in range(40, h - 80, 160):
        for x in range(40, w - 80, 160):
            if rng.uniform() < 0.7:
                size = int(rng.integers(32, 60))
                ox, oy = rng.integers(0, 30, 2)
                boxes.append([x + ox, y + oy, x + ox + size, y + oy + size])
                blue.append(rng.uniform() < 0.4)
    boxes, blue = np.array(boxes), np.array(blue)
    return draw_squares(image_hw, boxes, blue), boxes.astype(np.float32), blue.astype(int)


def assert_detects(dets: np.ndarray, boxes: np.ndarray, classes: np.ndarray, tol_px: float = 2.0):
    assert dets.dtype == np.float32 and dets.shape[1] == 6
    assert len(dets) == len(boxes), f"{len(dets)} detections for {len(boxes)} squares"
    for box, cls in zip(boxes, classes):
        best = int(np.argmax(iou_one_to_many(box, dets[:, :4])))
        np.testing.assert_allclose(dets[best, :4], box, atol=tol_px)
        assert dets[best, 5] == cls
    assert np.all(np.diff(dets[:, 4]) <= 0)


class CountingSession:
    """Wraps an InferenceSession to record the input shape of every run."""

    def __init__(self, session):
        self._session = session
        self.batches: list[int] = []
        self.shapes: list[tuple[int, ...]] = []

    def run(self, names, feeds):
        batch = next(iter(feeds.values()))
        self.batches.append(batch.shape[0])
        self.shapes.append(batch.shape)
        return self._session.run(names, feeds)

    def get_providers(self):
        return self._session.get_providers()


LAYOUTS = [
    ("yolov6", True),
    ("yolov6", False),
    ("yolov8", True),
    ("yolov8", False),
    ("end2end", False),
    ("end2end_ort", True),
    ("end2end_ort", False),
]


@pytest.mark.parametrize("layout,dynamic_batch", LAYOUTS)
def test_layout_decoded_through_onnxruntime(tmp_path, layout, dynamic_batch):
    """Each layout, with and without a dynamic batch: every square found at its true place and
    class, in original pixels; the pair goes in one run exactly when the batch is dynamic."""
    model_path = save_model(build_blob_detector(layout, INPUT_HW, dynamic_batch), tmp_path / "m.onnx", MANIFEST)
    backend = create_backend(OnnxConfig(model_path=model_path, execution_provider="cpu", intra_op_threads=1))
    assert isinstance(backend, OnnxBackend) and backend.layout == layout
    assert backend.class_names == ["drone", "bird"] and backend.input_hw == INPUT_HW
    backend._session = CountingSession(backend._session)
    rng = np.random.default_rng(hash(layout) % 1000)
    left, left_boxes, left_cls = scene(rng)
    right, right_boxes, right_cls = scene(rng)
    left_dets, right_dets = backend.detect_pair(left, right)
    assert backend._session.batches == ([2] if dynamic_batch else [1, 1])
    assert_detects(left_dets, left_boxes, left_cls)
    assert_detects(right_dets, right_boxes, right_cls)


def test_layout_detected_without_manifest(tmp_path):
    """With no manifest the layout comes from the graph, and the default RGB / 255 input works."""
    for layout in ("yolov6", "yolov8", "end2end", "end2end_ort"):
        model = build_blob_detector(layout, INPUT_HW, dynamic_batch=layout != "end2end")
        path = save_model(model, tmp_path / f"{layout}.onnx")
        backend = create_backend({"type": "onnx", "model_path": str(path), "execution_provider": "cpu"})
        assert backend.layout == layout
        image, boxes, classes = scene(np.random.default_rng(7))
        assert_detects(backend.detect(image), boxes, classes)


def test_wrong_channel_order_loses_the_blue_squares(tmp_path):
    """A manifest claiming BGR input feeds the channels swapped: the blue squares disappear,
    which shows the channel-order setting really reaches the network."""
    manifest = {"normalisation": {"channel_order": "BGR"}}
    path = save_model(build_blob_detector("yolov8", INPUT_HW), tmp_path / "m.onnx", manifest)
    backend = create_backend(OnnxConfig(model_path=path, execution_provider="cpu"))
    image, boxes, classes = scene(np.random.default_rng(3))
    assert classes.sum() > 0
    dets = backend.detect(image)
    assert len(dets) == int((classes == 0).sum())


def test_selection_settings_apply(tmp_path):
    """class_filter, max_detections and score_threshold act on the ONNX backend's output."""
    path = save_model(build_blob_detector("yolov6", INPUT_HW), tmp_path / "m.onnx", MANIFEST)
    image, boxes, classes = scene(np.random.default_rng(5))
    only_blue = create_backend(OnnxConfig(model_path=path, execution_provider="cpu", class_filter=(1,)))
    dets = only_blue.detect(image)
    assert len(dets) == int(classes.sum()) and set(dets[:, 5].tolist()) <= {1.0}
    capped = create_backend(OnnxConfig(model_path=path, execution_provider="cpu", max_detections=2))
    assert len(capped.detect(image)) == 2
    tiny = draw_squares((600, 800), np.array([[100, 100, 106, 106], [400, 300, 460, 360]]))
    strict = create_backend(OnnxConfig(model_path=path, execution_provider="cpu", score_threshold=0.5))
    loose = create_backend(OnnxConfig(model_path=path, execution_provider="cpu", score_threshold=0.01))
    assert len(strict.detect(tiny)) == 1 and len(loose.detect(tiny)) == 2


def test_forced_layout_and_dynamic_input_size(tmp_path):
    """config.layout overrides detection; a graph with symbolic H, W needs the manifest's size
    and then runs at it; a missing model file fails clearly."""
    path = save_model(build_blob_detector("yolov8", INPUT_HW), tmp_path / "m.onnx")
    backend = create_backend(OnnxConfig(model_path=path, execution_provider="cpu", layout="yolov8"))
    assert backend.layout == "yolov8"

    model = build_blob_detector("yolov8", INPUT_HW)
    dims = model.graph.input[0].type.tensor_type.shape.dim
    dims[2].dim_param, dims[3].dim_param = "height", "width"
    dynamic = save_model(model, tmp_path / "dyn.onnx")
    with pytest.raises(ValueError, match="input size"):
        create_backend(OnnxConfig(model_path=dynamic, execution_provider="cpu"))
    (tmp_path / "dyn.json").write_text(json.dumps({"input_height": INPUT_HW[0], "input_width": INPUT_HW[1]}))
    sized = create_backend(OnnxConfig(model_path=dynamic, execution_provider="cpu"))
    assert sized.input_hw == INPUT_HW
    image, boxes, classes = scene(np.random.default_rng(11))
    assert_detects(sized.detect(image), boxes, classes)

    with pytest.raises(FileNotFoundError):
        create_backend(OnnxConfig(model_path=tmp_path / "missing.onnx"))


def test_provider_choice():
    """auto prefers CUDA only where onnxruntime offers it; an explicit cuda without it fails."""
    assert choose_providers("auto", ["CPUExecutionProvider"]) == ["CPUExecutionProvider"]
    assert choose_providers("auto", ["CUDAExecutionProvider", "CPUExecutionProvider"])[0] == "CUDAExecutionProvider"
    assert choose_providers("cpu", ["CUDAExecutionProvider", "CPUExecutionProvider"]) == ["CPUExecutionProvider"]
    with pytest.raises(RuntimeError):
        choose_providers("cuda", ["CPUExecutionProvider"])


def test_native_resize_runs_frames_unscaled_and_boxes_stay_in_frame_pixels():
    """The shipped model is fully convolutional: in "native" mode a 200 x 330 pair runs as one
    batch padded up to the manifest's size multiple (not letterboxed to 800 x 800) and the boxes
    are the graph's own, unscaled; "letterbox" enlarges the same frames to 800 x 800."""
    from swarmtrack_detector.backends import SHIPPED_MODEL
    from swarmtrack_detector.yolo import decode_outputs, pad_native, preprocess

    rng = np.random.default_rng(5)
    left = np.clip(rng.normal(170, 20, (200, 330, 3)), 0, 255).astype(np.uint8)
    left[80:92, 150:170] = 30  # a small dark object
    right = np.roll(left, -6, axis=1)
    shapes = {}
    for mode in ("native", "letterbox"):  # one pass (the large-object pass: its own test)
        backend = create_backend(OnnxConfig(model_path=SHIPPED_MODEL, execution_provider="cpu", resize=mode,
                                            score_threshold=0.01, large_object_pass=False))
        spy = CountingSession(backend._session)
        backend._session = spy
        backend.detect_pair(left, right)
        shapes[mode] = spy.shapes
    m = backend.manifest.size_multiple
    padded_hw = (-(-200 // m) * m, -(-330 // m) * m)
    assert shapes == {"native": [(2, 3, *padded_hw)], "letterbox": [(2, 3, 800, 800)]}

    padded, transform = pad_native(left, padded_hw, backend.manifest.pad_value)
    assert padded.shape == (*padded_hw, 3) and transform.scale == 1.0 and (padded[200:] == backend.manifest.pad_value).all()
    batch, _ = preprocess([left], None, backend.manifest.normalisation, backend.manifest.pad_value, m)
    raw = backend._session.run(None, {"images": batch})
    direct = decode_outputs(raw, "yolov6", 1, 0.01)[0]
    # merge_nested off: the top box must be the graph's own, not one folded with its neighbours
    native = create_backend(OnnxConfig(model_path=SHIPPED_MODEL, execution_provider="cpu", resize="native",
                                       score_threshold=0.01, merge_nested=False, large_object_pass=False))
    found = native.detect(left)
    assert len(found) > 0
    top = direct.boxes[int(np.argmax(direct.scores))]
    np.testing.assert_allclose(found[0, :4], np.clip(top, 0, [330, 200, 330, 200]), atol=1e-3)


def test_the_large_object_pass_finds_drones_too_big_for_the_model_and_only_native_models_run_it():
    """Two 60 cm drones 1-2 m from the camera (230-290 px across, more than twice the largest the
    shipped model learnt): the full-resolution pass finds none of them; with the manifest's
    half-scale pass every one is found (IoU >= 0.5 at score >= 0.3). The pass runs at half the
    frame's size, and ROI mode's tiles (propose_batch) and letterboxed models run one pass."""
    from swarmtrack_camera.sim import Simulator
    from swarmtrack_camera.sim.scenario import Scenario
    from swarmtrack_detector.backends import SHIPPED_INT8_MODEL

    scenario = Scenario.model_validate({
        "name": "close", "seed": 4, "n_drones": 2, "fps": 25, "duration_s": 10,
        "volume": {"size_m": 1.2, "centre": [0, 0, 0]}, "drone": {"size_m": 0.6},
        "camera": {"distance_m": 1.4, "width": 800, "height": 800, "fx": 600, "fy": 600, "baseline_m": 0.12},
        "background": {"type": "clouds", "cloud_cover": 0.45}, "noise": {"sigma": 2.0}})
    sim = Simulator(scenario, scenario.build_rig())
    frames = [sim.step() for _ in range(40)][::5]
    found = {}
    for large in (True, False):
        backend = create_backend(OnnxConfig(model_path=SHIPPED_INT8_MODEL, execution_provider="cpu",
                                            intra_op_threads=1, large_object_pass=large))
        assert (backend.large_object_pass is not None) == large
        spy = CountingSession(backend._session)
        backend._session = spy
        hits = sizes = 0
        for frame in frames:
            rows = backend.detect(frame.left)
            rows = rows[(rows[:, 4] >= 0.3) & (rows[:, 5] == 0)]
            for box in frame.boxes_left[~np.isnan(frame.boxes_left).any(axis=1)].astype(np.float32):
                sizes += max(box[2] - box[0], box[3] - box[1]) > 200
                hits += bool(len(rows)) and iou_one_to_many(box, rows[:, :4]).max() >= 0.5
        found[large] = (hits, sizes)
        assert spy.shapes[:2] == ([(1, 3, 800, 800), (1, 3, 400, 400)] if large else [(1, 3, 800, 800)] * 2)
        if large:  # ROI tiles: one pass
            spy.shapes.clear()
            backend.propose_batch([frames[0].left[:320, :320]])
            assert spy.shapes == [(1, 3, 320, 320)]
    assert found == {True: (16, 16), False: (0, 16)}, found
    letterboxed = create_backend(OnnxConfig(model_path=SHIPPED_INT8_MODEL, execution_provider="cpu", resize="letterbox"))
    assert letterboxed.large_object_pass is None


def test_native_resize_needs_a_graph_with_dynamic_size(tmp_path):
    path = save_model(build_blob_detector("yolov6", INPUT_HW), tmp_path / "m.onnx")
    with pytest.raises(ValueError, match="dynamic height and width"):
        create_backend(OnnxConfig(model_path=path, execution_provider="cpu", resize="native"))


def test_nms_overlap_comes_from_the_manifest_unless_the_config_sets_it(tmp_path):
    """Guards issue 16: the service once ignored the manifest's nms_iou (ran 0.5 while the metrics
    were scored at 0.45). Manifest value wins over the default, the config over both; no manifest: 0.5."""
    graph = build_blob_detector("yolov6", INPUT_HW)
    bare = create_backend(OnnxConfig(model_path=save_model(graph, tmp_path / "bare.onnx"), execution_provider="cpu"))
    assert bare.nms_iou == 0.5
    path = save_model(graph, tmp_path / "m.onnx", {**MANIFEST, "nms_iou": 0.7, "score_threshold": 0.6})
    from_manifest = create_backend(OnnxConfig(model_path=path, execution_provider="cpu"))
    assert from_manifest.nms_iou == 0.7 and from_manifest.manifest.score_threshold == 0.6
    forced = create_backend(OnnxConfig(model_path=path, execution_provider="cpu", iou_threshold=0.3))
    assert forced.nms_iou == 0.3
    # Two boxes overlapping by IoU 0.6: one survives NMS at 0.3, both at the manifest's 0.7; the
    # score floor is the config's (0.1), not the manifest's operating point 0.6.
    boxes = np.array([[0, 0, 10, 10], [0, 0, 10, 6], [50, 50, 60, 60]], np.float32)
    scores, classes = np.array([0.9, 0.8, 0.2], np.float32), np.zeros(3, np.int64)
    assert len(forced._select(boxes, scores, classes)) == 2
    assert len(from_manifest._select(boxes, scores, classes)) == 3


def test_nested_boxes_fold_as_the_manifest_says_unless_the_config_turns_it_off(tmp_path):
    """The manifest's nested_overlap runs after NMS (a loose box around a tight one is one
    detection); no manifest value: off; OnnxConfig(merge_nested=False): off."""
    graph = build_blob_detector("yolov6", INPUT_HW)
    boxes = np.array([[379, 250, 403, 267], [376, 246, 409, 272]], np.float32)  # IoU 0.48: NMS keeps both
    scores, classes = np.array([0.7, 0.4], np.float32), np.zeros(2, np.int64)
    plain = create_backend(OnnxConfig(model_path=save_model(graph, tmp_path / "plain.onnx", MANIFEST),
                                      execution_provider="cpu"))
    assert plain.nested_overlap is None and len(plain._select(boxes, scores, classes)) == 2
    path = save_model(graph, tmp_path / "m.onnx", {**MANIFEST, "nested_overlap": 0.8})
    folding = create_backend(OnnxConfig(model_path=path, execution_provider="cpu"))
    assert folding.nested_overlap == 0.8
    (row,) = folding._select(boxes, scores, classes)
    np.testing.assert_allclose(row[:4], (0.7 * boxes[0] + 0.4 * boxes[1]) / 1.1, rtol=1e-6)
    off = create_backend(OnnxConfig(model_path=path, execution_provider="cpu", merge_nested=False))
    assert off.nested_overlap is None and len(off._select(boxes, scores, classes)) == 2


def test_model_classes_are_mapped_onto_the_bus_classes(tmp_path):
    """A model whose manifest names its classes in another order publishes the bus's ids
    (schemas.OBJECT_CLASSES): here its class 0 is a bird, its class 1 a drone. A model naming a
    class the system does not know is refused at its first frame (warm-up, before the bus), and
    the message names the class."""
    from swarmtrack_shared import schemas

    graph = build_blob_detector("yolov6", INPUT_HW, True)
    swapped = save_model(graph, tmp_path / "swapped.onnx", MANIFEST | {"class_names": ["Bird", "drone"]})
    backend = create_backend(OnnxConfig(model_path=swapped, execution_provider="cpu", intra_op_threads=1))
    image, boxes, blue = scene(np.random.default_rng(3))
    bird, drone = schemas.class_id_of("bird"), schemas.DRONE_CLASS
    assert_detects(backend.detect(image), boxes, np.where(blue == 0, bird, drone))
    unknown = save_model(graph, tmp_path / "cats.onnx", MANIFEST | {"class_names": ["drone", "cat"]})
    with pytest.raises(ValueError, match="'cat'"):
        create_backend(OnnxConfig(model_path=unknown, execution_provider="cpu", intra_op_threads=1)).warmup()


def test_overlapping_boxes_of_two_classes_give_one_box_of_the_surer_class():
    """Class-agnostic NMS by default: a drone box and a bird box on one object are one detection,
    the higher-scoring one's (the tracker votes on the class over time); per class on request."""
    from swarmtrack_detector.backends import DetectorBackend

    class TwoHeads(DetectorBackend):
        class_names = ["drone", "bird"]

        def detect_batch(self, images):
            boxes = np.array([[10, 10, 40, 40], [11, 10, 41, 40]], np.float32)
            return [self._select(boxes, np.array([0.6, 0.8], np.float32), np.array([0, 1]))]

    one = TwoHeads(OnnxConfig()).detect(np.zeros((64, 64, 3), np.uint8))
    assert one.shape == (1, 6) and one[0, 5] == 1 and one[0, 4] == pytest.approx(0.8)
    both = TwoHeads(OnnxConfig(class_agnostic_nms=False)).detect(np.zeros((64, 64, 3), np.uint8))
    assert sorted(both[:, 5].tolist()) == [0, 1]
