"""Frame-pair sources: videos, side-by-side video, image folders, live cameras; pairing, errors,
pacing, reconnection.

Clips are written to tmp_path with cv2.VideoWriter (MJPG .avi). Each frame is a flat grey whose
level encodes its index (MJPG keeps a flat level within a few units).
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from swarmtrack_camera.rectify import Rectifier
from swarmtrack_camera.sources import (
    BackoffPolicy,
    FramePair,
    FrameSizeError,
    ImageFolderSource,
    ImageFoldersConfig,
    LiveStereoConfig,
    LiveStereoSource,
    SideBySideVideoConfig,
    SourceError,
    SourceOpenError,
    TimestampPairer,
    VideoPairConfig,
    open_source,
    parse_source_config,
    retry_with_backoff,
    split_side_by_side,
)

REPO_ROOT = Path(__file__).resolve().parents[2]
HALMSTAD = REPO_ROOT.parent / "shared" / "data" / "halmstad-drone"
LEVEL_STEP = 20  # grey level per frame index; left frames at 20 i, right frames at 20 i + 10


def write_video(path: Path, levels: list[int], fps: float, size=(64, 48)) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert writer.isOpened()
    for level in levels:
        writer.write(np.full((size[1], size[0], 3), level, np.uint8))
    writer.release()
    return path


def level_index(image: np.ndarray, offset: int = 0) -> int:
    return int(round((float(image.mean()) - offset) / LEVEL_STEP))


@pytest.fixture
def video_pair(tmp_path) -> tuple[Path, Path]:
    left = write_video(tmp_path / "left.avi", [LEVEL_STEP * i for i in range(8)], fps=20)
    right = write_video(tmp_path / "right.avi", [LEVEL_STEP * i + 10 for i in range(8)], fps=20)
    return left, right


# ---- video pair -------------------------------------------------------------------------
def test_video_pair_by_index(video_pair):
    """Two videos pair frame i with frame i; seq counts up; t_capture_s is the media time."""
    left, right = video_pair
    with open_source({"type": "video_pair", "left": str(left), "right": str(right)}) as source:
        pairs = list(source)
    assert [p.seq for p in pairs] == list(range(8))
    for i, pair in enumerate(pairs):
        assert isinstance(pair, FramePair)
        assert pair.left.dtype == np.uint8 and pair.left.shape == (48, 64, 3)
        assert level_index(pair.left) == i and level_index(pair.right, 10) == i
        assert pair.t_capture_s == pytest.approx(i / 20)


def test_video_pair_by_timestamp_drops_unmatched(tmp_path):
    """Timestamp pairing of a 20 fps left and a 10 fps right video pairs each right frame with
    the left frame at the same time and drops the left frames in between."""
    left = write_video(tmp_path / "l.avi", [LEVEL_STEP * i for i in range(8)], fps=20)
    right = write_video(tmp_path / "r.avi", [LEVEL_STEP * 2 * i + 10 for i in range(4)], fps=10)
    config = VideoPairConfig(left=left, right=right, pairing="timestamp", tolerance_s=0.01)
    with open_source(config) as source:
        pairs = list(source)
        dropped = source.pairer.dropped_left
    assert [level_index(p.left) for p in pairs] == [0, 2, 4, 6]
    assert [level_index(p.right, 10) for p in pairs] == [0, 2, 4, 6]
    assert dropped == 3


def test_video_pair_size_mismatch(tmp_path):
    """Left and right videos of different sizes are refused with FrameSizeError naming both."""
    left = write_video(tmp_path / "l.avi", [0, 20], fps=20, size=(64, 48))
    right = write_video(tmp_path / "r.avi", [0, 20], fps=20, size=(80, 48))
    with pytest.raises(FrameSizeError, match="64x48.*80x48"):
        open_source(VideoPairConfig(left=left, right=right))


def test_missing_and_unreadable_files(tmp_path, video_pair):
    """A missing video and a file that is no video are SourceOpenErrors that name the path."""
    left, _ = video_pair
    with pytest.raises(SourceOpenError, match="video file not found: .*nope.avi"):
        open_source(VideoPairConfig(left=left, right=tmp_path / "nope.avi"))
    junk = tmp_path / "junk.avi"
    junk.write_text("not a video")
    with pytest.raises(SourceOpenError, match="cannot open video .*junk.avi"):
        open_source(VideoPairConfig(left=junk, right=left))
    with pytest.raises(SourceOpenError, match="image folder not found"):
        open_source(ImageFoldersConfig(left_dir=tmp_path / "none", right_dir=tmp_path))


# ---- side by side -----------------------------------------------------------------------
def test_side_by_side_split(tmp_path):
    """Each frame is split into its left and right halves."""
    path = tmp_path / "sbs.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20, (128, 48))
    for i in range(4):
        frame = np.zeros((48, 128, 3), np.uint8)
        frame[:, :64] = LEVEL_STEP * i
        frame[:, 64:] = LEVEL_STEP * i + 10
        writer.write(frame)
    writer.release()
    with open_source(SideBySideVideoConfig(path=path)) as source:
        pairs = list(source)
    assert len(pairs) == 4
    for i, pair in enumerate(pairs):
        assert pair.left.shape == pair.right.shape == (48, 64, 3)
        # Stay off the seam, where MJPG blurs the two halves together.
        assert level_index(pair.left[:, :48]) == i and level_index(pair.right[:, 16:], 10) == i


def test_side_by_side_split_refuses_odd_width():
    """A frame of odd width cannot be split into equal halves (cv2.VideoWriter rounds widths to
    even, so this is checked on the splitting function)."""
    left, right = split_side_by_side(np.arange(2 * 3 * 4).reshape(2, 4, 3))
    assert left.shape == right.shape == (2, 2, 3) and right[0, 0, 0] == 6
    with pytest.raises(FrameSizeError, match="odd width 5"):
        split_side_by_side(np.zeros((2, 5, 3), np.uint8))


# ---- image folders ----------------------------------------------------------------------
def write_folder(folder: Path, names: list[str], levels: list[int], size=(32, 24)) -> Path:
    folder.mkdir()
    for name, level in zip(names, levels):
        cv2.imwrite(str(folder / name), np.full((size[1], size[0], 3), level, np.uint8))
    return folder


def test_image_folders_by_index_in_natural_order(tmp_path):
    """Folders are sorted with numbers by value (img2 before img10) and paired by index."""
    names = [f"img{i}.png" for i in range(12)]
    left = write_folder(tmp_path / "L", names, [LEVEL_STEP * i for i in range(12)])
    right = write_folder(tmp_path / "R", names, [LEVEL_STEP * i + 10 for i in range(12)])
    with open_source(ImageFoldersConfig(left_dir=left, right_dir=right, fps=10)) as source:
        pairs = list(source)
    assert [level_index(p.left) for p in pairs] == list(range(12))
    assert [level_index(p.right, 10) for p in pairs] == list(range(12))
    assert pairs[5].t_capture_s == pytest.approx(0.5)


def test_image_folders_count_mismatch(tmp_path):
    """Index pairing of folders with different counts is an error that suggests timestamps."""
    left = write_folder(tmp_path / "L", ["a1.png", "a2.png"], [0, 20])
    right = write_folder(tmp_path / "R", ["b1.png"], [0])
    with pytest.raises(SourceError, match="2 left images but 1 right.*timestamp"):
        open_source(ImageFoldersConfig(left_dir=left, right_dir=right))


def test_image_folders_by_timestamp(tmp_path):
    """Timestamps in the names (ms) pair frames within the tolerance; a frame missing on one side
    drops its partner; t_capture_s is the left timestamp in seconds."""
    left_ms = [1000, 1040, 1080, 1120, 1160]
    right_ms = [1003, 1042, 1118, 1161]  # 1080 was lost on the right
    left = write_folder(tmp_path / "L", [f"cam0_{t}.png" for t in left_ms], [LEVEL_STEP * i for i in range(5)])
    right = write_folder(tmp_path / "R", [f"cam1_{t}.png" for t in right_ms], [10, 30, 70, 90])
    config = ImageFoldersConfig(
        left_dir=left, right_dir=right, pairing="timestamp", timestamp_unit_s=1e-3, tolerance_s=0.005
    )
    with open_source(config) as source:
        pairs = list(source)
    assert [level_index(p.left) for p in pairs] == [0, 1, 3, 4]
    assert [level_index(p.right, 10) for p in pairs] == [0, 1, 3, 4]
    assert [p.t_capture_s for p in pairs] == pytest.approx([1.0, 1.04, 1.12, 1.16])


def test_left_right_frame_size_mismatch(tmp_path):
    """Left and right images of different sizes fail with FrameSizeError when read."""
    left = write_folder(tmp_path / "L", ["0.png"], [0], size=(32, 24))
    right = write_folder(tmp_path / "R", ["0.png"], [0], size=(40, 24))
    with open_source(ImageFoldersConfig(left_dir=left, right_dir=right)) as source:
        with pytest.raises(FrameSizeError, match="32x24x3 but right frame is 40x24x3"):
            next(source)


# ---- rectification through the source ---------------------------------------------------
def test_source_rectifies_with_calibration(tmp_path, toy_calibration):
    """With a calibration file, frames come out remapped by the Rectifier."""
    rng = np.random.default_rng(0)
    (tmp_path / "L").mkdir()
    (tmp_path / "R").mkdir()
    image = rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "L" / "0.png"), image)
    cv2.imwrite(str(tmp_path / "R" / "0.png"), image)
    calibration = toy_calibration(32, 24)
    calibration.save(tmp_path / "rig.yaml")
    config = ImageFoldersConfig(left_dir=tmp_path / "L", right_dir=tmp_path / "R", calibration=tmp_path / "rig.yaml")
    with open_source(config) as source:
        pair = next(source)
    expected_left, _ = Rectifier(calibration).rectify(image, image)
    np.testing.assert_array_equal(pair.left, expected_left)
    assert not np.array_equal(pair.left, image)
    np.testing.assert_array_equal(pair.left[:, 5:20], image[:, 2:17])  # shifted 3 px right


def test_calibration_size_must_fit_frames(tmp_path, video_pair, toy_calibration):
    """A calibration for another image size is refused (videos: at open; folders: on read)."""
    toy_calibration(80, 60).save(tmp_path / "rig.yaml")
    left, right = video_pair
    with pytest.raises(FrameSizeError, match="64x48 but the calibration is for 80x60"):
        open_source(VideoPairConfig(left=left, right=right, calibration=tmp_path / "rig.yaml"))
    folder_left = write_folder(tmp_path / "L", ["0.png"], [0])
    folder_right = write_folder(tmp_path / "R", ["0.png"], [0])
    config = ImageFoldersConfig(left_dir=folder_left, right_dir=folder_right, calibration=tmp_path / "rig.yaml")
    with open_source(config) as source:
        with pytest.raises(FrameSizeError, match="32x24 but the calibration is for 80x60"):
            next(source)
    with pytest.raises(SourceOpenError, match="calibration file not found"):
        open_source(VideoPairConfig(left=left, right=right, calibration=tmp_path / "missing.yaml"))


# ---- pacing -----------------------------------------------------------------------------
def test_realtime_paces_at_the_clip_rate(tmp_path):
    """realtime=True delivers a 20 fps clip no faster than 0.8x its rate (wall clock)."""
    frames = 10
    left = write_video(tmp_path / "l.avi", [0] * frames, fps=20)
    right = write_video(tmp_path / "r.avi", [0] * frames, fps=20)
    start = time.monotonic()
    with open_source(VideoPairConfig(left=left, right=right, realtime=True)) as source:
        count = sum(1 for _ in source)
    elapsed = time.monotonic() - start
    assert count == frames
    assert elapsed >= 0.8 * (frames - 1) / 20


def test_pacing_sleeps_to_timestamps_only_when_realtime(tmp_path):
    """With a fake clock, realtime sleeps add up to the clip's duration; otherwise no sleep."""
    names = [f"{i}.png" for i in range(5)]
    left = write_folder(tmp_path / "L", names, [0] * 5)
    right = write_folder(tmp_path / "R", names, [0] * 5)
    for realtime, expected_total in ((True, 4 / 10), (False, 0.0)):
        now = [100.0]
        sleeps: list[float] = []

        def sleep(seconds: float) -> None:
            sleeps.append(seconds)
            now[0] += seconds

        config = ImageFoldersConfig(left_dir=left, right_dir=right, fps=10, realtime=realtime)
        with ImageFolderSource(config, clock=lambda: now[0], sleep=sleep) as source:
            assert sum(1 for _ in source) == 5
        assert sum(sleeps) == pytest.approx(expected_total)


