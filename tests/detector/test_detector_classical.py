"""Classical (background-subtraction) backend on drawn sky scenes."""

import numpy as np
import pytest
from pydantic import ValidationError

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
    """Low-contrast (grey 100-130 on a ~200-240 sky: Weber contrast about 0.5, against the 0.8 of
    a dark drone) and small (10-16 px) drones are still found. Fainter ones (grey 120-150) are
    found when the absolute contrast also scores (full_score_contrast)."""
    absolute = create_backend(ClassicalConfig(full_score_contrast=100.0))
    for grey_range, detector in (((100, 130), backend), ((120, 150), absolute)):
        rng = np.random.default_rng(11)
        hits = total = 0
        for _ in range(4):
            image, truth = drone_scene(rng, n_drones=8, span_range_px=(10.0, 16.0), grey_range=grey_range)
            h, _ = recall_and_false_positives(detector.detect(image), truth)
            hits, total = hits + h, total + len(truth)
        assert hits / total >= 0.9, grey_range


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
    assert capped.class_names[2] == "airplane"  # the bus's class ids (schemas.OBJECT_CLASSES)
    with pytest.raises(ValidationError):
        ClassicalConfig(class_id=4)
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


def test_score_follows_contrast_relative_to_the_background(backend):
    """The same scene under half the light (sky ~110, drones half as dark in grey levels) scores
    as it does in full light: a drone's score is its contrast over what is behind it."""
    rng = np.random.default_rng(14)
    image, _ = drone_scene(rng, n_drones=6)
    dim = (image.astype(np.float32) * 0.5).round().astype(np.uint8)
    bright_dets, dim_dets = backend.detect(image), backend.detect(dim)
    assert len(bright_dets) == len(dim_dets) == 6
    order = lambda dets: dets[np.lexsort((dets[:, 1], dets[:, 0]))]  # noqa: E731 - same drones, same order
    np.testing.assert_allclose(order(dim_dets)[:, 4], order(bright_dets)[:, 4], atol=0.05)
    assert np.all(dim_dets[:, 4] >= 0.7)


def test_drones_against_the_ground_score_to_start_tracks(backend):
    """Simulated drones seen from above against the ground (grey ~100, drones ~30-50): most fully
    visible drones get a box scored >= 0.7, the tracker's score to start a track (absolute grey
    levels scored them ~0.5), and boxes on no drone (the ground's dark texture) mostly stay below 0.6."""
    from swarmtrack_camera.sim import Simulator
    from swarmtrack_camera.sim.scenario import Scenario

    found = seen = off_drone = off_drone_high = 0
    for seed in (1, 2, 3):
        scenario = Scenario.model_validate({
            "name": "ground", "seed": seed, "n_drones": 15, "volume": {"size_m": 2.0},
            "camera": {"distance_m": 3.5, "elevation_deg": 40.0},
            "background": {"type": "ground", "ground_z_m": -1.5}, "motion": {"type": "flocking"}})
        sim = Simulator(scenario, scenario.build_rig())
        for step in range(40):
            frame = sim.step()
            if step % 4:
                continue
            dets = backend.detect(frame.left)
            on_screen = np.all(np.isfinite(frame.boxes_left), axis=1)
            cx, cy = (dets[:, 0] + dets[:, 2]) / 2, (dets[:, 1] + dets[:, 3]) / 2
            boxes = frame.boxes_left[on_screen]
            inside = ((boxes[:, None, 0] <= cx) & (cx <= boxes[:, None, 2])
                      & (boxes[:, None, 1] <= cy) & (cy <= boxes[:, None, 3]))  # (drones, detections)
            whole = frame.visible_left[on_screen] >= 0.8
            found += int((inside[whole] & (dets[None, :, 4] >= 0.7)).any(axis=1).sum())
            seen += int(whole.sum())
            off = ~inside.any(axis=0)
            off_drone += int(off.sum())
            off_drone_high += int((off & (dets[:, 4] >= 0.6)).sum())
    assert seen > 300
    assert found / seen >= 0.8
    assert off_drone_high <= 0.6 * max(off_drone, 1)


def test_clumps_of_touching_drones_are_split_drone_by_drone():
    """A dense swarm against the sky (40 drones crisscrossing a 2.5 m cube seen from 5 m) merges
    into blobs of several drones. Splitting each part again (split_rounds) finds far more of the
    wholly visible drones at IoU 0.5 than one split of the whole blob does, with few false boxes."""
    from swarmtrack_camera.sim import Simulator
    from swarmtrack_camera.sim.scenario import Scenario

    scenario = Scenario.model_validate({
        "name": "clumps", "seed": 5, "n_drones": 40, "volume": {"size_m": 2.5},
        "camera": {"distance_m": 5.0, "elevation_deg": 10.0},
        "background": {"type": "sky"}, "motion": {"type": "crisscross", "speed_mps": 2.0}})
    sim = Simulator(scenario, scenario.build_rig())
    detectors = {"rounds": create_backend(ClassicalConfig()),
                 "one split": create_backend(ClassicalConfig(split_rounds=1, min_region_fraction=0.2,
                                                             split_min_area_ratio=0.0))}
    hits, false_pos, seen = dict.fromkeys(detectors, 0), dict.fromkeys(detectors, 0), 0
    for step in range(60):
        frame = sim.step()
        if step % 6:
            continue
        on_screen = np.all(np.isfinite(frame.boxes_left), axis=1)
        whole = on_screen & (frame.visible_left >= 0.8)
        seen += int(whole.sum())
        for name, detector in detectors.items():
            dets = detector.detect(frame.left)
            dets = dets[dets[:, 4] >= 0.6]  # the tracker's first stage
            hits[name] += recall_and_false_positives(dets, frame.boxes_left[whole])[0]
            # a box on no drone at all: it overlaps none of them (even partly hidden ones)
            false_pos[name] += sum(iou_one_to_many(box, frame.boxes_left[on_screen]).max() < 0.3
                                   for box in dets[:, :4])
    assert seen > 200
    assert hits["rounds"] / seen >= 0.75, hits
    assert hits["rounds"] - hits["one split"] >= 0.1 * seen, hits
    assert false_pos["rounds"] <= max(false_pos["one split"], 0.02 * hits["rounds"]), false_pos
