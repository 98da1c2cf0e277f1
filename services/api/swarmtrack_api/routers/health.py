"""Health, liveness and readiness; open without an API key so that orchestrators can probe."""

from __future__ import annotations

from fastapi import APIRouter, Depends
from fastapi.responses import JSONResponse

from ..models import HealthPublic, ProbePublic, RigHealth
from ..runtime import COUNTER_PREFIX
from .deps import INVALID, Runtime, reject_unknown_query

router = APIRouter(tags=["health"], dependencies=[Depends(reject_unknown_query)], responses=INVALID)


@router.get("/health", response_model=HealthPublic)
def health(runtime: Runtime) -> HealthPublic:
    """What the service sees: bus link, message counters, stored rows, latest message per rig."""
    counters = runtime.counters.snapshot()
    bus_connected = runtime.bus_connected()
    rigs = []
    for rig_id, snapshot in runtime.live.current(include_stale=True).items():
        age = runtime.live.age_s(snapshot.received_monotonic)
        rigs.append(RigHealth(rig_id=rig_id, seq=snapshot.message.seq, tracks=len(snapshot.message.tracks),
                              last_message_age_s=age, stale=runtime.live.is_stale(snapshot)))
    history_answers = runtime.history.answers()
    return HealthPublic(
        status="ok" if bus_connected and runtime.writer.alive and history_answers else "degraded",
        bus_connected=bus_connected,
        messages_received=counters.get(f"{COUNTER_PREFIX}.received", 0),
        messages_malformed=counters.get(f"{COUNTER_PREFIX}.malformed", 0),
        counters=counters, db_rows=runtime.writer.rows, writer_queued=runtime.writer.queued,
        writer_backlog=runtime.writer.backlog, history=runtime.history.location, history_answers=history_answers,
        rigs=rigs)


@router.get("/live", response_model=ProbePublic, responses={503: {"model": ProbePublic}})
def live(runtime: Runtime) -> JSONResponse:
    """Alive while the history writer thread runs (the one part that cannot recover by itself)."""
    return _probe({"writer": runtime.writer.alive})


@router.get("/ready", response_model=ProbePublic, responses={503: {"model": ProbePublic}})
def ready(runtime: Runtime) -> JSONResponse:
    """Ready when the bus is connected and the writer runs. The history store is not asked: while
    a database server is down every replica still serves current tracks and streams, and keeps
    the states it receives for the history (/health says the store does not answer)."""
    return _probe({"bus": runtime.bus_connected(), "writer": runtime.writer.alive})


def _probe(checks: dict[str, bool]) -> JSONResponse:
    ok = all(checks.values())
    body = ProbePublic(status="ok" if ok else "failing", checks=checks)
    return JSONResponse(body.model_dump(), status_code=200 if ok else 503)
