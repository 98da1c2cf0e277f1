"""ROI mode (swarmtrack_detector.roi): the planning arithmetic on its own, then the shipped model
detecting HD simulator frames in regions against the same model on the whole frames (real ONNX
Runtime)."""

import numpy as np
import pytest
from pydantic import ValidationError

from swarmtrack_detector.nms import box_iou
from swarmtrack_detector.roi import (
    GRID_PX,
    GuideMemory,
    RoiDetector,
    RoiSettings,
    Window,
    band_of,
    band_window,
    cut_tile,
    guide_squares,
    merge_rectangles,
    merged_windows,
    owned,
    plan_frame,
    scale_level,
    tile_rows_to_frame,
    union_area,
)

HD = (1080, 1920)
SETTINGS = RoiSettings(enabled=True)


def box(cx, cy, size):
    return [cx - size / 2, cy - size / 2, cx + size / 2, cy + size / 2]


def guided_windows(boxes, image_hw, settings):
    """The planner's windows for these guides: their squares, merged."""
    return merged_windows(*guide_squares(boxes, image_hw, settings))


def area(rects):
    return float(np.sum((rects[:, 2] - rects[:, 0]) * (rects[:, 3] - rects[:, 1])))


def test_scale_levels_never_enlarge_and_step_by_a_root_of_two():
    levels = scale_level(np.array([3.0, 1.0, 0.9, 0.70, 0.5, 0.3]))
    assert levels.tolist() == pytest.approx([1.0, 1.0, 2**-0.5, 0.5, 0.5, 2**-2])


def test_a_small_drone_is_seen_in_full_resolution_and_a_large_one_downscaled():
    small, large = guided_windows(np.array([box(300, 300, 20), box(1500, 600, 200)]), HD, SETTINGS)
    assert small.scale == 1.0 and large.scale == 0.25  # 200 px brought to at most object_px (64)
    for window, (cx, cy, size) in ((small, (300, 300, 20)), (large, (1500, 600, 200))):
        assert window.width >= SETTINGS.context * size
        assert window.width * window.scale >= SETTINGS.min_window_px
        room = (SETTINGS.context - 1) / 2  # the box's size times this on every side, at least
        assert window.contains(np.array([box(cx, cy, size)]), room=room)[0]
        # On the model's grid: the whole frame's stride lines, so a drone scores as in the whole frame.
        for edge in (window.x0, window.y0, window.x0 + window.width, window.y0 + window.height):
            assert edge * window.scale / GRID_PX == pytest.approx(round(edge * window.scale / GRID_PX), abs=0.05)


def test_windows_are_clipped_to_the_frame():
    (window,) = guided_windows(np.array([box(5, 1075, 40)]), HD, SETTINGS)
    assert window.x0 == 0 and window.y0 + window.height == 1080
    assert window.width < SETTINGS.context * 40 + 32  # cut by the corner, not shifted


def test_overlapping_windows_of_one_level_merge_and_distant_ones_do_not():
    near = guided_windows(np.array([box(500, 500, 40), box(530, 510, 40)]), HD, SETTINGS)
    assert len(near) == 1 and near[0].contains(np.array([box(500, 500, 40), box(530, 510, 40)])).all()
    far = guided_windows(np.array([box(500, 500, 40), box(1500, 500, 40)]), HD, SETTINGS)
    assert len(far) == 2


def test_merging_never_costs_more_pixels_than_the_rectangles_apart():
    rng = np.random.default_rng(3)
    for _ in range(20):
        corners = rng.uniform(0, 1000, (12, 2))
        rects = np.concatenate([corners, corners + rng.uniform(50, 200, (12, 2))], axis=1)
        merged = merge_rectangles(rects)
        assert area(merged) <= area(rects) + 1e-6
        for rect in rects:  # every rectangle is inside one merged rectangle
            assert any((m[:2] <= rect[:2] + 1e-9).all() and (m[2:] >= rect[2:] - 1e-9).all() for m in merged)


