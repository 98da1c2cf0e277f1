"""Helpers shared by the camera tests."""

import threading
import time

import numpy as np
import pytest

from swarmtrack_camera.calibration import StereoCalibration
from swarmtrack_shared import keys, schemas

FAKE_RIG, FAKE_WORKER = "rig0", "det-fake"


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


class FakeDetector:
    """A detector worker in name only: liveliness token, frames in, empty detections out (or,
    with ``answer=False``, none: a detector that holds its frames)."""

    def __init__(self, session, work_s: float = 0.0, answer: bool = True) -> None:
        self.work_s = work_s  # time "spent detecting" each frame before acknowledging it
        self.answer = answer
        self.frames: list[tuple[schemas.FrameHeader, np.ndarray, np.ndarray]] = []
        self.arrivals_wall: list[float] = []  # time.time() at each frame's arrival
        self._lock = threading.Lock()
        self._pub = session.declare_publisher(keys.detections(FAKE_RIG))
        self._sub = session.declare_subscriber(keys.frames(FAKE_RIG, FAKE_WORKER), self._on_frame)
        self._token = session.liveliness().declare_token(keys.detector_alive(FAKE_RIG, FAKE_WORKER))

    def _on_frame(self, sample) -> None:
        header, left, right = schemas.decode_frame(sample.payload.to_bytes(), sample.attachment.to_bytes())
        with self._lock:
            self.frames.append((header, left, right))
            self.arrivals_wall.append(time.time())
        if not self.answer:
            return
        time.sleep(self.work_s)
        ack = schemas.DetectionsMsg(rig_id=FAKE_RIG, seq=header.seq, capture_time_s=header.capture_time_s,
                                    producer=FAKE_WORKER, width=header.width, height=header.height, left=[],
                                    right=[])
        payload, attachment = schemas.encode(ack)
        self._pub.put(payload, attachment=attachment)

    def count(self) -> int:
        with self._lock:
            return len(self.frames)

    def close(self) -> None:
        for entity in (self._token, self._sub, self._pub):
            entity.undeclare()


@pytest.fixture(name="fake_detector")
def _fake_detector():
    """The class :class:`FakeDetector` (rig ``FAKE_RIG``, worker ``FAKE_WORKER``): ``fake_detector(session, work_s=...)``;
    close it before its session."""
    return FakeDetector
