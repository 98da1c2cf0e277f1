"""Prometheus exposition at /metrics (behind the API key when one is configured)."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from .deps import GUARDED, GUARDED_RESPONSES

router = APIRouter(tags=["metrics"], dependencies=GUARDED,
                   responses=GUARDED_RESPONSES)


@router.get("/metrics", response_class=Response, responses={200: {"content": {CONTENT_TYPE_LATEST: {}}}})
def metrics(request: Request) -> Response:
    """Counters, gauges and HTTP timings in the Prometheus text format."""
    return Response(generate_latest(request.app.state.metrics_registry), media_type=CONTENT_TYPE_LATEST)
