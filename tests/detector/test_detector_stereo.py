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


def test_right_boxes_are_left_boxes_shifted_by_their_measured_disparity():
    """left_only stereo mode: each measured left box gets one right partner, same rows, size, score."""
    from swarmtrack_detector.stereo import right_boxes_from_disparities

    left = np.array([[100, 40, 120, 60, 0.9, 0], [300, 10, 330, 30, 0.5, 1], [5, 5, 9, 9, 0.3, 0]], np.float32)
    right = right_boxes_from_disparities(left, np.array([12.25, np.nan, 3.0]))
    assert right.shape == (2, 6) and right.dtype == np.float32
    np.testing.assert_allclose(right[0], [87.75, 40, 107.75, 60, 0.9, 0])
    np.testing.assert_allclose(right[1], [2, 5, 6, 9, 0.3, 0])  # the unmeasured box has no partner
    assert right_boxes_from_disparities(np.zeros((0, 6)), np.zeros(0)).shape == (0, 6)
    with pytest.raises(ValueError):
        right_boxes_from_disparities(left, np.zeros(2))


def test_left_only_pairs_pass_the_triangulators_gates_and_give_the_true_depth():
    """Guards stereo_mode left_only: the right boxes it builds must be matched by the
    triangulator (same rows, disparity range, size) one to one, with depths as accurate as the
    measured disparity allows."""
    from swarmtrack_detector.stereo import right_boxes_from_disparities
    from swarmtrack_triangulator.core import StereoMatchConfig, match_stereo

    sc = load_scenario("paper_10")
    rig = sc.build_rig()
    sim = Simulator(sc, rig)
    matched = total = 0
    for _ in range(10):
        f = sim.step()
        seen = (f.visible_left > 0.95) & (f.visible_right > 0.95)
        left = np.concatenate([f.boxes_left[seen], np.ones((seen.sum(), 2))], axis=1)  # truth boxes as detections
        left[:, 5] = 0
        disparities = stereo_disparities(f.left, f.right, left, 2.0, 200.0)
        right = right_boxes_from_disparities(left, disparities)
        pairs = match_stereo(left, right, rig, StereoMatchConfig(), disparities)
        # Right rows follow the measured left rows in order: the match must be that diagonal.
        measured_rows = np.flatnonzero(np.isfinite(disparities))
        assert [tuple(p) for p in pairs] == [(int(r), j) for j, r in enumerate(measured_rows)]
        matched, total = matched + len(pairs), total + len(left)
    assert matched / total > 0.98


def test_stereo_mode_setting(monkeypatch):
    """left_only is the default; both (the paper's two-view detection) is one variable away;
    left_only without disparities could find no right box and is refused."""
    from pydantic import ValidationError

    from swarmtrack_detector.settings import DetectorSettings

    assert DetectorSettings().stereo_mode == "left_only"
    monkeypatch.setenv("SWARMTRACK_DETECTOR_STEREO_MODE", "both")
    assert DetectorSettings().stereo_mode == "both"
    assert DetectorSettings(measure_disparity=False).measure_disparity is False  # both: fine
    monkeypatch.delenv("SWARMTRACK_DETECTOR_STEREO_MODE")
    with pytest.raises(ValidationError, match="measure_disparity"):
        DetectorSettings(measure_disparity=False)


def test_a_second_box_on_the_same_drone_gets_no_right_partner():
    """Guards against duplicate points: a lower-scoring box mostly inside another box at the same
    disparity is the same drone (it would become a second point and a false track); at another
    disparity it is another drone, in front or behind, and keeps its partner."""
    from swarmtrack_detector.stereo import right_boxes_from_disparities

    left = np.array([[100, 100, 140, 120, 0.9, 0], [110, 102, 125, 118, 0.4, 0], [105, 100, 130, 120, 0.3, 0]],
                    np.float32)
    right = right_boxes_from_disparities(left, np.array([20.0, 20.5, 35.0]))
    np.testing.assert_allclose(right[:, 0], [80, 70])  # the box at 20.5 px inside the first is dropped


def test_match_residual_tells_a_true_partner_from_the_best_of_bad_ones():
    """Guards left_only against partners that are not the object (occluded or merged in one view):
    the same blob shifted matches with a residual near 0; a blob half as dark does not (> 0.45)."""
    sky = np.full((60, 200, 3), 200, np.uint8)
    left, same, faded = sky.copy(), sky.copy(), sky.copy()
    left[20:30, 120:134] = 100
    same[20:30, 100:114] = 100
    faded[20:30, 100:114] = 150
    dets = np.array([[119, 19, 135, 31, 0.9, 0]], float)
    disp, residual = stereo_disparities(left, same, dets, 2.0, 60.0, return_residuals=True)
    assert abs(disp[0] - 20.0) < 0.1 and residual[0] < 0.05
    _, residual = stereo_disparities(left, faded, dets, 2.0, 60.0, return_residuals=True)
    assert residual[0] > 0.45  # well over the default gate, 0.35


def test_right_partners_gate_on_the_match_residual_then_drop_duplicates():
    """Guards left_only's choice of right boxes (plain arrays, no images): a box whose match
    residual is above the gate (or unmeasured, NaN) gets no partner, one at the gate keeps it; the
    gate comes before the duplicate rule, so a refused box does not take the partner of a box
    inside it; a second box on the same drone is still dropped."""
    from swarmtrack_detector.stereo import right_partners

    left = np.array([[100, 100, 140, 120, 0.9, 0],   # refused: residual over the gate
                     [110, 102, 125, 118, 0.6, 0],   # inside it, same disparity: kept (the first is gone)
                     [300, 50, 320, 70, 0.8, 0],     # at the gate: kept
                     [400, 50, 420, 70, 0.7, 0],     # no residual measured: refused
                     [302, 52, 318, 68, 0.5, 0]],    # a second box on the drone at x=300: dropped
                    np.float32)
    disparities = np.array([20.0, 20.5, 10.0, 12.0, 10.4])
    residuals = np.array([0.5, 0.1, 0.35, np.nan, 0.2])
    right = right_partners(left, disparities, residuals, max_match_residual=0.35)
    np.testing.assert_allclose(right[:, :4], [[89.5, 102, 104.5, 118], [290, 50, 310, 70]])
    np.testing.assert_allclose(right[:, 4], [0.6, 0.8])
    # With a looser gate the first box has its partner, and the box inside it is now the duplicate.
    loose = right_partners(left, disparities, residuals, max_match_residual=1.0)
    np.testing.assert_allclose(loose[:, 0], [80, 290])
    assert right_partners(np.zeros((0, 6)), np.zeros(0), np.zeros(0), 0.35).shape == (0, 6)
