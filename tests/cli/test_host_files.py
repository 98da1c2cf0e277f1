"""deploy/hosts/*.yaml: each host file loads, its services' environments are accepted by their
settings classes, and the routers form a full mesh over explicit endpoints with the measured links."""

import ipaddress
import json
import re
from pathlib import Path

import pytest

from swarmtrack_cli.hosts import load_host, host_plan
from swarmtrack_shared.bus import zenoh_config
from swarmtrack_shared.settings import build_settings
from test_deploy import settings_class

HOST_FILES = sorted((Path(__file__).resolve().parents[2] / "deploy" / "hosts").glob("*.yaml"))
HOSTS = {path.stem: load_host(path) for path in HOST_FILES}
# Several rigs on one swarm (issue 29): a camera host per rig and a fusion host.
MULTIRIG = {path.stem: load_host(path) for path in sorted(HOST_FILES[0].parent.glob("multirig/*.yaml"))}


def test_the_documented_hosts_exist():
    assert set(HOSTS) == {"camera", "cpu", "api", "detector-a", "detector-b"}
    kinds = {h: {c.kind(n) for n in c.services} for h, c in HOSTS.items()}
    assert kinds == {"camera": {"camera"}, "cpu": {"triangulator", "tracker"}, "api": {"api"},
                     "detector-a": {"detector"}, "detector-b": {"detector"}}


@pytest.mark.parametrize("host", sorted(HOSTS) + [f"multirig/{h}" for h in sorted(MULTIRIG)])
def test_every_session_gets_the_measured_link_settings(host):
    config = MULTIRIG[host.removeprefix("multirig/")] if host.startswith("multirig/") else HOSTS[host]
    router = zenoh_config(config.router_settings())
    assert json.loads(router.get_json("scouting/multicast/enabled")) is False
    assert json.loads(router.get_json("transport/link/tx/lease")) == 1000
    assert json.loads(router.get_json("transport/link/tx/keep_alive")) == 4
    assert json.loads(router.get_json("connect/retry"))["period_init_ms"] == 200
    for endpoint in config.router.listen[1:] + config.router.connect:
        address = ipaddress.ip_address(re.match(r"tcp/([\d.]+):\d+$", endpoint).group(1))
        assert address.is_private and not address.is_loopback
    for proc in host_plan(config, "host.yaml")[1:]:
        kind = config.kind(proc.name)
        settings = build_settings(settings_class(kind), proc.env)
        assert settings.bus.connect == [config.router.listen[0]] and not settings.bus.allow_remote
        assert (settings.bus.lease_ms, settings.bus.keep_alive) == (1000, 4) and settings.bus.retry is not None
        assert settings.bus.connect_timeout_ms == -1


def test_routers_form_a_mesh_with_one_connecting_side_per_link():
    """Every pair of hosts has a direct link, except detector hosts among themselves (they exchange nothing)."""
    address = {h: c.router.listen[1] for h, c in HOSTS.items()}
    links = [frozenset((h, other)) for h, c in HOSTS.items() for e in c.router.connect
             for other in [o for o, a in address.items() if a == e]]
    assert len(links) == len(set(links)), "a pair of routers is connected from both sides"
    pairs = {frozenset((a, b)) for a in HOSTS for b in HOSTS if a != b and not (a + b).count("detector") == 2}
    assert set(links) == pairs


def test_multirig_hosts_link_each_camera_host_to_the_fusion_host_only():
    """The fusion host's router connects to every camera host's; the camera hosts exchange nothing.
    Each camera host runs one rig's camera, detector and triangulator under that rig's id."""
    assert set(MULTIRIG) == {"rig0", "rig1", "fusion"}
    assert MULTIRIG["fusion"].router.connect == [MULTIRIG[r].router.listen[1] for r in ("rig0", "rig1")]
    assert MULTIRIG["fusion"].services["fusion"]["rigs"] == ["rig0", "rig1"]
    for rig in ("rig0", "rig1"):
        config = MULTIRIG[rig]
        assert config.router.connect == [] and set(config.services) == {"camera", "detector", "triangulator"}
        assert config.services["camera"]["scenario_rig"] == rig  # the camera's rig id is the scenario rig's
        assert config.services["detector"]["rig_id"] == config.services["triangulator"]["rig_id"] == rig


def test_overrides_and_errors_name_the_setting(tmp_path):
    config = load_host(HOST_FILES[0].with_name("camera.yaml"), ["camera.speed=0.5", "camera.scenario=paper_20"])
    assert config.services["camera"] == {"scenario": "paper_20", "speed": 0.5, "seq_origin": "clock"}
    with pytest.raises(ValueError, match="runs no service 'tracker'"):
        load_host(HOST_FILES[0].with_name("camera.yaml"), ["tracker.reorder_window=3"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("host: x\nrouter: {listen: [tcp/10.0.0.1:7447]}\n")
    with pytest.raises(ValueError, match="first listen endpoint must be on loopback"):
        load_host(bad)
    bad.write_text("host: x\nrouter: {listen: [tcp/127.0.0.1:7447, tcp/10.0.0.1:7447]}\n")
    with pytest.raises(ValueError, match="not on loopback"):  # beyond loopback needs allow_remote
        load_host(bad)
