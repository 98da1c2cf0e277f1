"""docker-compose.yml and the Dockerfiles: no Docker engine runs here, so check what can be checked.

Every service the compose file names exists, is built from a Dockerfile that exists, runs a
module that exists, and its environment is accepted by that service's settings class.
"""

import importlib.util
import re
from pathlib import Path

import pytest
import yaml

from swarmtrack_shared.settings import build_settings

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
SERVICES = {"camera", "detector", "triangulator", "tracker", "fusion", "api"}
# compose service -> the swarmtrack service it runs (the GPU profile's detector is a detector, the
# postgres profile's API replicas an API).
CONTAINERS = {**{s: s for s in SERVICES}, "detector-gpu": "detector", "api-pg": "api"}


def settings_class(service: str):
    """The service's pydantic-settings class (the one built from the environment)."""
    from pydantic_settings import BaseSettings

    module = importlib.import_module(f"swarmtrack_{service}.settings")
    (cls,) = [obj for obj in vars(module).values()
              if isinstance(obj, type) and issubclass(obj, BaseSettings) and obj.__module__ == module.__name__]
    return cls


def test_compose_names_router_and_every_service():
    assert set(COMPOSE["services"]) == set(CONTAINERS) | {"router", "postgres"}
    assert COMPOSE["services"]["router"]["image"].startswith("eclipse/zenoh:1.10")
    command = COMPOSE["services"]["router"]["command"]
    assert "--no-multicast-scouting" in command
    assert "ports" not in COMPOSE["services"]["router"]  # reachable from the compose network only


@pytest.mark.parametrize("container", sorted(CONTAINERS))
def test_service_builds_from_existing_dockerfile_and_runs_existing_module(container):
    spec, service = COMPOSE["services"][container], CONTAINERS[container]
    dockerfile = ROOT / spec["build"]["context"] / spec["build"]["dockerfile"]
    text = dockerfile.read_text()
    service_arg = spec["build"]["args"]["SERVICE"]
    for src in re.findall(r"^COPY (\S+) ", text, re.M):
        src = src.replace("${SERVICE}", service_arg)
        assert (ROOT / src).exists(), f"{dockerfile} copies missing {src}"
    module = re.search(r"SERVICE_MODULE=(\S+)", text).group(1).replace("${SERVICE}", service_arg)
    assert importlib.util.find_spec(module) is not None
    assert service_arg == service and (ROOT / "services" / service_arg / "pyproject.toml").exists()
    for arg in spec["build"]["args"]:
        assert re.search(rf"^ARG {arg}\b", text, re.M), f"{dockerfile} declares no ARG {arg}"
    check = spec["healthcheck"]["test"]
    assert check[0] == "CMD" and importlib.util.find_spec(check[3] if check[2] == "-m" else "urllib") is not None
    assert spec["depends_on"]["router"]["condition"] == "service_healthy"


@pytest.mark.parametrize("container", sorted(CONTAINERS))
def test_service_environment_is_accepted_by_its_settings(container):
    service = CONTAINERS[container]
    env = {k: str(v) for k, v in COMPOSE["services"][container]["environment"].items()}
    env = {k: re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", v) for k, v in env.items()}  # compose defaults
    env = {k: re.sub(r"\$\{[A-Z_]+:\?[^}]*\}", "compose-required-secret-value", v) for k, v in env.items()}
    settings = build_settings(settings_class(service), env)
    assert settings.bus.connect == ["tcp/router:7447"] and settings.bus.allow_remote


@pytest.mark.parametrize("container", sorted(COMPOSE["services"]))
def test_every_container_is_restarted_when_it_exits(container):
    assert COMPOSE["services"][container]["restart"] == "unless-stopped"


@pytest.mark.parametrize("container", sorted(c for c in CONTAINERS if CONTAINERS[c] != "api"))
def test_a_wedged_work_loop_is_noticed_and_ends_the_process(container):
    """The heartbeat healthcheck marks a stalled loop unhealthy; the watchdog, set longer than the
    healthcheck's limit, then ends the process so that the restart policy replaces it."""
    spec = COMPOSE["services"][container]
    check = spec["healthcheck"]["test"]
    assert check[2:4] == ["-m", "swarmtrack_shared.healthcheck"]
    max_age = float(check[5])
    assert float(spec["environment"]["SWARMTRACK_WATCHDOG_S"]) > max_age


def test_gpu_profile_reserves_a_gpu_and_installs_onnxruntime_gpu():
    spec = COMPOSE["services"]["detector-gpu"]
    assert spec["profiles"] == ["gpu"]
    assert spec["build"]["args"]["ONNXRUNTIME"] == "onnxruntime-gpu"
    (device,) = spec["deploy"]["resources"]["reservations"]["devices"]
    assert device["driver"] == "nvidia" and "gpu" in device["capabilities"]
    assert "profiles" not in COMPOSE["services"]["detector"]  # the CPU detector stays the default


def test_postgres_profile_runs_two_api_replicas_on_one_server():
    """The postgres profile: a PostgreSQL server with a volume and a readiness check, and two API
    replicas whose history URL names it (the password from the environment, never in the file),
    each on a loopback port of its own; the default API stays on SQLite."""
    server, replicas = COMPOSE["services"]["postgres"], COMPOSE["services"]["api-pg"]
    assert server["profiles"] == replicas["profiles"] == ["postgres"]
    assert server["image"].startswith("postgres:") and server["healthcheck"]["test"][1] == "pg_isready"
    assert any(volume.endswith(":/var/lib/postgresql/data") for volume in server["volumes"])
    assert replicas["deploy"]["replicas"] == 2 and replicas["ports"] == ["127.0.0.1:8001-8002:8000"]
    url = replicas["environment"]["SWARMTRACK_API_DB_URL"]
    assert url.startswith("postgresql://swarmtrack:${SWARMTRACK_POSTGRES_PASSWORD:?") and url.endswith("@postgres:5432/swarmtrack")
    assert replicas["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert "profiles" not in COMPOSE["services"]["api"] and "SWARMTRACK_API_DB_PATH" in COMPOSE["services"]["api"]["environment"]
