"""Stereo matching and triangulation (swarmtrack_triangulator.core)."""

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from swarmtrack_shared.rig import StereoRig
from swarmtrack_triangulator.core import StereoMatchConfig, match_stereo, pair_costs, triangulate, unmatched

# Unequal focal lengths and an off-centre principal point catch fx/fy and cx/cy mix-ups.
RIG = StereoRig(fx=600.0, fy=640.0, cx=410.0, cy=385.0, baseline_m=0.12, centre_sigma_px=0.5)
DRONE_M = 0.3


def boxes_for(points_cam: np.ndarray, rig: StereoRig = RIG, size_m: float = DRONE_M, score: float = 0.9):
    """Left and right detections (N, 6) of drones of ``size_m`` at camera-frame points (N, 3)."""
    uv_l, uv_r, depth = rig.project(rig.camera_to_world(points_cam))
    half_w = 0.5 * rig.fx * size_m / depth
    half_h = 0.5 * rig.fy * size_m / depth

    def rows(uv):
        return np.stack(
            [
                uv[:, 0] - half_w,
                uv[:, 1] - half_h,
                uv[:, 0] + half_w,
                uv[:, 1] + half_h,
                np.full(len(uv), score),
                np.zeros(len(uv)),
            ],
            axis=1,
        )

    return rows(uv_l), rows(uv_r)


def random_points(rng, n):
    return np.stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n), rng.uniform(2.0, 6.0, n)], axis=1)


def test_triangulate_matches_opencv_triangulate_points():
    """On exact projections (rig.projection_matrices) both methods recover the same 3D points."""
    rng = np.random.default_rng(1)
    points = random_points(rng, 200)
    p_left, p_right = RIG.projection_matrices()
    homogeneous = np.hstack([points, np.ones((len(points), 1))])
    uv_l = (p_left @ homogeneous.T).T
    uv_l = uv_l[:, :2] / uv_l[:, 2:]
    uv_r = (p_right @ homogeneous.T).T
    uv_r = uv_r[:, :2] / uv_r[:, 2:]
    xyz, _ = triangulate(uv_l, uv_r[:, 0], RIG)
    reference = cv2.triangulatePoints(p_left, p_right, uv_l.T, uv_r.T)
    reference = (reference[:3] / reference[3]).T
    np.testing.assert_allclose(xyz, reference, atol=1e-6)
    np.testing.assert_allclose(xyz, points, atol=1e-9)


def test_point_straight_ahead_has_the_textbook_disparity():
    """A point 3 m ahead on the optical axis sits at disparity fx * B / 3 and triangulates back."""
    _, uv_r, _ = RIG.project(RIG.camera_to_world(np.array([[0.0, 0.0, 3.0]])))
    assert RIG.cx - uv_r[0, 0] == pytest.approx(RIG.fx * RIG.baseline_m / 3.0)
    xyz, cov = triangulate(np.array([[RIG.cx, RIG.cy]]), uv_r[:, 0], RIG)
    np.testing.assert_allclose(xyz[0], [0.0, 0.0, 3.0], atol=1e-12)
    # On the axis the depth variance is the rig's stereo noise floor.
    assert np.sqrt(cov[0, 2, 2]) == pytest.approx(float(RIG.depth_sigma(3.0)))


def test_covariance_matches_monte_carlo():
    """First-order covariance agrees with the sample covariance of noisy pixel measurements."""
    rng = np.random.default_rng(2)
    points = np.array([[0.6, -0.4, 2.5], [-1.0, 0.8, 4.0], [0.2, 0.1, 3.0]])
    uv_l, uv_r, _ = RIG.project(RIG.camera_to_world(points))
    _, cov = triangulate(uv_l, uv_r[:, 0], RIG)
    n = 100_000
    sigma = RIG.centre_sigma_px
    for i in range(len(points)):
        noisy_l = uv_l[i] + rng.normal(0.0, sigma, (n, 2))
        noisy_r = uv_r[i, 0] + rng.normal(0.0, sigma, n)
        samples, _ = triangulate(noisy_l, noisy_r, RIG)
        empirical = np.cov(samples.T)
        assert np.linalg.norm(empirical - cov[i]) / np.linalg.norm(cov[i]) < 0.03
        # The off-diagonal X-Z coupling is what a diagonal model would miss.
        assert np.sign(empirical[0, 2]) == np.sign(cov[i, 0, 2])


