"""Classical detections -> stereo matching -> triangulation on simulator frames."""

import numpy as np

from swarmtrack_camera.sim import Simulator, load_scenario
from swarmtrack_detector.backends import ClassicalConfig, create_backend
from swarmtrack_triangulator.core import StereoMatchConfig, box_centres, match_stereo, triangulate


def test_simulated_swarm_is_located_in_3d():
    """paper_10 (10 drones, rig 3 m away): most drones get a stereo pair, and the triangulated
    box centres land within a few centimetres of the true drone centres (the paper reports a
    6.8 cm mean error); the predicted depth sigma is not smaller than the observed spread."""
    scenario = load_scenario("paper_10")
    rig = scenario.build_rig()
    sim = Simulator(scenario, rig)
    detector = create_backend(ClassicalConfig())
    cfg = StereoMatchConfig()
    errors, depth_errors, depth_sigmas, paired, visible = [], [], [], 0, 0
    for step in range(100):
        frame = sim.step()
        if step % 5:
            continue
        left, right = detector.detect_pair(frame.left, frame.right)
        pairs = match_stereo(left, right, rig, cfg)
        centres_l, centres_r = box_centres(left[pairs[:, 0]]), box_centres(right[pairs[:, 1]])
        xyz_cam, cov_cam = triangulate(centres_l, centres_r[:, 0], rig)
        truth_cam = rig.world_to_camera(frame.positions_world)  # (N, 3)
        nearest = np.argmin(np.linalg.norm(xyz_cam[:, None] - truth_cam[None], axis=2), axis=1)
        errors.extend(np.linalg.norm(xyz_cam - truth_cam[nearest], axis=1))
        depth_errors.extend(xyz_cam[:, 2] - truth_cam[nearest, 2])
        depth_sigmas.extend(np.sqrt(cov_cam[:, 2, 2]))
        paired += len(pairs)
        visible += int(np.sum((frame.visible_left >= 0.5) & (frame.visible_right >= 0.5)))
    errors = np.asarray(errors)
    assert paired >= 0.9 * visible
    assert np.median(errors) < 0.04
    assert np.mean(errors < 0.15) > 0.9
    # The covariance (rig.centre_sigma_px) must not claim more precision than the boxes give.
    robust_depth_sigma = 1.4826 * np.median(np.abs(np.asarray(depth_errors) - np.median(depth_errors)))
    assert robust_depth_sigma < np.median(depth_sigmas)
