"""ONNX export: onnxruntime runs it with the documented input and output layout."""

import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

import numpy as np  # noqa: E402

from swarmtrack_train.export import INPUT_NAME, OPSET, export_onnx  # noqa: E402
from swarmtrack_train.model import DroneYolo, ExportModel  # noqa: E402


def test_onnx_runs_with_dynamic_batch_and_size_in_the_yolov6_layout(tmp_path):
    """[B, 3, H, W] RGB 0..1 in; [B, H/8 * W/8, 6] out: cx, cy, w, h, obj = 1, sigmoid score; same
    numbers as torch; opset within 12-17."""
    model = DroneYolo()
    with torch.no_grad():
        model.train()
        model(torch.rand(2, 3, 64, 64))
    model.eval()
    path = tmp_path / "m.onnx"
    export_onnx(model, path)
    graph = onnx.load(str(path))
    assert 12 <= graph.opset_import[0].version <= 17 and graph.opset_import[0].version == OPSET
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    (inp,) = session.get_inputs()
    assert inp.name == INPUT_NAME and not isinstance(inp.shape[0], int)
    for batch, height, width in ((1, 128, 160), (2, 96, 96)):
        x = np.random.default_rng(0).random((batch, 3, height, width), dtype=np.float32)
        (out,) = session.run(None, {INPUT_NAME: x})
        assert out.shape == (batch, (height // 8) * (width // 8), 6)
        assert np.all(out[..., 4] == 1.0)
        assert np.all((out[..., 5] >= 0) & (out[..., 5] <= 1))
        assert np.all(out[..., 2:4] > 0)
        with torch.no_grad():
            reference = ExportModel(model)(torch.from_numpy(x)).numpy()
        np.testing.assert_allclose(out, reference, atol=1e-3, rtol=1e-3)


def test_export_scores_through_the_service_backend_at_the_given_nms(tmp_path, monkeypatch):
    """Guards issue 16: ``--nms-iou`` was only copied into the manifest while the metrics used 0.45.
    Now the folders are scored through the detector's backend at --nms-iou and the manifest says so."""
    import json

    import cv2

    from swarmtrack_train import export
    from swarmtrack_train.checkpoint import save_checkpoint
    from swarmtrack_train.datasets import write_yolo_labels

    monkeypatch.setattr(export, "time_onnx", lambda *a, **k: {})  # speed is not under test here
    folder = tmp_path / "val"
    (folder / "images").mkdir(parents=True)
    for i in range(2):
        cv2.imwrite(str(folder / "images" / f"v_{i:05d}.jpg"), np.full((64, 96, 3), 180, np.uint8))
        write_yolo_labels(folder / "labels" / f"v_{i:05d}.txt", np.zeros(1), np.array([[0.5, 0.5, 0.2, 0.2]]))
    save_checkpoint(tmp_path / "m.pt", DroneYolo().eval(), {"epoch": 1})
    out = tmp_path / "m.onnx"
    export.main(["--weights", str(tmp_path / "m.pt"), "--out", str(out), "--nms-iou", "0.4", "--threshold", "0.3",
                 "--eval", f"val={folder}"])
    manifest = json.loads(out.with_suffix(".json").read_text())
    assert manifest["nms_iou"] == 0.4 and manifest["resize"] == "native"
    assert manifest["score_threshold_rule"]["scored_with"]["nms_iou"] == 0.4
    assert manifest["metrics"]["val"]["images"] == 2 and manifest["metrics"]["val"]["threshold"] == 0.3
    from swarmtrack_train.evaluate import ServiceDetector

    assert ServiceDetector(out, threads=1).nms_iou == 0.4  # the detector then runs what was scored
