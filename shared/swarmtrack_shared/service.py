"""What every service process shares: logging, a stop signal, periodic stats."""

from __future__ import annotations

import logging
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable

from .bus import Counters


def setup_logging(service: str, instance: str, level: str | None = None) -> logging.Logger:
    """Log lines carry the service and instance, so interleaved process output stays readable."""
    logging.basicConfig(
        level=(level or os.environ.get("SWARMTRACK_LOG_LEVEL", "INFO")).upper(),
        format=f"%(asctime)s %(levelname)s {service}[{instance}] %(name)s: %(message)s",
    )
    return logging.getLogger(f"swarmtrack.{service}")


def default_instance_id(service: str) -> str:
    """A worker id unique on the bus: service, host and PID (key-safe characters only)."""
    host = "".join(c if c.isalnum() or c in "-_" else "-" for c in socket.gethostname())[:24]
    return f"{service}-{host}-{os.getpid()}"


def stop_on_signals() -> threading.Event:
    """An event set on SIGINT or SIGTERM (main thread only)."""
    stop = threading.Event()

    def handle(signum, _frame):
        stop.set()

    signal.signal(signal.SIGINT, handle)
    signal.signal(signal.SIGTERM, handle)
    return stop


class PeriodicStats:
    """Logs the counters every ``interval_s`` seconds from a daemon thread."""

    def __init__(self, logger: logging.Logger, counters: Counters, interval_s: float = 10.0,
                 extra: Callable[[], dict] | None = None) -> None:
        self._logger, self._counters, self._interval, self._extra = logger, counters, interval_s, extra
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stats", daemon=True)

    def start(self) -> "PeriodicStats":
        if self._interval > 0:
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self._interval):
            now = time.monotonic()
            values = self._counters.snapshot()
            if self._extra:
                values.update(self._extra())
            self._logger.info("stats over %.0fs: %s", now - last, values)
            last = now


def run_service(name: str, settings_cls, make_service) -> int:
    """The ``python -m`` entry of a service: settings, logging, signals, run, close.

    ``make_service(settings)`` returns an object with ``run(stop_event)`` and ``close()``.
    A configuration error exits with status 2 and a message naming the field.
    """
    from .settings import ConfigError, build_settings

    try:
        settings = build_settings(settings_cls)
    except ConfigError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    setup_logging(name, getattr(settings, "instance_id", None) or str(os.getpid()))
    stop = stop_on_signals()
    service = make_service(settings)
    try:
        service.run(stop)
    finally:
        service.close()
    return 0


class Heartbeat:
    """Liveness reported from a service's work loop: touches a file at most once a second.

    The file is named by ``SWARMTRACK_HEARTBEAT_FILE`` (unset: does nothing); a container's
    healthcheck runs ``python -m swarmtrack_shared.healthcheck FILE`` to see that the loop turns.
    """

    def __init__(self, path: str | None) -> None:
        self._path, self._last = path, 0.0

    @classmethod
    def from_env(cls) -> "Heartbeat":
        return cls(os.environ.get("SWARMTRACK_HEARTBEAT_FILE") or None)

    def beat(self) -> None:
        now = time.monotonic()
        if self._path and now - self._last >= 1.0:
            self._last = now
            with open(self._path, "a"):
                os.utime(self._path)
