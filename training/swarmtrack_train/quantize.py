"""Static int8 quantization of the shipped detector for CPUs (ONNX Runtime's quantization tools).

The float model stays the model for GPUs; this writes a second model beside it,
``drone_yolo6s_int8.onnx``, and its manifest (the float manifest's feeding, training and
architecture fields, with its own file, sha256 and a ``quantization`` record). Its metrics and
score threshold are then measured on their own by ``python -m swarmtrack_train.score --model
<int8 model> --update-manifest`` (the service path), never copied from the float model.

- Format: QDQ, weights int8 per output channel, activations uint8 per tensor (the u8 x s8 pair
  that x86 VNNI kernels run), ranges from MinMax calibration. Of the variants tried (fewer
  frames; the box head also kept in float) this one scored best on the calibration half of the
  scorer's split; the histogram calibrators (percentile, entropy) hold every activation of every
  frame and ran out of this machine's 24 GiB.
- Calibration frames: simulator frames of several scenarios (counts, backgrounds, distances) and
  frames of Halmstad videos on the *training* side of the float model's split only, so no video
  the metrics are scored on shapes the ranges.
- Kept in float: the stem convolution (3 input channels: too few for the int8 kernels, it ran
  slower quantized than in float and quantizing the 800 x 800 input costs more again) and
  whatever follows the last convolution (box decoding: softplus, scaling, concatenation), whose
  pixel-valued outputs uint8 cannot hold to sub-pixel precision.

CLI (training venv): ``python -m swarmtrack_train.quantize`` (defaults: the shipped float model
in, ``drone_yolo6s_int8.onnx`` beside it out).
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import json
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[2]
MODELS = REPO_ROOT / "services" / "detector" / "swarmtrack_detector" / "models"
FLOAT_MODEL = MODELS / "drone_yolo6s.onnx"
HALMSTAD = REPO_ROOT.parent / "shared" / "data" / "halmstad-drone"
SCENARIOS = REPO_ROOT / "services" / "camera" / "swarmtrack_camera" / "scenarios"
# Counts, a ground background with buildings, crisscrossing close passes, a top-down view.
CALIBRATION_SCENARIOS = ("paper_10", "paper_30", "randomised_buildings_20", "crisscross_10", "topdown_10")
STEM_NODES = ("/model/stem/stem.0/Conv",)


def simulator_frames(scenarios: tuple[str, ...], frames_each: int, step: int) -> Iterator[np.ndarray]:
    """Left images (800, 800, 3) uint8 BGR, every ``step``-th frame of each scenario."""
    from swarmtrack_camera.sim.scenario import load_scenario
    from swarmtrack_camera.sim.simulator import Simulator

    for name in scenarios:
        scenario = load_scenario(SCENARIOS / f"{name}.yaml")
        sim = Simulator(scenario, scenario.build_rig())
        for k in range(frames_each * step):
            frame = sim.step()
            if k % step == 0:
                yield frame.left


def training_side_videos(src: Path) -> list[Path]:
    """Halmstad videos on the training side of the converter's split (none that ``score`` scores:
    its videos are the val side of the same split, every kind)."""
    from .score import validation_videos

    held_out = {name for names in validation_videos(src).values() for name in names}
    return sorted(p for p in src.glob("V_*.mp4") if p.stem not in held_out)


def video_frames(videos: list[Path], frames_each: int) -> Iterator[np.ndarray]:
    """``frames_each`` frames spread evenly over each video, native resolution BGR."""
    for video in videos:
        capture = cv2.VideoCapture(str(video))
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        for index in np.linspace(0, count - 1, frames_each + 2)[1:-1].astype(int):
            capture.set(cv2.CAP_PROP_POS_FRAMES, int(index))
            ok, image = capture.read()
            if ok:
                yield image
        capture.release()


def decode_nodes(model) -> list[str]:
    """Names of the nodes after the graph's last convolution (the box decoding)."""
    nodes = list(model.graph.node)
    last_conv = max(i for i, n in enumerate(nodes) if n.op_type == "Conv")
    # Only nodes that depend on no later convolution: the heads' tails, in graph order.
    return [n.name for n in nodes[last_conv + 1 :]]


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def quantize(float_model: Path, out: Path, images: list[np.ndarray], keep_float: tuple[str, ...] = ()) -> dict:
    """Write the int8 model to ``out``; returns the facts its manifest records."""
    import onnx
    import onnxruntime
    from onnxruntime.quantization import CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process
    from swarmtrack_detector.yolo import ModelManifest, preprocess

    manifest = ModelManifest.load(float_model.with_suffix(".json"))

    class Frames(CalibrationDataReader):
        """The detector's own preprocessing (native size, padded), one frame per batch."""

        def __init__(self) -> None:
            self._images = iter(images)

        def get_next(self) -> dict | None:
            image = next(self._images, None)
            if image is None:
                return None
            batch, _ = preprocess([image], None, manifest.normalisation, manifest.pad_value, manifest.size_multiple)
            return {"images": batch}

    excluded = list(STEM_NODES) + list(keep_float) + decode_nodes(onnx.load(str(float_model)))
    with tempfile.TemporaryDirectory() as tmp:
        prepared = Path(tmp) / "prepared.onnx"
        # Symbolic shape inference needs sympy and adds nothing for a graph of static ranks.
        quant_pre_process(str(float_model), str(prepared), skip_symbolic_shape=True)
        quantize_static(
            str(prepared), str(out), Frames(), quant_format=QuantFormat.QDQ, per_channel=True,
            activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
            calibrate_method=CalibrationMethod.MinMax, nodes_to_exclude=excluded,
        )
    return {
        "tool": f"onnxruntime.quantization.quantize_static (onnxruntime {onnxruntime.__version__})",
        "format": "QDQ; weights int8 per output channel, activations uint8 per tensor; MinMax calibration",
        "kept_float": excluded,
        "source_model": {"file": float_model.name, "sha256": sha256(float_model)},
    }


