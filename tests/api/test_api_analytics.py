"""Swarm analytics (pure numpy) against geometry with known answers and brute-force references."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy.spatial import cKDTree
from swarmtrack_shared.bus import wait_for

from swarmtrack_api.app import create_app

from swarmtrack_api.analytics import close_approaches, nearest_neighbour_distances, polarisation, swarm_stats

CUBE_CORNERS = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (0.0, 2.0)])  # (8, 3)


def test_stats_of_the_cube_corners():
    """Eight corners of the 2 m cube: centroid at its centre, 8 m^3, 1 drone/m^3, NN 2 m."""
    stats = swarm_stats(CUBE_CORNERS, np.zeros_like(CUBE_CORNERS))
    assert stats.count == 8
    np.testing.assert_allclose(stats.centroid, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(stats.extent, [2.0, 2.0, 2.0])
    assert stats.bbox_volume_m3 == pytest.approx(8.0) and stats.density_per_m3 == pytest.approx(1.0)
    assert stats.mean_nearest_neighbour_m == pytest.approx(2.0)
    assert stats.polarisation is None  # nothing moves: no heading to align


def test_degenerate_swarms():
    """No tracks, one track, or a flat swarm give None where a value would be meaningless."""
    empty = swarm_stats(np.zeros((0, 3)), np.zeros((0, 3)))
    assert empty.count == 0 and empty.centroid is None and empty.density_per_m3 is None
    one = swarm_stats(np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    assert one.mean_nearest_neighbour_m is None and one.density_per_m3 is None and one.polarisation == 1.0
    flat = swarm_stats(np.array([[0.0, 0.0, 1.0], [1.0, 1.0, 1.0]]), np.zeros((2, 3)))
    assert flat.bbox_volume_m3 == 0.0 and flat.density_per_m3 is None


def test_nearest_neighbours_match_a_kd_tree():
    """Block-wise nearest neighbours equal a KD-tree's on a swarm larger than one block."""
    rng = np.random.default_rng(7)
    positions = rng.uniform(-1.0, 1.0, size=(600, 3))                      # (600, 3)
    expected, _ = cKDTree(positions).query(positions, k=2)
    np.testing.assert_allclose(nearest_neighbour_distances(positions), expected[:, 1])


def test_polarisation_of_aligned_opposed_and_hovering():
    """Aligned headings give 1 whatever the speeds; opposed ones cancel; hoverers are ignored."""
    assert polarisation(np.array([[1.0, 0, 0], [5.0, 0, 0], [0.2, 0, 0]])) == pytest.approx(1.0)
    assert polarisation(np.array([[1.0, 0, 0], [-3.0, 0, 0]])) == pytest.approx(0.0)
    assert polarisation(np.array([[0.0, 2.0, 0], [0.0, 0.0, 0.0]])) == pytest.approx(1.0)
    assert polarisation(np.array([[1.0, 0, 0], [0.0, 1.0, 0]])) == pytest.approx(np.sqrt(0.5))


def test_head_on_pair_within_and_beyond_the_horizon():
    """Two drones 2 m apart closing at 2 m/s meet at t=1 s: alerted within a 2 s horizon, not
    within 0.5 s (they are still 1 m apart then)."""
    positions = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0]])
    velocities = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    (alert,) = close_approaches(positions, velocities, separation_m=0.5, horizon_s=2.0)
    assert (alert.i, alert.j) == (0, 1)
    assert alert.time_to_closest_s == pytest.approx(1.0) and alert.closest_distance_m == pytest.approx(0.0)
    assert alert.distance_now_m == pytest.approx(2.0)
    assert close_approaches(positions, velocities, separation_m=0.5, horizon_s=0.5) == []


def test_close_but_separating_pair_alerts_now():
    """A pair already inside the separation and moving apart is reported at t=0."""
    positions = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0]])
    velocities = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    (alert,) = close_approaches(positions, velocities, separation_m=0.3, horizon_s=5.0)
    assert alert.time_to_closest_s == 0.0 and alert.closest_distance_m == pytest.approx(0.2)


def test_close_approaches_match_dense_time_sampling():
    """On a random swarm, the analytic closest approach agrees with sampling the paths every
    millisecond, and exactly the sampled pairs below the separation are reported."""
    rng = np.random.default_rng(3)
    n, separation, horizon = 300, 0.15, 1.0
    positions = rng.uniform(-1.0, 1.0, size=(n, 3))                        # (N, 3)
    velocities = rng.normal(0.0, 0.5, size=(n, 3))                         # (N, 3)
    alerts = close_approaches(positions, velocities, separation, horizon)
    times = np.linspace(0.0, horizon, 1001)                                # (T,)
    i, j = np.triu_indices(n, k=1)
    rel_p, rel_v = positions[j] - positions[i], velocities[j] - velocities[i]       # (P, 3)
    sampled = np.full(len(i), np.inf)
    for t in times:
        sampled = np.minimum(sampled, np.linalg.norm(rel_p + rel_v * t, axis=1))
    by_pair = {(a.i, a.j): a for a in alerts}
    clear_margin = np.abs(sampled - separation) > 1e-3                     # away from the threshold
    expected = {(int(a), int(b)) for a, b, d, m in zip(i, j, sampled, clear_margin) if m and d < separation}
    assert expected and expected <= set(by_pair)
    for pair, alert in by_pair.items():  # and every reported pair really comes that close
        index = np.flatnonzero((i == pair[0]) & (j == pair[1]))[0]
        assert alert.closest_distance_m == pytest.approx(sampled[index], abs=2e-3)
    assert [a.time_to_closest_s for a in alerts] == sorted(a.time_to_closest_s for a in alerts)


