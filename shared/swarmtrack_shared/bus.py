"""The zenoh bus: sessions from settings with safe defaults, publishers, and guarded subscribers.

Safe defaults (this project's rule): multicast scouting off, explicit ``tcp/127.0.0.1:PORT``
endpoints; any endpoint beyond loopback must be allowed explicitly with ``allow_remote``.

Delivery policy (see ZENOH.md): frames are published with congestion control DROP and consumed
through a small newest-wins inbox, so one slow consumer never stalls the camera; detections,
points and tracks use BLOCK and a bounded FIFO inbox whose overflow is counted, never silent.
"""

from __future__ import annotations

import collections
import ipaddress
import json
import logging
import re
import threading
import time
from collections.abc import Callable
from typing import Any, Generic, Literal, TypeVar

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from . import keys
from .rig import StereoRig
from .schemas import DecodeError

log = logging.getLogger("swarmtrack.bus")
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/(\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")


class ConnectRetry(BaseModel):
    """How often a session retries an endpoint it lost (zenoh's ``connect/retry``)."""

    model_config = ConfigDict(extra="forbid")

    period_init_ms: int = Field(200, ge=10)
    period_max_ms: int = Field(1000, ge=10)
    period_increase_factor: float = Field(1.5, ge=1.0)


class BusSettings(BaseModel):
    """How a service reaches the zenoh network.

    Across hosts set ``lease_ms`` / ``keep_alive`` / ``retry`` on every session, routers too
    (ZENOH.md, "Several hosts": a lease of 1000 ms with 4 keep-alives sees a dead host in about
    1 s instead of 10; the retry brings a returning link back in 0.6 s instead of 4.5).
    """

    model_config = ConfigDict(extra="forbid")

    mode: Literal["client", "peer", "router"] = "client"
    connect: list[str] = Field(default_factory=lambda: [DEFAULT_ROUTER])
    listen: list[str] = Field(default_factory=list)
    allow_remote: bool = Field(False, description="allow endpoints beyond loopback (deployments)")
    connect_timeout_ms: int = Field(10_000, ge=-1, description="-1: wait for the router forever")
    lease_ms: int | None = Field(None, ge=100, description="a link silent this long is closed (zenoh: 10000)")
    keep_alive: int | None = Field(None, ge=1, description="keep-alive messages per lease (zenoh: 4)")
    retry: ConnectRetry | None = Field(None, description="reconnect period of lost connect endpoints")

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints_well_formed(cls, endpoints: list[str]) -> list[str]:
        for endpoint in endpoints:
            if not _ENDPOINT.match(endpoint):
                raise ValueError(f"{endpoint!r} is not an endpoint like 'tcp/127.0.0.1:7447'")
        return endpoints

    @model_validator(mode="after")
    def _loopback_unless_allowed(self) -> "BusSettings":
        if not self.allow_remote:
            for endpoint in [*self.connect, *self.listen]:
                host = _ENDPOINT.match(endpoint).group(2).strip("[]")
                if not _is_loopback(host):
                    raise ValueError(f"endpoint {endpoint!r} is not on loopback; set allow_remote "
                                     "to open the bus to other hosts")
        if self.mode == "client" and not self.connect:
            raise ValueError("a client needs at least one connect endpoint")
        return self


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: only allowed with allow_remote


def zenoh_config(settings: BusSettings) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(settings.mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(settings.connect))
    conf.insert_json5("listen/endpoints", json.dumps(settings.listen))
    if settings.mode == "client":
        conf.insert_json5("connect/timeout_ms", json.dumps(settings.connect_timeout_ms))
    if settings.lease_ms is not None:
        conf.insert_json5("transport/link/tx/lease", json.dumps(settings.lease_ms))
    if settings.keep_alive is not None:
        conf.insert_json5("transport/link/tx/keep_alive", json.dumps(settings.keep_alive))
    if settings.retry is not None:
        conf.insert_json5("connect/retry", settings.retry.model_dump_json())
    return conf


def open_session(settings: BusSettings) -> zenoh.Session:
    """Open a zenoh session from settings. Close it when done (an open one hangs interpreter exit)."""
    return zenoh.open(zenoh_config(settings))


def open_router(listen: list[str], allow_remote: bool = False, connect: list[str] | None = None,
                **options: Any) -> zenoh.Session:
    """Run a zenoh router inside this process, listening on ``listen`` and connecting to the
    routers of other hosts at ``connect``; ``options``: further BusSettings (``lease_ms``, ...)."""
    settings = BusSettings(mode="router", connect=connect or [], listen=listen, allow_remote=allow_remote,
                           **options)
    return open_session(settings)


def declare_publisher(session: zenoh.Session, key: str, *, lossy: bool = False) -> zenoh.Publisher:
    """Frames are lossy (DROP: newest wins); every other message blocks rather than vanish."""
    if lossy:
        return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
    return session.declare_publisher(
        key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
    )


class CachedPublisher:
    """A reliable, blocking publisher (as ``declare_publisher``) that also keeps its last
    ``cache_samples`` samples for subscribers that missed them, in two ways:

    * a zenoh ``AdvancedPublisher`` with a cache, sequence numbers and a heartbeat every
      ``heartbeat_s``, so a running ``subscribe_decoded(..., history=n)`` recovers a gap it sees;
    * a queryable on ``keys.recent(key)`` answering with the same last samples, which such a
      subscriber asks once right after it subscribes. This is what a subscriber that was down
      relies on: zenoh's own start-up history query loses the race with live samples (a restarted
      API that received a live sample first got none of the outage, measured in
      tests/api/test_api_history_recovery.py), whereas subscribing live first and then asking
      leaves no gap between the two (the overlap comes twice; consumers are idempotent).

    Plain subscribers receive the same samples as from ``declare_publisher``. ``key`` must have no
    ``@`` chunk (``keys`` makes none).
    """

    def __init__(self, session: zenoh.Session, key: str, cache_samples: int, heartbeat_s: float = 0.5) -> None:
        import zenoh.ext as zext  # zenoh's "unstable" extension (ZENOH.md: works in 1.10)

        self._advanced = zext.declare_advanced_publisher(
            session, key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE,
            cache=zext.CacheConfig(cache_samples),
            sample_miss_detection=zext.MissDetectionConfig(heartbeat=heartbeat_s, sporadic_heartbeat=None),
            publisher_detection=True)
        self._recent_key = keys.recent(key)
        self._recent: collections.deque[tuple[bytes, bytes | None]] = collections.deque(maxlen=cache_samples)
        self._lock = threading.Lock()
        self._queryable = session.declare_queryable(self._recent_key, self._on_query)

    def put(self, payload: bytes, attachment: bytes | None = None) -> None:
        self._advanced.put(payload, attachment=attachment)
        with self._lock:
            self._recent.append((bytes(payload), None if attachment is None else bytes(attachment)))

    def _on_query(self, query: zenoh.Query) -> None:  # a zenoh thread
        with self._lock:
            samples = list(self._recent)
        for payload, attachment in samples:
            query.reply(self._recent_key, payload, attachment=attachment)

    def undeclare(self) -> None:
        self._queryable.undeclare()
        self._advanced.undeclare()


def declare_cached_publisher(session: zenoh.Session, key: str, cache_samples: int,
                             heartbeat_s: float = 0.5) -> CachedPublisher:
    """A publisher that keeps its last ``cache_samples`` samples for late subscribers (see
    :class:`CachedPublisher`); consumers use ``subscribe_decoded(..., history=n)``."""
    return CachedPublisher(session, key, cache_samples, heartbeat_s)


def declare_rig_queryable(session: zenoh.Session, rig: StereoRig | str) -> zenoh.Queryable:
    """Serve a rig's description on ``keys.rig(rig_id)``: every query gets the ``StereoRig`` JSON.

    ``rig`` is a ``StereoRig`` (a camera's own) or its JSON text, served exactly as given (a
    recorded one, so a replay answers what the camera answered then). Undeclare it when done.
    """
    if isinstance(rig, StereoRig):
        rig_id, rig_json = rig.rig_id, rig.model_dump_json()
    else:
        rig_id, rig_json = str(json.loads(rig)["rig_id"]), rig
    key = keys.rig(rig_id)
    return session.declare_queryable(key, lambda query: query.reply(key, rig_json))


# ---- counting -------------------------------------------------------------------------------
class Counters:
    """Thread-safe named counters (messages in, malformed, dropped, ...)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._values: collections.Counter[str] = collections.Counter()

    def inc(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._values[name] += n

    def get(self, name: str) -> int:
        with self._lock:
            return self._values[name]

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._values)


T = TypeVar("T")


class Inbox(Generic[T]):
    """A bounded queue between a zenoh callback thread and a worker thread.

    When full, the oldest items are dropped and counted under ``<name>.dropped``: a stalled worker
    must not block the session's delivery thread (which would stop every other subscriber).
    The bound is on the items' total ``weight`` (1 each by default; e.g. rows per message).
    """

    def __init__(self, maxlen: int, counters: Counters, name: str, weight: Callable[[T], int] | None = None) -> None:
        self._items: collections.deque[tuple[T, int]] = collections.deque()
        self._maxlen, self._total = maxlen, 0
        self._weight = weight or (lambda _item: 1)
        self._cond = threading.Condition()
        self._counters = counters
        self._name = name

    def put(self, item: T) -> None:
        weight = max(1, int(self._weight(item)))
        with self._cond:
            while self._items and self._total + weight > self._maxlen:
                _, dropped = self._items.popleft()
                self._total -= dropped
                self._counters.inc(f"{self._name}.dropped")
            self._items.append((item, weight))
            self._total += weight
            self._cond.notify()

    def get(self, timeout: float) -> T | None:
        with self._cond:
            if not self._items:
                self._cond.wait(timeout)
            if not self._items:
                return None
            item, weight = self._items.popleft()
            self._total -= weight
            return item

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)


def sample_bytes(sample: zenoh.Sample) -> tuple[bytes, bytes | None]:
    attachment = sample.attachment
    return sample.payload.to_bytes(), (attachment.to_bytes() if attachment is not None else None)


class RateLimitedLog:
    """Logs a repeated warning at most once per ``interval_s``, with the count in between."""

    def __init__(self, logger: logging.Logger, interval_s: float = 5.0) -> None:
        self._logger, self._interval, self._last, self._suppressed = logger, interval_s, 0.0, 0
        self._lock = threading.Lock()

    def warning(self, msg: str, *args: Any) -> None:
        with self._lock:
            now = time.monotonic()
            if now - self._last < self._interval:
                self._suppressed += 1
                return
            suppressed, self._suppressed, self._last = self._suppressed, 0, now
        suffix = f" (+{suppressed} similar suppressed)" if suppressed else ""
        self._logger.warning(msg + suffix, *args)


def subscribe_decoded(
    session: zenoh.Session,
    key: str,
    decode: Callable[[bytes, bytes | None], T],
    deliver: Callable[[T], None],
    counters: Counters,
    logger: logging.Logger,
    name: str,
    history: int | None = None,
) -> zenoh.Subscriber:
    """Subscribe to ``key``; decode each sample; hand good ones to ``deliver``.

    A malformed sample is logged (rate-limited), counted under ``<name>.malformed`` and dropped;
    the subscription goes on. ``deliver`` should be quick (e.g. ``Inbox.put``).

    ``history=n``: a zenoh ``AdvancedSubscriber`` that, at start and whenever a publisher of
    ``declare_cached_publisher`` appears, fetches up to ``n`` samples of that publisher's cache,
    and recovers samples it missed (a gap in the sequence numbers, seen on the next sample or
    heartbeat) from it. So a subscriber that was down gets what was published meanwhile, as far
    back as the publisher's cache reaches; samples it already had may come again (consumers must
    be idempotent).
    """
    warn = RateLimitedLog(logger)

    def on_sample(sample: zenoh.Sample) -> None:
        counters.inc(f"{name}.received")
        try:
            payload, attachment = sample_bytes(sample)
            message = decode(payload, attachment)
        except (DecodeError, ValueError) as exc:
            counters.inc(f"{name}.malformed")
            warn.warning("dropped malformed message on %s: %s", sample.key_expr, exc)
            return
        try:
            deliver(message)
        except Exception:  # a bug in a handler must not kill the session's delivery thread
            counters.inc(f"{name}.handler_errors")
            logger.exception("handler failed for a message on %s", sample.key_expr)

    if history is None:
        return session.declare_subscriber(key, on_sample)
    import zenoh.ext as zext

    subscriber = zext.declare_advanced_subscriber(
        session, key, on_sample, history=zext.HistoryConfig(detect_late_publishers=True, max_samples=history),
        recovery=zext.RecoveryConfig(heartbeat=True, periodic_queries=None))

    def ask_recent() -> None:
        # Subscribed first, asked second: nothing published in between can be missed.
        try:
            for reply in session.get(keys.recent(key), timeout=10.0, consolidation=zenoh.ConsolidationMode.NONE):
                if reply.ok is not None:
                    counters.inc(f"{name}.recovered")
                    on_sample(reply.ok)
        except zenoh.ZError as exc:  # the session closed while asking
            logger.warning("no recent %s from the cache: %s", name, exc)

    threading.Thread(target=ask_recent, name=f"recent-{name}", daemon=True).start()
    return subscriber


def wait_for(predicate: Callable[[], bool], timeout_s: float, interval_s: float = 0.02) -> bool:
    """Poll ``predicate`` until it is true or ``timeout_s`` passes; returns its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval_s)
    return predicate()
