"""Stereo calibration, the rig file, rectification and triangulation.

Real-data tests use OpenCV's stereo sample (../shared/data/opencv-stereo, 13 pairs, 9x6 inner
corners, square size 1 unit) and skip when it is absent; the synthetic tests render chessboards
seen by a known rig and always run.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from swarmtrack_shared.rig import StereoRig

from swarmtrack_camera.calibrate import main as calibrate_main
from swarmtrack_camera.calibration import (
    CalibrationError,
    ChessboardSpec,
    StereoCalibration,
    calibrate_stereo,
    find_chessboard_corners,
    image_pairs_from_globs,
    image_pairs_from_list,
    read_image_pairs,
)
from swarmtrack_camera.rectify import Rectifier, triangulate_calibrated

REPO_ROOT = Path(__file__).resolve().parents[2]
OPENCV_STEREO = REPO_ROOT.parent / "shared" / "data" / "opencv-stereo"
BOARD = ChessboardSpec(columns=9, rows=6, square_size=1.0)


@pytest.fixture(scope="module")
def sample_dir() -> Path:
    if not (OPENCV_STEREO / "stereo_calib.xml").is_file():
        pytest.skip(f"OpenCV stereo sample data not found at {OPENCV_STEREO} (../shared/data/opencv-stereo)")
    return OPENCV_STEREO


@pytest.fixture(scope="module")
def sample_pairs(sample_dir) -> list[tuple[str, np.ndarray, np.ndarray]]:
    return list(read_image_pairs(image_pairs_from_list(sample_dir / "stereo_calib.xml")))


@pytest.fixture(scope="module")
def sample_calibration(sample_pairs) -> StereoCalibration:
    # A threshold above every pair's error, so the pair set equals the direct OpenCV run's.
    return calibrate_stereo(sample_pairs, BOARD, max_pair_rms_px=10.0)


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = (np.trace(a.T @ b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


# ---- against OpenCV on the real sample --------------------------------------------------
def test_matches_opencv_run_directly(sample_dir, sample_calibration):
    """Our calibration equals OpenCV's own routines run step by step on the same 13 pairs."""
    storage = cv2.FileStorage(str(sample_dir / "stereo_calib.xml"), cv2.FILE_STORAGE_READ)
    names = storage.getNode("imagelist")
    files = [names.at(i).string() for i in range(names.size())]
    storage.release()
    object_points = np.zeros((54, 3), np.float32)
    object_points[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2)
    corners = {"left": [], "right": []}
    for side, file_names in (("left", files[0::2]), ("right", files[1::2])):
        for name in file_names:
            gray = cv2.imread(str(sample_dir / name), cv2.IMREAD_GRAYSCALE)
            found, c = cv2.findChessboardCorners(gray, (9, 6), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
            assert found, name
            criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)
            corners[side].append(cv2.cornerSubPix(gray, c, (11, 11), (-1, -1), criteria))
    size = (640, 480)
    objects = [object_points] * len(corners["left"])
    _, k1, d1, _, _ = cv2.calibrateCamera(objects, corners["left"], size, None, None)
    _, k2, d2, _, _ = cv2.calibrateCamera(objects, corners["right"], size, None, None)
    rms, k1, d1, k2, d2, rotation, translation, _, _ = cv2.stereoCalibrate(
        objects, corners["left"], corners["right"], k1, d1, k2, d2, size, flags=cv2.CALIB_USE_INTRINSIC_GUESS
    )

    cal = sample_calibration
    assert len(cal.used_pairs) == 13 and cal.rejected_pairs == []
    assert cal.image_size == size
    assert cal.rms_stereo_px == pytest.approx(rms, rel=0.01)
    # Near OpenCV's stereo_calib sample on this data.
    assert 0.3 < cal.rms_stereo_px < 0.6
    assert 0.3 < cal.rms_left_px < 0.6 and 0.3 < cal.rms_right_px < 0.6
    np.testing.assert_allclose(cal.K1, k1, rtol=0.005)
    np.testing.assert_allclose(cal.K2, k2, rtol=0.005)
    assert np.linalg.norm(cal.T - translation) < 0.005 * np.linalg.norm(translation)
    assert rotation_angle_deg(cal.R, rotation) < 0.05