def write_manifest(float_model: Path, out: Path, facts: dict, calibration: dict) -> Path:
    """The float manifest's feeding / architecture / training fields, with this model's identity;
    metrics, threshold and speed are left for the scorer and the benchmark to measure."""
    manifest = json.loads(float_model.with_suffix(".json").read_text())
    for measured in ("metrics", "metrics_source", "score_threshold", "score_threshold_rule", "speed_onnxruntime_cpu"):
        manifest.pop(measured, None)
    manifest.update({
        "name": out.stem,
        "file": out.name,
        "sha256": sha256(out),
        "format": "onnx (opset 13), int8 QDQ",
        "precision": "int8",
        "quantization": facts | {"calibration": calibration,
                                 "date": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")},
    })
    path = out.with_suffix(".json")
    path.write_text(json.dumps(manifest, indent=1) + "\n")
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=FLOAT_MODEL, help="the float model (its manifest beside it)")
    parser.add_argument("--out", type=Path, default=None, help="default: <model>_int8.onnx beside it")
    parser.add_argument("--src", type=Path, default=HALMSTAD, help="Halmstad videos (training side used)")
    parser.add_argument("--videos", type=int, default=80, help="training-side videos sampled (seeded)")
    parser.add_argument("--frames-per-video", type=int, default=4)
    parser.add_argument("--sim-frames", type=int, default=12, help="frames per simulator scenario")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--keep-float", nargs="*", default=[], metavar="NODE", help="more nodes to leave in float")
    args = parser.parse_args(argv)
    out = args.out or args.model.with_name(f"{args.model.stem}_int8.onnx")
    started = time.perf_counter()

    candidates = training_side_videos(args.src)
    rng = np.random.default_rng(args.seed)
    videos = sorted(rng.choice(candidates, min(args.videos, len(candidates)), replace=False), key=lambda p: p.name)
    images = list(simulator_frames(CALIBRATION_SCENARIOS, args.sim_frames, step=5))
    n_sim = len(images)
    images += list(video_frames(videos, args.frames_per_video))
    calibration = {
        "simulator": {"scenarios": list(CALIBRATION_SCENARIOS), "frames": n_sim, "every_nth_frame": 5},
        "halmstad": {"videos": [p.stem for p in videos], "frames": len(images) - n_sim,
                     "rule": f"{args.videos} training-side videos drawn with seed {args.seed}, "
                             f"{args.frames_per_video} frames each, spread evenly"},
        "command": "python -m swarmtrack_train.quantize " + " ".join(argv if argv is not None else sys.argv[1:]),
    }
    facts = quantize(args.model, out, images, tuple(args.keep_float))
    manifest_path = write_manifest(args.model, out, facts, calibration)
    print(f"wrote {out} ({out.stat().st_size / 1e3:.0f} kB) and {manifest_path} from {len(images)} calibration "
          f"frames in {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
