"""Push of track updates as TracksMsg arrive on the bus: a WebSocket, and the same updates as
server-sent events for clients that only speak HTTP (curl -N, a browser's EventSource)."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterable, AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Query, WebSocket, status
from fastapi.sse import EventSourceResponse
from pydantic import Field
from swarmtrack_shared.schemas import TrackStatusName, TracksMsg

from ..broadcast import StreamClient
from ..classes import keeps
from ..models import ErrorPublic, TrackPublic, TracksPublic
from ..settings import RigId
from .deps import GUARDED_STREAM, STREAM_RESPONSES, Classes, Runtime, require_api_key_ws

router = APIRouter(prefix="/api/v1", tags=["stream"])


class TracksUpdate(TracksPublic):
    """One frame of one rig, as sent on /api/v1/stream and /api/v1/stream/sse (after the client's
    status and class filters)."""

    rig_id: str
    seq: int
    updated_at: float = Field(description="capture time of the frame")


def update_of(message: TracksMsg, statuses: frozenset[str] | None,
              classes: tuple[int, ...] | None) -> TracksUpdate:
    data = [TrackPublic.of(message, track) for track in sorted(message.tracks, key=lambda tr: tr.id)
            if (statuses is None or track.status in statuses) and keeps(classes, track.class_id)]
    return TracksUpdate(rig_id=message.rig_id, seq=message.seq, updated_at=message.capture_time_s,
                        data=data, count=len(data))


@router.websocket("/stream", dependencies=[Depends(require_api_key_ws)])
async def stream(
    websocket: WebSocket,
    runtime: Runtime,
    classes: Classes,
    rig: Annotated[list[RigId] | None, Query()] = None,
    status_: Annotated[list[TrackStatusName] | None, Query(alias="status")] = None,
) -> None:
    """Sends a ``TracksUpdate`` JSON text message for every TracksMsg of the chosen rigs (all by
    default), keeping only tracks of the chosen statuses and classes (drones by default). A
    client that reads too slowly skips the oldest updates. Closes with 1013 when the server has
    max_clients already.

    With an api_key configured, send it as ``X-API-Key`` or, from a browser (which cannot set
    headers on a WebSocket), as ``?key=``; a wrong or missing key closes with 1008."""
    await websocket.accept()
    client = runtime.broadcast.subscribe(frozenset(rig) if rig else None)
    if client is None:
        await websocket.close(code=status.WS_1013_TRY_AGAIN_LATER, reason="too many stream clients")
        return
    statuses = frozenset(status_) if status_ else None
    # The client never sends anything we need, but reading is how a disconnect is noticed while
    # no update is due; otherwise a gone client would hold its queue until the next message.
    disconnected = asyncio.ensure_future(_until_disconnect(websocket))
    try:
        while True:
            next_update = asyncio.ensure_future(client.queue.get())
            done, _ = await asyncio.wait({next_update, disconnected}, return_when=asyncio.FIRST_COMPLETED)
            if disconnected in done:
                next_update.cancel()
                return
            await websocket.send_text(update_of(next_update.result(), statuses, classes).model_dump_json())
    finally:
        runtime.broadcast.unsubscribe(client)
        disconnected.cancel()
        await asyncio.gather(disconnected, return_exceptions=True)  # reap it, whatever it ended with


async def _until_disconnect(websocket: WebSocket) -> None:
    while (await websocket.receive())["type"] != "websocket.disconnect":
        pass


RigsQuery = Annotated[tuple[RigId, ...], Query(description="only these rigs (repeatable); every rig when omitted")]
StatusesQuery = Annotated[tuple[TrackStatusName, ...],
                          Query(alias="status", description="only tracks of these statuses (repeatable); every "
                                                            "status when omitted")]


async def sse_client(runtime: Runtime, rig: RigsQuery = ()) -> AsyncIterator[StreamClient]:
    """A broadcast client for the length of the response (the stream's end unsubscribes it); 503
    before any event when max_clients are connected."""
    client = runtime.broadcast.subscribe(frozenset(rig) if rig else None)
    if client is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, detail="too many stream clients")
    try:
        yield client
    finally:
        runtime.broadcast.unsubscribe(client)


@router.get("/stream/sse", response_class=EventSourceResponse, dependencies=GUARDED_STREAM,
            responses={**STREAM_RESPONSES, 503: {"model": ErrorPublic, "description": "max_clients are connected"}})
async def stream_sse(
    client: Annotated[StreamClient, Depends(sse_client)],
    classes: Classes,
    status_: StatusesQuery = (),
) -> AsyncIterable[TracksUpdate]:
    """Server-sent events: one ``data:`` event holding a ``TracksUpdate`` (the JSON the WebSocket
    sends) for every TracksMsg of the chosen rigs, with only tracks of the chosen statuses and
    classes (drones by default); a ``: ping`` comment keeps an idle connection open. A client
    that reads too slowly skips the oldest updates. The key, when configured, as ``X-API-Key``
    or ``?key=``."""
    statuses = frozenset(status_) if status_ else None
    while True:
        yield update_of(await client.queue.get(), statuses, classes)