def merged_by_recomputing(rects):
    """The rule merge_rectangles follows, computed the slow way: every pair's saving again after
    each merge, the merged rectangle last."""
    rects = rects.astype(np.float64)
    while rects.shape[0] > 1:
        union = np.concatenate([np.minimum(rects[:, None, :2], rects[None, :, :2]),
                                np.maximum(rects[:, None, 2:], rects[None, :, 2:])], axis=2)
        sides = (rects[:, 2] - rects[:, 0]) * (rects[:, 3] - rects[:, 1])
        saving = sides[:, None] + sides[None, :] - (union[..., 2] - union[..., 0]) * (union[..., 3] - union[..., 1])
        np.fill_diagonal(saving, -np.inf)
        i, j = np.unravel_index(np.argmax(saving), saving.shape)
        if saving[i, j] < 0.0:
            break
        keep = np.ones(rects.shape[0], dtype=bool)
        keep[[i, j]] = False
        rects = np.concatenate([rects[keep], union[i, j][None]])
    return rects


def test_merging_picks_the_same_pairs_as_recomputing_every_saving():
    rng = np.random.default_rng(5)
    for trial in range(300):
        count = int(rng.integers(0, 40))
        corners = rng.uniform(0, 1000, (count, 2))
        sides = rng.uniform(20, 200, (count, 2))
        if trial % 2:  # on a grid, of few sizes: many pairs save the same, and the order breaks the ties
            corners, sides = np.round(corners / 32) * 32, np.round(sides / 32 + 1) * 32
        rects = np.concatenate([corners, corners + sides], axis=1)
        assert np.array_equal(merge_rectangles(rects), merged_by_recomputing(rects))


def test_the_union_area_counts_overlaps_once():
    rng = np.random.default_rng(6)
    for _ in range(50):
        corners = rng.integers(0, 60, (int(rng.integers(1, 12)), 2))
        rects = np.concatenate([corners, corners + rng.integers(1, 30, corners.shape)], axis=1).astype(float)
        painted = np.zeros((100, 100), dtype=bool)
        for x0, y0, x1, y1 in rects.astype(int):
            painted[y0:y1, x0:x1] = True
        assert union_area(rects) == painted.sum()
    assert union_area(np.zeros((0, 4))) == 0.0


def test_a_box_inside_a_coarser_window_by_one_level_gets_none_of_its_own():
    big, small = box(800, 500, 100), box(800, 470, 80)  # levels 0.5 and 0.71: one step apart
    windows = guided_windows(np.array([big, small]), HD, SETTINGS)
    assert [w.scale for w in windows] == [0.5]
    # Two steps apart (a far drone in front of a close one): it keeps its finer window.
    windows = guided_windows(np.array([box(800, 500, 200), box(800, 470, 30)]), HD, SETTINGS)
    assert sorted(w.scale for w in windows) == [0.25, 1.0]


@pytest.mark.parametrize("bands", [1, 3, 4, 7])
def test_the_bands_cover_every_row_within_as_many_frames(bands):
    settings = RoiSettings(enabled=True, discovery_bands=bands, band_overlap_px=16)
    for start in (0, 5):
        covered = np.zeros(HD[0], dtype=bool)
        for seq in range(start, start + bands):
            band = band_window(band_of(seq, bands), HD, settings)
            covered[int(band.y0):int(band.y0 + band.height)] = True
            assert band.width == HD[1] and band.scale == 0.5  # auto at 1920x1080
        assert covered.all()
    # Neighbouring bands overlap by at least band_overlap_px on each side (grown to the grid).
    if bands > 1:
        first, second = band_window(0, HD, settings), band_window(1, HD, settings)
        assert first.y0 + first.height - second.y0 >= 2 * 16
        assert second.y0 * second.scale % GRID_PX == 0


def test_discovery_scale_auto_follows_the_frame_size():
    settings = RoiSettings()
    assert [settings.band_scale(hw) for hw in [(800, 800), (1080, 1920), (2160, 3840), (512, 640)]] == [1, 0.5, 0.25, 1]
    assert RoiSettings(discovery_scale=0.7).band_scale(HD) == 0.7
    with pytest.raises(ValidationError, match="discovery_scale"):
        RoiSettings(discovery_scale=0)