def test_triangulate_rejects_bad_input():
    """Non-positive disparity and mismatched lengths raise instead of returning garbage."""
    with pytest.raises(ValueError):
        triangulate(np.array([[400.0, 400.0]]), np.array([400.0]), RIG)
    with pytest.raises(ValueError):
        triangulate(np.array([[400.0, 400.0]]), np.array([390.0, 380.0]), RIG)


def test_match_recovers_shuffled_pairs_and_triangulates():
    """Random scene, right detections shuffled: the assignment undoes the shuffle."""
    rng = np.random.default_rng(3)
    points = random_points(rng, 12)
    left, right = boxes_for(points)
    left_order, right_order = rng.permutation(12), rng.permutation(12)
    left, right = left[left_order], right[right_order]
    pairs = match_stereo(left, right, RIG, StereoMatchConfig())
    assert len(pairs) == 12
    # Each pair must refer to the same original drone.
    assert np.array_equal(left_order[pairs[:, 0]], right_order[pairs[:, 1]])
    assert np.all(np.diff(pairs[:, 0]) > 0)
    centres_l = (left[pairs[:, 0], 0:2] + left[pairs[:, 0], 2:4]) / 2
    centres_r = (right[pairs[:, 1], 0:2] + right[pairs[:, 1], 2:4]) / 2
    xyz, _ = triangulate(centres_l, centres_r[:, 0], RIG)
    np.testing.assert_allclose(xyz, points[left_order[pairs[:, 0]]], atol=1e-9)


def test_drones_on_one_row_told_apart_by_disparity_and_size():
    """Three drones on one image row at 2, 2.5 and 3 m: wrong pairings pass every gate, and
    the box-size agreement and the size-predicted disparity each pick the truth on their own."""
    depths = np.array([2.0, 2.5, 3.0])
    u_left = np.array([420.0, 440.0, 460.0])  # close enough that the views interleave
    v = 420.0
    points = np.stack([(u_left - RIG.cx) * depths / RIG.fx, (v - RIG.cy) * depths / RIG.fy, depths], axis=1)
    left, right = boxes_for(points)
    right = right[::-1]
    truth = [[0, 2], [1, 1], [2, 0]]
    _, admissible = pair_costs(left, right, RIG, StereoMatchConfig())
    wrong = admissible.copy()
    wrong[[0, 1, 2], [2, 1, 0]] = False
    assert wrong.sum() >= 2  # the gates alone leave the assignment ambiguous
    assert match_stereo(left, right, RIG, StereoMatchConfig()).tolist() == truth
    size_only = StereoMatchConfig(object_size_m=None)
    assert match_stereo(left, right, RIG, size_only).tolist() == truth
    disparity_only = StereoMatchConfig(size_weight=0.0)
    assert match_stereo(left, right, RIG, disparity_only).tolist() == truth


def test_unpartnered_detections_stay_unmatched():
    """An extra right box off every left row and a left box with negative disparity get no pair."""
    rng = np.random.default_rng(4)
    points = random_points(rng, 5)
    left, right = boxes_for(points)
    stray_right = right[:1].copy()
    stray_right[0, [1, 3]] += 150.0  # 150 px down: outside the epipolar gate
    right = np.vstack([right, stray_right])
    bad_left = left[:1].copy()
    bad_left[0, [0, 2]] = right[0, [0, 2]] - 30.0  # left of its right twin: negative disparity
    bad_left[0, [1, 3]] = 5.0, 35.0
    left = np.vstack([left, bad_left])
    pairs = match_stereo(left, right, RIG, StereoMatchConfig())
    assert len(pairs) == 5
    left_free, right_free = unmatched(pairs, len(left), len(right))
    assert left_free.tolist() == [5] and right_free.tolist() == [5]


def test_gates_reject_size_class_and_depth():
    """Pairs with mismatched size, a disparity outside the depth range, or (when asked) class are
    refused; by default the class may differ between the views (a multi-class model's close call)."""
    left, right = boxes_for(np.array([[0.0, 0.0, 3.0]]))
    cfg = StereoMatchConfig()
    assert len(match_stereo(left, right, RIG, cfg)) == 1
    big = right.copy()
    big[0, 2:4] += 60.0  # far larger box
    assert len(match_stereo(left, big, RIG, cfg)) == 0
    other_class = right.copy()
    other_class[0, 5] = 1.0
    assert len(match_stereo(left, other_class, RIG, cfg)) == 1
    assert len(match_stereo(left, other_class, RIG, StereoMatchConfig(require_same_class=True))) == 0
    # 3 m is beyond a 2.5 m maximum depth: disparity too small.
    assert len(match_stereo(left, right, RIG, StereoMatchConfig(max_depth_m=2.5))) == 0
    assert match_stereo(np.zeros((0, 6)), right, RIG, cfg).shape == (0, 2)


