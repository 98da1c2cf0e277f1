"""Fine-tuning from an exported ONNX file: its folded weights in the unfolded training model."""

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

import numpy as np  # noqa: E402

from swarmtrack_train.export import export_onnx  # noqa: E402
from swarmtrack_train.loss import DetectionLoss  # noqa: E402
from swarmtrack_train.model import DetectorConfig, DroneYolo, ExportModel  # noqa: E402
from swarmtrack_train.onnx_init import (  # noqa: E402
    calibrate_batchnorm,
    load_onnx_weights,
    max_difference_to_onnx,
)


def _exported(tmp_path, config=None):
    """A model with non-trivial BatchNorm statistics, exported; -> (model, path)."""
    torch.manual_seed(0)
    model = DroneYolo(config).train()
    with torch.no_grad():
        for _ in range(3):
            model(torch.rand(4, 3, 64, 64))
    model.eval()
    path = tmp_path / "m.onnx"
    export_onnx(model, path)
    return model, path


def _images(seed=1, batch=2, height=96, width=128):
    return np.random.default_rng(seed).random((batch, 3, height, width), dtype=np.float32)


def test_loaded_weights_compute_what_onnxruntime_computes(tmp_path):
    """The unfolded model built from the folded graph gives onnxruntime's output (boxes in pixels,
    scores), and so does the original model: nothing of the function is lost."""
    model, path = _exported(tmp_path)
    torch.manual_seed(123)  # other random init for the branches that load_onnx_weights zeroes
    loaded = load_onnx_weights(path, model.config)
    x = _images()
    assert max_difference_to_onnx(loaded, path, x) < 1e-3
    with torch.no_grad():
        np.testing.assert_allclose(ExportModel(loaded)(torch.from_numpy(x)).numpy(),
                                   ExportModel(model)(torch.from_numpy(x)).numpy(), atol=1e-3, rtol=1e-4)


def test_the_shipped_model_loads_exactly():
    """The shipped drone_yolo6s.onnx (architecture from its manifest) on a simulated sky frame."""
    from swarmtrack_camera.sim import Scenario, Simulator
    from swarmtrack_detector.backends import SHIPPED_MODEL

    from swarmtrack_train.datasets import to_model_input

    scenario = Scenario()
    frame = Simulator(scenario, scenario.build_rig()).step()
    x = to_model_input([frame.left])
    loaded = load_onnx_weights(SHIPPED_MODEL)
    assert max_difference_to_onnx(loaded, SHIPPED_MODEL, x) < 1e-2  # pixels; scores agree to ~1e-6
    with torch.no_grad():
        scores = ExportModel(loaded)(torch.from_numpy(x))[0, :, 5]
    assert float(scores.max()) > 0.5  # it still sees the simulated drones


def test_a_graph_of_another_architecture_is_refused(tmp_path):
    _, path = _exported(tmp_path, DetectorConfig(depths=(1, 1, 1)))
    with pytest.raises(ValueError):
        load_onnx_weights(path, DetectorConfig())


def test_batchnorm_calibration_keeps_the_function_and_makes_training_mode_agree(tmp_path):
    """Loaded BatchNorms hold mean 0 / var 1, so in training mode (batch statistics) the model
    computes something else; after calibration on the batch the eval function is unchanged and
    training mode computes (nearly) the same, so fine-tuning starts from the loaded model."""
    model, path = _exported(tmp_path)
    loaded = load_onnx_weights(path, model.config)
    x = _images(seed=2, batch=4)
    batch = torch.from_numpy(x)

    def train_mode_gap():
        loaded.train()
        with torch.no_grad():
            train_out = ExportModel(loaded)(batch)
        loaded.eval()
        with torch.no_grad():
            eval_out = ExportModel(loaded)(batch)
        return float((train_out[..., 5] - eval_out[..., 5]).abs().max())

    state = {k: v.clone() for k, v in loaded.state_dict().items()}
    gap_before = train_mode_gap()
    loaded.load_state_dict(state)  # training-mode passes moved the running statistics
    assert calibrate_batchnorm(loaded, [batch[:2], batch[2:]]) == 4
    assert max_difference_to_onnx(loaded, path, x) < 1e-3
    gap_after = train_mode_gap()
    assert gap_after < 1e-3 and gap_before > 20 * gap_after


def test_the_zeroed_branches_learn(tmp_path):
    """The loaded 1x1 and identity branches start at BatchNorm scale 0 yet get a gradient, so
    fine-tuning can use them as training from scratch does."""
    model, path = _exported(tmp_path)
    loaded = load_onnx_weights(path, model.config).train()
    blocks = (loaded.stage8[1], loaded.fuse)
    assert all(float(b.bn1.weight.detach().abs().sum()) == 0 == float(b.bn_identity.weight.detach().abs().sum()) for b in blocks)
    images = torch.rand(2, 3, 64, 64)
    targets = torch.tensor([[0, 0, 10, 10, 30, 30], [1, 0, 20, 24, 44, 40]], dtype=torch.float32)
    loss, _ = DetectionLoss()(*loaded(images), targets)
    loss.backward()
    for block in blocks:
        assert float(block.bn1.weight.grad.abs().sum()) > 0
        assert float(block.bn_identity.weight.grad.abs().sum()) > 0
