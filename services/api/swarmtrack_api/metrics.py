"""Prometheus metrics: the service's counters and gauges read at scrape time, plus HTTP timings,
plus every other service's ServiceStats reports (so one scrape of the API covers the pipeline).

Each app has its own registry (several apps in one process, as in tests, never collide).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Iterator

from prometheus_client import CollectorRegistry, Histogram
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily, Metric
from prometheus_client.registry import Collector
from prometheus_client.utils import floatToGoString
from starlette.types import ASGIApp, Message, Receive, Scope, Send
from swarmtrack_shared.schemas import class_name

from .runtime import ApiRuntime


class RuntimeCollector(Collector):
    """Reads the runtime on each scrape: nothing is updated on the ingest path for metrics."""

    def __init__(self, get_runtime: Callable[[], ApiRuntime | None]) -> None:
        self._get_runtime = get_runtime

    def collect(self) -> Iterator[Metric]:
        runtime = self._get_runtime()
        if runtime is None:  # scraped before start-up finished
            return
        events = CounterMetricFamily("swarmtrack_api_events", "events of the service: tracks.received, "
                                     "tracks.malformed, writer.rows, writer.dropped, stream.dropped, ...",
                                     labels=["event"])
        for name, value in sorted(runtime.counters.snapshot().items()):
            events.add_metric([name], value)
        yield events
        yield GaugeMetricFamily("swarmtrack_api_history_rows", "track states stored in SQLite",
                                value=runtime.writer.rows)
        yield GaugeMetricFamily("swarmtrack_api_writer_queue", "TracksMsg waiting for the history writer",
                                value=runtime.writer.queued)
        yield GaugeMetricFamily("swarmtrack_api_bus_connected", "1 while the zenoh session reaches the network",
                                value=int(runtime.bus_connected()))
        yield GaugeMetricFamily("swarmtrack_api_stream_clients", "connected stream clients (WebSocket and server-sent events)",
                                value=runtime.broadcast.clients)
        current = GaugeMetricFamily("swarmtrack_api_current_tracks", "current tracks of fresh rigs by object "
                                    "class and status", labels=["rig", "class", "status"])
        for rig_id, snapshot in runtime.live.current().items():
            counts = Counter((class_name(t.class_id), t.status) for t in snapshot.message.tracks)
            for (object_class, track_status), n in sorted(counts.items()):
                current.add_metric([rig_id, object_class, track_status], n)
        yield current
        # The API's own hop of the per-hop latency breakdown (the other hops arrive as ServiceStats).
        latency = HistogramMetricFamily("swarmtrack_api_stage_latency_ms", "milliseconds from a frame's capture "
                                        "to its tracks' arrival at the API (stage since_capture.api_in)",
                                        labels=["stage"])
        for stage, histogram in sorted(runtime.latency.snapshot().items()):
            buckets = [(floatToGoString(b), c) for b, c in zip(histogram.bounds_ms, histogram.counts)]
            latency.add_metric([stage], [*buckets, ("+Inf", histogram.count)], sum_value=histogram.sum_ms)
        yield latency


INSTANCE_LABELS = ["rig", "service", "instance"]


class ServiceStatsCollector(Collector):
    """The latest ServiceStats of every instance as metric families, labelled rig/service/instance.

    Running totals become ``swarmtrack_service_events_total{counter=...}``, levels named in
    ``services.gauge_names`` become ``swarmtrack_service_gauge{gauge=...}``, latency histograms
    ``swarmtrack_stage_latency_ms{stage=...}`` (buckets as reported, cumulative). An instance
    whose last report is older than ``down_after_s`` keeps its last values with
    ``swarmtrack_service_up`` 0, until it is forgotten.
    """

    def __init__(self, get_runtime: Callable[[], ApiRuntime | None]) -> None:
        self._get_runtime = get_runtime

    def collect(self) -> Iterator[Metric]:
        runtime = self._get_runtime()
        if runtime is None:
            return
        store = runtime.services
        up = GaugeMetricFamily("swarmtrack_service_up", "1 while the instance reports its stats, 0 once it "
                               "missed about 3 report intervals", labels=INSTANCE_LABELS)
        uptime = GaugeMetricFamily("swarmtrack_service_uptime_seconds", "uptime of the instance at its last "
                                   "report", labels=INSTANCE_LABELS)
        age = GaugeMetricFamily("swarmtrack_service_report_age_seconds", "seconds since the instance's last "
                                "report arrived", labels=INSTANCE_LABELS)
        events = CounterMetricFamily("swarmtrack_service_events", "running totals reported by a service: "
                                     "frames.sent, frames.detected, points.published, tracks.published, "
                                     "*.dropped, *.malformed, ...", labels=[*INSTANCE_LABELS, "counter"])
        gauges = GaugeMetricFamily("swarmtrack_service_gauge", "levels reported by a service: tracks.alive, "
                                   "tracks.confirmed, detectors", labels=[*INSTANCE_LABELS, "gauge"])
        latency = HistogramMetricFamily("swarmtrack_stage_latency_ms", "processing time of a pipeline stage "
                                        "(detect, triangulate, track), milliseconds; since_capture.<hop>: age of "
                                        "a frame's message at that hop (camera_out, detector_in, detector_out, "
                                        "triangulator_in/out, tracker_in/out)",
                                        labels=[*INSTANCE_LABELS, "stage"])
        for state in store.instances():
            labels = list(state.key)
            report = state.report
            up.add_metric(labels, int(state.up))
            uptime.add_metric(labels, report.uptime_s)
            age.add_metric(labels, state.age_s)
            for name, value in sorted(report.counters.items()):
                (gauges if name in store.gauges else events).add_metric([*labels, name], value)
            for stage, histogram in sorted(report.latency.items()):
                buckets = [(floatToGoString(b), c) for b, c in zip(histogram.bounds_ms, histogram.counts)]
                latency.add_metric([*labels, stage], [*buckets, ("+Inf", histogram.count)],
                                   sum_value=histogram.sum_ms)
        yield from (up, uptime, age, events, gauges, latency)


class HttpMetrics:
    """ASGI middleware timing each HTTP request by method, route template and status.

    The route template (``/api/v1/tracks/{track_id}``), not the raw path, keeps the label set
    bounded; unmatched paths share the label ``unmatched``.
    """

    def __init__(self, app: ASGIApp, registry: CollectorRegistry) -> None:
        self.app = app
        self.duration = Histogram("swarmtrack_api_http_request_duration_seconds", "HTTP request handling time",
                                  ["method", "route", "status"], registry=registry,
                                  buckets=(0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5))

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status_code = 500  # an exception before the response started

        async def send_with_status(message: Message) -> None:
            nonlocal status_code
            if message["type"] == "http.response.start":
                status_code = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_with_status)
        finally:
            route = getattr(scope.get("route"), "path", "unmatched")
            self.duration.labels(scope["method"], route, str(status_code)).observe(time.perf_counter() - start)
