"""Tracker3D at swarm scale versus the naive reference (pure logic, no I/O).

Guards: with a couple of hundred targets, where the association's radius search runs on its grid, the
low-score and tentative stages share one solve and deletions and births share one copy of the
track table, the batched tracker still equals one filterpy filter per track with dense
association, field by field.
"""

import numpy as np

from swarmtrack_tracker.core import Tracker3D, TrackStatus
from swarmtrack_tracker.core.reference import FilterpyTracker3D

FRAME_DT = 0.04
NOISE_STD = np.array([0.005, 0.03, 0.005])  # m, stereo-like: worst along the viewing axis y


def test_matches_the_filterpy_reference_with_hundreds_of_targets():
    rng = np.random.default_rng(28)
    num_targets = 200
    half_side = (num_targets / 30.0) ** (1 / 3)  # 30 drones in a 2 m cube
    starts = rng.uniform(-half_side, half_side, (num_targets, 3))
    velocities = rng.normal(0.0, 0.4, (num_targets, 3))
    fast, reference = Tracker3D(), FilterpyTracker3D()
    saw = {"lost": False, "low-score match": False, "birth after the first frame": False}
    for frame in range(30):
        t = frame * FRAME_DT
        seen = rng.random(num_targets) > 0.05
        truth = np.concatenate([starts[seen] + velocities[seen] * t,
                                rng.uniform(-half_side, half_side, (5, 3))])  # clutter
        positions = truth + rng.normal(0.0, NOISE_STD, truth.shape)
        covs = np.tile(np.diag(NOISE_STD**2), (truth.shape[0], 1, 1))
        scores = rng.uniform(0.3, 1.0, truth.shape[0])
        got, expected = fast.update(t, positions, covs, scores), reference.update(t, positions, covs, scores)
        for name in ("ids", "status", "ages", "hits", "predicted", "det_index", "reported"):
            np.testing.assert_array_equal(getattr(got, name), getattr(expected, name), name)
        for name in ("positions", "velocities", "covariances"):
            np.testing.assert_allclose(getattr(got, name), getattr(expected, name), rtol=0, atol=1e-9, err_msg=name)
        saw["lost"] |= bool(np.any(got.status == TrackStatus.LOST))
        saw["low-score match"] |= bool(np.any(scores[got.det_index[got.det_index >= 0]] < 0.6))
        saw["birth after the first frame"] |= frame > 0 and int(got.ids.max()) > num_targets + 5
    assert all(saw.values()), saw
