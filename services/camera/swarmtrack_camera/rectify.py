"""Rectification of calibrated stereo pairs, and triangulation on both sides of it.

Downstream stages (detector, triangulator) assume rectified pairs: same intrinsics, rows aligned,
right camera at +baseline along x. :class:`Rectifier` builds the undistort+rectify maps once from
the rig file (cv2.initUndistortRectifyMap) and remaps every frame (cv2.remap).

Two triangulations, used to check each other:
- :meth:`swarmtrack_shared.rig.StereoRig.triangulate`: the paper's eqs. 1-3 on rectified pixels,
  in the rectified left camera frame (the triangulator's own equations).
- :func:`triangulate_calibrated`: raw (distorted, unrectified) pixels through undistortPoints and
  cv2.triangulatePoints with the calibrated [I|0], [R|T], in the physical left camera frame.
A rectified-frame point p_rect maps to the physical left frame by p_left = R1.T @ p_rect.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from swarmtrack_shared.rig import StereoRig

from swarmtrack_camera.calibration import StereoCalibration


class Rectifier:
    """Undistorts and rectifies left/right frames of one calibrated rig."""

    def __init__(self, calibration: StereoCalibration, interpolation: int = cv2.INTER_LINEAR):
        self.calibration = calibration
        self.interpolation = interpolation
        size = calibration.image_size
        # Fixed-point maps (CV_16SC2) remap about twice as fast as float maps, at 1/32 px precision.
        self._left_maps = cv2.initUndistortRectifyMap(
            calibration.K1, calibration.D1, calibration.R1, calibration.P1, size, cv2.CV_16SC2
        )
        self._right_maps = cv2.initUndistortRectifyMap(
            calibration.K2, calibration.D2, calibration.R2, calibration.P2, size, cv2.CV_16SC2
        )

    @classmethod
    def from_file(cls, path: str | Path, interpolation: int = cv2.INTER_LINEAR) -> "Rectifier":
        return cls(StereoCalibration.load(path), interpolation)

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) the rig was calibrated at; frames must have exactly this size."""
        return self.calibration.image_size

    def check_size(self, image: np.ndarray) -> None:
        width, height = self.image_size
        if image.shape[:2] != (height, width):
            raise ValueError(
                f"image is {image.shape[1]}x{image.shape[0]} but the calibration is for {width}x{height}"
            )

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rectified (left, right), same size and type as the inputs."""
        self.check_size(left)
        self.check_size(right)
        left_out = cv2.remap(left, *self._left_maps, self.interpolation)
        right_out = cv2.remap(right, *self._right_maps, self.interpolation)
        return left_out, right_out

    def rectify_points(self, uv: np.ndarray, side: Literal["left", "right"]) -> np.ndarray:
        """Raw pixel coordinates (N, 2) of one camera -> rectified pixel coordinates (N, 2)."""
        c = self.calibration
        k, d, r, p = (c.K1, c.D1, c.R1, c.P1) if side == "left" else (c.K2, c.D2, c.R2, c.P2)
        points = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        return cv2.undistortPoints(points, k, d, R=r, P=p).reshape(-1, 2)

    def rig(self, **pose) -> StereoRig:
        """The rectified StereoRig (see StereoCalibration.rectified_rig for the pose arguments)."""
        return self.calibration.rectified_rig(**pose)


def triangulate_calibrated(
    calibration: StereoCalibration, uv_left: np.ndarray, uv_right: np.ndarray
) -> np.ndarray:
    """Raw (distorted, unrectified) pixels (N, 2) of each camera -> points (N, 3) in the left camera frame.

    Points are undistorted to normalised coordinates first, so the projection matrices are
    [I | 0] and [R | T] (linear DLT triangulation, cv2.triangulatePoints).
    """
    c = calibration
    left_norm = cv2.undistortPoints(np.asarray(uv_left, np.float64).reshape(-1, 1, 2), c.K1, c.D1)
    right_norm = cv2.undistortPoints(np.asarray(uv_right, np.float64).reshape(-1, 1, 2), c.K2, c.D2)
    projection_left = np.hstack([np.eye(3), np.zeros((3, 1))])  # (3, 4)
    projection_right = np.hstack([c.R, c.T.reshape(3, 1)])  # (3, 4)
    homogeneous = cv2.triangulatePoints(
        projection_left, projection_right, left_norm.reshape(-1, 2).T, right_norm.reshape(-1, 2).T
    )  # (4, N)
    return (homogeneous[:3] / homogeneous[3]).T
