"""Stereo calibration from chessboard image pairs, and the rig file it writes.

Pipeline (all OpenCV): chessboard corners in each image (findChessboardCorners + cornerSubPix),
each camera calibrated alone (calibrateCamera: the per-camera RMS and the starting intrinsics),
then both jointly refined with the extrinsics (stereoCalibrateExtended, which also gives each
pair's reprojection error), then rectification (stereoRectify with CALIB_ZERO_DISPARITY, so the
rectified cameras share fx, fy, cx, cy and the paper's disparity equations hold).

Pairs are dropped, with a reason kept in the result, when the board is not found in one or both
images, when an image has a different size from the first pair, or when the pair's reprojection
error is above ``max_pair_rms_px`` (the worst such pair is removed and the rig re-solved, until
none is left: one bad view inflates every other view's error, so removing all at once would drop
good pairs too).

Units: the square size sets the unit of T, P2 and Q, and so of the StereoRig's baseline. Give it
in metres for a rig in metres.

The rig file is YAML in OpenCV's FileStorage format (``cv2.FileStorage(path, READ)`` reads it):
``image_width``, ``image_height``, ``K1``, ``D1``, ``K2``, ``D2`` (intrinsics and distortion of
the left / right camera), ``R``, ``T`` (left camera frame -> right camera frame), ``E``, ``F``,
``R1``, ``R2``, ``P1``, ``P2``, ``Q`` (stereoRectify's outputs), ``roi1``, ``roi2``, ``alpha``,
``rms_left_px``, ``rms_right_px``, ``rms_stereo_px``, ``board_columns``, ``board_rows``,
``square_size``, ``used_pairs`` (names), ``pair_rms_px`` (N x 2: left, right error of each used
pair), ``rejected_pairs`` (a list of {name, reason}).
"""

from __future__ import annotations

import glob as globlib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from swarmtrack_shared.rig import StereoRig

# cornerSubPix refinement: an 11x11 window as in OpenCV's stereo_calib sample.
_SUBPIX_WINDOW = (11, 11)
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)
_STEREO_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-6)
IDENTITY_ROTATION = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


class CalibrationError(RuntimeError):
    """Calibration cannot produce a rig (too few usable pairs, bad inputs, unusable geometry)."""


class ChessboardSpec(BaseModel):
    """A chessboard target: inner corners per row (columns) and per column (rows), square size."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    columns: int = Field(9, ge=2, le=100)
    rows: int = Field(6, ge=2, le=100)
    square_size: float = Field(1.0, gt=0)

    @classmethod
    def parse(cls, pattern: str, square_size: float = 1.0) -> "ChessboardSpec":
        """From ``"9x6"`` (inner corners, columns x rows)."""
        match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", pattern)
        if match is None:
            raise ValueError(f"board size must look like 9x6 (inner corners), got {pattern!r}")
        return cls(columns=int(match[1]), rows=int(match[2]), square_size=square_size)

    @property
    def pattern_size(self) -> tuple[int, int]:
        return (self.columns, self.rows)

    def object_points(self) -> np.ndarray:  # (rows*columns, 3) float32, z = 0, row-major
        grid = np.mgrid[0 : self.columns, 0 : self.rows].T.reshape(-1, 2)
        points = np.zeros((grid.shape[0], 3), np.float32)
        points[:, :2] = grid * self.square_size
        return points


def find_chessboard_corners(image: np.ndarray, board: ChessboardSpec) -> np.ndarray | None:
    """Sub-pixel inner corners (N, 2) float32 in OpenCV's order, or None if the board is not found."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, board.pattern_size, flags=flags)
    if not found:
        return None
    corners = cv2.cornerSubPix(gray, corners, _SUBPIX_WINDOW, (-1, -1), _SUBPIX_CRITERIA)
    return corners.reshape(-1, 2)


@dataclass(frozen=True)
class RejectedPair:
    name: str
    reason: str


