"""BusSettings' link settings for several hosts (lease, keep-alive, retry) reach the zenoh config."""

import json

import pytest
from pydantic import ValidationError

from swarmtrack_shared.bus import BusSettings, open_router, zenoh_config
from swarmtrack_shared.settings import build_settings
from swarmtrack_shared.testing import client_session, free_port


def test_link_settings_are_left_to_zenoh_unless_set():
    conf = zenoh_config(BusSettings())
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 10000  # zenoh's default
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False


def test_link_settings_reach_the_config():
    settings = BusSettings(lease_ms=1000, keep_alive=4, retry={"period_init_ms": 200, "period_max_ms": 1000})
    conf = zenoh_config(settings)
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 1000
    assert json.loads(conf.get_json("transport/link/tx/keep_alive")) == 4
    assert json.loads(conf.get_json("connect/retry")) == {"period_init_ms": 200, "period_max_ms": 1000,
                                              "period_increase_factor": 1.5}


def test_link_settings_from_the_environment_and_validated():
    from pydantic_settings import BaseSettings, SettingsConfigDict

    class Demo(BaseSettings):
        model_config = SettingsConfigDict(env_prefix="SWARMTRACK_DEMO_", env_nested_delimiter="__", extra="forbid")
        bus: BusSettings = BusSettings()

    env = {"SWARMTRACK_DEMO_BUS__LEASE_MS": "1000", "SWARMTRACK_DEMO_BUS__RETRY": '{"period_max_ms": 500}'}
    settings = build_settings(Demo, env)
    assert settings.bus.lease_ms == 1000 and settings.bus.retry.period_max_ms == 500
    with pytest.raises(ValidationError):
        BusSettings(lease_ms=10)
    with pytest.raises(ValidationError):
        BusSettings(retry={"period_init_ms": 200, "bogus": 1})


def test_a_router_connects_to_another_router_with_the_link_settings():
    first, second = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    a = open_router([first], lease_ms=1000, keep_alive=4)
    b = open_router([second], connect=[first], lease_ms=1000, keep_alive=4, retry={})
    try:
        with client_session(first) as pub_side, client_session(second) as sub_side:
            got = []
            sub = sub_side.declare_subscriber("demo/links", lambda s: got.append(s.payload.to_bytes()))
            import time

            deadline = time.monotonic() + 5
            while not got and time.monotonic() < deadline:
                pub_side.put("demo/links", b"across")
                time.sleep(0.1)
            sub.undeclare()
            assert got and got[0] == b"across"
    finally:
        b.close()
        a.close()
