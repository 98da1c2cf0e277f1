"""The FastAPI application: ``create_app(settings)`` wires the runtime into the routes."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from prometheus_client import CollectorRegistry

from .metrics import HttpMetrics, RuntimeCollector
from .routers import analytics, health, history, metrics, stream, tracks
from .runtime import ApiRuntime
from .settings import ApiSettings


DESCRIPTION = """
Tracks of every rig arrive on the zenoh bus (``swarmtrack/v1/data/<rig>/tracks``); this service keeps
the latest frame of each rig in memory and every track state in SQLite.

* ``/api/v1/tracks``: current tracks; ``/api/v1/tracks/{id}``: one (ids are per rig: ``?rig=``).
* ``/api/v1/history``, ``/api/v1/tracks/{id}/history``: stored states by capture time, paged with
  ``next`` -> ``?cursor=``; ``/api/v1/history/export``: CSV or JSON Lines.
* ``/api/v1/analytics``: swarm statistics and close-approach alerts per rig.
* WebSocket ``/api/v1/stream?rig=..&status=..``: one JSON ``TracksUpdate`` per frame as it arrives.
* ``/health``, ``/live``, ``/ready`` (never need a key), ``/metrics`` (Prometheus).

When the service has an ``api_key``, send it as the ``X-API-Key`` header.
"""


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
        summary="Current 3D drone tracks and their durable history",
        description=DESCRIPTION,
        lifespan=lifespan,
    )
    app.include_router(tracks.router)
    app.include_router(history.router)
    app.include_router(stream.router)
    app.include_router(analytics.router)
    app.include_router(health.router)
    app.include_router(metrics.router)
    registry = CollectorRegistry()
    registry.register(RuntimeCollector(lambda: getattr(app.state, "runtime", None)))
    app.state.metrics_registry = registry
    app.add_middleware(HttpMetrics, registry=registry)
    return app