def test_config_validation():
    """Configs forbid unknown keys, an inverted depth range and an oversize factor below 1."""
    with pytest.raises(ValidationError):
        StereoMatchConfig(max_row_px=3)
    with pytest.raises(ValidationError):
        StereoMatchConfig(min_depth_m=5.0, max_depth_m=4.0)
    with pytest.raises(ValidationError, match="oversize_tolerance"):
        StereoMatchConfig(oversize_tolerance=(1.25, 0.8))


def test_measured_disparities_pick_the_right_partner_among_lookalikes():
    """Two same-size drones on one row: box geometry alone is ambiguous, the measurement is not."""
    from swarmtrack_shared.rig import StereoRig
    from swarmtrack_triangulator.core import StereoMatchConfig, match_stereo

    rig = StereoRig()
    left = np.array([[300, 390, 340, 410, 0.9, 0], [420, 390, 460, 410, 0.9, 0]], float)
    right = np.array([[280, 390, 320, 410, 0.9, 0], [300, 390, 340, 410, 0.9, 0]], float)
    measured = np.array([20.0, 120.0])  # left 0 -> right 0 (d=20), left 1 -> right 1 (d=120)
    pairs = match_stereo(left, right, rig, StereoMatchConfig(object_size_m=None), measured)
    assert pairs.tolist() == [[0, 0], [1, 1]]
    # A partner whose box disparity contradicts the measurement is refused outright.
    pairs = match_stereo(left[:1], right[1:], rig, StereoMatchConfig(), np.array([20.0]))
    assert len(pairs) == 0


def test_covariance_with_a_measured_disparity_matches_monte_carlo():
    from swarmtrack_shared.rig import StereoRig
    from swarmtrack_triangulator.core import triangulate

    rig = StereoRig(centre_sigma_px=0.5)
    rng = np.random.default_rng(3)
    uv, disparity, sigma_d = np.array([[450.0, 380.0]]), 24.0, 0.1
    _, cov = triangulate(uv, uv[:, 0] - disparity, rig, np.array([sigma_d]))
    n = 200_000
    noisy_uv = uv + rng.normal(0, rig.centre_sigma_px, (n, 2))
    noisy_d = disparity + rng.normal(0, sigma_d, n)
    xyz, _ = triangulate(noisy_uv, noisy_uv[:, 0] - noisy_d, rig)
    np.testing.assert_allclose(cov[0], np.cov(xyz.T), rtol=0.05, atol=1e-7)
    # Depth is far sharper than with box centres (sigma_d = sqrt(2) * 0.5 px there).
    _, cov_boxes = triangulate(uv, uv[:, 0] - disparity, rig)
    assert cov[0, 2, 2] < cov_boxes[0, 2, 2] / 20


def test_an_oversized_box_gets_half_its_excess_as_extra_centre_error():
    """Boxes of a drone's size at their disparity get none; a box twice as wide (two drones
    merged into one blob) gets half the excess over 1.25x a drone's width; one 1.4x as tall
    (within the height's 1.5x of the frame's median aspect) none, 2x as tall half its excess."""
    from swarmtrack_triangulator.core import oversize_sigma_px

    rng = np.random.default_rng(4)
    left, right = boxes_for(random_points(rng, 8))
    disparity = (left[:, 0] + left[:, 2] - right[:, 0] - right[:, 2]) / 2  # (8,)
    per_disparity = DRONE_M / RIG.baseline_m

    def extra(l_boxes, r_boxes, d=disparity):
        return oversize_sigma_px(l_boxes, r_boxes, d, per_disparity, (1.25, 1.5), 4)

    np.testing.assert_allclose(extra(left, right), 0.0, atol=1e-9)
    width, height = left[:, 2] - left[:, 0], left[:, 3] - left[:, 1]  # (8,) px
    grown_l, grown_r = left.copy(), right.copy()
    grown_l[0, 2] += width[0]
    grown_r[0, 2] += width[0]
    grown_l[1, 3] += 0.4 * height[1]
    grown_r[1, 3] += 0.4 * height[1]
    grown_l[2, 3] += height[2]
    grown_r[2, 3] += height[2]
    out = extra(grown_l, grown_r)
    assert out[0] == pytest.approx(0.5 * (2.0 - 1.25) * width[0])
    assert out[1] == pytest.approx(0.0, abs=1e-9)
    assert out[2] == pytest.approx(0.5 * (2.0 - 1.5) * height[2])
    np.testing.assert_allclose(out[3:], 0.0, atol=1e-9)
    # Too few boxes for a median aspect: only the width is judged.
    few = extra(grown_l[:3], grown_r[:3], disparity[:3])
    assert few[0] == pytest.approx(out[0])
    np.testing.assert_allclose(few[1:], 0.0, atol=1e-9)


