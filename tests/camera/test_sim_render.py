"""Simulator frames: contract, determinism, ground truth against the rig, occlusion, appearance."""

import numpy as np
import pytest
from swarmtrack_camera.sim import Scenario, SimFrame, Simulator


def _scenario(**fields) -> Scenario:
    return Scenario.model_validate(fields)


def _static(positions, yaw_deg=None, **fields) -> Scenario:
    motion = {"type": "static", "positions_m": positions}
    if yaw_deg is not None:
        motion["yaw_deg"] = yaw_deg
    return _scenario(n_drones=len(positions), motion=motion, **fields)


@pytest.fixture(scope="module")
def paper_frames():
    """A few frames of the paper's 10-drone flocking case."""
    scenario = _scenario(n_drones=10, seed=4)
    rig = scenario.build_rig()
    sim = Simulator(scenario, rig)
    return rig, [sim.step() for _ in range(5)]


def test_frame_contract(paper_frames):
    """SimFrame carries the fields, shapes and dtypes the camera service relies on."""
    _, frames = paper_frames
    for seq, frame in enumerate(frames):
        assert isinstance(frame, SimFrame)
        assert frame.seq == seq and frame.t == pytest.approx(seq / 25.0)
        for image in (frame.left, frame.right):
            assert image.shape == (800, 800, 3) and image.dtype == np.uint8
        np.testing.assert_array_equal(frame.ids, np.arange(1, 11))
        assert frame.ids.dtype == np.int64
        assert frame.positions_world.shape == frame.velocities_world.shape == (10, 3)
        assert frame.boxes_left.shape == frame.boxes_right.shape == (10, 4)
        for visible in (frame.visible_left, frame.visible_right):
            assert visible.shape == (10,) and ((0 <= visible) & (visible <= 1)).all()
    # Positions advance by velocity * dt between frames (semi-implicit Euler, no wall contact here).
    step = frames[1].positions_world - frames[0].positions_world
    np.testing.assert_allclose(step, frames[1].velocities_world / 25.0, atol=1e-9)


def test_same_seed_same_frames_other_seed_differs():
    """Frames (images and truth) are a pure function of the scenario, seed included."""
    def run(seed):
        scenario = _scenario(n_drones=6, seed=seed)
        sim = Simulator(scenario, scenario.build_rig())
        return [sim.step() for _ in range(3)]

    first, second, other = run(1), run(1), run(2)
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a.left, b.left)
        np.testing.assert_array_equal(a.right, b.right)
        np.testing.assert_array_equal(a.positions_world, b.positions_world)
        np.testing.assert_array_equal(a.boxes_left, b.boxes_left)
    assert not np.array_equal(first[2].positions_world, other[2].positions_world)
    assert not np.array_equal(first[2].left, other[2].left)


def test_boxes_contain_projected_centres(paper_frames):
    """Each truth box contains StereoRig.project of the drone's centre, in both views."""
    rig, frames = paper_frames
    for frame in frames:
        uv_left, uv_right, _ = rig.project(frame.positions_world)
        for uv, boxes in ((uv_left, frame.boxes_left), (uv_right, frame.boxes_right)):
            assert np.isfinite(boxes).all()
            assert (boxes[:, 0] < uv[:, 0]).all() and (uv[:, 0] < boxes[:, 2]).all()
            assert (boxes[:, 1] < uv[:, 1]).all() and (uv[:, 1] < boxes[:, 3]).all()


def test_views_agree_on_rows_and_disparity_matches_depth(paper_frames):
    """Rectified truth: same rows in both views; box-centre disparity is fx * B / Z of the drone."""
    rig, frames = paper_frames
    for frame in frames:
        left, right = frame.boxes_left, frame.boxes_right
        np.testing.assert_allclose(left[:, [1, 3]], right[:, [1, 3]], atol=1.0)
        _, _, depth = rig.project(frame.positions_world)
        disparity = (left[:, 0] + left[:, 2]) / 2 - (right[:, 0] + right[:, 2]) / 2
        assert (disparity > 0).all()
        # A 30 cm drone spans +-0.15 m of depth, which moves its box edges' disparity by ~1 px at 3 m.
        np.testing.assert_allclose(disparity, rig.fx * rig.baseline_m / depth, atol=1.5)


