"""Halmstad converter: csv parsing, box normalisation, frame alignment and the split by video."""

import pytest

pytest.importorskip("torch")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from swarmtrack_train.datasets import read_yolo_labels  # noqa: E402
from swarmtrack_train.halmstad import convert_halmstad, read_halmstad_boxes, split_videos  # noqa: E402

WIDTH, HEIGHT = 64, 48


def _write_video(folder, name, n_frames, rows):
    """A tiny mp4 whose frame k has grey level 20 * k, and its csv (rows: frame -> 'x,y,w,h' or '')."""
    writer = cv2.VideoWriter(str(folder / f"{name}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 10, (WIDTH, HEIGHT))
    for k in range(n_frames):
        writer.write(np.full((HEIGHT, WIDTH, 3), 20 * k, np.uint8))
    writer.release()
    lines = ["frame,x,y,w,h"] + [f"{f},{rows.get(f, ',,,')}" for f in range(1, n_frames + 2)]  # one extra row
    (folder / f"{name}.csv").write_text("\n".join(lines) + "\n")


def test_csv_rows_become_corner_boxes_and_empty_rows_mean_no_target(tmp_path):
    """x, y is the top-left corner, frames count from 1, empty fields are skipped."""
    path = tmp_path / "V_DRONE_001.csv"
    path.write_text("frame,x,y,w,h\n1,,,,\n2,10.5,20,30,40\n3,1,2,3,4\n")
    boxes = read_halmstad_boxes(path)
    assert sorted(boxes) == [2, 3]
    np.testing.assert_allclose(boxes[2], [10.5, 20, 40.5, 60])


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


def test_convert_normalises_boxes_aligns_frames_and_keeps_videos_apart(tmp_path):
    """Label of frame 2 is the csv row of frame 2 in YOLO xywhn; bird boxes go to distractors only;
    every frame of a video lands in the same split."""
    src, out = tmp_path / "src", tmp_path / "out"
    src.mkdir()
    for i in range(5):
        _write_video(src, f"V_DRONE_{i:03d}", 4, {2: "8,12,16,24"})
    for i in range(3):
        _write_video(src, f"V_BIRD_{i:03d}", 4, {1: "0,0,8,8"})
    summary = convert_halmstad(src, out, frame_step=1, val_fraction=0.4, seed=0)

    seen = {}
    for split in ("train", "val", "val_birds"):
        for image in (out / split / "images").glob("*.jpg"):
            video = image.stem.rsplit("_", 1)[0]
            assert seen.setdefault(video, split) == split
    assert len(seen) == 8
    assert set(summary["videos"]["val_birds"]) == {v for v, s in seen.items() if s == "val_birds"}

    drone = summary["videos"]["train"][0] if "DRONE" in summary["videos"]["train"][0] else summary["videos"]["val"][0]
    split = seen[drone]
    classes, boxes = read_yolo_labels(out / split / "labels" / f"{drone}_00002.txt")
    assert classes.tolist() == [0]
    np.testing.assert_allclose(boxes[0], [(8 + 8) / WIDTH, (12 + 12) / HEIGHT, 16 / WIDTH, 24 / HEIGHT], atol=1e-6)
    assert read_yolo_labels(out / split / "labels" / f"{drone}_00001.txt")[1].shape == (0, 4)
    # Frame numbers follow decoding order: frame 3 is the third frame (grey 40).
    assert abs(float(cv2.imread(str(out / split / "images" / f"{drone}_00003.jpg")).mean()) - 40) < 4
    assert len(list((out / split / "images").glob(f"{drone}_*.jpg"))) == 4  # the extra csv row is ignored

    bird = next(v for v in seen if "BIRD" in v)
    bird_split = seen[bird]
    assert read_yolo_labels(out / bird_split / "labels" / f"{bird}_00001.txt")[1].shape == (0, 4)
    assert read_yolo_labels(out / bird_split / "distractors" / f"{bird}_00001.txt")[1].shape == (1, 4)


def test_excluded_videos_are_dropped_after_the_split_and_listed(tmp_path):
    """A mislabelled video is written nowhere, the others keep the side they had, split.json says why."""
    src = tmp_path / "src"
    src.mkdir()
    for i in range(5):
        _write_video(src, f"V_DRONE_{i:03d}", 2, {1: "8,12,16,24"})
    _write_video(src, "V_BIRD_000", 2, {})
    _write_video(src, "V_BIRD_001", 2, {})
    full = convert_halmstad(src, tmp_path / "all", frame_step=1, val_fraction=0.4, seed=0, exclude={})
    dropped = full["videos"]["val"][0]
    cut = convert_halmstad(src, tmp_path / "cut", frame_step=1, val_fraction=0.4, seed=0, exclude={dropped: "bad boxes"})
    assert cut["excluded"] == {dropped: {"split": "val", "reason": "bad boxes"}}
    assert not list((tmp_path / "cut").rglob(f"{dropped}_*"))
    for split, names in full["videos"].items():
        assert cut["videos"][split] == [n for n in names if n != dropped]
    assert cut["counts"]["val"]["videos"] == full["counts"]["val"]["videos"] - 1


def test_the_known_mislabelled_videos_are_excluded_unless_kept(tmp_path):
    """V_DRONE_106-108 (flyers in view, never or hardly labelled) are left out by default; the CLI
    keeps the ones named in --keep-bad-labels and refuses names it does not know."""
    from swarmtrack_train.halmstad import main

    src = tmp_path / "src"
    src.mkdir()
    for name in ("V_DRONE_001", "V_DRONE_002", "V_DRONE_106", "V_DRONE_107", "V_DRONE_108", "V_BIRD_001", "V_BIRD_002"):
        _write_video(src, name, 2, {1: "8,12,16,24"})
    summary = convert_halmstad(src, tmp_path / "out", frame_step=1, val_fraction=0.4, seed=0)
    assert sorted(summary["excluded"]) == ["V_DRONE_106", "V_DRONE_107", "V_DRONE_108"]
    assert not list((tmp_path / "out").rglob("V_DRONE_10[678]_*"))

    main(["--src", str(src), "--out", str(tmp_path / "kept"), "--frame-step", "1", "--keep-bad-labels", "V_DRONE_106"])
    written = {p.name.rsplit("_", 1)[0] for p in (tmp_path / "kept").rglob("images/*.jpg")}
    assert "V_DRONE_106" in written and not written & {"V_DRONE_107", "V_DRONE_108"}
    with pytest.raises(SystemExit):
        main(["--src", str(src), "--out", str(tmp_path / "x"), "--keep-bad-labels", "V_DRONE_001"])