# ---- pure pairing and backoff logic ------------------------------------------------------
def test_timestamp_pairer_nearest_match_and_drops():
    """Items pair with their nearest partner within tolerance; unmatched ones are dropped."""
    left = [(0.0, "a"), (1.0, "b"), (1.95, "c"), (2.02, "d"), (5.0, "e")]
    right = [(0.05, "A"), (2.0, "C"), (3.0, "X"), (5.08, "E")]
    pairer = TimestampPairer(tolerance_s=0.1)
    pairs = [(a[1], b[1]) for a, b in pairer.pair(left, right)]
    # "c" (1.95) is within tolerance of "C" (2.0) but "d" (2.02) is closer, so "c" is dropped.
    assert pairs == [("a", "A"), ("d", "C"), ("e", "E")]
    assert (pairer.dropped_left, pairer.dropped_right) == (2, 1)
    with pytest.raises(ValueError):
        TimestampPairer(-1.0)


def test_backoff_policy_delays():
    """Delays grow by the factor from the initial delay, are capped, one fewer than the tries."""
    policy = BackoffPolicy(max_attempts=6, initial_delay_s=0.5, factor=2.0, max_delay_s=3.0)
    assert policy.delays() == [0.5, 1.0, 2.0, 3.0, 3.0]
    assert BackoffPolicy(max_attempts=1).delays() == []
    with pytest.raises(ValidationError):
        BackoffPolicy(initial_delay_s=2.0, max_delay_s=1.0)
    with pytest.raises(ValidationError):
        BackoffPolicy(max_attempts=0)


