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
SERVICES = {"camera", "detector", "triangulator", "tracker", "api"}


def settings_class(service: str):
    """The service's pydantic-settings class (the one built from the environment)."""
    from pydantic_settings import BaseSettings

    module = importlib.import_module(f"swarmtrack_{service}.settings")
    (cls,) = [obj for obj in vars(module).values()
              if isinstance(obj, type) and issubclass(obj, BaseSettings) and obj.__module__ == module.__name__]
    return cls


def test_compose_names_router_and_every_service():
    assert set(COMPOSE["services"]) == SERVICES | {"router"}
    assert COMPOSE["services"]["router"]["image"].startswith("eclipse/zenoh:1.10")
    command = COMPOSE["services"]["router"]["command"]
    assert "--no-multicast-scouting" in command
    assert "ports" not in COMPOSE["services"]["router"]  # reachable from the compose network only


@pytest.mark.parametrize("service", sorted(SERVICES))
def test_service_builds_from_existing_dockerfile_and_runs_existing_module(service):
    spec = COMPOSE["services"][service]
    dockerfile = ROOT / spec["build"]["context"] / spec["build"]["dockerfile"]
    text = dockerfile.read_text()
    service_arg = spec["build"]["args"]["SERVICE"]
    for src in re.findall(r"^COPY (\S+) ", text, re.M):
        src = src.replace("${SERVICE}", service_arg)
        assert (ROOT / src).exists(), f"{dockerfile} copies missing {src}"
    module = re.search(r"SERVICE_MODULE=(\S+)", text).group(1).replace("${SERVICE}", service_arg)
    assert importlib.util.find_spec(module) is not None
    assert (ROOT / "services" / service_arg / "pyproject.toml").exists()
    check = spec["healthcheck"]["test"]
    assert check[0] == "CMD" and importlib.util.find_spec(check[3] if check[2] == "-m" else "urllib") is not None
    assert spec["depends_on"]["router"]["condition"] == "service_healthy"


@pytest.mark.parametrize("service", sorted(SERVICES))
def test_service_environment_is_accepted_by_its_settings(service):
    env = {k: str(v) for k, v in COMPOSE["services"][service]["environment"].items()}
    env = {k: re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", v) for k, v in env.items()}  # compose defaults
    env = {k: re.sub(r"\$\{[A-Z_]+:\?[^}]*\}", "compose-required-secret-value", v) for k, v in env.items()}
    settings = build_settings(settings_class(service), env)
    assert settings.bus.connect == ["tcp/router:7447"] and settings.bus.allow_remote
