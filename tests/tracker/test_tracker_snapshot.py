"""A restarted tracker keeps the ids of the drones it was tracking (issue 13: recovery).

Guards: the filter state survives export -> JSON -> restore exactly; a restore bridges the
restart's gap (longer than max_dt, which would otherwise end every track); a stale, corrupt or
foreign snapshot is ignored, never fatal, and new ids still come from above the ledger.
"""

import json
import logging
import threading
import time

import numpy as np
import pytest

from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, declare_publisher, subscribe_decoded, wait_for
from swarmtrack_shared.settings import build_settings
from swarmtrack_shared.testing import client_session
from swarmtrack_tracker.core import Tracker3D, TrackerState
from swarmtrack_tracker.service import TrackerService
from swarmtrack_tracker.settings import TrackerSettings
from swarmtrack_tracker.snapshot import SnapshotStore

DRONES = np.array([[0.0, 0.0, 3.0], [0.6, 0.0, 3.0], [0.0, 0.7, 3.2]])
COV = np.broadcast_to(1e-4 * np.eye(3), (3, 3, 3))


def fly(tracker: Tracker3D, t0: float, frames: int, positions=DRONES, velocity=(0.2, 0.0, 0.0)):
    snap = None
    for k in range(frames):
        t = t0 + 0.04 * k
        snap = tracker.update(t, positions + np.asarray(velocity) * (t - t0), COV, np.full(len(positions), 0.9))
    return snap


def test_state_round_trips_through_json_exactly():
    tracker = Tracker3D()
    fly(tracker, 100.0, 10)
    state = tracker.export_state()
    again = TrackerState.from_dict(json.loads(json.dumps(state.to_dict())))
    for name in ("ids", "status", "states", "state_covs", "ages", "hits", "misses", "last_seen", "last_measured"):
        np.testing.assert_array_equal(getattr(again.tracks, name), getattr(state.tracks, name), err_msg=name)
    assert (again.last_t, again.next_id) == (state.last_t, state.next_id)


# A version 1 state as the tracker wrote it before its tracks became one table (keys in its order).
STATE_V1 = {"version": 1, "last_t": 100.36, "next_id": 4, "ids": [1, 3], "status": [1, 2],
            "states": [[0.5, 0.0, 3.0, 0.25, 0.0, 0.0], [0.0, 0.75, 3.25, 0.0, 0.0, 0.0]],
            "state_covs": [np.diag([1e-4, 1e-4, 1e-4, 0.01, 0.01, 0.01]).tolist(),
                           np.diag([4e-4, 4e-4, 4e-4, 0.04, 0.04, 0.04]).tolist()],
            "ages": [9, 9], "hits": [10, 7], "misses": [0, 3], "last_seen": [100.36, 100.24],
            "last_measured": [[0.5, 0.0, 3.0], [0.0, 0.75, 3.25]]}


def test_a_state_written_before_the_track_table_still_restores_and_writes_back_the_same():
    """Guards the snapshot payload: a file written by the tracker of before its track table (and
    its class votes) is read, restored (its confirmed track as lost, its ids kept) and written back
    key for key, with its tracks' class votes (drones) after them."""
    state = TrackerState.from_dict(json.loads(json.dumps(STATE_V1)))
    drones = {"class_votes": [[1.0, 0.0, 0.0, 0.0]] * 2}
    assert json.dumps(state.to_dict()) == json.dumps(STATE_V1 | drones)
    tracker = Tracker3D(first_id=50)
    tracker.restore_state(state)
    exported = tracker.export_state().to_dict()
    assert exported["status"] == [2, 2] and exported["next_id"] == 50  # confirmed -> lost; new ids above both
    same = set(STATE_V1) - {"status", "next_id"}
    assert {k: exported[k] for k in same} == {k: STATE_V1[k] for k in same}
    snap = tracker.update(100.4, [[0.51, 0.0, 3.0]], [1e-4 * np.eye(3)], [0.9])
    assert snap.ids.tolist() == [1, 3] and snap.status.tolist() == [1, 2]  # track 1 found again


@pytest.mark.parametrize("damage", [
    lambda d: d.update(version=99), lambda d: d.update(states=[[1.0, 2.0]]), lambda d: d.update(ids=[1, 1, 2]),
    lambda d: d.update(next_id=1), lambda d: d.pop("hits"), lambda d: d.update(status=[0, 5, 1]),
])
def test_damaged_state_is_refused_with_a_value_error(damage):
    tracker = Tracker3D()
    fly(tracker, 100.0, 5)
    data = tracker.export_state().to_dict()
    damage(data)
    with pytest.raises(ValueError):
        TrackerState.from_dict(data)


