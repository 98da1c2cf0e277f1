"""Classical (background-subtraction) backend on drawn sky scenes."""

import numpy as np
import pytest

from swarmtrack_detector.backends import ClassicalConfig, create_backend
from swarmtrack_detector.nms import iou_one_to_many
from swarmtrack_detector.testing import drone_scene, sky_background


def recall_and_false_positives(dets: np.ndarray, truth: np.ndarray, iou: float = 0.5) -> tuple[int, int]:
    matched: set[int] = set()
    hits = 0
    for box in truth:
        if len(dets) == 0:
            break
        overlaps = iou_one_to_many(box, dets[:, :4])
        overlaps[list(matched)] = 0.0
        best = int(np.argmax(overlaps))
        if overlaps[best] >= iou:
            hits += 1
            matched.add(best)
    return hits, len(dets) - len(matched)


@pytest.fixture(scope="module")
def backend():
    b = create_backend(ClassicalConfig())
    b.warmup()
    return b


def test_recall_on_drawn_drone_scenes(backend):
    """Ten dark quadcopters of 20-90 px on a gradient sky with noise: >= 95 % found at IoU 0.5,
    almost no false positives, and scores high enough for the tracker's first stage (0.6)."""
    rng = np.random.default_rng(10)
    hits = total = false_pos = 0
    for _ in range(8):
        image, truth = drone_scene(rng, n_drones=10)
        dets = backend.detect(image)
        h, f = recall_and_false_positives(dets, truth)
        hits, total, false_pos = hits + h, total + len(truth), false_pos + f
        assert np.all(dets[:, 4] > 0.6)
    assert hits / total >= 0.95
    assert false_pos <= 2


def test_faint_and_small_drones(backend):
    """Low-contrast (grey 120-150 on a ~200-240 sky) and small (10-16 px) drones are still found."""
    rng = np.random.default_rng(11)
    hits = total = 0
    for _ in range(4):
        image, truth = drone_scene(rng, n_drones=8, span_range_px=(10.0, 16.0), grey_range=(120, 150))
        h, _ = recall_and_false_positives(backend.detect(image), truth)
        hits, total = hits + h, total + len(truth)
    assert hits / total >= 0.9


def test_empty_sky_gives_nothing(backend):
    """Gradient, blotch and sensor noise alone produce no detection."""
    rng = np.random.default_rng(12)
    for _ in range(5):
        assert len(backend.detect(sky_background(rng, (800, 800), noise_sigma=4.0))) == 0


def test_pair_and_settings(backend):
    """detect_pair gives one array per view; max_detections and class_id are honoured."""
    rng = np.random.default_rng(13)
    left, _ = drone_scene(rng, n_drones=6)
    right, _ = drone_scene(rng, n_drones=4)
    left_dets, right_dets = backend.detect_pair(left, right)
    assert left_dets.shape == (6, 6) and right_dets.shape == (4, 6)
    capped = create_backend(ClassicalConfig(max_detections=3, class_id=2))
    dets = capped.detect(left)
    assert len(dets) == 3 and set(dets[:, 5].tolist()) == {2.0}
    assert capped.class_names[2] == "drone"
    with pytest.raises(ValueError):
        backend.detect(left[..., 0])


@pytest.mark.parametrize("scenario", ["paper_10", "crisscross_10"])
def test_recall_on_simulator_frames(backend, scenario):
    """10-drone simulator scenes (clouds, flocking or crisscrossing, touching drones included):
    >= 95 % of the drones at least half visible are found at IoU 0.5 in both views, and under
    5 % of the detections match no drone."""
    from swarmtrack_camera.sim import Simulator, load_scenario

    sc = load_scenario(scenario)
    sim = Simulator(sc, sc.build_rig())
    hits = total = false_pos = detections = 0
    for step in range(300):
        frame = sim.step()
        if step % 10:
            continue
        views = (
            (frame.left, frame.boxes_left, frame.visible_left),
            (frame.right, frame.boxes_right, frame.visible_right),
        )
        for image, boxes, visible in views:
            seen = np.all(np.isfinite(boxes), axis=1) & (visible >= 0.5)
            dets = backend.detect(image)
            h, f = recall_and_false_positives(dets, boxes[seen])
            hits, total, false_pos, detections = (
                hits + h,
                total + int(seen.sum()),
                false_pos + f,
                detections + len(dets),
            )
    assert total > 500
    assert hits / total >= 0.95
    assert false_pos <= 0.05 * detections


def test_sky_estimate_follows_a_ramp_to_the_border(backend):
    """A sky darkening towards the top and left edges is reproduced up to the border, where a
    plain closing would overshoot and turn the border band into one false blob."""
    rows = np.linspace(150.0, 230.0, 800)[:, None]
    cols = np.linspace(-20.0, 10.0, 800)[None, :]
    ramp = np.clip(rows + cols, 0, 255).astype(np.uint8)  # (800, 800)
    sky = backend.background(ramp).astype(float)
    assert np.max(np.abs(sky - ramp)) <= 2.0
    image = np.repeat(ramp[..., None], 3, axis=2)
    noisy = np.clip(image + np.random.default_rng(14).normal(0, 4, image.shape), 0, 255).astype(np.uint8)
    assert len(backend.detect(noisy)) == 0