def test_rendered_silhouette_matches_truth_box():
    """Pixels the drone clearly changed (noise off, plain sky) span the truth box to within a pixel.

    "Clearly": by more than ~a fifth of the drone-sky contrast, as faint anti-aliasing spill does not count.
    """
    scenario = _static([[0.2, 0.1, -0.1]], yaw_deg=[20.0], noise={"sigma": 0.0}, background={"type": "sky"})
    rig = scenario.build_rig()
    sim = Simulator(scenario, rig)
    frame = sim.step()
    backgrounds = sim.backgrounds  # the static scene behind the drone
    for image, background, box in ((frame.left, backgrounds[0], frame.boxes_left[0]),
                                   (frame.right, backgrounds[1], frame.boxes_right[0])):
        changed = np.abs(image.astype(int) - background.astype(int)).max(axis=2) > 40
        rows, cols = np.nonzero(changed)
        np.testing.assert_allclose([cols.min(), rows.min(), cols.max(), rows.max()], box, atol=1.0)


def test_drone_behind_another_is_mostly_hidden():
    """Scripted occlusion: a drone 0.6 m straight behind another (seen from the rig) is mostly hidden."""
    # The rig stands on -Y looking along +Y, so larger y is farther away.
    hidden = _static([[0.0, -0.3, 0.0], [0.0, 0.3, 0.0]], yaw_deg=[0.0, 0.0])
    frame = Simulator(hidden, hidden.build_rig()).step()
    for visible in (frame.visible_left, frame.visible_right):
        assert visible[0] > 0.99
        assert visible[1] < 0.3
    # Control: the same far drone alone is fully visible.
    alone = _static([[0.0, 0.3, 0.0]], yaw_deg=[0.0])
    frame_alone = Simulator(alone, alone.build_rig()).step()
    assert frame_alone.visible_left[0] > 0.99 and frame_alone.visible_right[0] > 0.99
    # Its truth box does not depend on the occluder.
    np.testing.assert_allclose(frame.boxes_left[1], frame_alone.boxes_left[0])


def test_image_border_clips_box_and_visibility():
    """A drone half out of the image: box clipped to the border, visibility strictly between 0 and 1."""
    # 400 px wide: at 3 m the view spans +-1 m, so a drone at x = 0.85 pokes out on the right.
    scenario = _static([[0.85, 0.0, 0.0]], yaw_deg=[0.0], camera={"width": 400, "height": 400})
    frame = Simulator(scenario, scenario.build_rig()).step()
    assert frame.boxes_left[0, 2] == pytest.approx(400 - 0.5)
    assert 0.1 < frame.visible_left[0] < 0.95
    assert frame.visible_right[0] > frame.visible_left[0]  # the right camera sees it further inward


def test_drone_outside_the_view_has_nan_box_and_zero_visibility():
    """A drone entirely outside the field of view gets a NaN box row and visibility 0."""
    scenario = _static([[0.8, 0.0, 0.0], [0.0, 0.0, 0.0]], camera={"width": 200, "height": 200, "cx": 100, "cy": 100})
    frame = Simulator(scenario, scenario.build_rig()).step()
    assert np.isnan(frame.boxes_left[0]).all() and frame.visible_left[0] == 0.0
    assert np.isfinite(frame.boxes_left[1]).all() and frame.visible_left[1] > 0.99


