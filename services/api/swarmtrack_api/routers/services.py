"""The pipeline's services as their ServiceStats reports describe them (JSON for the dashboard;
the same reports feed /metrics)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from swarmtrack_shared.schemas import LatencyHistogram

from ..models import LatencyPublic, ServicePublic, ServicesPublic
from ..service_stats import InstanceState, counter_rates, histogram_delta, histogram_quantile
from ..settings import RigId
from .deps import GUARDED, GUARDED_RESPONSES, Runtime

router = APIRouter(prefix="/api/v1", tags=["services"], dependencies=GUARDED,
                   responses=GUARDED_RESPONSES)


@router.get("/services", response_model=ServicesPublic)
def list_services(
    runtime: Runtime,
    rig: Annotated[tuple[RigId, ...], Query(description="only these rigs (repeatable); every rig when omitted")] = (),
) -> ServicesPublic:
    """Every service instance that reported within forget_after_s, sorted by rig, service, instance:
    up or down, totals, levels, rates over the last interval and latency per stage."""
    gauges = runtime.services.gauges
    data = [_public(state, gauges) for state in runtime.services.instances()
            if not rig or state.report.rig_id in rig]
    return ServicesPublic(data=data, count=len(data), up=sum(s.up for s in data))


def _public(state: InstanceState, gauges: frozenset[str]) -> ServicePublic:
    report, previous = state.report, state.previous
    return ServicePublic(
        rig_id=report.rig_id, service=report.service, instance=report.producer, up=state.up, seq=report.seq,
        uptime_s=report.uptime_s, report_age_s=state.age_s,
        counters={k: v for k, v in sorted(report.counters.items()) if k not in gauges},
        gauges={k: v for k, v in sorted(report.counters.items()) if k in gauges},
        rates=counter_rates(previous, report, gauges) if previous is not None else {},
        latency={stage: _latency(histogram, previous.latency.get(stage) if previous else None)
                 for stage, histogram in sorted(report.latency.items())})


def _latency(histogram: LatencyHistogram, previous: LatencyHistogram | None) -> LatencyPublic:
    recent = histogram_delta(previous, histogram) if previous is not None else None
    summarised = recent if recent is not None and recent.count > 0 else histogram
    count = summarised.count
    return LatencyPublic(
        count=count, recent=summarised is recent, mean_ms=summarised.sum_ms / count if count else None,
        p50_ms=histogram_quantile(0.5, summarised), p95_ms=histogram_quantile(0.95, summarised),
        p99_ms=histogram_quantile(0.99, summarised))
