"""/api/v1/rigs gives every camera's pose and field of view, asked of the cameras on the bus
(keys.rig, the queryable a camera serves): real router, real queryables, the ASGI client."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from swarmtrack_shared import bus, keys
from swarmtrack_shared.bus import wait_for
from swarmtrack_shared.rig import StereoRig
from swarmtrack_shared.testing import client_session

from swarmtrack_api.app import create_app

pytestmark = pytest.mark.timeout(60)


def test_every_cameras_pose_and_view_are_listed_and_a_malformed_one_is_counted(router_endpoint, api_settings,
                                                                               publisher, make_tracks_msg,
                                                                               make_track):
    front = StereoRig.looking_at(3.0, 0.0, rig_id="rig0")
    side = StereoRig.looking_at(4.0, 90.0, 20.0, rig_id="rig1", width=1920, height=1080, fx=1400.0, fy=1400.0,
                                cx=960.0, cy=540.0)
    with client_session(router_endpoint) as cameras, TestClient(create_app(api_settings(rig_poses_interval_s=0.2))) as client:
        served = [bus.declare_rig_queryable(cameras, rig) for rig in (front, side)]
        served.append(cameras.declare_queryable(keys.rig("rig9"), lambda q: q.reply(keys.rig("rig9"), b"{not a rig")))
        publisher.wait_matched("world")
        publisher.publish(make_tracks_msg("world", 1, 0.04, [make_track(1)]))  # the fused view: no camera of its own

        def listed() -> dict:
            return {r["rig_id"]: r for r in client.get("/api/v1/rigs").json()["data"]}

        assert wait_for(lambda: {"rig0", "rig1", "world"} <= set(listed()), 15.0), listed()
        assert wait_for(lambda: client.get("/health").json()["counters"].get("rig.malformed", 0) > 0, 15.0)
        rigs = listed()
        for queryable in served:
            queryable.undeclare()
    assert "rig9" not in rigs and rigs["world"]["pose"] is None and rigs["world"]["tracks_messages"] == 1
    pose = rigs["rig1"]["pose"]
    assert pose["position_world_m"] == pytest.approx(side.position_world_m)
    # 1920 px at fx 1400: 2 atan(960 / 1400) = 68.88 degrees; 1080 px: 42.18
    assert pose["horizontal_fov_deg"] == pytest.approx(68.878, abs=0.001)
    assert pose["vertical_fov_deg"] == pytest.approx(42.185, abs=0.001)
    assert (pose["width"], pose["height"]) == (1920, 1080)
    # The rig at azimuth 90 stands on +X looking back at the origin, 20 degrees down.
    assert pose["view_direction"] == pytest.approx([-np.cos(np.radians(20)), 0.0, -np.sin(np.radians(20))], abs=1e-9)
    corners = np.array(pose["view_corners_world_m"]) - np.array(pose["position_world_m"])
    # Each corner lies 1 m along the optical axis and projects onto its image corner.
    assert corners @ np.array(pose["view_direction"]) == pytest.approx(np.ones(4))
    uv, _, _ = side.project(np.array(pose["view_corners_world_m"]))
    assert uv == pytest.approx(np.array([[0, 0], [1920, 0], [1920, 1080], [0, 1080]]), abs=1e-6)
    assert rigs["rig0"]["pose"]["horizontal_fov_deg"] == pytest.approx(2 * np.degrees(np.arctan(400 / 600)))
