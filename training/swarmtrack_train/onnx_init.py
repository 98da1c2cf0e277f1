"""Start training from an exported ONNX file: its folded weights loaded into the training model.

The export folds every RepVGG block and BatchNorm into plain 3x3 / 1x1 convolutions with a bias,
so the training-time branches cannot be recovered. They need not be: a RepVGG block whose 3x3
branch holds the folded kernel (its BatchNorm an identity plus the bias) and whose 1x1 and
identity branches have BatchNorm scale and shift 0 computes exactly the folded function, and so
does a ConvBNReLU whose BatchNorm is the identity plus the bias. The zero branches still learn:
their BatchNorm scale gets a gradient (the normalised input is not zero), the 1x1 kernel keeps its
random initialisation for that.

:func:`calibrate_batchnorm` then sets every BatchNorm's running statistics to those its input has on
real training crops and rescales its scale and shift so the eval-mode function stays exactly the
same. Without it, the first training steps (BatchNorm on batch statistics) would compute something
far from the loaded model, because the loaded running statistics (0 and 1) are not its inputs'.

Verified against onnxruntime by :func:`max_difference_to_onnx` (train.py refuses to start on a
mismatch) and in tests/training/test_onnx_init.py.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .model import ConvBNReLU, DetectorConfig, DroneYolo, ExportModel, RepConv


def conv_execution_order(config: DetectorConfig) -> list[str]:
    """Dotted names of the Conv2d modules of the folded model in the order a forward pass runs
    them, which is the order of the exported graph's Conv nodes (the exporter traces it)."""
    folded = DroneYolo(config).eval().reparameterize()
    order: list[str] = []
    hooks = [module.register_forward_pre_hook(lambda _m, _x, name=name: order.append(name))
             for name, module in folded.named_modules() if isinstance(module, nn.Conv2d)]
    with torch.no_grad():
        folded(torch.zeros(1, 3, 32, 32))
    for hook in hooks:
        hook.remove()
    return order