def test_retry_with_backoff_succeeds_then_gives_up():
    """retry_with_backoff sleeps the policy's delays between failures and raises after the
    last try."""
    policy = BackoffPolicy(max_attempts=4, initial_delay_s=0.1, factor=3.0, max_delay_s=10.0)
    sleeps: list[float] = []
    outcomes = iter([None, None, "capture"])
    assert retry_with_backoff(lambda: next(outcomes), policy, sleeps.append) == "capture"
    assert sleeps == pytest.approx([0.1, 0.3])
    sleeps.clear()
    with pytest.raises(SourceOpenError, match="cannot open cam after 4 attempts"):
        retry_with_backoff(lambda: None, policy, sleeps.append, what="cam")
    assert sleeps == pytest.approx([0.1, 0.3, 0.9])


@pytest.mark.parametrize("device", [99, "rtsp://127.0.0.1:9/none", "http://127.0.0.1:9/video.mjpg"])
def test_unopenable_live_device_fails_after_bounded_retries(device):
    """A device index or URL that cannot open raises SourceOpenError after max_attempts tries."""
    config = LiveStereoConfig(
        left=device, right=device, open_timeout_s=0.5, read_timeout_s=0.5,
        reconnect=BackoffPolicy(max_attempts=3, initial_delay_s=0.05, max_delay_s=0.1),
    )
    with pytest.raises(SourceOpenError, match="cannot open left camera .* after 3 attempts"):
        open_source(config)


