"""Several rigs on several hosts (issue 29): two camera hosts, one rig each, and a fusion host, in
network namespaces of their own (conftest.py), started from deploy/hosts/multirig; one camera
host's link cut and restored.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from swarmtrack_camera.sim import load_scenario
from swarmtrack_shared.bus import wait_for
from test_hosts import records

pytestmark = pytest.mark.integration
DRONES = load_scenario("crisscross_2rigs").n_drones


def test_two_camera_hosts_and_a_fusion_host_keep_one_world_track_per_drone_through_a_cut(multirig_cluster):
    cluster = multirig_cluster
    seen = cluster.observe("fusion", "tracks:world", "points:rig0", "points:rig1")

    def world(since: float = 0.0) -> list[dict]:
        return [r for r in records(seen, "tracks") if r["t"] >= since]

    def points_of(rig: str, since: float = 0.0) -> int:
        return sum(r["rig"] == rig and r["t"] >= since for r in records(seen, "points"))

    # Up: both rigs' points reach the fusion host, and the world tracks hold (nearly) every drone.
    ok = wait_for(lambda: sum(len(r["confirmed"]) >= DRONES - 2 for r in world()) > 25
                  and min(points_of("rig0"), points_of("rig1")) > 25, 150, 0.5)
    assert ok, (f"no world tracks of the swarm: {len(world())} messages, points {points_of('rig0')} / "
                f"{points_of('rig1')}\n" + "\n".join(f"--- {h}\n{cluster.log(h)[-1500:]}" for h in cluster.procs))
    steady_from = time.time()
    time.sleep(3.0)
    steady = world(steady_from)
    assert max(len(r["confirmed"]) for r in steady) <= DRONES  # one world track per drone, never two
    before = set(steady[-1]["confirmed"])

    # rig1's host cut off: the world tracks go on from rig0, with the identities they had.
    cut = cluster.link("rig1", up=False)
    time.sleep(6.0)
    during = world(cut)
    gaps = np.diff([cut] + [r["t"] for r in during])
    assert during and gaps.max() < 1.5, f"world tracks stalled {gaps.max():.2f} s after the cut"
    assert points_of("rig1", cut + 1.0) == 0  # the cut is real
    after_lease = [r for r in during if r["t"] >= cut + 2.0]  # the fusion no longer waits for rig1
    kept = before & set(after_lease[0]["confirmed"])
    assert len(kept) >= 0.7 * len(before), (sorted(before), after_lease[0]["confirmed"])

    # rig1 back: its points are fused again, and no drone gets a second world track.
    back = cluster.link("rig1", up=True)
    assert wait_for(lambda: points_of("rig1", back) > 25, 30, 0.5), "rig1's points did not come back"
    time.sleep(3.0)
    rejoined = world(back + 3.0)
    assert rejoined and max(len(r["confirmed"]) for r in rejoined) <= DRONES
    assert len(before & set(rejoined[-1]["confirmed"])) >= 0.5 * len(before)
