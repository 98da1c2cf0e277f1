"""Scripted runs for the evaluation tests: truth, detections -> the real triangulation -> our tracker."""

import numpy as np
import pytest

from swarmtrack_eval.evaluate import Recording
from swarmtrack_shared import schemas
from swarmtrack_shared.rig import StereoRig
from swarmtrack_tracker.core import Tracker3D, TrackerConfig
from swarmtrack_tracker.core.messages import measurement_arrays, tracks_message
from swarmtrack_triangulator.core import StereoMatchConfig
from swarmtrack_triangulator.core import points_message

FPS = 25.0
DRONE_HALF_M = 0.15
EPOCH_S = 1000.0


def scripted_recording(n_drones: int = 6, frames: int = 60, centre_sigma_px: float = 0.25, seed: int = 0,
                       distance_m: float = 3.0) -> Recording:
    """Drones on parallel straight lines 0.6 m apart, seen by a rig ``distance_m`` away.

    Box centres get Gaussian noise of ``centre_sigma_px`` in each view, so the disparity error
    has sigma sqrt(2) * centre_sigma_px; the points come from the triangulator's own code and the
    tracks from our tracker core, as the services would publish them.
    """
    rng = np.random.default_rng(seed)
    rig = StereoRig.looking_at(distance_m)
    start = np.stack([np.linspace(-0.75, 0.75, n_drones), np.zeros(n_drones), np.linspace(-0.4, 0.4, n_drones)], 1)
    velocity = np.array([0.0, 0.0, 0.25])  # m/s, all alike so the lines never cross
    tracker, match_cfg = Tracker3D(TrackerConfig()), StereoMatchConfig()
    truth, points, tracks = {}, {}, {}
    for seq in range(frames):
        t = EPOCH_S + seq / FPS  # capture time
        positions = start + velocity * (seq / FPS - 1.0)  # (N, 3), around the cube centre
        uv_left, uv_right, depth = rig.project(positions)
        half = rig.fx * DRONE_HALF_M / depth  # (N,) box half size, px

        def boxes(uv):
            return np.stack([uv[:, 0] - half, uv[:, 1] - half, uv[:, 0] + half, uv[:, 1] + half], 1)  # (N, 4)

        box_left, box_right = boxes(uv_left), boxes(uv_right)
        truth[seq] = schemas.TruthMsg(rig_id="rig0", seq=seq, capture_time_s=t, drones=[
            schemas.TruthDrone(id=i + 1, position=tuple(positions[i]), velocity=tuple(velocity),
                               box_left=tuple(box_left[i]), box_right=tuple(box_right[i]),
                               visible_left=1.0, visible_right=1.0) for i in range(n_drones)])
        shift_left = np.repeat(rng.normal(0, centre_sigma_px, (n_drones, 2)), 2, axis=0).reshape(n_drones, 4)
        shift_right = np.zeros((n_drones, 4))
        shift_right[:, [0, 2]] = rng.normal(0, centre_sigma_px, (n_drones, 1))
        shift_right[:, [1, 3]] = shift_left[:, [1, 3]]  # rectified: the same row in both views
        detections = schemas.DetectionsMsg(
            rig_id="rig0", seq=seq, capture_time_s=t, width=rig.width, height=rig.height,
            left=[schemas.Detection(box=tuple(b), score=0.9) for b in box_left + shift_left],
            right=[schemas.Detection(box=tuple(b), score=0.9) for b in box_right + shift_right])
        points[seq] = points_message(detections, rig, match_cfg, "test")
        tracks[seq] = tracks_message(tracker.update(t, *measurement_arrays(points[seq])), points[seq], "test")
    return Recording(scenario="scripted", rig=rig, fps=FPS, frames_sent=frames, truth=truth, points=points,
                     tracks=tracks, detected_seqs=frozenset(points),
                     truth_arrivals={s: m.capture_time_s for s, m in truth.items()})


@pytest.fixture(scope="session")
def recording() -> Recording:
    return scripted_recording()