@dataclass(frozen=True)
class PairDetection:
    """Chessboard corners found in one image pair; ``problem`` says why the pair is unusable."""

    name: str
    image_size: tuple[int, int] | None  # (width, height)
    left_corners: np.ndarray | None  # (N, 2)
    right_corners: np.ndarray | None  # (N, 2)
    problem: str | None


def detect_pair(
    name: str, left: np.ndarray | None, right: np.ndarray | None, board: ChessboardSpec
) -> PairDetection:
    """Find the board in both images of a pair (None images count as unreadable)."""
    if left is None or right is None:
        missing = " and ".join(side for side, img in (("left", left), ("right", right)) if img is None)
        return PairDetection(name, None, None, None, f"cannot read {missing} image")
    if left.shape[:2] != right.shape[:2]:
        return PairDetection(
            name, None, None, None, f"left {left.shape[1]}x{left.shape[0]} and right "
            f"{right.shape[1]}x{right.shape[0]} images differ in size"
        )
    size = (int(left.shape[1]), int(left.shape[0]))
    left_corners = find_chessboard_corners(left, board)
    right_corners = find_chessboard_corners(right, board)
    missing = [side for side, c in (("left", left_corners), ("right", right_corners)) if c is None]
    problem = f"board not found in {' and '.join(missing)} image" if missing else None
    return PairDetection(name, size, left_corners, right_corners, problem)


