"""A multi-host deployment inside Linux network namespaces of its own (root only).

One namespace per host (camera, cpu, api, detector-a, detector-b; for several rigs, rig0, rig1 and
fusion: deploy/hosts/multirig) and one holding a bridge; each
host's ``eth0`` is one end of a veth pair whose other end is a port of that bridge. Addresses are
the host files' (10.213.0.0/24) and exist only inside these namespaces; the root namespace gets
none. Each host runs ``swarmtrack host deploy/hosts/<host>.yaml`` (its router and services) via
``ip netns exec``. Teardown (also after a failure) stops every process by PID and deletes the
namespaces, which takes their veths and the bridge with them.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
OBSERVER = Path(__file__).with_name("observe.py")
HOSTS = {"camera": 1, "cpu": 2, "api": 3, "detector-a": 11, "detector-b": 12}
# The classical detector is far cheaper on CPU than the ONNX model; a slow simulated clock keeps
# the 2-core CI machine (five routers, six services) from dropping most frames.
OVERRIDES = {"camera": ["camera.speed=0.4"], "detector-a": ['detector.backend={"type": "classical"}'],
             "detector-b": ['detector.backend={"type": "classical"}']}


def sh(*cmd: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, check=check, capture_output=True, text=True, timeout=20)


def namespaces_usable() -> str | None:
    """Why namespace tests cannot run here, or None when they can."""
    if sys.platform != "linux" or os.geteuid() != 0:
        return "needs root on Linux (creates network namespaces)"
    if shutil.which("ip") is None:
        return "needs iproute2's ip"
    probe = f"stprobe{os.getpid()}"
    try:
        sh("ip", "netns", "add", probe)
    except (subprocess.CalledProcessError, OSError) as exc:
        return f"'ip netns add' failed: {getattr(exc, 'stderr', exc)}"
    sh("ip", "netns", "del", probe, check=False)
    return None


# Several rigs (issue 29): a camera host per rig and a fusion host. The rigs' simulated cameras
# share one epoch (set when the cluster starts); both run at the same slow speed.
MULTIRIG_HOSTS = {"rig0": 21, "rig1": 22, "fusion": 23}
MULTIRIG_SPEED = 0.5


class Cluster:
    def __init__(self, tmp: Path, hosts: dict[str, int] = HOSTS, host_dir: Path = ROOT / "deploy" / "hosts",
                 overrides: dict[str, list[str]] = OVERRIDES, tag: str = "") -> None:
        self.tmp, self.prefix = tmp, f"st{os.getpid() % 100000}{tag}"
        self.hosts, self.host_dir, self.overrides = hosts, host_dir, overrides
        self.bridge_ns = f"{self.prefix}-br"
        self.namespaces: list[str] = []
        self.procs: dict[str, subprocess.Popen] = {}

    def ns(self, host: str) -> str:
        return f"{self.prefix}-{host}"

    def port(self, host: str) -> str:
        return f"vh-{host}"[:15]  # the bridge's port for that host

    def exec(self, host: str, *cmd: str, check: bool = True) -> subprocess.CompletedProcess:
        return sh("ip", "netns", "exec", self.ns(host), *cmd, check=check)

    def build_network(self) -> None:
        sh("ip", "netns", "add", self.bridge_ns)
        self.namespaces.append(self.bridge_ns)
        br = ["ip", "netns", "exec", self.bridge_ns]
        sh(*br, "ip", "link", "set", "lo", "up")
        sh(*br, "ip", "link", "add", "br0", "type", "bridge")
        sh(*br, "ip", "link", "set", "br0", "up")
        for host, last in self.hosts.items():
            ns = self.ns(host)
            sh("ip", "netns", "add", ns)
            self.namespaces.append(ns)
            # Both ends are created inside namespaces of ours: nothing appears in the root namespace.
            sh("ip", "link", "add", "eth0", "netns", ns, "type", "veth", "peer", "name", self.port(host),
               "netns", self.bridge_ns)
            sh(*br, "ip", "link", "set", self.port(host), "master", "br0")
            sh(*br, "ip", "link", "set", self.port(host), "up")
            self.exec(host, "ip", "addr", "add", f"10.213.0.{last}/24", "dev", "eth0")
            self.exec(host, "ip", "link", "set", "lo", "up")
            self.exec(host, "ip", "link", "set", "eth0", "up")

    def link(self, host: str, up: bool) -> float:
        """Cut or restore a host's only link (its port on the bridge); returns the wall time it happened."""
        sh("ip", "netns", "exec", self.bridge_ns, "ip", "link", "set", self.port(host), "up" if up else "down")
        return time.time()

    def _spawn(self, name: str, host: str, cmd: list[str]) -> subprocess.Popen:
        workdir = self.tmp / host
        workdir.mkdir(exist_ok=True)
        log = open(self.tmp / f"{name}.log", "ab")
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT / "tests" / "hosts")}
        proc = subprocess.Popen(["ip", "netns", "exec", self.ns(host), *cmd], cwd=workdir, env=env,
                                stdout=log, stderr=subprocess.STDOUT)
        log.close()
        self.procs[name] = proc
        return proc

    def start_host(self, host: str, overrides: list[str] | None = None) -> None:
        overrides = self.overrides.get(host, []) if overrides is None else overrides
        self._spawn(host, host, [sys.executable, "-m", "swarmtrack_cli.launcher", "host",
                                 str(self.host_dir / f"{host}.yaml"),
                                 *[a for o in overrides for a in ("--set", o)],
                                 "--state-file", str(self.state_file(host))])

    def restart_host(self, host: str, overrides: list[str]) -> None:
        """Stop a host's runner (SIGTERM: it stops its router and services) and start it again
        with other settings."""
        proc = self.procs[host]
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        self.start_host(host, overrides)

    def observe(self, host: str, *kinds: str) -> Path:
        out = self.tmp / f"observed-{host}.jsonl"
        self._spawn(f"observer-{host}", host, [sys.executable, str(OBSERVER), str(out), *kinds])
        return out

    def state_file(self, host: str) -> Path:
        return self.tmp / f"state-{host}.json"

    def children(self, host: str) -> dict[str, int]:
        try:
            state = json.loads(self.state_file(host).read_text())
        except (OSError, ValueError):
            return {}
        return {name: child["pid"] for name, child in state["children"].items() if child["pid"]}

    def log(self, name: str) -> str:
        path = self.tmp / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def teardown(self) -> None:
        children = {host: list(self.children(host).values()) for host in self.hosts}
        orphans: list[int] = []
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 20
        for name, proc in self.procs.items():
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                orphans += children.get(name, [])
        for pid in orphans:  # a host runner killed before it could stop its children
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        for ns in reversed(self.namespaces):
            sh("ip", "netns", "del", ns, check=False)


