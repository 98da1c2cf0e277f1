"""Training mechanics: the loss falls on a tiny batch, schedule and optimiser groups."""

import pytest

torch = pytest.importorskip("torch")

from swarmtrack_train.loss import DetectionLoss  # noqa: E402
from swarmtrack_train.model import DroneYolo  # noqa: E402
from swarmtrack_train.train import build_optimizer, learning_rate, schedule_progress  # noqa: E402


def _toy_batch():
    """Four 64 x 64 images, each with bright squares on a dark background, and their boxes."""
    generator = torch.Generator().manual_seed(0)
    images = torch.rand(4, 3, 64, 64, generator=generator) * 0.2
    rows = []
    for b, (x, y, s) in enumerate([(8, 8, 20), (30, 20, 16), (12, 36, 24), (40, 40, 18)]):
        images[b, :, y : y + s, x : x + s] = 0.9
        rows.append([b, 0, x, y, x + s, y + s])
    return images, torch.tensor(rows, dtype=torch.float32)


def test_a_few_steps_lower_the_loss_on_a_tiny_batch():
    """SGD on one fixed batch drives the loss well below its start."""
    torch.manual_seed(0)
    model = DroneYolo().train()
    criterion = DetectionLoss()
    optimizer = build_optimizer(model, lr=0.02, momentum=0.9, weight_decay=5e-4)
    images, targets = _toy_batch()
    losses = []
    for _ in range(40):
        loss, parts = criterion(*model(images), targets)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    assert parts["positives"] > 4  # several cells per target, not one
    assert sum(losses[-5:]) / 5 < 0.7 * losses[0]


def test_loss_on_an_image_without_targets_is_finite_and_pushes_scores_down():
    """Pure-background batches (hard negatives) still give a gradient."""
    model = DroneYolo().train()
    cls_logits, reg, grid = model(torch.rand(2, 3, 64, 64))
    loss, parts = DetectionLoss()(cls_logits, reg, grid, torch.zeros((0, 6)))
    loss.backward()
    assert torch.isfinite(loss) and parts["positives"] == 0
    assert model.cls_pred.bias.grad is not None and float(model.cls_pred.bias.grad.sum()) > 0


def test_schedule_warms_up_then_decays_by_cosine():
    """Linear warm-up to the peak, then monotone cosine decay to lr * final_fraction."""
    lrs = [learning_rate(s, schedule_progress(s, 100, 0.0, None), 10, 0.01, 0.01) for s in range(101)]
    assert lrs[0] < lrs[5] < lrs[9] == pytest.approx(0.01)
    assert all(a >= b for a, b in zip(lrs[10:], lrs[11:]))
    assert lrs[100] == pytest.approx(1e-4)


def test_time_budget_drives_the_schedule_when_steps_lag():
    """With a wall-clock budget, progress follows elapsed time once it runs ahead of the steps."""
    assert schedule_progress(10, 1000, elapsed_s=30.0, budget_s=60.0) == pytest.approx(0.5)
    assert schedule_progress(900, 1000, elapsed_s=30.0, budget_s=60.0) == pytest.approx(0.9)
    assert schedule_progress(10, 1000, elapsed_s=90.0, budget_s=60.0) == 1.0


def test_batchnorm_and_biases_get_no_weight_decay():
    """Only conv weights are decayed."""
    model = DroneYolo()
    decay, no_decay = build_optimizer(model, 0.01, 0.9, 5e-4).param_groups
    assert decay["weight_decay"] == 5e-4 and no_decay["weight_decay"] == 0.0
    assert all(p.dim() == 4 for p in decay["params"]) and all(p.dim() == 1 for p in no_decay["params"])


def test_per_image_normalisation_weighs_sparse_and_dense_images_alike():
    """With normalise='image' the batch loss is the mean of the images' own losses, so an image
    with one target counts as much as one with many; 'batch' (YOLOv6) pools them instead."""
    from swarmtrack_train.loss import LossConfig

    torch.manual_seed(0)
    model = DroneYolo().eval()  # eval: BatchNorm must not mix the images
    images, targets = _toy_batch()
    dense = torch.tensor([[1, 0, x, y, x + 10, y + 10] for x in range(2, 50, 12) for y in range(2, 50, 12)], dtype=torch.float32)
    batch_targets = torch.cat([targets[:1], dense])
    with torch.no_grad():
        outputs = model(images[:2])
        single = [model(images[i : i + 1]) for i in range(2)]
    per_image = DetectionLoss(LossConfig(normalise="image"))
    both, _ = per_image(*outputs, batch_targets)
    alone = [per_image(*single[0], targets[:1])[0], per_image(*single[1], dense.clone().index_fill_(1, torch.tensor([0]), 0))[0]]
    assert float(both) == pytest.approx(float(sum(alone) / 2), rel=1e-4)
    pooled, _ = DetectionLoss(LossConfig(normalise="batch"))(*outputs, batch_targets)
    assert abs(float(pooled) - float(both)) > 1e-3


def test_cpu_budget_drives_the_schedule_like_a_time_budget():
    """A CPU-time budget gives runs compared on a busy machine the same compute: progress follows
    the process's CPU seconds when they run ahead of the steps and the wall clock."""
    assert schedule_progress(10, 1000, 1.0, None, cpu_s=30.0, cpu_budget_s=60.0) == pytest.approx(0.5)
    assert schedule_progress(10, 1000, 50.0, 60.0, cpu_s=30.0, cpu_budget_s=60.0) == pytest.approx(50 / 60)
    assert schedule_progress(10, 1000, 1.0, None, cpu_s=61.0, cpu_budget_s=60.0) == 1.0
