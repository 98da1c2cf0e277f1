"""The zenoh bus: sessions from settings with safe defaults, publishers, and guarded subscribers.

Safe defaults (this project's rule): multicast scouting off, explicit ``tcp/127.0.0.1:PORT``
endpoints; any endpoint beyond loopback must be allowed explicitly with ``allow_remote``.

Delivery policy (see ZENOH.md): frames are published with congestion control DROP and consumed
through a small newest-wins inbox, so one slow consumer never stalls the camera; detections,
points and tracks use BLOCK and a bounded FIFO inbox whose overflow is counted, never silent.
"""

from __future__ import annotations

import collections
import json
import logging
import os
import threading
import time
from collections.abc import Callable
from typing import Any, Generic, Literal, TypeVar

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from . import keys
from .net import endpoint_host, is_loopback
from .rig import StereoRig
from .schemas import DecodeError

log = logging.getLogger("swarmtrack.bus")
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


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
    # zenoh hands a message to processes on its host through shared memory only when it fits this
    # session's pool; a larger one goes through the TCP link, copied (a 50 MB 4K stereo pair took
    # 89 ms that way against 1.6 ms for a 12 MB HD pair that fits; docs/hd.md).
    shm_pool_bytes: int | None = Field(None, ge=1 << 20, description="shared-memory pool of the messages this "
                                       "session publishes (zenoh: 16 MiB); the camera sizes its own to its frames")

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints_well_formed(cls, endpoints: list[str]) -> list[str]:
        for endpoint in endpoints:
            if endpoint_host(endpoint) is None:
                raise ValueError(f"{endpoint!r} is not an endpoint like 'tcp/127.0.0.1:7447'")
        return endpoints

    @model_validator(mode="after")
    def _loopback_unless_allowed(self) -> "BusSettings":
        if not self.allow_remote:
            for endpoint in [*self.connect, *self.listen]:
                if not is_loopback(endpoint_host(endpoint)):
                    raise ValueError(f"endpoint {endpoint!r} is not on loopback; set allow_remote "
                                     "to open the bus to other hosts")
        if self.mode == "client" and not self.connect:
            raise ValueError("a client needs at least one connect endpoint")
        return self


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
    if settings.shm_pool_bytes is not None:
        conf.insert_json5("transport/shared_memory/transport_optimization/pool_size", json.dumps(settings.shm_pool_bytes))
    return conf


ZENOH_SHM_POOL_BYTES = 16 << 20  # zenoh's default transport_optimization pool


