"""ServiceStats reports of the pipeline's services: the newest two per instance, and what follows
from them (up/down, counter rates, latency quantiles). No I/O; the runtime feeds it from zenoh.

An instance is ``(rig_id, service, producer)``. Reports carry totals since the instance started;
rates and recent latency come from the difference of its last two reports, over the producer's
own uptime clock (not the arrival times, which carry the bus's jitter).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from swarmtrack_shared.schemas import DecodeError, LatencyHistogram, ServiceStats, decode

from .settings import ServiceHealthSettings

#: Caps on one report, so that a faulty publisher cannot blow up the metric label sets.
MAX_COUNTERS = 256
MAX_STAGES = 32
MAX_BOUNDS = 64


def check_histogram(stage: str, histogram: LatencyHistogram) -> None:
    """Raise DecodeError unless the histogram is a valid cumulative one (Prometheus' layout)."""
    bounds, counts = histogram.bounds_ms, histogram.counts
    if not 1 <= len(bounds) <= MAX_BOUNDS or len(counts) != len(bounds):
        raise DecodeError(f"latency {stage!r}: {len(counts)} counts for {len(bounds)} bounds "
                          f"(1 to {MAX_BOUNDS} bounds, one count each)")
    if not all(math.isfinite(b) for b in bounds) or any(b2 <= b1 for b1, b2 in zip(bounds, bounds[1:])):
        raise DecodeError(f"latency {stage!r}: bounds must be finite and increasing")
    if any(c < 0 for c in counts) or any(c2 < c1 for c1, c2 in zip(counts, counts[1:])) \
            or counts[-1] > histogram.count:
        raise DecodeError(f"latency {stage!r}: counts must be cumulative and at most count")
    if not math.isfinite(histogram.sum_ms):
        raise DecodeError(f"latency {stage!r}: sum_ms is not finite")


def decode_stats(payload: bytes, attachment: bytes | None) -> ServiceStats:
    """Strict decode plus the checks the schema cannot state (consistent histograms, caps)."""
    stats = decode(ServiceStats, payload, attachment)
    if not stats.producer:
        raise DecodeError("stats without producer: the instance cannot be told apart")
    if len(stats.counters) > MAX_COUNTERS or len(stats.latency) > MAX_STAGES:
        raise DecodeError(f"stats with {len(stats.counters)} counters / {len(stats.latency)} stages "
                          f"(at most {MAX_COUNTERS} / {MAX_STAGES})")
    for stage, histogram in stats.latency.items():
        check_histogram(stage, histogram)
    return stats


def counter_rates(previous: ServiceStats, current: ServiceStats, gauges: frozenset[str]) -> dict[str, float]:
    """Per-second increase of each running total between two reports of one instance. Empty when
    the instance restarted in between (its uptime went back); a counter that went down is left out."""
    elapsed = current.uptime_s - previous.uptime_s
    if elapsed <= 0:
        return {}
    return {name: (value - previous.counters[name]) / elapsed for name, value in sorted(current.counters.items())
            if name not in gauges and name in previous.counters and value >= previous.counters[name]}


def histogram_delta(previous: LatencyHistogram, current: LatencyHistogram) -> LatencyHistogram | None:
    """The observations made between two reports, or ``None`` when the two cannot be subtracted
    (other bounds, or a restart made the counts go down)."""
    if previous.bounds_ms != current.bounds_ms or current.count < previous.count:
        return None
    counts = tuple(c - p for c, p in zip(current.counts, previous.counts))
    if any(c < 0 for c in counts):
        return None
    return LatencyHistogram(bounds_ms=current.bounds_ms, counts=counts, count=current.count - previous.count,
                            sum_ms=max(0.0, current.sum_ms - previous.sum_ms))


def histogram_quantile(q: float, histogram: LatencyHistogram) -> float | None:
    """Estimated q-quantile (0 <= q <= 1) in ms, interpolated linearly inside the bucket holding the
    rank, as Prometheus' histogram_quantile does (lowest bucket from 0; a rank in the +Inf bucket
    gives the highest finite bound). ``None`` without observations."""
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"quantile must be in [0, 1], got {q}")
    if histogram.count == 0:
        return None
    rank = q * histogram.count
    lower_bound, lower_count = 0.0, 0
    for bound, cumulative in zip(histogram.bounds_ms, histogram.counts):
        if cumulative >= rank and cumulative > lower_count:
            return lower_bound + (bound - lower_bound) * (rank - lower_count) / (cumulative - lower_count)
        lower_bound, lower_count = bound, cumulative
    return float(histogram.bounds_ms[-1])


@dataclass(frozen=True)
class InstanceState:
    """The newest report of one instance (and the one before it), seen at ``age_s`` ago."""

    report: ServiceStats
    previous: ServiceStats | None
    age_s: float
    up: bool

    @property
    def key(self) -> tuple[str, str, str]:
        return self.report.rig_id, self.report.service, self.report.producer


class ServiceStatsStore:
    """The last two reports of every instance, by arrival (thread-safe)."""

    def __init__(self, settings: ServiceHealthSettings, rigs: list[str] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.settings = settings
        self.gauges = frozenset(settings.gauge_names)
        self._rigs = frozenset(rigs) if rigs is not None else None
        self._clock = clock
        self._lock = threading.Lock()
        # key -> (newest report, arrival, the report before it)
        self._reports: dict[tuple[str, str, str], tuple[ServiceStats, float, ServiceStats | None]] = {}

    def follows(self, rig_id: str) -> bool:
        return self._rigs is None or rig_id in self._rigs

    def update(self, stats: ServiceStats) -> None:
        """Keep ``stats`` as its instance's newest report (reports of rigs not followed are ignored)."""
        if not self.follows(stats.rig_id):
            return
        key = (stats.rig_id, stats.service, stats.producer)
        now = self._clock()
        with self._lock:
            newest = self._reports.get(key)
            self._reports[key] = (stats, now, newest[0] if newest else None)
            self._forget(now)

    def _forget(self, now: float) -> None:
        for key in [k for k, (_, seen, _) in self._reports.items() if now - seen > self.settings.forget_after_s]:
            del self._reports[key]

    def instances(self) -> list[InstanceState]:
        """Every remembered instance, sorted by (rig, service, instance)."""
        now = self._clock()
        with self._lock:
            self._forget(now)
            entries = sorted(self._reports.items())
        return [InstanceState(report, previous, now - seen, now - seen <= self.settings.down_after_s)
                for _, (report, seen, previous) in entries]
