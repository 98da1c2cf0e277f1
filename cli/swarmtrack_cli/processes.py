"""Service processes on one machine: environment from settings, start, stop by PID.

Used by the launcher, the integration tests, the evaluation and the benchmarks, so all of them
run the real services the same way.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO

log = logging.getLogger("swarmtrack.processes")


def service_env(prefix: str, router: str, **values) -> dict[str, str]:
    """Env variables for one service: its bus pointed at ``router`` plus ``values`` as settings.

    ``service_env("TRACKER", "tcp/127.0.0.1:7447", reorder_window=4)`` ->
    ``{"SWARMTRACK_TRACKER_BUS__CONNECT": '["tcp/127.0.0.1:7447"]', "SWARMTRACK_TRACKER_REORDER_WINDOW": "4"}``.
    Dicts and lists are passed as JSON (pydantic-settings parses complex values that way).
    """
    env = {f"SWARMTRACK_{prefix}_BUS__CONNECT": json.dumps([router])}
    for key, value in values.items():
        if value is None:
            continue
        text = json.dumps(value) if isinstance(value, (dict, list, bool)) else str(value)
        env[f"SWARMTRACK_{prefix}_{key.upper()}"] = text
    return env


class ServiceProcess:
    """One ``python -m <module>`` child. ``stop`` ends it by its PID: SIGTERM, then SIGKILL.

    ``start`` again after it exited runs a fresh process (the supervisor's restarts); ``argv``
    replaces ``-m <module>`` for a child that is not a service module (a router).
    """

    def __init__(self, name: str, module: str, env: dict[str, str], log_path: Path | None = None,
                 argv: list[str] | None = None) -> None:
        self.name, self.module, self.env, self.log_path = name, module, env, log_path
        self.argv = argv if argv is not None else ["-m", module]
        self.process: subprocess.Popen | None = None
        self._log_file: IO | None = None

    def start(self) -> "ServiceProcess":
        env = {**os.environ, **self.env, "PYTHONUNBUFFERED": "1"}
        out = None
        if self.log_path is not None:  # a restart appends to what the earlier runs printed
            self._log_file = open(self.log_path, "ab" if self.process is not None else "wb")
            out = self._log_file
        self.process = subprocess.Popen([sys.executable, *self.argv], env=env, stdout=out,
                                        stderr=subprocess.STDOUT if out else None)
        log.info("started %s (pid %d)", self.name, self.process.pid)
        return self

    @property
    def pid(self) -> int:
        return self.process.pid

    @property
    def returncode(self) -> int | None:
        return None if self.process is None else self.process.poll()

    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def terminate(self) -> None:
        if self.running():
            self.process.send_signal(signal.SIGTERM)

    def wait(self, timeout_s: float) -> int:
        """Wait for exit; SIGKILL if it is still running after ``timeout_s``."""
        try:
            self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            log.warning("%s (pid %d) ignored SIGTERM; killing it", self.name, self.process.pid)
            self.process.kill()
            self.process.wait()
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        return self.process.returncode

    def stop(self, timeout_s: float = 10.0) -> int | None:
        if self.process is None:
            return None
        self.terminate()
        return self.wait(timeout_s)

    def output(self) -> str:
        """What the process printed so far (when started with a log path)."""
        if self.log_path is None or not self.log_path.exists():
            return ""
        return self.log_path.read_text(errors="replace")


def stop_all(processes: list[ServiceProcess], grace_s: float = 10.0) -> None:
    """SIGTERM all at once (newest first), then wait for each within one shared grace period."""
    started = [p for p in reversed(processes) if p.process is not None]
    for proc in started:
        proc.terminate()
    deadline = time.monotonic() + grace_s
    for proc in started:
        proc.wait(max(0.0, deadline - time.monotonic()))