def onnx_conv_weights(path: str | Path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(node name, kernel, bias) of every Conv node of the graph, in graph order."""
    import onnx
    from onnx import numpy_helper

    graph = onnx.load(str(path)).graph
    initializers = {i.name: numpy_helper.to_array(i) for i in graph.initializer}
    convs = []
    for node in graph.node:
        if node.op_type != "Conv":
            continue
        if len(node.input) != 3 or node.input[1] not in initializers or node.input[2] not in initializers:
            raise ValueError(f"{node.name}: expected a Conv with constant kernel and bias")
        convs.append((node.name, initializers[node.input[1]], initializers[node.input[2]]))
    return convs


def _identity_batchnorm(bn: nn.BatchNorm2d, bias: torch.Tensor) -> None:
    """BatchNorm (eval) -> x + bias: mean 0, var 1, scale sqrt(1 + eps)."""
    bn.running_mean.zero_()
    bn.running_var.fill_(1.0)
    bn.weight.fill_(float(np.sqrt(1.0 + bn.eps)))
    bn.bias.copy_(bias)


def _zero_batchnorm(bn: nn.BatchNorm2d) -> None:
    bn.running_mean.zero_()
    bn.running_var.fill_(1.0)
    bn.weight.zero_()
    bn.bias.zero_()


@torch.no_grad()
def load_onnx_weights(path: str | Path, config: DetectorConfig | None = None) -> DroneYolo:
    """-> an unfolded :class:`DroneYolo` (eval mode) computing what the ONNX file computes.
    ``config`` defaults to the architecture in the manifest beside the file."""
    if config is None:
        manifest = json.loads(Path(path).with_suffix(".json").read_text())
        config = DetectorConfig(**manifest["architecture"]["config"])
    model = DroneYolo(config).eval()
    names = conv_execution_order(config)
    convs = onnx_conv_weights(path)
    if len(names) != len(convs):
        raise ValueError(f"{path} has {len(convs)} Conv nodes, the model {len(names)}")
    modules = dict(model.named_modules())
    for name, (node_name, kernel, bias) in zip(names, convs):
        # The exporter names nodes by module scope: '.../stage4.0/fused/Conv', '.../reduce/reduce.0/Conv'.
        if not node_name.endswith("/Conv") or not name.endswith(node_name.split("/")[-2]):
            raise ValueError(f"graph order differs from the model's: {node_name} where {name} runs")
        kernel_t, bias_t = torch.from_numpy(kernel.copy()), torch.from_numpy(bias.copy())
        if name.endswith(".fused"):  # a RepVGG block: 3x3 branch = the folded conv
            block = modules[name.removesuffix(".fused")]
            assert isinstance(block, RepConv)
            block.conv3.weight.copy_(kernel_t)
            _identity_batchnorm(block.bn3, bias_t)
            _zero_batchnorm(block.bn1)
            if block.bn_identity is not None:
                _zero_batchnorm(block.bn_identity)
            continue
        parent_name, _, index = name.rpartition(".")
        parent = modules.get(parent_name)
        if isinstance(parent, ConvBNReLU) and index == "0":
            conv, bn = parent[0], parent[1]
            conv.weight.copy_(kernel_t)
            _identity_batchnorm(bn, bias_t)
        else:  # a plain prediction conv with its own bias
            conv = modules[name]
            conv.weight.copy_(kernel_t)
            conv.bias.copy_(bias_t)
    return model


@torch.no_grad()
def calibrate_batchnorm(model: DroneYolo, batches: Iterable[torch.Tensor]) -> int:
    """Running statistics := each BatchNorm's input mean / variance over ``batches`` (eval-mode
    forward), scale and shift adjusted so the eval-mode function is unchanged; -> images seen.

    A BatchNorm computes a * x + c in eval mode (a = weight / sqrt(var + eps), c = bias - mean * a);
    with the measured mean m and variance v the same a and c come from weight = a * sqrt(v + eps)
    and bias = c + m * a. In training mode it then normalises by batch statistics close to m and v,
    so the first steps start from (nearly) the loaded function."""
    was_training = model.training
    model.eval()
    sums: dict[nn.BatchNorm2d, list] = {}

    def record(bn, inputs):
        x = inputs[0].double()
        entry = sums.setdefault(bn, [0, 0.0, 0.0])
        entry[0] += x.shape[0] * x.shape[2] * x.shape[3]
        entry[1] = entry[1] + x.sum(dim=(0, 2, 3))
        entry[2] = entry[2] + (x * x).sum(dim=(0, 2, 3))

    hooks = [m.register_forward_pre_hook(record) for m in model.modules() if isinstance(m, nn.BatchNorm2d)]
    images = 0
    try:
        for batch in batches:
            model(batch)
            images += batch.shape[0]
    finally:
        for hook in hooks:
            hook.remove()
    for bn, (count, total, total_sq) in sums.items():
        mean = total / count
        var = (total_sq / count - mean * mean).clamp_min(0.0)
        a = bn.weight.double() / (bn.running_var.double() + bn.eps).sqrt()
        c = bn.bias.double() - bn.running_mean.double() * a
        bn.running_mean.copy_(mean)
        bn.running_var.copy_(var)
        bn.weight.copy_(a * (var + bn.eps).sqrt())
        bn.bias.copy_(c + mean * a)
    model.train(was_training)
    return images


def max_difference_to_onnx(model: DroneYolo, path: str | Path, images: np.ndarray) -> float:
    """max |ExportModel(model) - onnxruntime(path)| on ``images`` (B, 3, H, W) float32 RGB 0..1."""
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    reference = session.run(None, {session.get_inputs()[0].name: images})[0]
    was_training = model.training
    with torch.no_grad():
        ours = ExportModel(model.eval())(torch.from_numpy(images)).numpy()
    model.train(was_training)
    return float(np.abs(ours - reference).max())
