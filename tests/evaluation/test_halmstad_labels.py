"""The monocular VideoSource and the one Halmstad label reader, on written files and on the real
corrected Halmstad CSVs (one row per object, frame 1 = the video's first frame)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from swarmtrack_camera.sources import SourceOpenError
from swarmtrack_eval.halmstad import LabelFileError, load_halmstad_labels
from swarmtrack_eval.mono_video import VideoSource

REPO_ROOT = Path(__file__).resolve().parents[2]
HALMSTAD = REPO_ROOT.parent / "shared" / "data" / "halmstad-drone"


def _need_halmstad(name: str) -> Path:
    path = HALMSTAD / name
    if not path.is_file():
        pytest.skip(f"Halmstad data not found at {HALMSTAD} (../shared/data/halmstad-drone)")
    return path


def test_mono_video_source(tmp_path):
    """VideoSource yields each frame once with its index and media time, and refuses a missing file."""
    path = tmp_path / "m.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (64, 48))
    for level in range(5):
        writer.write(np.full((48, 64, 3), 40 * level, np.uint8))
    writer.release()
    with VideoSource(path) as video:
        assert video.fps == pytest.approx(25) and video.size == (64, 48)
        frames = list(video)
    assert [f.index for f in frames] == list(range(5))
    assert [int(round(f.image.mean() / 40)) for f in frames] == list(range(5))
    assert frames[2].t_s == pytest.approx(2 / 25)
    with pytest.raises(SourceOpenError, match="not found"):
        VideoSource(tmp_path / "none.mp4")


def test_label_parsing(tmp_path):
    """Frames count from 1 in the file and from 0 in the list; an empty row is a frame without
    objects; several rows of one frame are several boxes; boxes become corners."""
    path = tmp_path / "V.csv"
    path.write_text("frame,x,y,w,h\n1,,,,\n2,10.5,20,30,40\n2,1,2,3,4\n3,5,5,1,1\n")
    labels = load_halmstad_labels(path)
    assert len(labels) == 3
    assert labels[0].shape == (0, 4)
    np.testing.assert_allclose(labels[1], [[10.5, 20.0, 40.5, 60.0], [1.0, 2.0, 4.0, 6.0]])
    np.testing.assert_allclose(labels[2], [[5.0, 5.0, 6.0, 6.0]])


@pytest.mark.parametrize(
    "body, message",
    [
        ("1,1,2,,\n", "incomplete box"),
        ("1,,,,\n1,,,,\n", "empty row"),
        ("1,1,1,2,2\n1,,,,\n", "empty row"),
        ("1,,,,\n1,1,1,2,2\n", "marked empty"),
        ("1,,,,\n3,,,,\n", "frame 3 follows frame 1"),
        ("2,,,,\n", "frame 2 follows frame 0"),
        ("1,1,1,0,2\n", "size"),
        ("x,,,,\n", "bad frame number"),
        ("1,,,\n", "expected 5 fields"),
    ],
)
def test_label_errors_name_the_line(tmp_path, body, message):
    path = tmp_path / "V.csv"
    path.write_text("frame,x,y,w,h\n" + body)
    with pytest.raises(LabelFileError, match=message):
        load_halmstad_labels(path)


def test_label_header_and_missing_file(tmp_path):
    path = tmp_path / "V.csv"
    path.write_text("frame,x,y,width,height\n1,,,,\n")
    with pytest.raises(LabelFileError, match="expected header"):
        load_halmstad_labels(path)
    with pytest.raises(LabelFileError, match="not found"):
        load_halmstad_labels(tmp_path / "none.csv")


def test_real_video_has_one_label_entry_per_frame():
    """A real Halmstad drone video has exactly as many label entries as frames, and every
    labelled box lies inside the 640x512 frame."""
    video_path = _need_halmstad("V_DRONE_001.mp4")
    labels = load_halmstad_labels(video_path.with_suffix(".csv"))
    shapes, count = set(), 0
    with VideoSource(video_path) as video:
        width, height = video.size
        for frame in video:
            shapes.add(frame.image.shape)
            count += 1
    assert shapes == {(height, width, 3)} and (width, height) == (640, 512)
    assert len(labels) == count
    boxes = np.concatenate(labels)
    assert len(boxes) > count // 2
    assert np.all((0 <= boxes[:, 0]) & (boxes[:, 0] < boxes[:, 2]) & (boxes[:, 2] <= width))
    assert np.all((0 <= boxes[:, 1]) & (boxes[:, 1] < boxes[:, 3]) & (boxes[:, 3] <= height))


def test_two_drone_video_has_frames_with_two_boxes():
    """V_DRONE_106 holds two drones in most frames (the old decoding wrote those frames empty)."""
    labels = load_halmstad_labels(_need_halmstad("V_DRONE_106.csv"))
    counts = np.array([len(boxes) for boxes in labels])
    assert np.mean(counts == 2) > 0.5
    assert counts.max() == 2