def test_extra_centre_error_acts_like_more_pixel_noise_on_each_box():
    """The extra error acts on xL, yL and xR independently (as centre_sigma_px does, which
    test_covariance_matches_monte_carlo checks), so it widens depth too."""
    rng = np.random.default_rng(5)
    points = random_points(rng, 5)
    uv_l, uv_r, _ = RIG.project(RIG.camera_to_world(points))
    extra = rng.uniform(0.0, 4.0, 5)  # px
    _, cov = triangulate(uv_l, uv_r[:, 0], RIG, None, extra)
    for i in range(5):
        noisier = RIG.model_copy(update={"centre_sigma_px": float(np.hypot(RIG.centre_sigma_px, extra[i]))})
        _, expected = triangulate(uv_l[i:i + 1], uv_r[i:i + 1, 0], noisier)
        np.testing.assert_allclose(cov[i], expected[0], rtol=1e-12, atol=1e-15)
    # With a measured disparity the extra error still reaches D (the detector's match of a
    # merged blob is no better than its box centres) but not through xL.
    sigma_d = np.full(5, 0.1)
    _, measured = triangulate(uv_l, uv_r[:, 0], RIG, sigma_d, extra)
    _, measured_plain = triangulate(uv_l, uv_r[:, 0], RIG, sigma_d)
    assert np.all(measured[:, 2, 2] > measured_plain[:, 2, 2])


def test_a_merged_blob_is_published_with_a_wider_covariance():
    """points_message: the point from two drones' boxes merged into one gets more covariance
    than the clean points of its frame, which keep theirs (oversize_tolerance None: all alike)."""
    from swarmtrack_shared import schemas
    from swarmtrack_triangulator.core import points_message

    rng = np.random.default_rng(6)
    points = random_points(rng, 8)
    left, right = boxes_for(points)
    width = left[0, 2] - left[0, 0]
    left[0, 2] += width
    right[0, 2] += width

    def dets(rows):
        return [schemas.Detection(box=tuple(r[:4]), score=float(r[4]), class_id=int(r[5])) for r in rows]

    msg = schemas.DetectionsMsg(rig_id="rig0", seq=1, capture_time_s=0.0, producer="test", width=800, height=800,
                                left=dets(left), right=dets(right))

    def sigmas(cfg):
        out = points_message(msg, RIG, cfg, "test")
        by_left_x = {round(p.left_box[0], 6): np.sqrt(np.trace(np.array(p.covariance))) for p in out.points}
        return np.array([by_left_x[round(x, 6)] for x in left[:, 0]])

    on, off = sigmas(StereoMatchConfig()), sigmas(StereoMatchConfig(oversize_tolerance=None))
    assert on[0] > 2 * off[0]
    np.testing.assert_allclose(on[1:], off[1:])


def test_a_point_carries_the_class_of_its_surer_view():
    """points_message: a pair whose views agree keeps their class; where they differ (a bird in
    the left view at 0.4, a drone in the right at 0.7) the point takes the surer view's class."""
    from swarmtrack_shared import schemas
    from swarmtrack_triangulator.core import points_message

    points = np.array([[-0.5, 0.0, 3.0], [0.5, 0.2, 3.5]])
    left, right = boxes_for(points)
    left[:, 5], right[:, 5] = [1, 1], [1, 0]  # both bird; bird / drone
    left[:, 4], right[:, 4] = [0.9, 0.4], [0.8, 0.7]

    def dets(rows):
        return [schemas.Detection(box=tuple(r[:4]), score=float(r[4]), class_id=int(r[5])) for r in rows]

    msg = schemas.DetectionsMsg(rig_id="rig0", seq=1, capture_time_s=0.0, producer="test", width=800, height=800,
                                left=dets(left), right=dets(right))
    out = points_message(msg, RIG, StereoMatchConfig(), "test")
    by_left_x = {round(p.left_box[0], 6): p for p in out.points}
    first, second = (by_left_x[round(x, 6)] for x in left[:, 0])
    assert (first.class_id, first.score) == (1, pytest.approx(0.8))
    assert (second.class_id, second.score) == (schemas.DRONE_CLASS, pytest.approx(0.4))
