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
