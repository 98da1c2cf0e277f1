"""ServiceStats of the other services -> /metrics and /api/v1/services, over the real bus, with
the shared PeriodicStats as the publisher (the code every service runs)."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import Counters, wait_for
from swarmtrack_shared.service import LatencyRecorder, PeriodicStats
from swarmtrack_shared.testing import client_session

from swarmtrack_api.app import create_app
from swarmtrack_api.service_stats import (
    ServiceStatsStore, check_histogram, counter_rates, decode_stats, histogram_delta, histogram_quantile,
)
from swarmtrack_api.settings import ServiceHealthSettings

pytestmark = pytest.mark.timeout(60)
INSTANCE = {"rig": "rig0", "service": "tracker", "instance": "tracker-test-1"}


def _stats(seq: int, uptime_s: float, counters: dict[str, int], latency=None, **fields) -> schemas.ServiceStats:
    values = {"rig_id": "rig0", "seq": seq, "capture_time_s": 1000.0 + uptime_s, "producer": "tracker-test-1",
              "service": "tracker", "uptime_s": uptime_s, "counters": counters, "latency": latency or {}}
    values.update(fields)
    return schemas.ServiceStats(**values)


def _histogram(samples_ms: np.ndarray) -> schemas.LatencyHistogram:
    recorder = LatencyRecorder()
    for value in samples_ms:
        recorder.observe("track", value / 1e3)
    return recorder.snapshot()["track"]


def test_quantiles_fall_inside_the_bucket_of_the_true_quantile():
    """Interpolated quantiles of a LatencyRecorder histogram lie in the bucket that holds the
    exact sample quantile; an empty histogram has none; ranks past the last bound give that bound."""
    rng = np.random.default_rng(5)
    samples = rng.lognormal(mean=np.log(8.0), sigma=0.6, size=5000)          # ms, mostly 2..40
    histogram = _histogram(samples)
    bounds = (0.0, *histogram.bounds_ms)
    for q in (0.1, 0.5, 0.9, 0.95, 0.99):
        exact = np.quantile(samples, q)
        bucket = np.searchsorted(histogram.bounds_ms, exact)                  # index of exact's bucket
        assert bounds[bucket] <= histogram_quantile(q, histogram) <= bounds[bucket + 1]
    empty = schemas.LatencyHistogram(bounds_ms=histogram.bounds_ms, counts=(0,) * len(histogram.bounds_ms),
                                     count=0, sum_ms=0.0)
    assert histogram_quantile(0.5, empty) is None
    assert histogram_quantile(0.99, _histogram(np.array([1.0, 5000.0]))) == histogram.bounds_ms[-1]
    with pytest.raises(ValueError, match="quantile"):
        histogram_quantile(1.5, histogram)


def test_rates_and_deltas_between_reports():
    """Rates are per second of producer uptime; gauges and counters that went down are left out;
    a restart (uptime back) gives no rates and no latency delta."""
    first = _stats(0, 10.0, {"tracks.published": 100, "tracks.alive": 5, "points.malformed": 2},
                   latency={"track": _histogram(np.array([1.0, 3.0]))})
    second = _stats(1, 12.0, {"tracks.published": 150, "tracks.alive": 9, "points.malformed": 1},
                    latency={"track": _histogram(np.array([1.0, 3.0, 30.0, 40.0]))})
    restarted = _stats(0, 1.0, {"tracks.published": 3})
    assert counter_rates(first, second, frozenset({"tracks.alive"})) == {"tracks.published": 25.0}
    assert counter_rates(second, restarted, frozenset()) == {}
    delta = histogram_delta(first.latency["track"], second.latency["track"])
    assert delta.count == 2 and delta.sum_ms == pytest.approx(70.0)
    assert histogram_quantile(0.5, delta) > 20.0  # only the two slow observations
    assert histogram_delta(second.latency["track"], first.latency["track"]) is None


def test_inconsistent_reports_are_refused():
    """Histograms that are not cumulative or whose lengths differ, and reports without producer,
    are DecodeErrors (so the subscription counts them malformed)."""
    good = _histogram(np.array([1.0, 2.0]))
    for bad in (good.model_copy(update={"counts": good.counts[:-1]}),
                good.model_copy(update={"counts": tuple(reversed(good.counts))}),
                good.model_copy(update={"bounds_ms": tuple(reversed(good.bounds_ms))}),
                good.model_copy(update={"count": 1})):
        with pytest.raises(schemas.DecodeError, match="latency 'track'"):
            check_histogram("track", bad)
    with pytest.raises(schemas.DecodeError, match="producer"):
        decode_stats(*schemas.encode(_stats(0, 1.0, {}, producer="")))


def test_store_marks_silent_instances_down_then_forgets_them():
    """Up within down_after_s of the last report, down after, gone after forget_after_s; rigs not
    followed are ignored."""
    now = [0.0]
    store = ServiceStatsStore(ServiceHealthSettings(down_after_s=6.0, forget_after_s=60.0), rigs=["rig0"],
                              clock=lambda: now[0])
    store.update(_stats(0, 1.0, {}))
    store.update(_stats(0, 1.0, {}, rig_id="rig9"))
    now[0] = 5.0
    assert [(s.key, s.up) for s in store.instances()] == [(("rig0", "tracker", "tracker-test-1"), True)]
    now[0] = 7.0
    assert [s.up for s in store.instances()] == [False]
    now[0] = 61.0
    assert store.instances() == []
    with pytest.raises(ValueError, match="forget_after_s"):
        ServiceHealthSettings(down_after_s=10.0, forget_after_s=5.0)


def _families(text: str) -> dict:
    return {family.name: family for family in text_string_to_metric_families(text)}


def _sample(families: dict, family: str, name: str, **labels: str) -> float:
    values = [s.value for s in families[family].samples if s.name == name and s.labels == labels]
    assert len(values) == 1, f"{name}{labels}: {values}"
    return values[0]


def test_metrics_and_services_from_periodic_stats(api_settings, router_endpoint):
    """A service's PeriodicStats, published over zenoh, shows on /metrics as counters, gauges, a
    latency histogram with the reported buckets, uptime and up=1; on /api/v1/services with rates
    and latency; once it stops, up drops to 0. A malformed report is counted, not exported."""
    counters = Counters()
    latency = LatencyRecorder()
    alive = {"tracks.alive": 4, "tracks.confirmed": 3}
    settings = api_settings(services={"down_after_s": 0.6, "forget_after_s": 60.0})
    with TestClient(create_app(settings)) as client, client_session(router_endpoint) as session:
        stats = PeriodicStats(logging.getLogger("test"), counters, interval_s=0, extra=lambda: alive, session=session,
                              rig_id="rig0", service="tracker", instance="tracker-test-1", latency=latency,
                              publish_interval_s=0.1)
        publisher = session.declare_publisher(keys.stats("rig0", "tracker", "tracker-test-1"))
        assert wait_for(lambda: publisher.matching_status.matching, 15.0)
        for value_ms in (0.7, 3.0, 3.5, 15.0):
            latency.observe("track", value_ms / 1e3)
        counters.inc("tracks.published", 40)
        counters.inc("points.malformed", 2)
        stats.start()
        try:
            assert wait_for(lambda: client.get("/api/v1/services").json()["count"] == 1, 15.0)
            counters.inc("tracks.published", 10)
            assert wait_for(lambda: client.get("/api/v1/services").json()["data"][0]["counters"]
                            ["tracks.published"] == 50, 15.0)
            assert wait_for(lambda: "tracks.published" in client.get("/api/v1/services").json()["data"][0]["rates"],
                            15.0)  # two reports in: a rate over their interval
            families = _families(client.get("/metrics").text)
            service = client.get("/api/v1/services").json()["data"][0]
            bad = schemas.ServiceStats(rig_id="rig0", seq=99, capture_time_s=0.0, producer="tracker-test-1",
                                       service="tracker", uptime_s=1.0, counters={},
                                       latency={"track": schemas.LatencyHistogram(bounds_ms=(1.0, 2.0), counts=(1,),
                                                                                   count=1, sum_ms=1.0)})
            payload, attachment = schemas.encode(bad)
            publisher.put(payload, attachment=attachment)
            assert wait_for(lambda: client.get("/health").json()["counters"].get("stats.malformed") == 1, 15.0)
        finally:
            stats.stop()
            publisher.undeclare()
        assert wait_for(lambda: client.get("/api/v1/services").json()["up"] == 0, 15.0)
        stopped = _families(client.get("/metrics").text)
    assert _sample(families, "swarmtrack_service_events", "swarmtrack_service_events_total",
                   **INSTANCE, counter="tracks.published") == 50
    assert _sample(families, "swarmtrack_service_events", "swarmtrack_service_events_total",
                   **INSTANCE, counter="points.malformed") == 2
    assert families["swarmtrack_service_gauge"].type == "gauge"
    assert _sample(families, "swarmtrack_service_gauge", "swarmtrack_service_gauge", **INSTANCE, gauge="tracks.alive") == 4
    assert not [s for s in families["swarmtrack_service_events"].samples if s.labels["counter"] == "tracks.alive"]
    histogram = families["swarmtrack_stage_latency_ms"]
    assert histogram.type == "histogram"
    buckets = {s.labels["le"]: s.value for s in histogram.samples if s.name.endswith("_bucket")}
    assert (buckets["0.5"], buckets["1.0"], buckets["5.0"], buckets["20.0"], buckets["+Inf"]) == (0, 1, 3, 4, 4)
    assert _sample(families, "swarmtrack_stage_latency_ms", "swarmtrack_stage_latency_ms_sum",
                   **INSTANCE, stage="track") == pytest.approx(22.2)
    assert _sample(families, "swarmtrack_service_up", "swarmtrack_service_up", **INSTANCE) == 1
    assert _sample(families, "swarmtrack_service_uptime_seconds", "swarmtrack_service_uptime_seconds", **INSTANCE) > 0
    assert "swarmtrack_api_events" in families  # the API's own metrics are still there
    assert _sample(stopped, "swarmtrack_service_up", "swarmtrack_service_up", **INSTANCE) == 0
    assert (service["up"], service["gauges"], service["counters"]["tracks.published"]) == (True, alive, 50)
    track_latency = service["latency"]["track"]
    assert track_latency["recent"] is False and track_latency["count"] == 4  # no new observations lately
    assert 2.0 <= track_latency["p50_ms"] <= 5.0 and track_latency["mean_ms"] == pytest.approx(5.55)
