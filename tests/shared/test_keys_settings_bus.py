"""Key expressions, settings errors, bus endpoint safety, the rig query."""

import re

import pytest
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from swarmtrack_shared import keys
from swarmtrack_shared.bus import (
    ZENOH_SHM_POOL_BYTES,
    BusSettings,
    declare_rig_queryable,
    query_rig,
    shm_pool_for,
    zenoh_config,
)
from swarmtrack_shared.net import endpoint_host, is_loopback
from swarmtrack_shared.rig import StereoRig
from swarmtrack_shared.settings import ConfigError, build_settings
from swarmtrack_shared.testing import client_session, rig_replies


def test_keys_are_versioned_and_planes_apart():
    assert keys.tracks("rig0") == "swarmtrack/v1/data/rig0/tracks"
    assert keys.frames("rig0", "w1") == "swarmtrack/v1/data/rig0/frames/w1"
    assert keys.any_rig(keys.tracks) == "swarmtrack/v1/data/*/tracks"
    assert keys.detector_alive("rig0", "w1").startswith("swarmtrack/v1/health/")
    assert keys.worker_of_detector_key(keys.detector_alive("rig0", "w-1")) == "w-1"
    assert keys.service_of_stage_key(keys.stage_alive("rig0", "tracker", "k-1")) == "tracker"
    assert keys.rig_of_data_key(keys.tracks("rig-2")) == "rig-2"
    assert keys.rig_of_frames_key(keys.frames("rig-2", "w1")) == "rig-2"
    for not_frames in (keys.tracks("rig0"), keys.detector_alive("rig0", "w1"), "swarmtrack/v1/data/*/frames/w1",
                       keys.frames("rig0", "w1") + "/extra", "a/b"):
        with pytest.raises(ValueError):
            keys.rig_of_frames_key(not_frames)
    with pytest.raises(ValueError):
        keys.rig_of_data_key(keys.stats("rig0", "tracker", "t1"))


@pytest.mark.parametrize("bad", ["a/b", "*", "", "x" * 65, "@cache", "rig 0"])
def test_keys_refuse_unsafe_chunks(bad):
    with pytest.raises(ValueError):
        keys.tracks(bad)


class DemoSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="DEMO_", env_nested_delimiter="__", extra="forbid")
    bus: BusSettings = Field(default_factory=BusSettings)
    port: int = 8000


def test_settings_from_env_and_errors_name_the_field():
    s = build_settings(DemoSettings, {"DEMO_PORT": "9000", "DEMO_BUS__CONNECT": '["tcp/127.0.0.1:1234"]'})
    assert s.port == 9000 and s.bus.connect == ["tcp/127.0.0.1:1234"]
    with pytest.raises(ConfigError, match="port.*DEMO_PORT"):
        build_settings(DemoSettings, {"DEMO_PORT": "abc"})
    with pytest.raises(ConfigError, match="DEMO_PROT: unknown setting"):
        build_settings(DemoSettings, {"DEMO_PROT": "1"})
    with pytest.raises(ConfigError, match="bus"):
        build_settings(DemoSettings, {"DEMO_BUS__MODE": "satellite"})


@pytest.mark.parametrize("var, message", [
    ("DEMO_PORT__X", "'port' of DemoSettings is a single value and has no field 'x'"),
    ("DEMO_BUS__CONECT", "unknown setting 'bus.conect'"),
    ("DEMO_BUS__CONNECT__X", "'bus.connect' of DemoSettings is a single value"),
])
def test_settings_refuse_unknown_nested_names(var, message):
    """A nested name is checked to its end: SWARMTRACK_API_PORT__X=1 was accepted silently."""
    with pytest.raises(ConfigError, match=re.escape(message)):
        build_settings(DemoSettings, {var: "1"})


def test_settings_nested_names_of_real_services_are_checked():
    """Through a discriminated union (the detector's backend) and into a model (the tracker's filter)."""
    from swarmtrack_detector.settings import DetectorSettings
    from swarmtrack_tracker.settings import TrackerSettings

    ok = build_settings(DetectorSettings, {"SWARMTRACK_DETECTOR_BACKEND__TYPE": "classical"})
    assert ok.backend.type == "classical"
    with pytest.raises(ConfigError, match="unknown setting 'backend.tpye'"):
        build_settings(DetectorSettings, {"SWARMTRACK_DETECTOR_BACKEND__TPYE": "classical"})
    assert build_settings(TrackerSettings, {"SWARMTRACK_TRACKER_TRACKER__MAX_LOST_FRAMES": "30"}).tracker.max_lost_frames == 30
    with pytest.raises(ConfigError, match="unknown setting 'tracker.max_lots_frames'"):
        build_settings(TrackerSettings, {"SWARMTRACK_TRACKER_TRACKER__MAX_LOTS_FRAMES": "30"})


