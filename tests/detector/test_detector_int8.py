"""The shipped int8 model: the float model quantized (kept in step with its weights), chosen on the
CPU, and finding the same drones as the float model on simulator frames (real ONNX Runtime)."""

import hashlib
import json

import numpy as np
import pytest

from swarmtrack_detector.backends import SHIPPED_INT8_MODEL, SHIPPED_MODEL, OnnxConfig, create_backend, shipped_model
from swarmtrack_detector.backends.onnx import resolve_model_path
from swarmtrack_detector.nms import iou_one_to_many


def sha256(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_the_cpu_runs_the_int8_model_and_cuda_the_float_one(tmp_path):
    assert shipped_model(["CPUExecutionProvider"]) == SHIPPED_INT8_MODEL
    assert shipped_model(["CUDAExecutionProvider", "CPUExecutionProvider"]) == SHIPPED_MODEL
    assert resolve_model_path(OnnxConfig(), ["CPUExecutionProvider"]) == SHIPPED_INT8_MODEL
    assert resolve_model_path(OnnxConfig(), ["CUDAExecutionProvider", "CPUExecutionProvider"]) == SHIPPED_MODEL
    # execution_provider="cpu" on a GPU build still runs the CPU's model.
    assert resolve_model_path(OnnxConfig(execution_provider="cpu"), ["CUDAExecutionProvider"]) == SHIPPED_INT8_MODEL
    own = tmp_path / "m.onnx"
    assert resolve_model_path(OnnxConfig(model_path=own), ["CPUExecutionProvider"]) == own
    assert create_backend(OnnxConfig(execution_provider="cpu")).model_path == SHIPPED_INT8_MODEL


def test_the_int8_model_is_the_shipped_float_model_quantized_and_scored_on_its_own():
    """Fails when the float model is retrained and the int8 one not quantized again from it."""
    manifest = json.loads(SHIPPED_INT8_MODEL.with_suffix(".json").read_text())
    float_manifest = json.loads(SHIPPED_MODEL.with_suffix(".json").read_text())
    assert manifest["sha256"] == sha256(SHIPPED_INT8_MODEL)
    assert manifest["quantization"]["source_model"]["sha256"] == sha256(SHIPPED_MODEL) == float_manifest["sha256"]
    assert manifest["precision"] == "int8" and manifest["nms_iou"] == float_manifest["nms_iou"]
    # Its own operating point and metrics, from the scorer's run on this file.
    assert manifest["metrics_source"] != float_manifest["metrics_source"]
    assert manifest["metrics"]["real_test"]["ap50"] > 0 and 0 < manifest["score_threshold"] < 1
    calibration = set(manifest["quantization"]["calibration"]["halmstad"]["videos"])
    real = float_manifest["training"]["data"]["real"]
    assert not calibration & (set(real["val_videos"]) | set(real["val_bird_videos"]))


@pytest.fixture(scope="module")
def simulator_frames():
    from swarmtrack_camera.sim import Simulator, load_scenario

    scenario = load_scenario("paper_30")
    sim = Simulator(scenario, scenario.build_rig())
    return [sim.step().left for _ in range(12)][::4]


def test_int8_finds_the_drones_the_float_model_finds(simulator_frames):
    """Confident boxes of either model have a partner of the other at IoU >= 0.5, with a close score."""
    float_model = create_backend(OnnxConfig(model_path=SHIPPED_MODEL, execution_provider="cpu", intra_op_threads=1))
    int8_model = create_backend(OnnxConfig(model_path=SHIPPED_INT8_MODEL, execution_provider="cpu", intra_op_threads=1))
    matched, total, score_gaps = 0, 0, []
    for image in simulator_frames:
        a, b = float_model.detect(image), int8_model.detect(image)
        for ours, theirs in ((a, b), (b, a)):
            for row in ours[ours[:, 4] >= 0.5]:
                total += 1
                iou = iou_one_to_many(row[:4], theirs[:, :4]) if len(theirs) else np.zeros(1)
                if iou.max() >= 0.5:
                    matched += 1
                    score_gaps.append(abs(row[4] - theirs[int(np.argmax(iou)), 4]))
    assert total > 60  # about 30 drones a frame, three frames
    assert matched / total >= 0.95, f"{matched} of {total} confident boxes found by the other model"
    assert np.median(score_gaps) < 0.05
