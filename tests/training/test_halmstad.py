"""Halmstad converter: the shared label reader, several boxes per frame, frame alignment (frame 1 =
the video's first frame), the four classes and the split by video."""

from pathlib import Path

import pytest

pytest.importorskip("torch")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from swarmtrack_train import halmstad  # noqa: E402
from swarmtrack_train.datasets import read_yolo_labels  # noqa: E402
from swarmtrack_train.halmstad import KNOWN_BAD_LABELS, convert_halmstad, convert_video, main, split_videos  # noqa: E402

WIDTH, HEIGHT = 64, 48
HALMSTAD = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "halmstad-drone"


def write_halmstad_video(folder, name, n_frames, rows, n_label_frames=None):
    """A tiny mp4 whose frame k (from 0) has grey level 20 * k, and its csv in the corrected format:
    ``rows`` maps a csv frame number (1 = first frame) to 'x,y,w,h' or a list of them (one row per
    object); other frames get one empty row. ``n_label_frames`` (default n_frames) csv frames."""
    writer = cv2.VideoWriter(str(folder / f"{name}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 10, (WIDTH, HEIGHT))
    for k in range(n_frames):
        writer.write(np.full((HEIGHT, WIDTH, 3), 20 * k, np.uint8))
    writer.release()
    lines = ["frame,x,y,w,h"]
    for frame in range(1, (n_frames if n_label_frames is None else n_label_frames) + 1):
        boxes = rows.get(frame, [])
        boxes = [boxes] if isinstance(boxes, str) else boxes
        lines += [f"{frame},{box}" for box in boxes] or [f"{frame},,,,"]
    (folder / f"{name}.csv").write_text("\n".join(lines) + "\n")


def _xywhn(x, y, w, h):
    return [(x + w / 2) / WIDTH, (y + h / 2) / HEIGHT, w / WIDTH, h / HEIGHT]


def _split_dirs(out):
    for split in ("train", "val", "val_birds", "val_airplanes", "val_helicopters"):
        for sub in ("images", "labels", "distractors"):
            (out / split / sub).mkdir(parents=True, exist_ok=True)
    return out / "train"


def test_the_converter_uses_the_shared_reader_only():
    """One Halmstad label reader in the project: swarmtrack_eval's; the old one is gone."""
    from swarmtrack_eval.halmstad import load_halmstad_labels

    assert halmstad.load_halmstad_labels is load_halmstad_labels
    assert not hasattr(halmstad, "read_halmstad_boxes")


def test_split_is_by_whole_video_and_holds_both_kinds():
    """No video on both sides; drones and birds on both sides; the seed fixes the split."""
    names = [f"V_DRONE_{i:03d}" for i in range(10)] + [f"V_BIRD_{i:03d}" for i in range(5)]
    train, val = split_videos(names, 0.2, seed=3)
    assert not set(train) & set(val)
    assert sorted(train + val) == sorted(names)
    for side in (train, val):
        assert any("DRONE" in n for n in side) and any("BIRD" in n for n in side)
    assert (train, val) == split_videos(names, 0.2, seed=3)
    assert val != split_videos(names, 0.2, seed=4)[1] or train != split_videos(names, 0.2, seed=4)[0]


def test_split_holds_every_kind_and_puts_flocks_on_both_sides():
    """Airplanes and helicopters are split like drones and birds; adding them leaves a seed's
    drone/bird split as it was (the shipped model's val videos stay val); at least two flock
    videos go to val while train keeps one, swapped for plain bird videos so the sizes stay."""
    drones_birds = [f"V_DRONE_{i:03d}" for i in range(10)] + [f"V_BIRD_{i:03d}" for i in range(10)]
    others = [f"V_AIRPLANE_{i:03d}" for i in range(5)] + [f"V_HELICOPTER_{i:03d}" for i in range(5)]
    old_train, old_val = split_videos(drones_birds, 0.2, seed=0)
    train, val = split_videos(drones_birds + others, 0.2, seed=0)
    assert [n for n in val if "AIRPLANE" not in n and "HELICOPTER" not in n] == old_val
    for kind in ("DRONE", "BIRD", "AIRPLANE", "HELICOPTER"):
        assert any(kind in n for n in train) and any(kind in n for n in val)
    flocks = {n for n in old_train if "BIRD" in n}  # every train bird a flock: none on val so far
    train_f, val_f = split_videos(drones_birds + others, 0.2, seed=0, flocks=flocks)
    assert sum(n in flocks for n in val_f) == 2 and any(n in flocks for n in train_f)
    assert len(val_f) == len(val) and sorted(train_f + val_f) == sorted(drones_birds + others)
    lone = {old_train[-1]} if "BIRD" in old_train[-1] else {next(n for n in old_train if "BIRD" in n)}
    assert sum(n in lone for n in split_videos(drones_birds, 0.2, seed=0, flocks=lone)[0]) == 1  # a lone flock stays in train


def test_video_kind_names_the_bad_video():
    assert halmstad.video_kind("V_HELICOPTER_012") == "HELICOPTER"
    with pytest.raises(ValueError, match="V_CAT_001"):
        halmstad.video_kind("V_CAT_001")


def test_four_classes_label_each_video_with_its_class(tmp_path):
    """By default every kind is a class of its own (drone 0, bird 1, airplane 2, helicopter 3),
    each val kind in its own folder; --classes drone makes the others distractors again."""
    src = tmp_path / "src"
    src.mkdir()
    for kind in ("DRONE", "BIRD", "AIRPLANE", "HELICOPTER"):
        for i in range(3):
            write_halmstad_video(src, f"V_{kind}_{i:03d}", 2, {1: ["0,0,8,8", "20,20,6,6"] if kind == "BIRD" else "2,4,6,8"})
    summary = convert_halmstad(src, tmp_path / "four", frame_step=1, val_fraction=0.4, seed=0)
    assert summary["classes"] == ["drone", "bird", "airplane", "helicopter"]
    for kind, class_id in halmstad.KINDS.items():
        val_split = halmstad.VAL_SPLITS[kind]
        assert summary["videos"][val_split] and all(kind in n for n in summary["videos"][val_split])
        video = summary["videos"][val_split][0]
        classes, _ = read_yolo_labels(tmp_path / "four" / val_split / "labels" / f"{video}_00001.txt")
        assert set(classes.tolist()) == {class_id}
    assert sum(c["distractors"] for c in summary["counts"].values()) == 0
    drone_only = convert_halmstad(src, tmp_path / "one", frame_step=1, val_fraction=0.4, seed=0, classes="drone")
    assert drone_only["classes"] == ["drone"]
    assert sum(c["distractors"] for c in drone_only["counts"].values()) == 3 * 2 + 3 + 3
    assert sum(c["boxes"] for c in drone_only["counts"].values()) == 3
    with pytest.raises(ValueError, match="classes"):
        convert_halmstad(src, tmp_path / "x", classes="two")


def test_convert_normalises_boxes_aligns_frames_and_keeps_videos_apart(tmp_path):
    """Label of csv frame n is in image <video>_n, which is the n-th decoded frame (frame 1 = the
    first: no offset); in drone-only mode bird boxes go to distractors only; every frame of a
    video lands in one split."""
    src, out = tmp_path / "src", tmp_path / "out"
    src.mkdir()
    for i in range(5):
        write_halmstad_video(src, f"V_DRONE_{i:03d}", 4, {1: "2,4,6,8", 3: "8,12,16,24"})
    for i in range(3):
        write_halmstad_video(src, f"V_BIRD_{i:03d}", 4, {1: "0,0,8,8"})
    summary = convert_halmstad(src, out, frame_step=1, val_fraction=0.4, seed=0, classes="drone")

    seen = {}
    for split in ("train", "val", "val_birds"):
        for image in (out / split / "images").glob("*.jpg"):
            video = image.stem.rsplit("_", 1)[0]
            assert seen.setdefault(video, split) == split
    assert len(seen) == 8
    assert set(summary["videos"]["val_birds"]) == {v for v, s in seen.items() if s == "val_birds"}
    assert summary["excluded"] == {}

    drone = summary["videos"]["train"][0] if "DRONE" in summary["videos"]["train"][0] else summary["videos"]["val"][0]
    split = seen[drone]
    labels = out / split / "labels"
    classes, boxes = read_yolo_labels(labels / f"{drone}_00001.txt")
    assert classes.tolist() == [0]
    np.testing.assert_allclose(boxes[0], _xywhn(2, 4, 6, 8), atol=1e-6)
    np.testing.assert_allclose(read_yolo_labels(labels / f"{drone}_00003.txt")[1], [_xywhn(8, 12, 16, 24)], atol=1e-6)
    assert read_yolo_labels(labels / f"{drone}_00002.txt")[1].shape == (0, 4)
    assert read_yolo_labels(labels / f"{drone}_00004.txt")[1].shape == (0, 4)
    # Image n is the n-th decoded frame: image 1 is grey 0, image 3 grey 40.
    images = out / split / "images"
    assert float(cv2.imread(str(images / f"{drone}_00001.jpg")).mean()) < 4
    assert abs(float(cv2.imread(str(images / f"{drone}_00003.jpg")).mean()) - 40) < 4
    assert len(list(images.glob(f"{drone}_*.jpg"))) == 4

    bird = next(v for v in seen if "BIRD" in v)
    bird_split = seen[bird]
    assert read_yolo_labels(out / bird_split / "labels" / f"{bird}_00001.txt")[1].shape == (0, 4)
    assert read_yolo_labels(out / bird_split / "distractors" / f"{bird}_00001.txt")[1].shape == (1, 4)
    assert read_yolo_labels(out / bird_split / "distractors" / f"{bird}_00002.txt")[1].shape == (0, 4)
    # 5 drone videos with 2 labelled frames each, 3 bird videos with 1 bird box each.
    assert sum(c["boxes"] for c in summary["counts"].values()) == 10
    assert sum(c["distractors"] for c in summary["counts"].values()) == 3


def test_two_drones_in_a_frame_give_two_label_rows(tmp_path):
    """A frame with two csv rows gets both boxes as labels, in csv order; one and none stay one and none."""
    write_halmstad_video(tmp_path, "V_DRONE_106", 3, {1: ["2,4,6,8", "30,20,10,12"], 2: "30,20,10,12"})
    split = _split_dirs(tmp_path / "out")
    assert convert_video(tmp_path / "V_DRONE_106.mp4", split, frame_step=1, class_id=0) == (3, 3, 0)
    classes, boxes = read_yolo_labels(split / "labels" / "V_DRONE_106_00001.txt")
    assert classes.tolist() == [0, 0]
    np.testing.assert_allclose(boxes, [_xywhn(2, 4, 6, 8), _xywhn(30, 20, 10, 12)], atol=1e-6)
    assert len((split / "labels" / "V_DRONE_106_00001.txt").read_text().splitlines()) == 2
    assert read_yolo_labels(split / "labels" / "V_DRONE_106_00002.txt")[1].shape == (1, 4)
    assert read_yolo_labels(split / "labels" / "V_DRONE_106_00003.txt")[1].shape == (0, 4)
    for k in (1, 2, 3):
        assert read_yolo_labels(split / "distractors" / f"V_DRONE_106_{k:05d}.txt")[1].shape == (0, 4)


def test_several_birds_in_a_frame_all_become_distractors(tmp_path):
    write_halmstad_video(tmp_path, "V_BIRD_001", 2, {2: ["0,0,8,8", "20,20,4,4", "40,10,6,6"]})
    split = _split_dirs(tmp_path / "out")
    assert convert_video(tmp_path / "V_BIRD_001.mp4", split, frame_step=1, class_id=None) == (2, 0, 3)
    assert read_yolo_labels(split / "labels" / "V_BIRD_001_00002.txt")[1].shape == (0, 4)
    np.testing.assert_allclose(
        read_yolo_labels(split / "distractors" / "V_BIRD_001_00002.txt")[1],
        [_xywhn(0, 0, 8, 8), _xywhn(20, 20, 4, 4), _xywhn(40, 10, 6, 6)], atol=1e-6,
    )


def test_frame_step_keeps_csv_frame_numbers(tmp_path):
    """Every 2nd frame: images 1, 3, 5 with the labels of csv frames 1, 3, 5."""
    write_halmstad_video(tmp_path, "V_DRONE_001", 5, {3: "8,12,16,24", 4: "1,1,2,2"})
    split = _split_dirs(tmp_path / "out")
    assert convert_video(tmp_path / "V_DRONE_001.mp4", split, frame_step=2, class_id=0) == (3, 1, 0)
    assert sorted(p.stem for p in (split / "images").glob("*.jpg")) == [f"V_DRONE_001_{k:05d}" for k in (1, 3, 5)]
    assert read_yolo_labels(split / "labels" / "V_DRONE_001_00003.txt")[1].shape == (1, 4)


@pytest.mark.parametrize("n_label_frames", [3, 5])
def test_a_csv_that_does_not_cover_the_video_is_refused(tmp_path, n_label_frames):
    """The corrected csv files cover exactly the video's frames; anything else is an error, not a shift."""
    write_halmstad_video(tmp_path, "V_DRONE_001", 4, {1: "8,12,16,24"}, n_label_frames=n_label_frames)
    split = _split_dirs(tmp_path / "out")
    with pytest.raises(ValueError, match="frames"):
        convert_video(tmp_path / "V_DRONE_001.mp4", split, frame_step=1, class_id=0)


def test_excluded_videos_are_dropped_after_the_split_and_listed(tmp_path):
    """A mislabelled video is written nowhere, the others keep the side they had, split.json says why."""
    src = tmp_path / "src"
    src.mkdir()
    for i in range(5):
        write_halmstad_video(src, f"V_DRONE_{i:03d}", 2, {1: "8,12,16,24"})
    write_halmstad_video(src, "V_BIRD_000", 2, {})
    write_halmstad_video(src, "V_BIRD_001", 2, {})
    full = convert_halmstad(src, tmp_path / "all", frame_step=1, val_fraction=0.4, seed=0, exclude={})
    dropped = full["videos"]["val"][0]
    cut = convert_halmstad(src, tmp_path / "cut", frame_step=1, val_fraction=0.4, seed=0, exclude={dropped: "bad boxes"})
    assert cut["excluded"] == {dropped: {"split": "val", "reason": "bad boxes"}}
    assert not list((tmp_path / "cut").rglob(f"{dropped}_*"))
    for split, names in full["videos"].items():
        assert cut["videos"][split] == [n for n in names if n != dropped]
    assert cut["counts"]["val"]["videos"] == full["counts"]["val"]["videos"] - 1


def test_the_two_drone_videos_are_converted_by_default(tmp_path):
    """V_DRONE_106-108 were excluded for faults of the old decoding; now they are converted like any
    other video, and the CLI has no --keep-bad-labels any more."""
    assert not set(KNOWN_BAD_LABELS) & {"V_DRONE_106", "V_DRONE_107", "V_DRONE_108"}
    src = tmp_path / "src"
    src.mkdir()
    for name in ("V_DRONE_001", "V_DRONE_002", "V_DRONE_106", "V_DRONE_107", "V_DRONE_108", "V_BIRD_001", "V_BIRD_002"):
        write_halmstad_video(src, name, 2, {1: ["8,12,16,24", "40,10,8,8"] if "10" in name else "8,12,16,24"})
    main(["--src", str(src), "--out", str(tmp_path / "out"), "--frame-step", "1", "--val-fraction", "0.4",
          "--classes", "drone"])
    written = {p.name.rsplit("_", 1)[0] for p in (tmp_path / "out").rglob("images/*.jpg")}
    assert {"V_DRONE_106", "V_DRONE_107", "V_DRONE_108"} <= written
    label = next((tmp_path / "out").rglob("labels/V_DRONE_107_00001.txt"))
    assert read_yolo_labels(label)[1].shape == (2, 4)
    with pytest.raises(SystemExit):
        main(["--src", str(src), "--out", str(tmp_path / "x"), "--keep-bad-labels", "V_DRONE_106"])


def test_the_real_two_drone_video_gives_two_labels_per_frame(tmp_path):
    """On the corrected V_DRONE_106 (two drones in every frame): every written frame has 2 label
    rows, none are distractors, and the labels line up with all 304 decoded frames."""
    video = HALMSTAD / "V_DRONE_106.mp4"
    if not video.is_file() or not video.with_suffix(".csv").is_file():
        pytest.skip(f"Halmstad data not found at {HALMSTAD} (../shared/data/halmstad-drone)")
    split = _split_dirs(tmp_path / "out")
    frames, n_boxes, n_distractors = convert_video(video, split, frame_step=50, class_id=0)
    assert frames == 7 and n_boxes == 14 and n_distractors == 0  # frames 1, 51, ..., 301 of 304
    for label in (split / "labels").glob("*.txt"):
        classes, boxes = read_yolo_labels(label)
        assert classes.tolist() == [0, 0]
        assert ((boxes[:, 2:] > 0) & (boxes[:, 2:] < 1)).all()
