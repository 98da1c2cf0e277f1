"""Backend configuration, factory and the lazy onnxruntime import."""

import subprocess
import sys

import numpy as np
import pytest
from pydantic import TypeAdapter, ValidationError

from swarmtrack_detector.backends import (
    ClassicalConfig,
    DetectorBackend,
    DetectorConfig,
    OnnxConfig,
    create_backend,
    parse_detector_config,
)


def test_config_union_picks_the_backend_by_type():
    """The discriminated union turns plain dicts into the right config model."""
    adapter = TypeAdapter(DetectorConfig)
    assert isinstance(adapter.validate_python({"type": "classical", "min_contrast": 20}), ClassicalConfig)
    onnx_cfg = parse_detector_config({"type": "onnx", "model_path": "m.onnx", "intra_op_threads": 2})
    assert isinstance(onnx_cfg, OnnxConfig) and onnx_cfg.intra_op_threads == 2
    # NMS overlap left to the model's manifest (nms_iou), else 0.5; the score floor stays low for ByteTrack.
    assert onnx_cfg.iou_threshold is None and onnx_cfg.score_threshold <= 0.1


def test_the_shipped_model_is_the_onnx_default_and_loads():
    """Guards the package: the trained model and its manifest ship inside swarmtrack_detector."""
    from swarmtrack_detector.backends import SHIPPED_INT8_MODEL, SHIPPED_MODEL, OnnxConfig, create_backend

    config = parse_detector_config({"type": "onnx"})
    # No path: the shipped model in the precision of the provider (tests/detector/test_detector_int8.py).
    assert isinstance(config, OnnxConfig) and config.model_path is None
    assert SHIPPED_MODEL.exists() and SHIPPED_INT8_MODEL.exists()
    backend = create_backend(config)
    assert backend.model_path in (SHIPPED_MODEL, SHIPPED_INT8_MODEL)
    left, right = backend.detect_pair(np.full((96, 160, 3), 200, np.uint8), np.full((96, 160, 3), 200, np.uint8))
    assert left.shape[1] == 6 and right.shape[1] == 6


@pytest.mark.parametrize(
    "data",
    [
        {"type": "classical", "min_contrst": 20},  # misspelt key
        {"type": "onnx", "model_path": "m.onnx", "min_contrast": 3},  # other backend's key
        {"type": "yolo", "model_path": "m.onnx"},  # unknown type
        {"type": "classical", "iou_threshold": 1.5},
        {"type": "classical", "max_detections": 0},
        {"type": "classical", "core_levels": [0.8, 0.5]},  # must rise
        {"type": "classical", "min_area_px": 50, "max_area_px": 40},
    ],
)
def test_bad_configs_are_rejected(data):
    """extra='forbid' and field bounds catch typos and out-of-range values."""
    with pytest.raises(ValidationError):
        parse_detector_config(data)


def test_create_backend_from_dict_and_contract():
    """create_backend accepts a dict; detect_pair returns two (K, 6) float32 arrays."""
    backend = create_backend({"type": "classical"})
    assert isinstance(backend, DetectorBackend)
    backend.warmup()
    blank = np.full((120, 160, 3), 210, dtype=np.uint8)
    left, right = backend.detect_pair(blank, blank)
    assert left.shape == (0, 6) and right.dtype == np.float32


def test_classical_process_never_imports_onnxruntime():
    """Importing the backends package and running the classical backend leaves onnxruntime
    unimported, so a classical-only service needs no ONNX Runtime at all."""
    code = (
        "import sys\n"
        "from swarmtrack_detector.backends import ClassicalConfig, create_backend\n"
        "b = create_backend(ClassicalConfig()); b.warmup()\n"
        "assert 'onnxruntime' not in sys.modules, 'onnxruntime was imported'\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


def test_shipped_manifest_matches_the_model_and_the_committed_scores():
    """Guards issue 16: the manifest's sha256, NMS overlap, operating threshold and metrics are the
    ones ``python -m swarmtrack_train.score`` wrote to results/detector.json for this very file, and
    the service runs the NMS the numbers were scored with."""
    import hashlib
    import json

    from swarmtrack_detector.backends import SHIPPED_MODEL, OnnxConfig, create_backend

    manifest = json.loads(SHIPPED_MODEL.with_suffix(".json").read_text())
    results = json.loads((SHIPPED_MODEL.parents[4] / "results" / "detector.json").read_text())
    sha = hashlib.sha256(SHIPPED_MODEL.read_bytes()).hexdigest()
    assert manifest["sha256"] == sha == results["environment"]["model_sha256"]
    assert manifest["nms_iou"] == results["config"]["nms_iou"] == 0.5
    assert create_backend(OnnxConfig(execution_provider="cpu")).nms_iou == 0.5
    assert manifest["score_threshold"] == results["threshold"]
    assert set(results["splits"]["calibration"]).isdisjoint(results["splits"]["test"])
    real = manifest["training"]["data"]["real"]
    assert set(manifest["score_threshold_rule"]["videos"]) == set(results["splits"]["calibration"])
    # The model's own validation videos and the four-kind split's airplane and helicopter ones (the
    # verifier's classes, never trained on), with one bird swap: that split puts the flock video
    # V_BIRD_017 on the val side for V_BIRD_028 (training/README.md, "Four classes").
    scored = set(results["splits"]["calibration"]) | set(results["splits"]["test"])
    own = set(real["val_videos"]) | set(real["val_bird_videos"]) | {"V_DRONE_108"}
    assert own - scored == {"V_BIRD_028"}
    assert all(v.startswith(("V_AIRPLANE_", "V_HELICOPTER_")) for v in scored - own - {"V_BIRD_017"})
    for split in ("test", "calibration"):
        for key in ("ap30", "ap50", "precision_iou30", "recall_iou30", "false_drones_per_bird_frame"):
            assert manifest["metrics"][f"real_{split}"][key] == results["splits_metrics"][split][key], (split, key)