class FakeCapture:
    """Stands in for cv2.VideoCapture: delivers ``frames`` grabs, then fails (stream dropped).

    Each grab sets the shared clock to the frame's time, so the source sees that grab time.
    """

    def __init__(self, clock: list[float], times: list[float], level: int, opened: bool = True):
        self.clock, self.times, self.level, self.opened = clock, list(times), level, opened
        self.grabbed = 0

    def isOpened(self) -> bool:
        return self.opened

    def grab(self) -> bool:
        if not self.opened or self.grabbed >= len(self.times):
            return False
        self.clock[0] = self.times[self.grabbed]
        self.grabbed += 1
        return True

    def retrieve(self):
        return True, np.full((8, 8, 3), self.level + self.grabbed - 1, np.uint8)

    def release(self) -> None:
        self.opened = False


def test_live_source_reconnects_after_a_dropped_stream():
    """When the left stream stops, it is reopened with backoff (a failed reopen waits the first
    delay) and pairing continues with the new stream's frames."""
    clock = [0.0]
    plan = {
        "left": [
            FakeCapture(clock, [0.0, 0.04], level=0),
            FakeCapture(clock, [], level=0, opened=False),  # first reopen fails
            FakeCapture(clock, [0.12, 0.16], level=100),
        ],
        "right": [FakeCapture(clock, [0.0, 0.04, 0.12, 0.16], level=50)],
    }
    sleeps: list[float] = []
    config = LiveStereoConfig(
        left="left", right="right", tolerance_s=0.01,
        reconnect=BackoffPolicy(max_attempts=3, initial_delay_s=0.25, max_delay_s=1.0),
    )
    source = LiveStereoSource(config, capture_factory=lambda name: plan[name].pop(0), clock=lambda: clock[0],
                              sleep=sleeps.append)
    with source:
        pairs = [next(source) for _ in range(4)]
    assert [p.t_capture_s for p in pairs] == pytest.approx([0.0, 0.04, 0.12, 0.16])
    assert [int(p.left[0, 0, 0]) for p in pairs] == [0, 1, 100, 101]
    assert [int(p.right[0, 0, 0]) for p in pairs] == [50, 51, 52, 53]
    assert source.reconnects == {"left": 1, "right": 0}
    assert sleeps == [0.25]


