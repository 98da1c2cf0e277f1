"""Synthetic scenes: close range (rig 1-2 m from the swarm) gives large drones in a valid scene."""

import pytest

pytest.importorskip("torch")

import numpy as np  # noqa: E402

from swarmtrack_train.datasets import YoloFolder  # noqa: E402
from swarmtrack_train.synthetic import drones_that_fit, generate, volume_for_distance  # noqa: E402


def test_the_volume_shrinks_only_where_the_rig_would_stand_in_it():
    """From 2 m on, the paper's 2 m cube (so the shipped model's data renders as before); closer,
    a smaller cube, with fewer drones."""
    assert volume_for_distance(2.0) == volume_for_distance(9.0) == 2.0
    assert 0.8 < volume_for_distance(1.0) < volume_for_distance(1.5) < 2.0
    assert drones_that_fit(2.0) >= 30 and 1 <= drones_that_fit(volume_for_distance(1.0)) < 10


def test_close_range_scenes_hold_drones_of_100_to_350_px(tmp_path):
    summary = generate(tmp_path, 4, seed=0, frames_per_scene=2, layout="grid", grid_drones=(4,), grid_distances=(1.0,))
    assert summary["images"] == 4 and summary["boxes"] >= 4
    folder = YoloFolder(tmp_path)
    widths = np.concatenate([item.boxes_xyxy[:, 2] - item.boxes_xyxy[:, 0] for item in folder.items])
    assert 100 <= np.median(widths) <= 350