def shm_pool_for(message_bytes: int, in_flight: int = 2, shm_dir: str = "/dev/shm") -> int:
    """A shared-memory pool for a publisher of ``message_bytes`` messages: ``in_flight`` of them
    (each stays in the pool until every local subscriber has let it go), at least zenoh's default,
    at most half of ``shm_dir``'s size (a container's /dev/shm is 64 MB unless configured; a pool
    it cannot hold would fail at the first large put)."""
    wanted = max(ZENOH_SHM_POOL_BYTES, in_flight * message_bytes + (1 << 20))
    try:
        stat = os.statvfs(shm_dir)
    except OSError:  # no shared memory here: zenoh sends every message over its link anyway
        return ZENOH_SHM_POOL_BYTES
    return max(ZENOH_SHM_POOL_BYTES, min(wanted, stat.f_blocks * stat.f_frsize // 2))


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
        last = query.parameters.get("last")  # "?last=N": only the newest N
        with self._lock:
            samples = list(self._recent)[-int(last):] if last and last.isdigit() and int(last) > 0 else list(self._recent)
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


def query_rig(session: zenoh.Session, rig_id: str, timeout_s: float) -> list[bytes]:
    """Ask ``keys.rig(rig_id)`` once (``declare_rig_queryable`` answers): the payload of every
    reply within ``timeout_s``, as served, unparsed (``StereoRig.model_validate_json`` parses it;
    a recorder keeps the bytes); [] when none came."""
    return [reply.ok.payload.to_bytes() for reply in session.get(keys.rig(rig_id), timeout=timeout_s)
            if reply.ok is not None]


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
) -> zenoh.Subscriber | HistorySubscriber:
    """Subscribe to ``key``; decode each sample; hand good ones to ``deliver``.

    A malformed sample is logged (rate-limited), counted under ``<name>.malformed`` and dropped;
    the subscription goes on. ``deliver`` should be quick (e.g. ``Inbox.put``).

    ``history=n``: a :class:`HistorySubscriber`, a zenoh ``AdvancedSubscriber`` that, at start
    and whenever a publisher of ``declare_cached_publisher`` appears, fetches up to ``n`` samples
    of that publisher's cache, and recovers samples it missed (a gap in the sequence numbers, seen
    on the next sample or heartbeat) from it. So a subscriber that was down gets what was
    published meanwhile, as far back as the publisher's cache reaches; samples it already had may
    come again (consumers must be idempotent).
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
    return HistorySubscriber(session, key, on_sample, history, counters, logger, name)


class HistorySubscriber:
    """``subscribe_decoded(..., history=n)``: an AdvancedSubscriber that asks the publishers'
    ``keys.recent`` queryable for their cache right after subscribing, and that keeps itself
    routed.

    Why the latter: after a partition heals, zenoh 1.10's routers can lose a subscriber's
    declaration on its way to the publisher's router (tests/hosts, the API host cut off for 10 s
    on a loaded 2-core machine: in a few runs the CPU host's router knew none of the API router's
    subscribers afterwards, while the tracker's tokens and queryables still reached the API host;
    zenoh issue #1886 reports such a reconnection race). Then no live sample and no heartbeat
    ever arrives again, so the AdvancedSubscriber's own recovery never starts. So while no sample has arrived for
    ``silence_s``, this asks the publishers for their newest sample (``?last=1``) every
    ``silence_s / 2``; one still not received ``silence_s`` after it was told of (not in flight,
    nor being recovered: right after a partition heals, routes can take seconds to return) means
    it is cut off from a reachable publisher: it undeclares its subscriber and declares it anew
    (the new declaration travels the routers' current graph), then fetches the cache (the gap).
    Idle or absent publishers cost one small query per ``silence_s / 2``. Another subscriber to
    the same key on the same router keeps the router's declaration alive, so it is not sent again.
    """

    SEEN = 4096  # digests of the last samples received, to tell a missed newest sample from an old one

    def __init__(self, session: zenoh.Session, key: str, on_sample: Callable[[zenoh.Sample], None], history: int,
                 counters: Counters, logger: logging.Logger, name: str, silence_s: float = 2.0) -> None:
        self._session, self._key, self._history, self._on_sample = session, key, history, on_sample
        self._counters, self._log, self._name, self._silence_s = counters, logger, name, silence_s
        self._lock = threading.Lock()
        self._seen: collections.OrderedDict[int, None] = collections.OrderedDict()
        self._last_sample = time.monotonic()
        self._suspects: dict[int, float] = {}  # newest samples not received: digest -> when first told of
        self._stop = threading.Event()
        self._declaring = threading.Lock()  # a re-declaration vs undeclare
        self._subscriber = self._declare()
        self._thread = threading.Thread(target=self._watch, name=f"history-{name}", daemon=True)
        self._thread.start()

    def _declare(self):
        import zenoh.ext as zext

        return zext.declare_advanced_subscriber(
            self._session, self._key, self._received,
            history=zext.HistoryConfig(detect_late_publishers=True, max_samples=self._history),
            recovery=zext.RecoveryConfig(heartbeat=True, periodic_queries=None))

    @staticmethod
    def _digest(sample: zenoh.Sample) -> int:
        return hash(sample_bytes(sample))

    def _received(self, sample: zenoh.Sample) -> None:  # a zenoh thread
        with self._lock:
            self._last_sample = time.monotonic()
            self._seen[self._digest(sample)] = None
            while len(self._seen) > self.SEEN:
                self._seen.popitem(last=False)
        self._on_sample(sample)

    def _recent(self, selector: str, timeout_s: float) -> list[zenoh.Sample]:
        try:
            return [reply.ok for reply in self._session.get(selector, timeout=timeout_s,
                                                            consolidation=zenoh.ConsolidationMode.NONE)
                    if reply.ok is not None]
        except zenoh.ZError as exc:  # the session closed while asking
            self._log.warning("no recent %s from the cache: %s", self._name, exc)
            return []

    def _ask_recent(self) -> None:
        # Subscribed first, asked second: nothing published in between can be missed.
        for sample in self._recent(keys.recent(self._key), 10.0):
            self._counters.inc(f"{self._name}.recovered")
            self._received(sample)

    def _watch(self) -> None:
        self._ask_recent()
        while not self._stop.wait(self._silence_s / 2):
            with self._lock:
                silent = time.monotonic() - self._last_sample >= self._silence_s
            if not silent:
                self._suspects.clear()
                continue
            newest = self._recent(f"{keys.recent(self._key)}?last=1", self._silence_s)
            now = time.monotonic()
            with self._lock:  # told of silence_s ago and still not here: not in flight, nor being recovered
                self._suspects = {d: t for d, t in self._suspects.items() if d not in self._seen}
                for digest in map(self._digest, newest):
                    if digest not in self._seen:
                        self._suspects.setdefault(digest, now)
                confirmed = any(now - t >= self._silence_s for t in self._suspects.values())
            if confirmed and self._resubscribe():
                self._suspects.clear()
                self._ask_recent()

    def _resubscribe(self) -> bool:
        with self._declaring:
            if self._stop.is_set():
                return False
            self._counters.inc(f"{self._name}.resubscribed")
            self._log.warning("%s: a publisher's newest sample never arrived live, though it answers queries "
                              "(its router lost our subscription); subscribing anew and fetching its cache", self._name)
            # Undeclared first: the router then withdraws its own declaration of the key and sends
            # it again for the new one (declared over the old, it would send nothing new, measured).
            self._subscriber.undeclare()
            self._subscriber = self._declare()
            return True

    def undeclare(self) -> None:
        # The watch thread is not waited for: a query it has under way ends with the session.
        with self._declaring:
            self._stop.set()
            self._subscriber.undeclare()


def wait_for(predicate: Callable[[], bool], timeout_s: float, interval_s: float = 0.02) -> bool:
    """Poll ``predicate`` until it is true or ``timeout_s`` passes; returns its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval_s)
    return predicate()