def running(cluster: Cluster):
    """A fixture's body: the cluster's network and every host started, torn down after (also on a failure)."""
    try:
        cluster.build_network()
        for host in cluster.hosts:
            cluster.start_host(host)
        yield cluster
    finally:
        cluster.teardown()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    reason = namespaces_usable()
    if reason:
        pytest.skip(f"multi-host tests skipped: {reason}")
    yield from running(Cluster(tmp_path_factory.mktemp("hosts")))


@pytest.fixture(scope="module")
def multirig_cluster(tmp_path_factory):
    """Two camera hosts (one rig each: camera, classical detector, triangulator) and a fusion host
    (fusion and API), deploy/hosts/multirig, the cameras on one shared epoch."""
    reason = namespaces_usable()
    if reason:
        pytest.skip(f"multi-host tests skipped: {reason}")
    epoch = round(time.time() + 20.0, 3)  # every host up (routers linked, stages subscribed) before t = 0
    camera = [f"camera.speed={MULTIRIG_SPEED}", f"camera.frame_clock_epoch_s={epoch}",
              'detector.backend={"type": "classical"}']
    cluster = Cluster(tmp_path_factory.mktemp("multirig"), MULTIRIG_HOSTS, ROOT / "deploy" / "hosts" / "multirig",
                      # Ten processes per rig pair on two cores: a rig's points of an instant can
                      # come seconds after the other's; the fusion waits for them (default 0.1 s).
                      {"rig0": camera, "rig1": camera, "fusion": ["fusion.max_wait_s=2.0"]}, tag="m")
    yield from running(cluster)
