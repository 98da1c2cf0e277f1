"""Sub-pixel disparity measured by matching each left box's object pixels in the right image."""

import numpy as np
import pytest

from swarmtrack_camera.sim import Simulator, load_scenario
from swarmtrack_detector.stereo import stereo_disparities


def box_centre(box):
    return np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])


@pytest.mark.parametrize("scenario", ["paper_10", "crisscross_10"])
def test_measured_disparity_is_sub_pixel_on_simulated_frames(scenario):
    """Guards the depth accuracy: box-centre disparities err by ~0.5 px (6 cm at 3 m)."""
    sc = load_scenario(scenario)
    rig = sc.build_rig()
    sim = Simulator(sc, rig)
    errors = []
    for _ in range(20):
        f = sim.step()
        seen = (f.visible_left > 0.95) & (f.visible_right > 0.95)
        true_disparity = rig.fx * rig.baseline_m / rig.world_to_camera(f.positions_world)[:, 2]  # (N,)
        dets = np.concatenate([f.boxes_left[seen], np.ones((seen.sum(), 2))], axis=1)  # truth boxes as detections
        measured = stereo_disparities(f.left, f.right, dets, 2.0, 200.0)
        errors.extend(measured - true_disparity[seen])
    errors = np.abs(np.array(errors))
    assert np.isfinite(errors).all()
    assert np.median(errors) < 0.15 and np.percentile(errors, 95) < 0.5


def test_no_measurement_without_an_object_or_outside_the_image():
    sky = np.full((100, 200, 3), 200, np.uint8)
    dets = np.array([[50, 40, 70, 60, 1, 0], [195, 40, 199, 43, 1, 0]], dtype=float)
    assert np.isnan(stereo_disparities(sky, sky, dets, 2.0, 60.0)).all()


def test_synthetic_shift_is_recovered_to_a_tenth_of_a_pixel():
    """A dark blob shifted by a known sub-pixel amount between the views."""
    yy, xx = np.mgrid[0:120, 0:300].astype(float)

    def blob(cx):
        darkness = 120 * np.exp(-(((xx - cx) / 6) ** 2 + ((yy - 60) / 4) ** 2))
        return np.repeat((220 - darkness)[..., None], 3, axis=2).astype(np.uint8)

    left, right = blob(180.0), blob(180.0 - 23.4)
    measured = stereo_disparities(left, right, np.array([[165, 48, 195, 72, 1, 0]], float), 2.0, 80.0)
    assert abs(measured[0] - 23.4) < 0.1