@dataclass
class StereoCalibration:
    """Everything the rig file holds. Matrices are float64 as OpenCV returns them."""

    image_size: tuple[int, int]  # (width, height)
    K1: np.ndarray  # (3, 3)
    D1: np.ndarray  # (1, 5)
    K2: np.ndarray  # (3, 3)
    D2: np.ndarray  # (1, 5)
    R: np.ndarray  # (3, 3) left camera frame -> right camera frame
    T: np.ndarray  # (3, 1)
    E: np.ndarray  # (3, 3)
    F: np.ndarray  # (3, 3)
    R1: np.ndarray  # (3, 3) left camera frame -> rectified left frame
    R2: np.ndarray  # (3, 3)
    P1: np.ndarray  # (3, 4)
    P2: np.ndarray  # (3, 4)
    Q: np.ndarray  # (4, 4)
    roi1: tuple[int, int, int, int] = (0, 0, 0, 0)
    roi2: tuple[int, int, int, int] = (0, 0, 0, 0)
    alpha: float = 0.0
    rms_left_px: float = float("nan")
    rms_right_px: float = float("nan")
    rms_stereo_px: float = float("nan")
    board: ChessboardSpec | None = None
    used_pairs: list[str] = field(default_factory=list)
    pair_rms_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (N, 2)
    rejected_pairs: list[RejectedPair] = field(default_factory=list)

    # ---- rectified geometry -----------------------------------------------------------------
    @property
    def baseline(self) -> float:
        """Rectified baseline in square-size units, from P2[0, 3] = -fx * B."""
        return float(-self.P2[0, 3] / self.P2[0, 0])

    def rectified_rig(
        self,
        rotation_world_from_left: Sequence[Sequence[float]] = IDENTITY_ROTATION,
        position_world_m: Sequence[float] = (0.0, 0.0, 0.0),
        rig_id: str = "rig0",
        centre_sigma_px: float = 0.5,
    ) -> StereoRig:
        """The StereoRig of the rectified pair.

        ``rotation_world_from_left`` / ``position_world_m`` are the pose of the physical
        (unrectified) left camera in the world. The rig's reference camera is the rectified left
        camera, which has the same centre but is turned by R1 (p_rect = R1 @ p_left), so its
        rotation is R_world_from_left @ R1.T.
        """
        p1, p2 = self.P1, self.P2
        if abs(p2[1, 3]) > 1e-9 * max(1.0, abs(p2[0, 3])):
            raise CalibrationError("vertical stereo (P2[1,3] != 0) cannot be a StereoRig")
        if abs(p1[0, 2] - p2[0, 2]) > 1e-6:
            raise CalibrationError("rectified cx differ between cameras: rectify with CALIB_ZERO_DISPARITY")
        if self.baseline <= 0:
            raise CalibrationError(
                f"baseline {self.baseline:.4g} <= 0: the 'right' camera is on the left; swap the inputs"
            )
        rotation = np.asarray(rotation_world_from_left, dtype=float) @ self.R1.T  # (3, 3)
        width, height = self.image_size
        return StereoRig(
            rig_id=rig_id,
            width=width,
            height=height,
            fx=float(p1[0, 0]),
            fy=float(p1[1, 1]),
            cx=float(p1[0, 2]),
            cy=float(p1[1, 2]),
            baseline_m=self.baseline,
            rotation_world_from_left=tuple(tuple(float(v) for v in row) for row in rotation),
            position_world_m=tuple(float(v) for v in position_world_m),
            centre_sigma_px=centre_sigma_px,
        )

    # ---- file -------------------------------------------------------------------------------
    _MATRICES = ("K1", "D1", "K2", "D2", "R", "T", "E", "F", "R1", "R2", "P1", "P2", "Q")

    def save(self, path: str | Path) -> None:
        """Write the rig file (OpenCV FileStorage YAML)."""
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        if not fs.isOpened():
            raise CalibrationError(f"cannot write calibration file {path}")
        try:
            fs.write("image_width", int(self.image_size[0]))
            fs.write("image_height", int(self.image_size[1]))
            for name in self._MATRICES:
                fs.write(name, np.asarray(getattr(self, name), dtype=np.float64))
            fs.write("roi1", np.asarray(self.roi1, dtype=np.int32).reshape(1, 4))
            fs.write("roi2", np.asarray(self.roi2, dtype=np.int32).reshape(1, 4))
            fs.write("alpha", float(self.alpha))
            fs.write("rms_left_px", float(self.rms_left_px))
            fs.write("rms_right_px", float(self.rms_right_px))
            fs.write("rms_stereo_px", float(self.rms_stereo_px))
            if self.board is not None:
                fs.write("board_columns", self.board.columns)
                fs.write("board_rows", self.board.rows)
                fs.write("square_size", float(self.board.square_size))
            fs.startWriteStruct("used_pairs", cv2.FileNode_SEQ)
            for name in self.used_pairs:
                fs.write("", name)
            fs.endWriteStruct()
            fs.write("pair_rms_px", np.asarray(self.pair_rms_px, dtype=np.float64).reshape(-1, 2))
            fs.startWriteStruct("rejected_pairs", cv2.FileNode_SEQ)
            for rejected in self.rejected_pairs:
                fs.startWriteStruct("", cv2.FileNode_MAP)
                fs.write("name", rejected.name)
                fs.write("reason", rejected.reason)
                fs.endWriteStruct()
            fs.endWriteStruct()
        finally:
            fs.release()

    @classmethod
    def load(cls, path: str | Path) -> "StereoCalibration":
        """Read a rig file written by :meth:`save`."""
        if not Path(path).is_file():
            raise CalibrationError(f"calibration file not found: {path}")
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        if not fs.isOpened():
            raise CalibrationError(f"cannot read calibration file {path}")
        try:
            matrices = {}
            for name in cls._MATRICES:
                value = fs.getNode(name).mat()
                if value is None:
                    raise CalibrationError(f"calibration file {path} has no matrix {name}")
                matrices[name] = value
            width, height = fs.getNode("image_width").real(), fs.getNode("image_height").real()
            if width <= 0 or height <= 0:
                raise CalibrationError(f"calibration file {path} has no image_width/image_height")
            board = None
            if not fs.getNode("board_columns").empty():
                board = ChessboardSpec(
                    columns=int(fs.getNode("board_columns").real()),
                    rows=int(fs.getNode("board_rows").real()),
                    square_size=fs.getNode("square_size").real(),
                )
            used = fs.getNode("used_pairs")
            rejected = fs.getNode("rejected_pairs")
            pair_rms = fs.getNode("pair_rms_px").mat()

            def roi(name: str) -> tuple[int, int, int, int]:
                value = fs.getNode(name).mat()
                return (0, 0, 0, 0) if value is None else tuple(int(v) for v in value.ravel())

            def real_or_nan(name: str) -> float:
                node = fs.getNode(name)
                return float("nan") if node.empty() else node.real()

            return cls(
                image_size=(int(width), int(height)),
                **matrices,
                roi1=roi("roi1"),
                roi2=roi("roi2"),
                alpha=real_or_nan("alpha"),
                rms_left_px=real_or_nan("rms_left_px"),
                rms_right_px=real_or_nan("rms_right_px"),
                rms_stereo_px=real_or_nan("rms_stereo_px"),
                board=board,
                used_pairs=[used.at(i).string() for i in range(used.size())] if used.isSeq() else [],
                pair_rms_px=np.zeros((0, 2)) if pair_rms is None else pair_rms.reshape(-1, 2),
                rejected_pairs=[
                    RejectedPair(rejected.at(i).getNode("name").string(), rejected.at(i).getNode("reason").string())
                    for i in range(rejected.size())
                ]
                if rejected.isSeq()
                else [],
            )
        finally:
            fs.release()


