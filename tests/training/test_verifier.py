"""The verifier's training: windows from a real proposer on a YOLO folder, a short training run,
the export beside the detector, and the detector service's backend running what was exported."""

import json

import pytest

torch = pytest.importorskip("torch")
ort = pytest.importorskip("onnxruntime")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from swarmtrack_detector.backends import OnnxConfig, create_backend  # noqa: E402
from swarmtrack_detector.testing import build_blob_detector, draw_squares, save_model  # noqa: E402
from swarmtrack_detector.verifier import box_size_features, crop_windows, to_verifier_input  # noqa: E402

from swarmtrack_train import verifier  # noqa: E402
from swarmtrack_train.datasets import write_yolo_labels  # noqa: E402


def test_video_names_group_halmstad_frames_by_video_and_synthetic_frames_by_scene(tmp_path):
    assert verifier.video_of(tmp_path / "train" / "images" / "V_DRONE_011_00031.jpg") == "V_DRONE_011"
    assert verifier.video_of(tmp_path / "close_train" / "images" / "s00012_f03_L.jpg") == "close_train/s00012"


def test_proposals_are_labelled_by_the_object_they_overlap():
    proposals = np.array([[0, 0, 10, 10], [0, 0, 10, 14], [50, 50, 60, 60], [100, 100, 110, 110]], np.float32)
    truth = np.array([[0, 0, 10, 10], [52, 52, 62, 62]], np.float32)
    labels = verifier.label_proposals(proposals, truth, np.array([2, 0]), np.zeros((0, 4), np.float32))
    # IoU 1 with an airplane; 0.71 with it; 0.47 with the drone; 0 with everything: background.
    assert labels.tolist() == [3, 3, 1, 0]
    distractor = np.array([[100, 100, 112, 112]], np.float32)
    assert verifier.label_proposals(proposals, truth, np.array([2, 0]), distractor)[3] == -1


def test_a_part_of_a_large_object_takes_its_class_where_asked():
    """A helicopter's skid (a box wholly inside the helicopter's, a ninth of its area, IoU 0.11) is
    left out by default, and labelled helicopter with part_cover; a box half outside stays out."""
    helicopter = np.array([[0, 0, 90, 90]], np.float32)
    proposals = np.array([[30, 60, 60, 90], [75, 75, 105, 105]], np.float32)
    none = np.zeros((0, 4), np.float32)
    assert verifier.label_proposals(proposals, helicopter, np.array([3]), none).tolist() == [-1, 0]
    assert verifier.label_proposals(proposals, helicopter, np.array([3]), none, part_cover=0.7).tolist() == [4, 0]


@pytest.fixture
def squares_folder(tmp_path):
    """Black squares labelled drones and blue ones labelled birds on a bright background."""
    rng = np.random.default_rng(0)
    folder = tmp_path / "data"
    (folder / "images").mkdir(parents=True)
    for i in range(6):
        boxes, blue = [], []
        for x in range(20, 300, 90):
            size = int(rng.integers(20, 36))
            boxes.append([x + 5, 40 + 10 * (i % 3), x + 5 + size, 40 + 10 * (i % 3) + size])
            blue.append(bool(rng.random() < 0.5))
        boxes = np.array(boxes)
        image = draw_squares((160, 320), boxes, np.array(blue))
        cv2.imwrite(str(folder / "images" / f"V_TEST_{i:03d}_00001.png"), image)
        xywhn = np.column_stack([(boxes[:, 0] + boxes[:, 2]) / 640, (boxes[:, 1] + boxes[:, 3]) / 320,
                                 (boxes[:, 2] - boxes[:, 0]) / 320, (boxes[:, 3] - boxes[:, 1]) / 160])
        write_yolo_labels(folder / "labels" / f"V_TEST_{i:03d}_00001.txt", np.array(blue, float), xywhn)
    manifest = {"class_names": ["drone", "bird"], "normalisation": {"scale": 1 / 255, "channel_order": "RGB"},
                "input_width": 320, "input_height": 160}
    save_model(build_blob_detector("yolov6", (160, 320)), tmp_path / "proposer.onnx", manifest)
    return folder


