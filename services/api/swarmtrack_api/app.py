"""The FastAPI application: ``create_app(settings)`` wires the runtime into the routes."""

from __future__ import annotations

import asyncio
import logging
import re
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from prometheus_client import CollectorRegistry

from .metrics import HttpMetrics, RuntimeCollector, ServiceStatsCollector
from .openapi import install_openapi
from .routers import analytics, dashboard, health, history, metrics, rigs, services, stream, tracks
from .runtime import ApiRuntime
from .settings import ApiSettings
from .store import HistoryError

log = logging.getLogger("swarmtrack.api")


DESCRIPTION = """
Tracks of every rig arrive on the zenoh bus (``swarmtrack/v1/data/<rig>/tracks``); this service keeps
the latest frame of each rig in memory and every track state in SQLite.

* ``/api/v1/tracks``: current tracks; ``/api/v1/tracks/{id}``: one (ids are per rig: ``?rig=``).
* ``/api/v1/history``, ``/api/v1/tracks/{id}/history``: stored states by capture time, paged with
  ``next`` -> ``?cursor=``; ``/api/v1/history/export``: CSV or JSON Lines.
* ``/api/v1/analytics``: swarm statistics and close-approach alerts per rig.
* ``/api/v1/rigs``: rigs seen; ``/api/v1/rigs/{rig}/preview`` and ``preview.jpg``: the newest left
  camera image with its detections and the tracks of that same frame.
* ``/api/v1/services``: every pipeline service instance from its stats reports (up, rates, latency).
* WebSocket ``/api/v1/stream?rig=..&status=..&class=..``: one JSON ``TracksUpdate`` per frame as it
  arrives; ``/api/v1/stream/sse`` (same filters): the same updates as server-sent events, one
  ``data:`` each.
* ``/health``, ``/live``, ``/ready`` (never need a key), ``/metrics`` (Prometheus: this service and
  every service that reports stats).
* ``/`` (also ``/dashboard``): the live web dashboard.

Tracks are of four object classes (``drone``, ``bird``, ``airplane``, ``helicopter``: each track's
``class``, by the vote of its boxes, and its ``class_score``). Current tracks, history, export and
both streams give drones unless asked ``?class=bird,airplane`` (a comma list, repeatable) or
``?class=all``; a track asked for by id comes whatever its class. Analytics and close-approach
alerts count drones (the ``analytics_classes`` setting) unless asked ``?class=``.

A query parameter a route does not declare is refused with 422 (a typo never widens a filter).
When the service has an ``api_key``, send it as the ``X-API-Key`` header (the WebSocket and the
event stream also take ``?key=``; open the dashboard once as ``/?key=...``); without one, this
document declares no security and no route asks for a key.
"""

_KEY_IN_URL = re.compile(r"([?&]key=)[^&\s\"]*")


class RedactKeyInUrls(logging.Filter):
    """Blanks ``key=`` query values in uvicorn's request lines: the dashboard and the WebSocket
    stream carry the API key in the URL, and logs must not."""

    def filter(self, record: logging.LogRecord) -> bool:
        # Argument by argument: uvicorn's access formatter unpacks record.args by position.
        if isinstance(record.args, tuple):
            record.args = tuple(_redact(a) if isinstance(a, str) else a for a in record.args)
        if isinstance(record.msg, str):
            record.msg = _redact(record.msg)
        return True


def _redact(text: str) -> str:
    return _KEY_IN_URL.sub(r"\1***", text)


def redact_keys_in_server_logs() -> None:
    for name in ("uvicorn.access", "uvicorn.error"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactKeyInUrls) for f in logger.filters):
            logger.addFilter(RedactKeyInUrls())



async def _history_unavailable(request: Request, exc: HistoryError) -> JSONResponse:
    """A history read the store could not answer (a database server down): 503, with the reason,
    while current tracks and streams go on."""
    log.warning("history read failed: %s", exc)
    return JSONResponse({"detail": f"the history store does not answer: {exc}"}, status_code=503)


def create_app(settings: ApiSettings) -> FastAPI:
    """An app that, while it runs (lifespan), follows tracks on the bus and stores their history.

    Nothing is opened here: the zenoh session, the SQLite file and the writer thread live from
    lifespan start-up to shutdown, so creating an app has no side effects.
    """

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # Opening the history counts its rows and opening the session may wait for the router
        # (connect_timeout_ms): both run off the event loop.
        runtime = await asyncio.to_thread(ApiRuntime, settings)
        await asyncio.to_thread(runtime.start, asyncio.get_running_loop())
        app.state.runtime = runtime
        try:
            yield
        finally:
            await asyncio.to_thread(runtime.close)

    app = FastAPI(
        title="swarmtrack API",
        version="1.0.0",
        summary="Current 3D tracks of drones (and of birds, airplanes, helicopters) and their durable history",
        description=DESCRIPTION,
        lifespan=lifespan,
    )
    app.add_exception_handler(HistoryError, _history_unavailable)
    app.include_router(tracks.router)
    app.include_router(history.router)
    app.include_router(stream.router)
    app.include_router(analytics.router)
    app.include_router(rigs.router)
    app.include_router(services.router)
    app.include_router(health.router)
    app.include_router(metrics.router)
    app.include_router(dashboard.router)
    app.mount("/static", dashboard.static_files(), name="static")
    install_openapi(app, keyed=settings.api_key is not None)
    redact_keys_in_server_logs()
    registry = CollectorRegistry()
    get_runtime = lambda: getattr(app.state, "runtime", None)  # noqa: E731  (None until start-up is done)
    registry.register(RuntimeCollector(get_runtime))
    registry.register(ServiceStatsCollector(get_runtime))
    app.state.metrics_registry = registry
    app.add_middleware(HttpMetrics, registry=registry)
    return app
