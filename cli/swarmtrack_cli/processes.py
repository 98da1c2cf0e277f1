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
import threading
import time
from collections.abc import Callable
from pathlib import Path

from swarmtrack_shared.service import STANDBY_ENV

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

    ``standby=True`` (services only): the supervisor may keep a warm spare of it
    (:meth:`start_spare`): the same command with ``SWARMTRACK_STANDBY=1``, which imports and
    prepares everything that needs neither the bus nor shared state, then blocks on its stdin
    (``swarmtrack_shared.service.await_go``). The next :meth:`start` hands the spare the go line
    instead of starting a fresh process. A spare whose pipe closes (stopped, or its supervisor
    died) exits by itself.

    ``on_exit`` (a supervisor's wake-up): when set, called from a thread of its own each time one
    of its processes, live or spare, has exited and been reaped, so nobody has to poll.
    """

    def __init__(self, name: str, module: str, env: dict[str, str], log_path: Path | None = None,
                 argv: list[str] | None = None, standby: bool = False) -> None:
        self.name, self.module, self.env, self.log_path = name, module, env, log_path
        self.argv = argv if argv is not None else ["-m", module]
        self.standby = standby
        self.process: subprocess.Popen | None = None
        self.spare: subprocess.Popen | None = None
        self.spare_failures = 0  # spares that exited by themselves before they were needed
        self.from_spare = False  # the running process was a spare
        self._log_started = False
        self.on_exit: Callable[[], None] | None = None

    def _popen(self, extra_env: dict[str, str], **options) -> subprocess.Popen:
        env = {**os.environ, **self.env, "PYTHONUNBUFFERED": "1", **extra_env}
        out = None
        if self.log_path is not None:
            if not self._log_started:  # a fresh log, which later processes (restarts, spares) append to
                self.log_path.write_bytes(b"")
                self._log_started = True
            out = open(self.log_path, "ab")  # append mode in every process: a spare and the live one share it
        try:
            process = subprocess.Popen([sys.executable, *self.argv], env=env, stdout=out,
                                       stderr=subprocess.STDOUT if out else None, **options)
        finally:
            if out is not None:
                out.close()  # the child has its own copy
        if self.on_exit is not None:
            threading.Thread(target=self._report_exit, args=(process,), name=f"wait-{self.name}", daemon=True).start()
        return process

    def _report_exit(self, process: subprocess.Popen) -> None:
        # Popen's lock makes this safe beside poll() and wait(timeout) in other threads: they see
        # the process running until this wait has reaped it, and on_exit comes after.
        process.wait()
        self.on_exit()

    def start(self) -> "ServiceProcess":
        spare, self.spare = self.spare, None
        self.from_spare = spare is not None and self._go(spare)
        self.process = spare if self.from_spare else self._popen({})
        log.info("started %s (pid %d%s)", self.name, self.process.pid, ", its warm standby" if self.from_spare else "")
        return self

    def _go(self, spare: subprocess.Popen) -> bool:
        """Tell a waiting spare to take over, with this child's environment as it is now (the
        restart count); False when it is gone."""
        if not self.spare_waiting(spare):
            return False
        try:
            spare.stdin.write((json.dumps(self.env) + "\n").encode())
            spare.stdin.close()
        except OSError:  # it died just now
            spare.wait()
            return False
        return True

    def start_spare(self) -> None:
        """Start a warm spare (no-op while one is waiting). Its own session, so a Ctrl-C meant
        for the launcher does not reach it; the launcher stops it with the others."""
        if self.standby and not self.spare_waiting():
            self.spare = self._popen({STANDBY_ENV: "1"}, stdin=subprocess.PIPE, start_new_session=True)
            log.info("warm standby of %s started (pid %d)", self.name, self.spare.pid)

    def spare_waiting(self, spare: subprocess.Popen | None = None) -> bool:
        """Whether the spare (by default this child's) still runs; one that exited by itself is
        reaped, counted in ``spare_failures`` and logged."""
        spare = spare or self.spare
        if spare is None:
            return False
        status = spare.poll()
        if status is None:
            return True
        self.spare_failures += 1
        log.warning("the warm standby of %s (pid %d) exited with status %s before it was needed",
                    self.name, spare.pid, status)
        if spare is self.spare:
            self.spare = None
        return False

    def stop_spare(self, timeout_s: float = 10.0) -> None:
        spare, self.spare = self.spare, None
        if spare is None:
            return
        if spare.poll() is None:
            spare.terminate()  # it may still be importing: SIGTERM is quicker than closing its pipe
        try:
            spare.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            spare.kill()
            spare.wait()
        spare.stdin.close()

    @property
    def pid(self) -> int | None:
        """The live process's PID; None before the first start."""
        return None if self.process is None else self.process.pid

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
        return self.process.returncode

    def stop(self, timeout_s: float = 10.0) -> int | None:
        self.stop_spare(timeout_s)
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
    """SIGTERM all at once (newest first), then wait for each within one shared grace period;
    warm spares are stopped first."""
    for proc in processes:
        proc.stop_spare(grace_s)
    started = [p for p in reversed(processes) if p.process is not None]
    for proc in started:
        proc.terminate()
    deadline = time.monotonic() + grace_s
    for proc in started:
        proc.wait(max(0.0, deadline - time.monotonic()))