def test_live_source_drops_grabs_out_of_sync():
    """A left grab older than the right one by more than the tolerance is dropped and re-grabbed;
    cameras that never come within tolerance are an error."""
    clock = [0.0]
    captures = {
        "left": FakeCapture(clock, [0.00, 0.04, 0.08], level=0),
        "right": FakeCapture(clock, [0.041, 0.081], level=50),
    }
    config = LiveStereoConfig(left="left", right="right", tolerance_s=0.005)
    with LiveStereoSource(config, capture_factory=captures.get, clock=lambda: clock[0]) as source:
        first = next(source)
        assert first.t_capture_s == pytest.approx(0.04)
        assert source.dropped == {"left": 1, "right": 0}
    captures = {
        "left": FakeCapture(clock, [0.02 * i for i in range(20)], level=0),
        "right": FakeCapture(clock, [0.02 * i + 0.01 for i in range(20)], level=0),
    }
    config = LiveStereoConfig(left="left", right="right", tolerance_s=0.005, max_resync_grabs=4)
    with LiveStereoSource(config, capture_factory=captures.get, clock=lambda: clock[0]) as source:
        with pytest.raises(SourceError, match="not in sync"):
            next(source)


# ---- configs ----------------------------------------------------------------------------
def test_config_is_discriminated_by_type_and_strict():
    """`type` picks the config model; unknown keys and types are refused; '0' means device 0."""
    config = parse_source_config({"type": "live", "left": "0", "right": "rtsp://cam/1"})
    assert isinstance(config, LiveStereoConfig) and config.left == 0 and config.right == "rtsp://cam/1"
    assert isinstance(parse_source_config({"type": "side_by_side", "path": "x.avi"}), SideBySideVideoConfig)
    with pytest.raises(ValidationError):
        parse_source_config({"type": "video_pair", "left": "a", "right": "b", "fps": 3})
    with pytest.raises(ValidationError):
        parse_source_config({"type": "webcam", "left": 0})
    with pytest.raises(ValidationError):
        ImageFoldersConfig(left_dir="a", right_dir="b", timestamp_regex="(")