def test_a_tile_maps_back_onto_the_frame():
    image = np.full((400, 600, 3), 230, np.uint8)
    image[100:140, 300:360] = 20
    window = Window(200.0, 40.0, 256.0, 256.0, 0.5)
    tile = cut_tile(image, window)
    assert tile.shape == (128, 128, 3)
    ys, xs = np.nonzero(tile[..., 0] < 125)
    tile_box = np.array([[xs.min(), ys.min(), xs.max() + 1, ys.max() + 1, 0.9, 0]], np.float32)
    (frame_box,) = tile_rows_to_frame(tile_box, window, (400, 600), 2.0)
    assert frame_box[:4] == pytest.approx([300, 100, 360, 140], abs=2.0)


def test_a_window_past_the_frame_is_padded_not_stretched():
    image = np.zeros((100, 100, 3), np.uint8)
    tile = cut_tile(image, Window(-20.0, 60.0, 64.0, 64.0, 1.0), pad_value=114)
    assert tile.shape == (64, 64, 3)
    assert (tile[:, :20] == 114).all() and (tile[40:, 20:] == 114).all() and (tile[:40, 20:] == 0).all()


def test_boxes_cut_by_an_inner_tile_edge_are_dropped_but_not_at_the_frame_edge():
    rows = np.array([[0, 10, 20, 30, 0.9, 0], [50, 50, 70, 70, 0.9, 0], [100, 10, 128, 30, 0.9, 0]], np.float32)
    inner = tile_rows_to_frame(rows, Window(100.0, 100.0, 128.0, 128.0, 1.0), (1000, 1000), 2.0)
    assert inner[:, 0].tolist() == [150]  # the left and the right box touch inner edges
    at_corner = tile_rows_to_frame(rows, Window(0.0, 0.0, 128.0, 128.0, 1.0), (1000, 1000), 2.0)
    assert at_corner[:, 0].tolist() == [0, 50]  # the left edge is the frame's


def test_a_box_an_earlier_window_holds_is_its_answer():
    fine = Window(0.0, 0.0, 200.0, 200.0, 1.0)
    band = Window(0.0, 0.0, 1000.0, 300.0, 0.5)
    inside, elsewhere = box(100, 100, 30), box(600, 100, 30)
    band_rows = np.array([[*inside, 0.8, 0], [*elsewhere, 0.8, 0]], np.float32)
    kept_fine, kept_band = owned([np.zeros((0, 6), np.float32), band_rows], [fine, band])
    assert kept_band[:, 0].tolist() == [elsewhere[0]]
    edge = np.array([[*box(190, 100, 30), 0.8, 0]], np.float32)  # in the fine window, but no room around it
    assert owned([np.zeros((0, 6), np.float32), edge], [fine, band])[1].shape[0] == 1


def test_no_recent_frame_or_too_many_regions_means_the_whole_frame():
    assert plan_frame(None, 7, HD, SETTINGS).whole_frame
    assert not plan_frame(np.zeros((0, 4)), 7, HD, SETTINGS).whole_frame  # known: nothing there
    crowd = np.array([box(x, y, 60) for x in range(60, 1900, 200) for y in range(60, 1060, 200)])
    assert plan_frame(crowd, 7, HD, SETTINGS).whole_frame


def test_the_union_shortcut_decides_as_the_merged_plan_does():
    # plan_frame calls a frame whole from its squares' union before merging them: the same call
    # as comparing the merged windows' pixels with the limit, on crowds of every density.
    rng = np.random.default_rng(7)
    decided = set()
    for trial in range(200):
        image_hw = (HD, (800, 800))[trial % 2]
        count = int(rng.integers(1, 120))
        centres = rng.uniform(0, [image_hw[1], image_hw[0]], (count, 2))
        sizes = rng.uniform(10, 80, (count, 1))
        guides = np.concatenate([centres - sizes / 2, centres + sizes / 2], axis=1)
        plan = plan_frame(guides, trial, image_hw, SETTINGS)
        merged = sum(int(np.prod(w.tile_hw)) for w in guided_windows(guides, image_hw, SETTINGS))
        band = band_window(band_of(trial, SETTINGS.discovery_bands), image_hw, SETTINGS)
        over = merged + int(np.prod(band.tile_hw)) > SETTINGS.max_pixel_fraction * image_hw[0] * image_hw[1]
        assert plan.whole_frame == over
        decided.add(over)
    assert decided == {True, False}