def test_bus_defaults_are_loopback_without_multicast():
    settings = BusSettings()
    assert settings.connect == ["tcp/127.0.0.1:7447"]
    conf = zenoh_config(settings)
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert conf.get_json("connect/endpoints") == '["tcp/127.0.0.1:7447"]'


def test_the_shared_memory_pool_is_zenohs_unless_set():
    """Unset, zenoh's own 16 MiB; set, the session's config carries it (read back from zenoh)."""
    key = "transport/shared_memory/transport_optimization/pool_size"
    assert zenoh_config(BusSettings()).get_json(key) == str(ZENOH_SHM_POOL_BYTES)
    assert zenoh_config(BusSettings(shm_pool_bytes=100 << 20)).get_json(key) == str(100 << 20)
    with pytest.raises(ValueError, match="shm_pool_bytes"):
        BusSettings(shm_pool_bytes=1000)


@pytest.mark.parametrize("shm_bytes, expected", [
    (24 << 30, 2 * (2 * 3840 * 2160 * 3) + (1 << 20)),  # a host's /dev/shm: two 4K pairs and a margin
    (64 << 20, 32 << 20),  # a container's default 64 MB: half of it
])
def test_a_frame_pool_holds_its_pairs_within_half_the_shared_memory(monkeypatch, shm_bytes, expected):
    """Two 4K pairs (50 MB each) want 101 MB, capped at half of /dev/shm, never below zenoh's
    default (small frames; no shared memory at all)."""
    import os

    class Stat:
        f_blocks, f_frsize = shm_bytes // 4096, 4096

    monkeypatch.setattr(os, "statvfs", lambda path: Stat)
    assert shm_pool_for(2 * 3840 * 2160 * 3, in_flight=2) == expected
    assert shm_pool_for(2 * 640 * 480 * 3, in_flight=2) == ZENOH_SHM_POOL_BYTES


def test_a_frame_pool_without_shared_memory_is_zenohs_default(tmp_path):
    assert shm_pool_for(50 << 20, shm_dir=str(tmp_path / "none")) == ZENOH_SHM_POOL_BYTES


@pytest.mark.parametrize("endpoint", ["tcp/0.0.0.0:7447", "tcp/10.0.0.5:7447", "tcp/router:7447"])
def test_bus_refuses_non_loopback_unless_allowed(endpoint):
    with pytest.raises(ValueError, match="allow_remote"):
        BusSettings(connect=[endpoint])
    assert BusSettings(connect=[endpoint], allow_remote=True).connect == [endpoint]


@pytest.mark.parametrize("host, loopback", [("localhost", True), ("127.0.0.1", True), ("127.8.9.1", True),
                                             ("::1", True), ("0.0.0.0", False), ("10.0.0.5", False),
                                             ("::", False), ("router", False), ("", False), (None, False)])
def test_is_loopback_takes_names_as_beyond_loopback(host, loopback):
    """The one loopback test (bus, API, host files, viewers): a name other than localhost may
    resolve anywhere, so it counts as remote."""
    assert is_loopback(host) is loopback


def test_endpoint_host():
    assert endpoint_host("tcp/127.0.0.1:7447") == "127.0.0.1"
    assert endpoint_host("udp/[::1]:7447") == "::1"
    assert endpoint_host("tcp/router-1:7447") == "router-1"
    assert endpoint_host("127.0.0.1:7447") is None and endpoint_host("tcp/127.0.0.1") is None


def test_bus_refuses_malformed_endpoint():
    with pytest.raises(ValueError, match="not an endpoint"):
        BusSettings(connect=["127.0.0.1:7447"])


def test_rig_queryable_serves_a_rig_or_its_json_text_as_given(router_endpoint):
    """The one rig queryable (camera and replay): a StereoRig is served as its JSON; JSON text (a
    recorded rig) is served byte for byte on the key of the rig id it names."""
    rig = StereoRig(rig_id="rig7", width=16, height=12, cx=8, cy=6)
    recorded = '{"rig_id": "rig8", "width": 16, "height": 12, "cx": 8, "cy": 6}'
    with client_session(router_endpoint) as server, client_session(router_endpoint) as asker:
        queryables = [declare_rig_queryable(server, rig), declare_rig_queryable(server, recorded)]
        assert rig_replies(asker, "rig7") == [rig]
        raw = query_rig(asker, "rig8", 2.0)
        for queryable in queryables:
            queryable.undeclare()
        assert query_rig(asker, "rig9", 0.5) == []  # nobody serves it
    assert raw == [recorded.encode()]
