"""What every service process shares: logging, a stop signal, periodic stats."""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable

from . import keys, schemas
from .bus import Counters

# Environment a supervisor (swarmtrack up / host) sets for the services it runs.
RESTARTS_ENV = "SWARMTRACK_RESTARTS"  # how often it restarted this stage: the stats' restarts counter
STANDBY_ENV = "SWARMTRACK_STANDBY"  # "1": a supervisor's warm standby (see await_go)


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


def stop_on_signals(also: Callable[[], None] | None = None) -> threading.Event:
    """An event set on SIGINT or SIGTERM (main thread only); ``also`` (optional) is called too,
    for a loop that waits on something else (a supervisor's ``stop``)."""
    stop = threading.Event()

    def handle(signum, _frame):
        stop.set()
        if also is not None:
            also()

    signal.signal(signal.SIGINT, handle)
    signal.signal(signal.SIGTERM, handle)
    return stop


LATENCY_BOUNDS_MS = (0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000)


class LatencyRecorder:
    """Per-stage processing-time histograms (cumulative buckets, as Prometheus wants them)."""

    def __init__(self, bounds_ms: tuple[float, ...] = LATENCY_BOUNDS_MS) -> None:
        self.bounds_ms = tuple(bounds_ms)
        self._lock = threading.Lock()
        self._stages: dict[str, list] = {}  # stage -> [counts per bound, count, sum_ms]

    def observe(self, stage: str, seconds: float) -> None:
        value_ms = seconds * 1e3
        with self._lock:
            counts, _, _ = entry = self._stages.setdefault(stage, [[0] * len(self.bounds_ms), 0, 0.0])
            for i, bound in enumerate(self.bounds_ms):
                if value_ms <= bound:
                    counts[i] += 1
            entry[1] += 1
            entry[2] += value_ms

    def observe_since_capture(self, hop: str, capture_time_s: float) -> None:
        """Age of a frame's message at ``hop`` (e.g. ``detector_in``): wall time now minus its
        capture time, as stage ``since_capture.<hop>``. Along the hops (camera_out, detector_in,
        detector_out, triangulator_in, ..., api_in) the differences are the per-hop latencies.
        Meaningful when capture times are wall-clock times (a live or paced source); an unpaced
        simulator runs ahead of the clock, and negative ages count as 0."""
        self.observe(f"since_capture.{hop}", max(0.0, time.time() - capture_time_s))

    def snapshot(self) -> dict[str, schemas.LatencyHistogram]:
        with self._lock:
            return {
                stage: schemas.LatencyHistogram(bounds_ms=self.bounds_ms, counts=tuple(counts), count=count,
                                                sum_ms=total)
                for stage, (counts, count, total) in self._stages.items()
            }


class PeriodicStats:
    """Every ``interval_s``: logs the counters and, given a session, publishes ``ServiceStats``
    on ``keys.stats(rig, service, instance)`` (the API turns them into Prometheus metrics)."""

    def __init__(self, logger: logging.Logger, counters: Counters, interval_s: float = 10.0,
                 extra: Callable[[], dict] | None = None, *, session=None, rig_id: str = "rig0",
                 service: str = "", instance: str = "", latency: LatencyRecorder | None = None,
                 publish_interval_s: float = 2.0) -> None:
        self._logger, self._counters, self._interval, self._extra = logger, counters, interval_s, extra
        self._latency, self._service, self._instance, self._rig_id = latency, service, instance, rig_id
        self._publisher = None
        if session is not None and service:
            from .bus import declare_publisher

            self._publisher = declare_publisher(session, keys.stats(rig_id, service, instance), lossy=True)
        self._publish_interval = publish_interval_s
        self._started = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stats", daemon=True)

    def start(self) -> "PeriodicStats":
        self._logged = self._counters.snapshot()  # the first line counts from here
        if self._interval > 0 or self._publisher is not None:
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread, and log the counters once more (also with ``interval_s`` 0): the
        last line of a service's log says what became of everything it handled."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._logger.info("stats at stop, after %.0fs: %s", time.monotonic() - self._started, self._values())
        if self._publisher is not None:
            self._publisher.undeclare()
            self._publisher = None

    def _values(self) -> dict:
        values = self._counters.snapshot()
        if self._extra:
            values.update(self._extra())
        restarts = os.environ.get(RESTARTS_ENV)  # set by a supervisor (swarmtrack up / host) that restarted us
        if restarts and restarts.isdigit():
            values["restarts"] = int(restarts)
        return values

    def _run(self) -> None:
        tick = min(t for t in (self._interval, self._publish_interval if self._publisher else 0) if t > 0)
        last_log = last_pub = time.monotonic()
        logged = self._logged
        seq = 0
        while not self._stop.wait(tick):
            now = time.monotonic()
            if self._interval > 0 and now - last_log >= self._interval - 1e-3:
                counts = self._counters.snapshot()
                self._logger.info("stats over %.0fs: %s; totals: %s", now - last_log,
                                  interval_counts(counts, logged), self._values())
                last_log, logged = now, counts
            if self._publisher is not None and now - last_pub >= self._publish_interval - 1e-3:
                msg = schemas.ServiceStats(
                    rig_id=self._rig_id, seq=seq, capture_time_s=time.time(), producer=self._instance,
                    service=self._service, uptime_s=now - self._started,
                    counters={k: int(v) for k, v in self._values().items()},
                    latency=self._latency.snapshot() if self._latency else {},
                )
                payload, attachment = schemas.encode(msg)
                self._publisher.put(payload, attachment=attachment)
                seq += 1
                last_pub = now


