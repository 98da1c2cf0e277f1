"""CaptureAligner (pure): instants grouped by capture time, released in time order, waiting for
every awaited rig up to max_wait_s; a rig's notices of lost frames fill its place without counting
as the rig having moved past its other frames."""

import numpy as np

from swarmtrack_fusion.align import CaptureAligner
from swarmtrack_fusion.core import RigPoints

RIGS = {"rig0", "rig1"}
DT = 0.04


def points(rig: str, k: int) -> RigPoints:
    return RigPoints(rig, 100.0 + k * DT, np.zeros((1, 3)), np.eye(3)[None] * 1e-4, np.ones(1), np.zeros(1, np.int64))


def lost(rig: str, k: int) -> RigPoints:
    return RigPoints.empty(rig, 100.0 + k * DT, dropped=True)


def released(out) -> list[tuple[int, list[str]]]:
    return [(round((t - 100.0) / DT), [("-" if s.dropped else "") + s.rig_id for s in sets]) for t, sets in out]


def test_complete_instants_leave_in_order_and_a_set_after_its_instant_is_late():
    aligner = CaptureAligner(max_wait_s=0.1)
    aligner.push(points("rig1", 1), 0.0)
    aligner.push(points("rig1", 0), 0.0)
    assert aligner.ready(RIGS, 0.01) == []  # rig0 has given nothing yet: both wait
    aligner.push(points("rig0", 0), 0.02)
    aligner.push(points("rig0", 0), 0.02)
    assert released(aligner.ready(RIGS, 0.03)) == [(0, ["rig0", "rig1"])] and aligner.duplicates == 1
    assert released(aligner.ready(RIGS, 0.2)) == [(1, ["rig1"])] and aligner.incomplete == 1  # by the deadline
    aligner.push(points("rig0", 1), 0.21)
    assert aligner.late == 1


def test_frames_a_camera_skips_while_one_is_in_flight_do_not_make_its_points_late():
    """A camera behind announces the frames it skips (1-3) at once, while frame 0 is still being
    detected: those notices come first, frame 0's points after them, and are fused, not late."""
    aligner = CaptureAligner(max_wait_s=0.5)
    for k in (1, 2, 3):
        for rig in sorted(RIGS):
            aligner.push(lost(rig, k), 0.0)
    assert released(aligner.ready(RIGS, 0.01)) == [(1, ["-rig0", "-rig1"]), (2, ["-rig0", "-rig1"]),
                                                   (3, ["-rig0", "-rig1"])]
    aligner.push(points("rig1", 0), 0.2)
    aligner.push(points("rig0", 0), 0.3)
    assert released(aligner.ready(RIGS, 0.31)) == [(0, ["rig0", "rig1"])] and aligner.late == 0


def test_a_notice_of_a_later_frame_does_not_pass_a_rigs_frame_in_flight():
    aligner = CaptureAligner(max_wait_s=0.5)
    aligner.push(points("rig1", 0), 0.0)
    aligner.push(lost("rig0", 1), 0.0)  # rig0 skipped frame 1; its frame 0 is still on its way
    aligner.push(points("rig1", 1), 0.0)
    assert aligner.ready(RIGS, 0.1) == []
    aligner.push(points("rig0", 0), 0.2)
    assert released(aligner.ready(RIGS, 0.2)) == [(0, ["rig0", "rig1"]), (1, ["-rig0", "rig1"])]
    assert aligner.late == 0 and aligner.incomplete == 0