# ---- solving ------------------------------------------------------------------------------
def calibrate_from_detections(
    detections: Iterable[PairDetection],
    board: ChessboardSpec,
    max_pair_rms_px: float = 2.0,
    alpha: float = 0.0,
    min_pairs: int = 3,
) -> StereoCalibration:
    """Solve the stereo rig from detected corners; unusable and high-error pairs are rejected.

    ``alpha`` is stereoRectify's free scaling: 0 crops the rectified images to valid pixels only,
    1 keeps every source pixel (black borders).
    """
    if max_pair_rms_px <= 0:
        raise ValueError("max_pair_rms_px must be > 0")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError("alpha must be in [0, 1]")
    if min_pairs < 1:
        raise ValueError("min_pairs must be >= 1")

    rejected: list[RejectedPair] = []
    kept: list[PairDetection] = []
    image_size: tuple[int, int] | None = None
    for det in detections:
        if det.problem is not None:
            rejected.append(RejectedPair(det.name, det.problem))
            continue
        if image_size is None:
            image_size = det.image_size
        if det.image_size != image_size:
            rejected.append(RejectedPair(
                det.name, f"image size {det.image_size[0]}x{det.image_size[1]} differs from "
                f"{image_size[0]}x{image_size[1]} of the first pair"
            ))
            continue
        kept.append(det)

    object_points = board.object_points()  # (N, 3)
    while True:
        if len(kept) < min_pairs:
            reasons = "; ".join(f"{r.name}: {r.reason}" for r in rejected) or "no pairs given"
            raise CalibrationError(f"only {len(kept)} usable pairs (need {min_pairs}); rejected: {reasons}")
        solution = _solve(kept, object_points, image_size)
        pair_rms = solution["pair_rms_px"]  # (N, 2)
        worst = int(np.argmax(pair_rms.max(axis=1)))
        worst_rms = float(pair_rms[worst].max())
        if worst_rms <= max_pair_rms_px:
            break
        rejected.append(RejectedPair(
            kept[worst].name, f"reprojection error {worst_rms:.3f} px > {max_pair_rms_px} px"
        ))
        del kept[worst]

    r1, r2, p1, p2, q, roi1, roi2 = cv2.stereoRectify(
        solution["K1"], solution["D1"], solution["K2"], solution["D2"], image_size,
        solution["R"], solution["T"], flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha,
    )
    return StereoCalibration(
        image_size=image_size,
        K1=solution["K1"], D1=solution["D1"], K2=solution["K2"], D2=solution["D2"],
        R=solution["R"], T=solution["T"], E=solution["E"], F=solution["F"],
        R1=r1, R2=r2, P1=p1, P2=p2, Q=q,
        roi1=tuple(int(v) for v in roi1), roi2=tuple(int(v) for v in roi2), alpha=alpha,
        rms_left_px=solution["rms_left_px"], rms_right_px=solution["rms_right_px"],
        rms_stereo_px=solution["rms_stereo_px"],
        board=board,
        used_pairs=[det.name for det in kept],
        pair_rms_px=pair_rms,
        rejected_pairs=rejected,
    )