def test_bad_input_is_refused():
    """Wrong shapes, non-finite values and bad parameters raise ValueError with the reason."""
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        swarm_stats(np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        polarisation(np.array([[np.nan, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="differ"):
        close_approaches(np.zeros((2, 3)), np.zeros((3, 3)), 0.5, 1.0)
    with pytest.raises(ValueError, match="separation_m"):
        close_approaches(np.zeros((2, 3)), np.zeros((2, 3)), 0.0, 1.0)


def test_analytics_endpoint_per_rig(api_settings, publisher, make_track, make_tracks_msg):
    """/api/v1/analytics summarises each rig's confirmed tracks and names the tracks of an alert."""
    tracks = [make_track(10, position=(0.0, 0.0, 1.0), velocity=(1.0, 0.0, 0.0)),
              make_track(20, position=(2.0, 0.0, 1.0), velocity=(-1.0, 0.0, 0.0)),
              make_track(30, position=(1.0, 2.0, 1.0), velocity=(0.0, 1.0, 0.0)),
              make_track(40, status="tentative", position=(1.0, 0.0, 1.0))]
    with TestClient(create_app(api_settings())) as client:
        publisher.wait_matched("rig0")
        publisher.publish(make_tracks_msg("rig0", 4, 7.0, tracks))
        assert wait_for(lambda: client.get("/api/v1/analytics").json()["count"] == 1, 15.0)
        default = client.get("/api/v1/analytics").json()["data"][0]
        all_statuses = client.get("/api/v1/analytics", params=[("status", "confirmed"), ("status", "tentative"),
                                                               ("horizon_s", "0.7")]).json()["data"][0]
        capped = client.get("/api/v1/analytics", params=[("status", "confirmed"), ("status", "tentative"),
                                                         ("horizon_s", "0.7"), ("max_alerts", "1")]).json()["data"][0]
        bad = client.get("/api/v1/analytics", params={"separation_m": 0})
    assert (default["rig_id"], default["seq"], default["updated_at"], default["count"]) == ("rig0", 4, 7.0, 3)
    assert default["centroid"] == pytest.approx([1.0, 2.0 / 3.0, 1.0])
    assert default["extent"] == [2.0, 2.0, 0.0] and default["density_per_m3"] is None  # a flat swarm
    assert [(a["track_a"], a["track_b"]) for a in default["close_approaches"]] == [(10, 20)]
    assert default["close_approaches"][0]["time_to_closest_s"] == pytest.approx(1.0)
    # Tentative track 40 hovers 1 m from 10 and 20, which close on it at 1 m/s: 0.3 m apart at the
    # 0.7 s horizon, while 10 and 20 are still 0.6 m apart then.
    assert all_statuses["count"] == 4
    alerts = {(a["track_a"], a["track_b"]): a for a in all_statuses["close_approaches"]}
    assert set(alerts) == {(10, 40), (20, 40)}
    assert alerts[(10, 40)]["closest_distance_m"] == pytest.approx(0.3)
    assert alerts[(20, 40)]["time_to_closest_s"] == pytest.approx(0.7)
    assert len(capped["close_approaches"]) == 1 and capped["close_approaches_total"] == 2
    assert bad.status_code == 422


def test_analytics_are_published_on_the_bus(api_settings, publisher, make_track, make_tracks_msg, router_endpoint):
    """Any zenoh subscriber gets each rig's swarm figures, the same the endpoint serves."""
    import logging

    from swarmtrack_shared import keys, schemas
    from swarmtrack_shared.bus import Counters, subscribe_decoded
    from swarmtrack_shared.testing import client_session

    tracks = [make_track(10, position=(0.0, 0.0, 1.0), velocity=(1.0, 0.0, 0.0)),
              make_track(20, position=(2.0, 0.0, 1.0), velocity=(-1.0, 0.0, 0.0))]
    received: list[schemas.SwarmAnalyticsMsg] = []
    with client_session(router_endpoint) as listener, \
            TestClient(create_app(api_settings(analytics={"interval_s": 0.1}))) as client:
        sub = subscribe_decoded(listener, keys.analytics("rig0"),
                                lambda p, a: schemas.decode(schemas.SwarmAnalyticsMsg, p, a), received.append,
                                Counters(), logging.getLogger("test"), "analytics")
        publisher.wait_matched("rig0")
        publisher.publish(make_tracks_msg("rig0", 9, 3.0, tracks))
        assert wait_for(lambda: len(received) >= 1, 15.0)
        served = client.get("/api/v1/analytics").json()["data"][0]
        sub.undeclare()
    msg = received[0]
    assert (msg.rig_id, msg.seq, msg.capture_time_s, msg.count) == ("rig0", 9, 3.0, 2)
    assert [(a.track_a, a.track_b) for a in msg.close_approaches] == [(10, 20)]
    assert msg.centroid == pytest.approx(served["centroid"]) and msg.polarisation == served["polarisation"]
    assert len(received) == 1  # a rig's frame is published once, not every interval
