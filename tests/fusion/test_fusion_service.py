"""The fusion service over a real zenoh router: two rigs' points in, one world track set out."""

import logging
import threading
import time

import numpy as np
import pytest

from swarmtrack_fusion.service import FusionService
from swarmtrack_fusion.settings import FusionSettings
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, declare_publisher, subscribe_decoded, wait_for
from swarmtrack_shared.settings import ConfigError, build_settings
from swarmtrack_shared.testing import client_session

FPS = 25.0
T0 = 1_700_000_000.0  # capture times are wall-clock times
DEPTH_SIGMA, LATERAL_SIGMA = 0.04, 0.004


def swarm(t: float) -> np.ndarray:
    """Four drones on circles, 1 m/s."""
    phase = np.arange(4) * np.pi / 2
    return np.stack([np.cos(t + phase), np.sin(t + phase), 0.3 * np.arange(4) - 0.45], axis=1)


def rig_message(rig: str, axis: int, seq: int, t_true: float, stamp: float, rng) -> schemas.PointsMsg:
    """What rig ``rig`` (looking along world ``axis``) triangulates of the swarm at ``t_true``,
    stamped ``stamp``."""
    sigmas = np.full(3, LATERAL_SIGMA)
    sigmas[axis] = DEPTH_SIGMA
    cov = np.diag(sigmas**2)
    positions = swarm(t_true) + rng.normal(0.0, sigmas, size=(4, 3))
    points = [schemas.Point3D(position=tuple(p), covariance=tuple(map(tuple, cov)), score=0.9, disparity_px=30.0,
                              left_box=(0, 0, 10, 10), right_box=(0, 0, 10, 10)) for p in positions]
    return schemas.PointsMsg(rig_id=rig, seq=seq, capture_time_s=stamp, points=points)


@pytest.fixture
def fusion(router_endpoint):
    settings = build_settings(FusionSettings, {}, bus={"connect": [router_endpoint]}, stats_interval_s=0,
                              max_wait_s=0.5, reference_rig="rig0")
    service = FusionService(settings)
    stop = threading.Event()
    thread = threading.Thread(target=service.run, args=(stop,), daemon=True)
    thread.start()
    yield service
    stop.set()
    thread.join(5)
    service.close()


class Rig:
    """A rig in name only: its triangulator's liveliness token and its points publisher."""

    def __init__(self, session, rig: str) -> None:
        self.rig, self.session = rig, session
        self.pub = declare_publisher(session, keys.points(rig))
        self.token = None
        self.join()

    def join(self) -> None:
        self.token = self.session.liveliness().declare_token(keys.stage_alive(self.rig, "triangulator", "t0"))

    def leave(self) -> None:
        self.token.undeclare()
        self.token = None

    def send(self, msg: schemas.PointsMsg) -> None:
        payload, attachment = schemas.encode(msg)
        self.pub.put(payload, attachment=attachment)


def world_tracks(session, received: list) -> object:
    return subscribe_decoded(session, keys.tracks("world"), lambda p, a: schemas.decode(schemas.TracksMsg, p, a),
                             received.append, Counters(), logging.getLogger("test"), "tracks")


def test_two_rigs_give_one_world_track_per_drone_and_it_survives_a_rig_leaving_and_coming_back(
        router_endpoint, fusion, caplog):
    rng = np.random.default_rng(0)
    received: list[schemas.TracksMsg] = []
    with client_session(router_endpoint) as session:
        sub = world_tracks(session, received)
        rigs = {"rig0": Rig(session, "rig0"), "rig1": Rig(session, "rig1")}
        assert wait_for(lambda: len(fusion.awaited(time.monotonic()) | fusion._alive) == 2, 5.0)
        for seq in range(150):
            t = seq / FPS
            if seq == 60:
                rigs["rig1"].leave()  # gone for two seconds
            if seq == 110:
                rigs["rig1"].join()
            # rig1 delivers first at times (a faster host): the instant waits for rig0.
            order = ["rig1", "rig0"] if seq % 3 else ["rig0", "rig1"]
            for rig in order:
                if rig == "rig1" and 60 <= seq < 110:
                    continue
                rigs[rig].send(rig_message(rig, 1 if rig == "rig0" else 0, seq, t, T0 + t, rng))
            time.sleep(0.01)
        assert wait_for(lambda: received and received[-1].capture_time_s >= T0 + 149 / FPS - 1e-6, 10.0), \
            (len(received), fusion.counters.snapshot())
        sub.undeclare()
    times = [m.capture_time_s for m in received]
    assert times == sorted(times) and len(set(times)) == len(times)
    assert len(received) >= 140 and fusion.aligner.late == 0
    assert all(m.rig_id == "world" and m.seq == round(m.capture_time_s * 1000) for m in received)
    confirmed = [frozenset(t.id for t in m.tracks if t.status == "confirmed") for m in received[10:]]
    ids = set().union(*confirmed)
    assert len(ids) == 4, ids  # one identity per drone, before, during and after rig1's absence
    assert sum(len(c) == 4 for c in confirmed) >= 0.95 * len(confirmed)
    # Where both rigs see a drone, the fused position beats either rig's depth error.
    errors = [np.linalg.norm(np.array(t.position) - swarm(m.capture_time_s - T0), axis=1).min()
              for m in received[10:55] for t in m.tracks if not t.predicted]
    assert np.mean(errors) < DEPTH_SIGMA / 2, np.mean(errors)
    # Clocks in step: measured so, and nothing reported.
    assert abs(fusion.clock_offsets_s()["rig1"]) < 0.01
    assert not [r for r in caplog.records if "clock" in r.getMessage() and r.levelno >= logging.WARNING]


