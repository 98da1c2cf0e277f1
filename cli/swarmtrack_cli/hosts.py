"""``swarmtrack host FILE``: run one host's share of a multi-host deployment (deploy/hosts/*.yaml).

Each host runs its own zenoh router, connected to the other hosts' routers by explicit endpoints
(no multicast), and its services as local processes connected to that router on loopback. The
router and every service are supervised by the loop that runs ``swarmtrack up``
(``supervision.supervise``): one that exits is restarted (the router too), the rest go on.
``swarmtrack up`` builds its one host in code (``launcher.local_host``); a host file says the
same in YAML::

    host: cpu
    bus: {lease_ms: 1000, keep_alive: 4, retry: {period_init_ms: 200, period_max_ms: 1000}}
    router:
      listen: [tcp/127.0.0.1:7447, tcp/10.213.0.4:7447]   # loopback for this host's services
      connect: [tcp/10.213.0.1:7447]                       # the routers of hosts listed before
      allow_remote: true
    services:
      triangulator: {}
      tracker: {state_dir: swarmtrack-state}

``bus`` applies to every session of the host (router and services): ZENOH.md's measured lease,
keep-alive and retry. A service entry is named by its process name; ``service:`` says which
service it runs when the name is not one (``detector-1: {service: detector, instance_id: ...}``);
the other keys are that service's settings, as ``SWARMTRACK_<SERVICE>_<KEY>`` variables.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from swarmtrack_shared.bus import BusSettings, ConnectRetry
from swarmtrack_shared.net import endpoint_host, is_loopback
from swarmtrack_shared.settings import load_mapping

from .processes import ServiceProcess, service_env
from .supervision import supervise

SERVICES = ("camera", "detector", "triangulator", "tracker", "fusion", "api")


class HostBus(BaseModel):
    """Link settings for every session on the host (see BusSettings)."""

    model_config = ConfigDict(extra="forbid")

    lease_ms: int | None = Field(None, ge=100)
    keep_alive: int | None = Field(None, ge=1)
    retry: ConnectRetry | None = None


class HostRouter(BaseModel):
    model_config = ConfigDict(extra="forbid")

    listen: list[str]
    connect: list[str] = Field(default_factory=list)
    allow_remote: bool = False

    @field_validator("listen")
    @classmethod
    def _loopback_first(cls, listen: list[str]) -> list[str]:
        if not listen or not is_loopback(endpoint_host(listen[0])):
            raise ValueError("the first listen endpoint must be on loopback: this host's services connect there")
        return listen


class HostConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    host: str = Field(pattern=r"^[A-Za-z0-9_-]+$")
    bus: HostBus = Field(default_factory=HostBus)
    router: HostRouter
    services: dict[str, dict[str, Any]] = Field(default_factory=dict)

    def router_settings(self) -> BusSettings:
        return BusSettings(mode="router", connect=self.router.connect, listen=self.router.listen,
                           allow_remote=self.router.allow_remote, **self.bus.model_dump(exclude_none=True))

    def kind(self, name: str) -> Literal["camera", "detector", "triangulator", "tracker", "fusion", "api"]:
        kind = self.services[name].get("service", name)
        if kind not in SERVICES:
            raise ValueError(f"host {self.host}: service {name!r} runs unknown service {kind!r}; known: {SERVICES}")
        return kind


def load_host(path: str | Path, overrides: list[str] = ()) -> HostConfig:
    """A host file plus ``NAME.KEY=VALUE`` overrides (VALUE as JSON where it parses, else text)."""
    data = load_mapping(path)
    for item in overrides:
        target, _, text = item.partition("=")
        name, dot, key = target.partition(".")
        if not dot or not key:
            raise ValueError(f"--set {item!r}: expected SERVICE.KEY=VALUE")
        try:
            value = json.loads(text)
        except ValueError:
            value = text
        services = data.setdefault("services", {})
        if name not in services:
            raise ValueError(f"--set {item!r}: this host runs no service {name!r} ({', '.join(services)})")
        services[name] = {**(services[name] or {}), key: value}
    config = HostConfig.model_validate(data)
    config.router_settings()  # endpoints well formed and allowed
    for name in config.services:
        config.kind(name)
    return config


def service_processes(config: HostConfig, standby: bool = False) -> list[ServiceProcess]:
    """The host's services, consumers first, each connected to the host's router on loopback and
    waiting for it (it may still be starting); ``standby``: each may keep a warm spare."""
    router = config.router.listen[0]
    bus = {f"bus__{k}": v for k, v in config.bus.model_dump(exclude_none=True).items()}
    order = {kind: i for i, kind in enumerate(reversed(SERVICES))}  # api first, camera last
    plan = []
    for name in sorted(config.services, key=lambda n: order[config.kind(n)]):
        kind = config.kind(name)
        values = {k: v for k, v in config.services[name].items() if k != "service"}
        if kind == "detector":
            values.setdefault("instance_id", f"{config.host}-{name}")
        env = service_env(kind.upper(), router, bus__connect_timeout_ms=-1, **bus, **values)
        plan.append(ServiceProcess(name, f"swarmtrack_{kind}", env, standby=standby))
    return plan


def host_plan(config: HostConfig, host_file: str) -> list[ServiceProcess]:
    """The router (``swarmtrack router --host-file``), then the services."""
    router = ServiceProcess("router", "swarmtrack_cli.launcher", {},
                            argv=["-m", "swarmtrack_cli.launcher", "router", "--host-file", host_file])
    return [router, *service_processes(config)]


def run_host(host_file: str, overrides: list[str], state_file: str | None, log) -> int:
    config = load_host(host_file, overrides)
    state_file = state_file or f"swarmtrack-host-{config.host}.json"
    print(f"host {config.host}: router on {', '.join(config.router.listen)}, services "
          f"{', '.join(config.services) or '(none)'}; state in {state_file}", flush=True)
    return supervise(host_plan(config, os.path.abspath(host_file)), log, state_file=state_file)
