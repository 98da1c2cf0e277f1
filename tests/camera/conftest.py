"""Helpers shared by the camera tests."""

import numpy as np
import pytest

from swarmtrack_camera.calibration import StereoCalibration


def toy_calibration(width: int, height: int) -> StereoCalibration:
    """An ideal rig whose rectified left camera is shifted by 3 px in x (visible in the remap)."""
    k = np.array([[50.0, 0, width / 2], [0, 50.0, height / 2], [0, 0, 1]])
    p1 = np.hstack([k, np.zeros((3, 1))])
    p1[0, 2] += 3.0
    p2 = p1.copy()
    p2[0, 3] = -50.0 * 0.1
    zeros = np.zeros((1, 5))
    return StereoCalibration(
        image_size=(width, height), K1=k, D1=zeros, K2=k, D2=zeros, R=np.eye(3),
        T=np.array([[-0.1], [0.0], [0.0]]), E=np.zeros((3, 3)), F=np.zeros((3, 3)),
        R1=np.eye(3), R2=np.eye(3), P1=p1, P2=p2, Q=np.eye(4),
    )


@pytest.fixture(name="toy_calibration")
def _toy_calibration():
    """Factory ``toy_calibration(width, height)`` of an ideal rig shifted 3 px by rectification."""
    return toy_calibration