def _solve(kept: list[PairDetection], object_points: np.ndarray, image_size: tuple[int, int]) -> dict:
    """Per-camera calibrations, then the joint stereo refinement started from them."""
    objects = [object_points] * len(kept)
    left = [det.left_corners for det in kept]
    right = [det.right_corners for det in kept]
    rms_left, k1, d1, _, _ = cv2.calibrateCamera(objects, left, image_size, None, None)
    rms_right, k2, d2, _, _ = cv2.calibrateCamera(objects, right, image_size, None, None)
    (rms_stereo, k1, d1, k2, d2, rotation, translation, essential, fundamental, _, _,
     per_view) = cv2.stereoCalibrateExtended(
        objects, left, right, k1, d1, k2, d2, image_size, None, None,
        flags=cv2.CALIB_USE_INTRINSIC_GUESS, criteria=_STEREO_CRITERIA,
    )
    return dict(
        K1=k1, D1=d1, K2=k2, D2=d2, R=rotation, T=translation, E=essential, F=fundamental,
        rms_left_px=float(rms_left), rms_right_px=float(rms_right), rms_stereo_px=float(rms_stereo),
        pair_rms_px=np.asarray(per_view, dtype=np.float64).reshape(-1, 2),
    )


def calibrate_stereo(
    pairs: Iterable[tuple[str, np.ndarray | None, np.ndarray | None]],
    board: ChessboardSpec,
    max_pair_rms_px: float = 2.0,
    alpha: float = 0.0,
    min_pairs: int = 3,
) -> StereoCalibration:
    """Calibrate from (name, left image, right image) pairs; None images count as unreadable."""
    detections = [detect_pair(name, left, right, board) for name, left, right in pairs]
    return calibrate_from_detections(detections, board, max_pair_rms_px, alpha, min_pairs)


# ---- inputs -------------------------------------------------------------------------------
def natural_sort_key(path: str | Path) -> list:
    """Sort key that orders img2 before img10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", str(path))]


def image_pairs_from_list(xml_path: str | Path) -> list[tuple[Path, Path]]:
    """(left, right) paths from an OpenCV image list (``<imagelist>`` of alternating left, right).

    Relative names resolve against the list file's folder.
    """
    xml_path = Path(xml_path)
    if not xml_path.is_file():
        raise CalibrationError(f"image list not found: {xml_path}")
    fs = cv2.FileStorage(str(xml_path), cv2.FILE_STORAGE_READ)
    try:
        node = fs.getNode("imagelist")
        if not node.isSeq():
            raise CalibrationError(f"{xml_path} has no <imagelist> sequence")
        names = [node.at(i).string() for i in range(node.size())]
    finally:
        fs.release()
    if len(names) % 2:
        raise CalibrationError(f"{xml_path} lists {len(names)} images; left/right pairs need an even count")
    paths = [(xml_path.parent / name) for name in names]
    return list(zip(paths[0::2], paths[1::2]))


def image_pairs_from_globs(left_glob: str, right_glob: str) -> list[tuple[Path, Path]]:
    """(left, right) paths from two globs, each sorted naturally and paired by position."""
    left = sorted(globlib.glob(left_glob), key=natural_sort_key)
    right = sorted(globlib.glob(right_glob), key=natural_sort_key)
    if not left or not right:
        raise CalibrationError(f"no images match {left_glob if not left else right_glob!r}")
    if len(left) != len(right):
        raise CalibrationError(f"{len(left)} left images but {len(right)} right images")
    return [(Path(a), Path(b)) for a, b in zip(left, right)]


def read_image_pairs(paths: Iterable[tuple[Path, Path]]):
    """Yield (name, left, right) with images read as BGR (None where a file cannot be read)."""
    for left_path, right_path in paths:
        name = f"{Path(left_path).name}+{Path(right_path).name}"
        yield name, cv2.imread(str(left_path), cv2.IMREAD_COLOR), cv2.imread(str(right_path), cv2.IMREAD_COLOR)