def test_rig_file_reads_back_with_filestorage(sample_calibration, tmp_path):
    """The YAML rig file is readable by cv2.FileStorage and round-trips through load()."""
    path = tmp_path / "rig.yaml"
    cal = sample_calibration
    cal.save(path)

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened()
    for name in ("K1", "D1", "K2", "D2", "R", "T", "E", "F", "R1", "R2", "P1", "P2", "Q"):
        np.testing.assert_allclose(fs.getNode(name).mat(), getattr(cal, name), rtol=1e-12, atol=1e-12)
    assert (fs.getNode("image_width").real(), fs.getNode("image_height").real()) == (640, 480)
    assert fs.getNode("rms_stereo_px").real() == pytest.approx(cal.rms_stereo_px)
    assert fs.getNode("used_pairs").size() == 13
    fs.release()

    loaded = StereoCalibration.load(path)
    assert loaded.used_pairs == cal.used_pairs
    assert loaded.board == BOARD
    np.testing.assert_allclose(loaded.pair_rms_px, cal.pair_rms_px)
    assert loaded.rectified_rig() == cal.rectified_rig()


def test_bad_pairs_are_named_and_excluded(sample_dir, sample_pairs):
    """Pairs without a board in one or both images, unreadable ones, and high-error ones are
    rejected with a reason; every kept pair is then under the error threshold."""
    no_board = cv2.imread(str(sample_dir / "aloeL.jpg"))
    no_board = cv2.resize(no_board, (640, 480))
    good_left = sample_pairs[0][1]
    pairs = list(sample_pairs) + [
        ("noboard_both", no_board, no_board),
        ("noboard_right", good_left, no_board),
        ("unreadable", None, good_left),
    ]
    full = calibrate_stereo(pairs, BOARD, max_pair_rms_px=10.0)
    reasons = {r.name: r.reason for r in full.rejected_pairs}
    assert reasons == {
        "noboard_both": "board not found in left and right image",
        "noboard_right": "board not found in right image",
        "unreadable": "cannot read left image",
    }
    threshold = 0.8
    above = {name for name, err in zip(full.used_pairs, full.pair_rms_px.max(axis=1)) if err > threshold}
    assert above, "the sample has at least one pair above the threshold"
    strict = calibrate_stereo(pairs, BOARD, max_pair_rms_px=threshold)
    rejected_for_error = {r.name for r in strict.rejected_pairs if "reprojection error" in r.reason}
    assert rejected_for_error and rejected_for_error <= above
    assert not set(strict.used_pairs) & rejected_for_error
    assert strict.pair_rms_px.max() <= threshold
    assert strict.rms_stereo_px < full.rms_stereo_px


def test_too_few_pairs_is_an_error(sample_pairs):
    """With fewer usable pairs than min_pairs, calibration fails and says which were rejected."""
    blank = np.zeros((480, 640, 3), np.uint8)
    with pytest.raises(CalibrationError, match="blank0: board not found"):
        calibrate_stereo([sample_pairs[0], ("blank0", blank, blank)], BOARD, min_pairs=3)


def test_glob_inputs_pair_by_sorted_name(sample_dir):
    """Globs are sorted and paired by position; unequal counts are an error."""
    pairs = image_pairs_from_globs(str(sample_dir / "left*.jpg"), str(sample_dir / "right*.jpg"))
    assert len(pairs) == 13
    assert all(a.name[4:] == b.name[5:] for a, b in pairs)
    with pytest.raises(CalibrationError, match="13 left images but 1 right"):
        image_pairs_from_globs(str(sample_dir / "left*.jpg"), str(sample_dir / "right01.jpg"))


