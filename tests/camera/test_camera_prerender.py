"""prerender_frames: the simulator's frames rendered before the frame clock starts (benchmarks of
what a camera that renders nothing costs)."""

import numpy as np
import pytest
from pydantic import ValidationError

from swarmtrack_camera.providers import SimulatedProvider
from swarmtrack_camera.settings import CameraSettings


def test_prerendered_frames_are_the_simulators_own_handed_out_later():
    """The first frames rendered before the clock starts, then the simulator renders on: the same
    seqs, times and drones as a simulator rendering live, skips included (a skipped frame was
    rendered all the same, so the sensor noise of the frames after it differs; until then the
    images are the same to the byte)."""
    live, ready = SimulatedProvider("paper_10"), SimulatedProvider("paper_10", prerender_frames=3)
    assert len(ready._ready) == 3
    first = live.next_frame(), ready.next_frame()
    assert np.array_equal(first[0].left, first[1].left) and np.array_equal(first[0].right, first[1].right)
    for step in range(1, 6):  # through the prerendered frames and past them, one skipped in each part
        if step in (1, 4):
            assert live.next_t_s() == ready.next_t_s() and live.skip() == ready.skip()
            continue
        a, b = live.next_frame(), ready.next_frame()
        assert (a.seq, a.t_s) == (b.seq, b.t_s)
        assert np.array_equal(a.truth.positions_world, b.truth.positions_world)
        assert np.array_equal(a.truth.boxes_left, b.truth.boxes_left, equal_nan=True)
    with pytest.raises(ValidationError, match="prerender_frames"):
        CameraSettings(source={"type": "video_pair", "left": "l.mp4", "right": "r.mp4", "calibration": "c.yaml"},
                       prerender_frames=5)
