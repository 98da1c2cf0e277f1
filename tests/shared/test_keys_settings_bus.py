"""Key expressions, settings errors, bus endpoint safety."""

import pytest
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from swarmtrack_shared import keys
from swarmtrack_shared.bus import BusSettings, zenoh_config
from swarmtrack_shared.settings import ConfigError, build_settings


def test_keys_are_versioned_and_planes_apart():
    assert keys.tracks("rig0") == "swarmtrack/v1/data/rig0/tracks"
    assert keys.frames("rig0", "w1") == "swarmtrack/v1/data/rig0/frames/w1"
    assert keys.any_rig(keys.tracks) == "swarmtrack/v1/data/*/tracks"
    assert keys.detector_alive("rig0", "w1").startswith("swarmtrack/v1/health/")
    assert keys.worker_of_detector_key(keys.detector_alive("rig0", "w-1")) == "w-1"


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


def test_bus_defaults_are_loopback_without_multicast():
    settings = BusSettings()
    assert settings.connect == ["tcp/127.0.0.1:7447"]
    conf = zenoh_config(settings)
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert conf.get_json("connect/endpoints") == '["tcp/127.0.0.1:7447"]'


@pytest.mark.parametrize("endpoint", ["tcp/0.0.0.0:7447", "tcp/10.0.0.5:7447", "tcp/router:7447"])
def test_bus_refuses_non_loopback_unless_allowed(endpoint):
    with pytest.raises(ValueError, match="allow_remote"):
        BusSettings(connect=[endpoint])
    assert BusSettings(connect=[endpoint], allow_remote=True).connect == [endpoint]


def test_bus_refuses_malformed_endpoint():
    with pytest.raises(ValueError, match="not an endpoint"):
        BusSettings(connect=["127.0.0.1:7447"])
