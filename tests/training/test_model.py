"""Model shapes and the RepVGG re-parameterisation."""

import copy

import pytest

torch = pytest.importorskip("torch")

from swarmtrack_train.model import DetectorConfig, DroneYolo, ExportModel, count_parameters  # noqa: E402


def test_forward_gives_one_row_per_stride_8_cell():
    """(B, 3, H, W) -> logits (B, H/8 * W/8, C) and distances (B, H/8 * W/8, 4)."""
    model = DroneYolo(DetectorConfig(num_classes=2)).eval()
    cls_logits, reg, grid = model(torch.rand(3, 3, 96, 160))
    assert grid == (12, 20)
    assert cls_logits.shape == (3, 240, 2) and reg.shape == (3, 240, 4)


def test_default_model_is_the_shipped_architecture():
    """The default config builds exactly the shipped model: 176,557 parameters in training, 160,813
    after folding (the manifest's architecture.parameters); any change to the architecture fails here."""
    import json

    from swarmtrack_detector.backends import SHIPPED_MODEL

    model = DroneYolo()
    assert count_parameters(model) == 176_557
    architecture = json.loads(SHIPPED_MODEL.with_suffix(".json").read_text())["architecture"]
    assert model.config.model_dump(mode="json") == architecture["config"]
    assert count_parameters(model.reparameterize()) == architecture["parameters"] == 160_813


def test_reparameterisation_keeps_the_output():
    """Folding RepVGG branches into one conv changes nothing in eval mode (after some training
    so that BatchNorm statistics are not trivial)."""
    model = DroneYolo()
    model.train()
    with torch.no_grad():
        for _ in range(3):
            model(torch.rand(4, 3, 64, 64))  # updates BN running statistics
    model.eval()
    x = torch.rand(2, 3, 64, 96)
    reference = ExportModel(model)(x)
    folded = copy.deepcopy(model).reparameterize()
    assert count_parameters(folded) < count_parameters(model)
    torch.testing.assert_close(ExportModel(folded)(x), reference, atol=1e-4, rtol=1e-4)


def test_export_layout_is_centre_size_objectness_scores():
    """Boxes in the export layout are centred on their cells at init, with positive size, obj 1."""
    out = ExportModel(DroneYolo().eval())(torch.rand(1, 3, 64, 64))
    assert out.shape == (1, 64, 6)
    torch.testing.assert_close(out[0, 0, :2], torch.tensor([4.0, 4.0]), atol=2.0, rtol=0)
    assert bool((out[..., 2:4] > 0).all()) and bool((out[..., 4] == 1).all())
    assert bool(((out[..., 5] > 0) & (out[..., 5] < 1)).all())


def test_a_drone_model_grows_classes_without_forgetting_its_drones():
    """with_classes keeps every weight and the drone scores exactly; the new classes start at the
    prior score (0.01) and can learn; the same class count gives the same model back."""
    from swarmtrack_train.model import with_classes

    torch.manual_seed(0)
    drone = DroneYolo().eval()
    grown = with_classes(drone, 4).eval()
    assert grown.config.num_classes == 4 and drone.config.num_classes == 1
    images = torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        before, reg_before, _ = drone(images)
        after, reg_after, _ = grown(images)
    assert after.shape[-1] == 4
    torch.testing.assert_close(after[..., :1], before)
    torch.testing.assert_close(reg_after, reg_before)
    assert torch.allclose(after[..., 1:].sigmoid().mean(), torch.tensor(0.01), atol=0.005)
    assert grown.cls_pred.weight.requires_grad and with_classes(grown, 4) is grown