@pytest.mark.parametrize("background", ["sky", "clouds", "ground", "buildings"])
def test_visible_drones_are_dark_against_the_background(background):
    """Inside every well-visible box there are pixels much darker than the scene around it."""
    scenario = _scenario(n_drones=10, seed=8, background={"type": background}, camera={"elevation_deg": 15})
    frame = Simulator(scenario, scenario.build_rig()).step()
    for image, boxes, visible in ((frame.left, frame.boxes_left, frame.visible_left),
                                  (frame.right, frame.boxes_right, frame.visible_right)):
        grey = image.mean(axis=2)
        for box in boxes[visible > 0.5]:
            x0, y0, x1, y1 = np.round(box).astype(int)
            assert grey[y0:y1 + 1, x0:x1 + 1].min() < 90
        assert np.median(grey) > 100


def test_sensor_noise_has_the_configured_sigma_and_changes_every_frame():
    """Two frames of a static scene differ by noise of std sigma * sqrt(2) per pixel."""
    scenario = _static([[0.0, 0.0, 0.0]], noise={"sigma": 2.0}, background={"type": "sky"})
    sim = Simulator(scenario, scenario.build_rig())
    first, second = sim.step(), sim.step()
    difference = first.left.astype(float) - second.left.astype(float)
    assert difference.std() == pytest.approx(2.0 * np.sqrt(2.0), rel=0.05)
    left_right = first.left.astype(float) - first.right.astype(float)
    assert left_right[:100, :100].std() > 2.0  # views get independent noise


def test_sensor_noise_saturates_at_black_and_white_as_a_signed_add_would():
    """The pool's noise, added in place, equals the clipped sum of the image and signed noise, at
    the extremes too (a sigma this large saturates many pixels)."""
    from swarmtrack_camera.sim.render import NoisePool

    shape = (40, 50, 3)
    pool = NoisePool(shape, sigma=60.0, rng=np.random.default_rng(1))
    image = np.random.default_rng(2).integers(0, 256, shape).astype(np.uint8)
    image[:5] = 0
    image[5:10] = 255
    noisy = image.copy()
    pool.add_to(noisy, np.random.default_rng(3))
    offset = int(np.random.default_rng(3).integers(0, NoisePool.SPARE + 1))  # the offset add_to drew
    values = np.clip(np.round(np.random.default_rng(1).normal(0.0, 60.0, image.size + NoisePool.SPARE)), -127, 127)
    expected = np.clip(image.astype(int) + values[offset:offset + image.size].reshape(shape), 0, 255)
    assert np.array_equal(noisy, expected)
    assert (noisy == 0).sum() > image.size // 20 and (noisy == 255).sum() > image.size // 20


def test_drones_look_different_from_different_angles():
    """The same drone seen from the side and from above has a different silhouette shape."""
    shapes = []
    for elevation in (0.0, 60.0):
        scenario = _static([[0.0, 0.0, 0.0]], yaw_deg=[30.0], camera={"elevation_deg": elevation})
        box = Simulator(scenario, scenario.build_rig()).step().boxes_left[0]
        shapes.append((box[3] - box[1]) / (box[2] - box[0]))
    assert shapes[1] > 1.5 * shapes[0]  # from above the rotor cross is much taller than edge-on


def test_randomisation_varies_size_and_brightness():
    """Size jitter changes drones' box sizes; a lighting gain brightens the whole image."""
    positions = [[-0.5, 0.0, 0.0], [0.5, 0.0, 0.0]]
    plain = _static(positions, yaw_deg=[0.0, 0.0], noise={"sigma": 0.0})
    jittered = _static(positions, yaw_deg=[0.0, 0.0], noise={"sigma": 0.0},
                       randomisation={"drone_size_jitter": 0.3, "lighting_gain": [1.3, 1.3]})
    a, b = (Simulator(s, s.build_rig()).step() for s in (plain, jittered))
    width_a, width_b = (f.boxes_left[:, 2] - f.boxes_left[:, 0] for f in (a, b))
    assert not np.allclose(width_a, width_b, rtol=0.01)
    assert b.left.mean() > 1.1 * a.left.mean()