def test_restored_tracker_keeps_ids_across_a_gap_longer_than_max_dt():
    old = Tracker3D()
    before = fly(old, 100.0, 10)
    assert set(before.ids.tolist()) == {1, 2, 3}
    new = Tracker3D(first_id=1001)  # the ledger's next block
    new.restore_state(TrackerState.from_dict(old.export_state().to_dict()))
    gap = 3.0  # a process restart: longer than max_dt (1 s)
    after = fly(new, before.t + gap, 3, positions=DRONES + [0.2 * (before.t + gap - 100.0), 0.0, 0.0])
    assert after.ids.tolist() == [1, 2, 3] and set(after.status.tolist()) == {1}  # confirmed again
    # A drone that appears now gets a new id from above the ledger.
    born = new.update(after.t + 0.04, np.vstack([DRONES[:3] + [0.2 * (after.t + 0.04 - 100.0), 0, 0],
                                                 [[2.0, 2.0, 3.0]]]),
                      np.broadcast_to(1e-4 * np.eye(3), (4, 3, 3)), np.full(4, 0.9))
    assert born.ids.tolist() == [1, 2, 3, 1001]
    # Without a restore a gap that long ends every track (the documented max_dt rule).
    plain = Tracker3D()
    fly(plain, 100.0, 10)
    assert fly(plain, before.t + gap, 1).ids.tolist() == [4, 5, 6]


def test_snapshot_store_ignores_stale_corrupt_and_foreign_files(tmp_path, caplog):
    tracker = Tracker3D()
    fly(tracker, 100.0, 5)
    store = SnapshotStore.in_dir(tmp_path, "rig0")
    assert store.load(5.0) is None  # none yet
    store.write(tracker.export_state(), seq=4, now=1000.0)
    assert store.load(5.0, now=1003.0).seq == 4
    assert store.load(5.0, now=1006.0) is None  # stale: the drones have moved on
    assert SnapshotStore(store.path, "rig1").load(5.0, now=1001.0) is None  # another rig's
    store.path.write_text('{"version": 1, "rig_id": "rig0", "written_at": 1000.0, "state": {"vers')
    with caplog.at_level(logging.WARNING):
        assert store.load(5.0, now=1001.0) is None
    assert "ignoring the tracker snapshot" in caplog.text
    assert not list(tmp_path.glob("*.tmp"))  # written by rename


def points_msg(seq: int, t: float, positions) -> schemas.PointsMsg:
    pts = [schemas.Point3D(position=tuple(map(float, p)), covariance=tuple(map(tuple, 1e-4 * np.eye(3))),
                           score=0.9, disparity_px=20.0, left_box=(0, 0, 1, 1), right_box=(0, 0, 1, 1))
           for p in positions]
    return schemas.PointsMsg(rig_id="rig0", seq=seq, capture_time_s=t, points=pts)


def run_service(router_endpoint, state_dir, frames, **extra) -> tuple[TrackerService, list[schemas.TracksMsg]]:
    settings = build_settings(TrackerSettings, {}, bus={"connect": [router_endpoint]}, stats_interval_s=0,
                              reorder_timeout_s=0.1, state_dir=state_dir, snapshot_interval_s=0.05, **extra)
    service = TrackerService(settings)
    stop = threading.Event()
    thread = threading.Thread(target=service.run, args=(stop,), daemon=True)
    thread.start()
    received: list[schemas.TracksMsg] = []
    try:
        with client_session(router_endpoint) as session:
            sub = subscribe_decoded(session, keys.tracks("rig0"), lambda p, a: schemas.decode(schemas.TracksMsg, p, a),
                                    received.append, Counters(), logging.getLogger("test"), "tracks")
            pub = declare_publisher(session, keys.points("rig0"))
            time.sleep(0.5)
            for msg in frames:
                payload, attachment = schemas.encode(msg)
                pub.put(payload, attachment=attachment)
            assert wait_for(lambda: len(received) >= len(frames), 5.0)
            time.sleep(0.2)  # a snapshot after the last frame
            sub.undeclare()
    finally:
        stop.set()
        thread.join(5)
        service.close()
    return service, received


def test_restarted_service_takes_over_the_tracks_and_their_ids(router_endpoint, tmp_path):
    first_frames = [points_msg(s, 1000.0 + 0.04 * s, DRONES + [0.01 * s, 0, 0]) for s in range(10)]
    _, first = run_service(router_endpoint, tmp_path, first_frames)
    ids = {t.id for t in first[-1].tracks if t.status == "confirmed"}
    assert len(ids) == 3
    # Restarted 2.5 s of capture time later (the frames meanwhile reached no tracker).
    later = [points_msg(100 + s, 1002.9 + 0.04 * s, DRONES + [0.01 * (72 + s), 0, 0]) for s in range(4)]
    service, second = run_service(router_endpoint, tmp_path, later)
    assert sorted(service.restored_ids) == sorted(ids)
    assert {t.id for t in second[-1].tracks if t.status == "confirmed"} == ids


def test_corrupt_snapshot_is_not_fatal_and_ids_stay_fresh(router_endpoint, tmp_path):
    frames = [points_msg(s, 1000.0 + 0.04 * s, DRONES) for s in range(4)]
    _, first = run_service(router_endpoint, tmp_path, frames)
    SnapshotStore.in_dir(tmp_path, "rig0").path.write_bytes(b"\x00garbage")
    service, second = run_service(router_endpoint, tmp_path, [points_msg(50 + s, 1010.0 + 0.04 * s, DRONES)
                                                              for s in range(4)])
    assert service.restored_ids == []
    assert min(t.id for m in second for t in m.tracks) > max(t.id for m in first for t in m.tracks)