def interval_counts(now: dict, before: dict) -> dict:
    """What each counter counted between two snapshots (a counter new since ``before`` from 0);
    counters that did not move are left out, so a quiet interval logs ``{}``."""
    return {name: value - before.get(name, 0) for name, value in now.items() if value != before.get(name, 0)}


def await_go(logger: logging.Logger) -> bool:
    """In a warm standby (``SWARMTRACK_STANDBY=1``, started by ``swarmtrack up``'s supervisor):
    block until the supervisor writes its go line, a JSON object of environment variables (the
    restart count) to set before the service is built. Returns False when the pipe closes
    instead (the spare was not needed, or its supervisor died): the process then just exits.
    Without the variable it returns True at once, so ``python -m`` runs as before.

    Everything before this call must leave the bus and shared state alone (no session, no
    SQLite, no snapshot, no port): the live process still owns them.
    """
    if os.environ.pop(STANDBY_ENV, None) != "1":
        return True
    logger.info("warm standby ready (pid %d): waiting for the supervisor's go", os.getpid())
    try:
        line = sys.stdin.readline()
    except KeyboardInterrupt:
        return False
    if not line.strip():
        return False
    os.environ.update(json.loads(line))
    logger.info("warm standby taking over")
    return True


def run_service(name: str, settings_cls, make_service, prepare=None) -> int:
    """The ``python -m`` entry of a service: settings, logging, prepare, signals, run, close.

    ``prepare(settings)`` (optional) builds what needs neither the bus nor shared state (a warmed
    detector backend) and returns it as keyword arguments of ``make_service(settings, **kw)``,
    which returns an object with ``run(stop_event)`` and ``close()``; a warm standby waits
    between the two (:func:`await_go`). A configuration error (also one ``prepare`` or
    ``make_service`` finds, such as an unreadable state file) exits with status 2 and a message
    naming the field or file.
    """
    from .settings import ConfigError, build_settings

    try:
        settings = build_settings(settings_cls)
    except ConfigError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    logger = setup_logging(name, getattr(settings, "instance_id", None) or str(os.getpid()))
    try:
        prepared = prepare(settings) if prepare else {}
    except ConfigError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    if not await_go(logger):
        return 0
    stop = stop_on_signals()
    try:
        service = make_service(settings, **prepared)
    except ConfigError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    try:
        service.run(stop)
    finally:
        service.close()
    return 0


class Heartbeat:
    """Liveness reported from a service's work loop: touches a file at most once a second.

    The file is named by ``SWARMTRACK_HEARTBEAT_FILE`` (unset: does nothing); a container's
    healthcheck runs ``python -m swarmtrack_shared.healthcheck FILE`` to see that the loop turns.
    With ``SWARMTRACK_WATCHDOG_S`` set, a loop that stops beating for that long (wedged) ends the
    process with status 70, so a supervisor's restart policy (compose, ``swarmtrack up``) acts:
    compose alone only marks an unhealthy container, it never restarts it.
    """

    WEDGED_STATUS = 70

    def __init__(self, path: str | None, watchdog_s: float | None = None) -> None:
        self._path, self._last = path, 0.0
        self._watchdog_s, self._beaten, self._watchdog = watchdog_s, time.monotonic(), None

    @classmethod
    def from_env(cls) -> "Heartbeat":
        watchdog = os.environ.get("SWARMTRACK_WATCHDOG_S")
        return cls(os.environ.get("SWARMTRACK_HEARTBEAT_FILE") or None, float(watchdog) if watchdog else None)

    def _watch(self) -> None:
        while True:
            time.sleep(min(1.0, self._watchdog_s / 4))
            silent = time.monotonic() - self._beaten
            if silent > self._watchdog_s:
                logging.getLogger("swarmtrack.watchdog").error(
                    "work loop silent for %.1f s (SWARMTRACK_WATCHDOG_S=%g): exiting so it is restarted",
                    silent, self._watchdog_s)
                os._exit(self.WEDGED_STATUS)

    def beat(self) -> None:
        now = time.monotonic()
        self._beaten = now
        if self._watchdog_s and self._watchdog is None:  # armed by the first beat (after warm-up)
            self._watchdog = threading.Thread(target=self._watch, name="watchdog", daemon=True)
            self._watchdog.start()
        if self._path and now - self._last >= 1.0:
            self._last = now
            with open(self._path, "a"):
                os.utime(self._path)