def test_guides_keep_the_newest_box_of_a_drone_and_the_drones_only_older_frames_saw():
    memory = GuideMemory(RoiSettings(enabled=True, guide_frames=2, guide_min_score=0.3))
    assert memory.guides(10) is None
    memory.remember(8, np.array([[*box(100, 100, 20), 0.9], [*box(500, 500, 20), 0.9]], np.float32))
    memory.remember(9, np.array([[*box(104, 101, 20), 0.9], [*box(900, 900, 20), 0.2]], np.float32))
    guides = memory.guides(10)
    assert guides.tolist() == [box(104, 101, 20), box(500, 500, 20)]  # 8's first drone is 9's; 0.2 too weak
    assert memory.guides(11).tolist() == [box(104, 101, 20)]  # frame 8 is beyond guide_frames
    assert memory.guides(12) is None
    # A sequence that starts again (a replay onto a running worker) is not hidden by the old one's frames.
    memory.remember(0, np.array([[*box(300, 300, 20), 0.9]], np.float32))
    assert memory.guides(1).tolist() == [box(300, 300, 20)] and memory.guides(10) is None


@pytest.fixture(scope="module")
def far_hd_frames():
    """hd_far_30: 30 drones of about 35 px in 1920x1080 frames."""
    from swarmtrack_camera.sim import Simulator, load_scenario

    scenario = load_scenario("hd_far_30")
    sim = Simulator(scenario, scenario.build_rig())
    return [sim.step() for _ in range(6)]


def test_roi_mode_finds_what_the_whole_frame_finds_at_a_fraction_of_the_pixels(far_hd_frames):
    from swarmtrack_detector.backends import OnnxConfig, create_backend

    backend = create_backend(OnnxConfig(execution_provider="cpu", intra_op_threads=1))
    roi = RoiDetector(backend, RoiSettings(enabled=True))
    found = total = 0
    for index, frame in enumerate(far_hd_frames):
        rows = roi.detect(frame.left, frame.seq)
        plan = roi.last_plan
        assert plan.whole_frame == (index == 0)  # the first frame has nothing to guide it
        if index == 0:
            continue
        assert plan.pixels < 0.4 * HD[0] * HD[1]
        whole = backend.detect(frame.left)
        whole, rows = whole[whole[:, 4] >= 0.5], rows[rows[:, 4] >= 0.5]
        total += whole.shape[0]
        found += int((box_iou(whole[:, :4], rows[:, :4]).max(axis=1) >= 0.5).sum())
        assert rows.shape[0] <= whole.shape[0] + 1  # no crop invents drones
    assert total >= 5 * 25 and found >= 0.97 * total


def test_a_region_on_the_grid_scores_as_the_whole_frame_and_one_off_it_does_not():
    """Why regions start on GRID_PX lines: a CNN is not shift-invariant below its stride. The
    shipped model's proposals in a region on the grid match the whole frame's for every drone well
    inside it; the same region shifted by 8 px changes some scores by far more."""
    from swarmtrack_camera.sim import Simulator, load_scenario
    from swarmtrack_detector.backends import OnnxConfig, create_backend

    backend = create_backend(OnnxConfig(execution_provider="cpu", intra_op_threads=1, verify=False))
    scenario = load_scenario("paper_30")
    image = Simulator(scenario, scenario.build_rig()).step().left
    whole = backend.propose_batch([image])[0]
    whole = whole[whole[:, 4] >= 0.3]

    def score_gap(offset: float) -> float:
        region = Window(6 * GRID_PX + offset, 6 * GRID_PX + offset, 13 * GRID_PX, 13 * GRID_PX, 1.0)
        rows = tile_rows_to_frame(backend.propose_batch([cut_tile(image, region)])[0], region, image.shape[:2], 2.0)
        inner = whole[Window(region.x0 + 64, region.y0 + 64, region.width - 128, region.height - 128, 1.0)
                      .contains(whole[:, :4])]
        assert inner.shape[0] >= 10
        iou = box_iou(inner[:, :4], rows[:, :4])
        return float(np.abs(inner[:, 4] - rows[iou.argmax(axis=1), 4]).max())

    assert score_gap(0.0) < 0.02
    assert score_gap(8.0) > 0.05