def test_rectified_rig_from_projection_matrices(sample_calibration):
    """The StereoRig takes fx, fy, cx, cy from P1, the baseline from P2[0,3] = -fx B, and the
    world pose of the physical left camera composed with the rectifying rotation."""
    cal = sample_calibration
    turn = cv2.Rodrigues(np.array([0.1, -0.2, 0.3]))[0]
    position = (1.0, -2.0, 0.5)
    rig = cal.rectified_rig(turn, position, rig_id="test")
    assert (rig.fx, rig.fy, rig.cx, rig.cy) == (cal.P1[0, 0], cal.P1[1, 1], cal.P1[0, 2], cal.P1[1, 2])
    assert rig.baseline_m == pytest.approx(-cal.P2[0, 3] / cal.P2[0, 0])
    assert rig.baseline_m == pytest.approx(np.linalg.norm(cal.T), rel=1e-6)
    assert (rig.width, rig.height) == (640, 480)
    point_rect = np.array([[0.3, -0.2, 20.0]])
    expected_world = (turn @ (cal.R1.T @ point_rect[0])) + np.asarray(position)
    np.testing.assert_allclose(rig.camera_to_world(point_rect)[0], expected_world, atol=1e-9)


# ---- rectification ----------------------------------------------------------------------
def test_rectified_corners_share_rows_and_give_the_square_size(sample_calibration, sample_pairs):
    """After remapping, board corners of a pair lie on the same rows, and triangulating them with
    the rectified rig gives 1-unit squares."""
    rectifier = Rectifier(sample_calibration)
    rig = rectifier.rig()
    row_errors, spacings = [], []
    for _, left, right in sample_pairs:
        left_r, right_r = rectifier.rectify(left, right)
        assert left_r.shape == left.shape and left_r.dtype == np.uint8
        c_left, c_right = find_chessboard_corners(left_r, BOARD), find_chessboard_corners(right_r, BOARD)
        if c_left is None or c_right is None:
            continue
        row_errors.append(np.abs(c_left[:, 1] - c_right[:, 1]))
        grid = rig.triangulate(c_left, c_right[:, 0]).reshape(6, 9, 3)  # (rows, columns, 3)
        spacings.append(np.linalg.norm(np.diff(grid, axis=1), axis=2).ravel())
        spacings.append(np.linalg.norm(np.diff(grid, axis=0), axis=2).ravel())
    assert len(row_errors) >= 10
    assert np.mean(np.concatenate(row_errors)) < 1.0
    assert np.mean(np.concatenate(spacings)) == pytest.approx(1.0, rel=0.01)


def test_general_triangulation_agrees_with_rectified_path(sample_calibration, sample_pairs):
    """Raw corners triangulated through undistortPoints + triangulatePoints equal the rectified
    disparity triangulation brought back to the left camera frame (p_left = R1.T p_rect)."""
    cal = sample_calibration
    rectifier = Rectifier(cal)
    rig = rectifier.rig()
    for _, left, right in sample_pairs[:5]:
        c_left, c_right = find_chessboard_corners(left, BOARD), find_chessboard_corners(right, BOARD)
        general = triangulate_calibrated(cal, c_left, c_right)  # (54, 3)
        rectified = rig.triangulate(
            rectifier.rectify_points(c_left, "left"), rectifier.rectify_points(c_right, "right")[:, 0]
        )
        in_left_frame = rectified @ cal.R1  # row-vector form of R1.T @ p
        error = np.linalg.norm(general - in_left_frame, axis=1)
        assert np.all(error < 0.005 * general[:, 2])


def test_rectifier_rejects_wrong_image_size(sample_calibration):
    """Frames of another size than the calibration's are refused, not silently remapped."""
    rectifier = Rectifier(sample_calibration)
    small = np.zeros((240, 320, 3), np.uint8)
    with pytest.raises(ValueError, match="320x240 but the calibration is for 640x480"):
        rectifier.rectify(small, small)