def test_crops_train_export_and_the_service_runs_the_verifier(tmp_path, squares_folder):
    crops = tmp_path / "crops.npz"
    verifier.main(["crops", "--proposer", str(tmp_path / "proposer.onnx"), "--data", str(squares_folder),
                   "--out", str(crops)])
    data = np.load(crops)
    assert data["windows"].shape[1:] == (verifier.CROP_PX, verifier.CROP_PX, 3)
    assert {1, 2} <= set(data["labels"].tolist())  # drones and birds, from proposals and jittered truth
    assert set(data["videos"].tolist()) == {f"V_TEST_{i:03d}" for i in range(6)}
    run = tmp_path / "run"
    verifier.main(["train", "--crops", str(crops), "--epochs", "2", "--batch", "16", "--held-out", "0.5",
                   "--threads", "1", "--out", str(run)])
    rows = [json.loads(line) for line in (run / "results.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1, 2] and all(np.isfinite(r["loss"]) for r in rows)

    other = tmp_path / "other"
    verifier.main(["train", "--crops", str(crops), "--epochs", "1", "--batch", "16", "--held-out", "0.5",
                   "--threads", "1", "--seed", "1", "--dropout", "0.3", "--strong-augment", "--out", str(other)])
    verifier.main(["export", "--weights", str(run / "last.pt"), str(other / "last.pt"),
                   "--detector", str(tmp_path / "proposer.onnx"), "--score-power", "0.5"])
    exported = tmp_path / "proposer_verifier.onnx"
    entry = json.loads((tmp_path / "proposer.json").read_text())["verifier"]
    assert entry["file"] == exported.name and entry["score_power"] == 0.5
    assert entry["class_names"] == ["background", "drone", "bird", "airplane", "helicopter"]

    # The exported graph gives, on the service's windows, torch's probabilities ...
    image = cv2.imread(str(next((squares_folder / "images").iterdir())))
    boxes = np.array([[25, 40, 50, 65], [115, 40, 140, 65]], np.float32)
    windows = crop_windows(image, boxes, entry["crop_px"], entry["context"], entry["min_window_px"])
    session = ort.InferenceSession(str(exported), providers=["CPUExecutionProvider"])
    (probabilities,) = session.run(None, {"windows": to_verifier_input(windows), "sizes": box_size_features(boxes)})
    # ... the mean of the two nets' probabilities.
    nets = [verifier.load_net(path / "last.pt")[0] for path in (run, other)]
    with torch.no_grad():
        each = [torch.softmax(net(torch.from_numpy(to_verifier_input(windows)),
                                  torch.from_numpy(box_size_features(boxes))), dim=1).numpy() for net in nets]
    assert not np.allclose(each[0], each[1], atol=1e-3)
    np.testing.assert_allclose(probabilities, (each[0] + each[1]) / 2, atol=1e-5)
    assert [net["epochs"] for net in entry["training"]["nets"]] == [2, 1]
    np.testing.assert_allclose(probabilities.sum(axis=1), 1.0, atol=1e-5)

    backend = create_backend(OnnxConfig(model_path=tmp_path / "proposer.onnx"))
    assert backend.verifier is not None and backend.verifier.path == exported
    dets = backend.detect(image)
    assert dets.shape[1] == 6 and np.all(np.diff(dets[:, 4]) <= 0)


def test_another_window_travels_from_the_crops_to_the_manifest_and_the_service(tmp_path, squares_folder):
    crops, run = tmp_path / "crops48.npz", tmp_path / "run48"
    verifier.main(["crops", "--proposer", str(tmp_path / "proposer.onnx"), "--data", str(squares_folder),
                   "--crop-px", "48", "--context", "4", "--out", str(crops)])
    assert np.load(crops)["windows"].shape[1:] == (48, 48, 3)
    verifier.main(["train", "--crops", str(crops), "--epochs", "1", "--batch", "16", "--held-out", "0.5",
                   "--threads", "1", "--out", str(run)])
    checkpoint = verifier.load_net(run / "last.pt")[1]
    assert (checkpoint["crop_px"], checkpoint["context"]) == (48, 4.0)

    # Nets of different sides are not averaged: their windows differ.
    small = tmp_path / "run32"
    verifier.main(["crops", "--proposer", str(tmp_path / "proposer.onnx"), "--data", str(squares_folder),
                   "--out", str(tmp_path / "crops32.npz")])
    verifier.main(["train", "--crops", str(tmp_path / "crops32.npz"), "--epochs", "1", "--batch", "16",
                   "--held-out", "0.5", "--threads", "1", "--out", str(small)])
    with pytest.raises(SystemExit, match="different windows"):
        verifier.main(["export", "--weights", str(run / "last.pt"), str(small / "last.pt"),
                       "--out", str(tmp_path / "mixed.onnx")])

    verifier.main(["export", "--weights", str(run / "last.pt"), "--detector", str(tmp_path / "proposer.onnx")])
    exported = tmp_path / "proposer_verifier.onnx"
    entry = json.loads((tmp_path / "proposer.json").read_text())["verifier"]
    assert (entry["crop_px"], entry["context"]) == (48, 4.0)
    assert verifier.window_of(exported) == (48, 4.0)  # what tune reads back from the file
    backend = create_backend(OnnxConfig(model_path=tmp_path / "proposer.onnx"))
    image = cv2.imread(str(next((squares_folder / "images").iterdir())))
    assert backend.verifier is not None and backend.detect(image).shape[1] == 6