def test_instants_every_rig_lost_are_gone_past_so_tracks_are_still_born(router_endpoint, fusion):
    """A loaded deployment loses frames: where every rig announced its frame of an instant dropped,
    the world tracker is not stepped with nothing (that would count a miss on every track, and a
    tentative track dies of one, so with every other instant lost none was ever confirmed)."""
    rng = np.random.default_rng(2)
    received: list[schemas.TracksMsg] = []
    with client_session(router_endpoint) as session:
        sub = world_tracks(session, received)
        rigs = {"rig0": Rig(session, "rig0"), "rig1": Rig(session, "rig1")}
        dropped = {rig: declare_publisher(session, keys.dropped(rig)) for rig in rigs}
        assert wait_for(lambda: len(fusion.awaited(time.monotonic()) | fusion._alive) == 2, 5.0)
        for seq in range(60):
            t = seq / FPS
            for rig, axis in (("rig0", 1), ("rig1", 0)):
                if seq % 2:  # every other instant, both rigs lose their frame
                    payload, attachment = schemas.encode(schemas.FrameDroppedMsg(
                        rig_id=rig, seq=seq, capture_time_s=T0 + t, reason="camera_behind"))
                    dropped[rig].put(payload, attachment=attachment)
                else:
                    rigs[rig].send(rig_message(rig, axis, seq, t, T0 + t, rng))
            time.sleep(0.01)
        # The last lost instant (59) leaves after the last fused one (58): wait for both.
        assert wait_for(lambda: received and received[-1].capture_time_s >= T0 + 58 / FPS - 1e-6
                        and fusion.counters.get("frames.lost_by_every_rig") >= 30, 10.0), \
            (len(received), fusion.counters.snapshot())
        sub.undeclare()
    assert fusion.counters.get("frames.lost_by_every_rig") == 30
    assert len(received) == 30 and all(round((m.capture_time_s - T0) * FPS) % 2 == 0 for m in received)
    assert {t.id for t in received[-1].tracks if t.status == "confirmed"} and \
        sum(t.status == "confirmed" for t in received[-1].tracks) == 4


def test_a_rig_whose_clock_runs_late_is_reported_and_fused_on_the_reference_clock(router_endpoint, fusion, caplog):
    rng = np.random.default_rng(1)
    late_s = 0.05
    received: list = []
    with client_session(router_endpoint) as session:
        sub = world_tracks(session, received)
        rigs = {"rig0": Rig(session, "rig0"), "rig1": Rig(session, "rig1")}
        with caplog.at_level(logging.WARNING, logger="swarmtrack.fusion"):
            for seq in range(200):
                t = seq / FPS
                rigs["rig0"].send(rig_message("rig0", 1, seq, t, T0 + t, rng))
                # rig1 stamps T0 + t what it saw at t - late_s.
                rigs["rig1"].send(rig_message("rig1", 0, seq, t - late_s, T0 + t, rng))
                time.sleep(0.005)
            assert wait_for(lambda: "rig1" in fusion.clock_offsets_s(), 10.0)
            assert wait_for(lambda: fusion.counters.get("frames.fused") >= 195, 10.0)
            assert wait_for(lambda: len(received) >= 195, 10.0)
        sub.undeclare()
    assert abs(fusion.clock_offsets_s()["rig1"] - late_s) < 0.015, fusion.clock_offsets_s()
    assert any("rig1: clock +" in r.getMessage() and "fused on the reference's clock" in r.getMessage()
               for r in caplog.records)
    assert fusion._extra_stats()["clock_corrected_ms.rig1"] == pytest.approx(late_s * 1e3, abs=15)
    # Fused as sent, rig1's points (precise across x, along which the drones move at up to 1 m/s)
    # would pull every track about 2.5 cm back along its path; on rig0's clock they do not.
    errors = []
    for msg in received[-50:]:
        truth = swarm(msg.capture_time_s - T0)
        for track in msg.tracks:
            errors.append(np.min(np.linalg.norm(truth - np.asarray(track.position), axis=1)))
    assert len(errors) >= 50 * 4 and np.mean(errors) < 0.012, np.mean(errors)


def test_settings_refuse_a_world_id_among_the_rigs():
    with pytest.raises(ConfigError, match="world_id"):
        build_settings(FusionSettings, {}, rigs=["rig0", "world"])


def test_the_world_trackers_floor_and_gate_survive_other_tracker_settings():
    """The world tracker keeps accel_std as its floor and its wider gate (WorldTrackerConfig)
    however its other fields are set: from the environment, from keywords, or not at all."""
    from swarmtrack_fusion.core import WorldTracker

    assert WorldTracker().tracker.config.adaptive_accel_min_scale == 1.0  # the evaluation's default too
    assert build_settings(FusionSettings, {}).tracker.adaptive_accel_min_scale == 1.0
    # And its wider gate (a rig's is 16.27): the service builds what the evaluation measured.
    assert WorldTracker().tracker.config.gate == build_settings(FusionSettings, {}).tracker.gate == 30.0
    from_env = build_settings(FusionSettings, {"SWARMTRACK_FUSION_TRACKER__GATE": "20.0"})
    assert from_env.tracker.gate == 20.0 and from_env.tracker.adaptive_accel_min_scale == 1.0
    assert build_settings(FusionSettings, {}, tracker={"max_lost_frames": 30}).tracker.adaptive_accel_min_scale == 1.0
    lowered = build_settings(FusionSettings, {"SWARMTRACK_FUSION_TRACKER__ADAPTIVE_ACCEL_MIN_SCALE": "0.5"})
    assert lowered.tracker.adaptive_accel_min_scale == 0.5
    with pytest.raises(ConfigError, match="adaptive_accel_min_scale"):
        build_settings(FusionSettings, {"SWARMTRACK_FUSION_TRACKER__ADAPTIVE_ACCEL_MIN_SCALE": "1.5"})