# ---- CLI --------------------------------------------------------------------------------
def test_cli_writes_rig_file_and_stereo_rig(sample_dir, sample_calibration, tmp_path, capsys):
    """The CLI calibrates from the image list and writes the YAML and the StereoRig JSON."""
    out = tmp_path / "rig.yaml"
    code = calibrate_main([
        "--board", "9x6", "--square-size", "0.025", "--image-list", str(sample_dir / "stereo_calib.xml"),
        "--out", str(out), "--max-pair-rms", "1.0", "--position", "0", "-3", "0",
        "--rotation", "1", "0", "0", "0", "0", "1", "0", "-1", "0",
    ])
    assert code == 0
    printed = capsys.readouterr().out
    cal = StereoCalibration.load(out)
    assert "rejected" in printed and all(r.name in printed for r in cal.rejected_pairs)
    rig = StereoRig.from_file(tmp_path / "rig.rig.json")
    assert rig.baseline_m == pytest.approx(np.linalg.norm(cal.T), rel=1e-6)
    # The square size sets the unit: 0.025 per square scales the 1-unit baseline.
    assert rig.baseline_m == pytest.approx(0.025 * sample_calibration.baseline, rel=0.01)
    assert rig.position_world_m == (0.0, -3.0, 0.0)


def test_cli_failure_exits_2(tmp_path, capsys):
    """A calibration with no usable pairs exits with status 2 and a message."""
    blank = np.zeros((48, 64, 3), np.uint8)
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"l{i}.png"), blank)
        cv2.imwrite(str(tmp_path / f"r{i}.png"), blank)
    code = calibrate_main([
        "--board", "9x6", "--square-size", "1", "--left", str(tmp_path / "l*.png"),
        "--right", str(tmp_path / "r*.png"), "--out", str(tmp_path / "x.yaml"),
    ])
    assert code == 2
    assert "only 0 usable pairs" in capsys.readouterr().err


# ---- synthetic rig with known geometry (no data needed) ---------------------------------
def render_board_views(k: np.ndarray, baseline: float, poses: list[tuple[np.ndarray, np.ndarray]],
                       size: tuple[int, int], board: ChessboardSpec):
    """Images of a flat chessboard seen by an ideal pair (right camera at +baseline along x)."""
    square_px = 20
    squares_x, squares_y = board.columns + 1, board.rows + 1
    margin = square_px
    texture = np.full((squares_y * square_px + 2 * margin, squares_x * square_px + 2 * margin), 255, np.uint8)
    for j in range(squares_y):
        for i in range(squares_x):
            if (i + j) % 2 == 0:
                y0, x0 = margin + j * square_px, margin + i * square_px
                texture[y0 : y0 + square_px, x0 : x0 + square_px] = 0
    # Board units (origin at the first inner corner) -> texture pixels.
    units_to_texture = np.array([
        [square_px / board.square_size, 0, margin + square_px],
        [0, square_px / board.square_size, margin + square_px],
        [0, 0, 1],
    ])
    pairs = []
    for index, (rvec, tvec) in enumerate(poses):
        rotation = cv2.Rodrigues(rvec)[0]
        images = []
        for offset in (0.0, baseline):
            t = tvec - np.array([offset, 0.0, 0.0])
            board_to_image = k @ np.column_stack([rotation[:, 0], rotation[:, 1], t])
            h = board_to_image @ np.linalg.inv(units_to_texture)
            gray = cv2.warpPerspective(texture, h, size, flags=cv2.INTER_AREA, borderValue=255)
            images.append(cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR))
        pairs.append((f"view{index}", images[0], images[1]))
    return pairs


def test_synthetic_rig_is_recovered():
    """Chessboards rendered through a known ideal rig give back its focal length and baseline,
    and the rectified rig triangulates the board corners at their true depth."""
    k = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    baseline = 0.12
    board = ChessboardSpec(columns=7, rows=5, square_size=0.03)
    rng = np.random.default_rng(3)
    poses = []
    for _ in range(10):
        rvec = np.array([np.pi, 0.0, 0.0]) + rng.uniform(-0.35, 0.35, 3)  # board facing the cameras
        tvec = np.array([rng.uniform(-0.25, 0.05), rng.uniform(-0.1, 0.2), rng.uniform(0.5, 0.8)])
        poses.append((rvec, tvec))
    pairs = render_board_views(k, baseline, poses, (640, 480), board)
    cal = calibrate_stereo(pairs, board, max_pair_rms_px=1.0)
    assert len(cal.used_pairs) >= 8
    assert cal.rms_stereo_px < 0.5
    assert cal.K1[0, 0] == pytest.approx(500.0, rel=0.01)
    rig = cal.rectified_rig()
    assert rig.baseline_m == pytest.approx(baseline, rel=0.01)
    # Triangulated depth of the first view's corners matches the rendered pose.
    rectifier = Rectifier(cal)
    _, left, right = pairs[0]
    points = rig.triangulate(
        rectifier.rectify_points(find_chessboard_corners(left, board), "left"),
        rectifier.rectify_points(find_chessboard_corners(right, board), "right")[:, 0],
    ) @ cal.R1
    rotation = cv2.Rodrigues(poses[0][0])[0]
    true_points = board.object_points() @ rotation.T + poses[0][1]
    # Nearest true corner, since the detector may number a symmetric board from either end.
    nearest = np.linalg.norm(points[:, None, :] - true_points[None, :, :], axis=2).min(axis=1)
    assert np.max(nearest) < 0.01 * poses[0][1][2]


def test_board_spec_parsing():
    """'9x6' parses to inner corners; malformed sizes are refused."""
    spec = ChessboardSpec.parse("9x6", 0.025)
    assert spec.pattern_size == (9, 6)
    points = spec.object_points()
    assert points.shape == (54, 3) and points[1, 0] == pytest.approx(0.025) and points[9, 1] == pytest.approx(0.025)
    for bad in ("9", "9x", "ax6", "1x6"):
        with pytest.raises(ValueError):
            ChessboardSpec.parse(bad)


def test_cli_calibrates_from_a_frame_source(tmp_path, capsys):
    """--source collects pairs from a frame-source config (here image folders of rendered boards)
    and keeps only pairs where the board is found in both images."""
    k = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    board = ChessboardSpec(columns=7, rows=5, square_size=0.03)
    rng = np.random.default_rng(5)
    poses = [(np.array([np.pi, 0.0, 0.0]) + rng.uniform(-0.3, 0.3, 3),
              np.array([rng.uniform(-0.2, 0.0), rng.uniform(-0.1, 0.1), rng.uniform(0.5, 0.8)])) for _ in range(8)]
    pairs = render_board_views(k, 0.1, poses, (640, 480), board)
    blank = np.full((480, 640, 3), 255, np.uint8)
    pairs.insert(3, ("blank", blank, blank))
    for side in ("L", "R"):
        (tmp_path / side).mkdir()
    for index, (_, left, right) in enumerate(pairs):
        cv2.imwrite(str(tmp_path / "L" / f"{index}.png"), left)
        cv2.imwrite(str(tmp_path / "R" / f"{index}.png"), right)
    config = tmp_path / "source.json"
    config.write_text(
        f'{{"type": "image_folders", "left_dir": "{tmp_path / "L"}", "right_dir": "{tmp_path / "R"}", "fps": 1}}'
    )
    code = calibrate_main([
        "--board", "7x5", "--square-size", "0.03", "--source", str(config), "--min-interval-s", "0",
        "--out", str(tmp_path / "rig.yaml"), "--rig-out", str(tmp_path / "rig.json"),
    ])
    assert code == 0, capsys.readouterr().err
    cal = StereoCalibration.load(tmp_path / "rig.yaml")
    assert len(cal.used_pairs) == 8 and "pair00003" not in cal.used_pairs
    assert StereoRig.from_file(tmp_path / "rig.json").baseline_m == pytest.approx(0.1, rel=0.01)
