"""Current tracks: the latest TracksMsg of every rig that is not stale."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, Query, status
from swarmtrack_shared.schemas import TrackStatusName

from ..classes import keeps
from ..models import ErrorPublic, TrackPublic, TracksPublic
from ..settings import INT64_MAX, RigId
from .deps import GUARDED, GUARDED_RESPONSES, Classes, Runtime

router = APIRouter(prefix="/api/v1", tags=["tracks"], dependencies=GUARDED,
                   responses=GUARDED_RESPONSES)

TrackId = Annotated[int, Path(ge=1, le=INT64_MAX, description="track id (unique within a rig)")]
RigQuery = Annotated[RigId | None, Query(description="rig id; needed when the id exists on several rigs")]


@router.get("/tracks", response_model=TracksPublic)
def list_tracks(
    runtime: Runtime,
    classes: Classes,
    rig: Annotated[tuple[RigId, ...], Query(description="only these rigs (repeatable); every rig when omitted")] = (),
    status_: Annotated[tuple[TrackStatusName, ...],
                       Query(alias="status", description="only these statuses (repeatable); every status when "
                                                         "omitted")] = (),
) -> TracksPublic:
    """Current tracks of every fresh rig, ordered by rig then id: drones of every status unless
    filtered (``?class=all``: every class)."""
    data = []
    for rig_id, snapshot in runtime.live.current().items():
        if rig and rig_id not in rig:
            continue
        for track in sorted(snapshot.message.tracks, key=lambda tr: tr.id):
            if (not status_ or track.status in status_) and keeps(classes, track.class_id):
                data.append(TrackPublic.of(snapshot.message, track))
    return TracksPublic(data=data, count=len(data))


@router.get("/tracks/{track_id}", response_model=TrackPublic,
            responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def get_track(runtime: Runtime, track_id: TrackId, rig: RigQuery = None) -> TrackPublic:
    """One current track, whatever its class (the id chooses it). Ids are per rig: if the id is
    current on several rigs and ``rig`` is not given, the answer is 409 naming those rigs (never a
    silent pick)."""
    found = [(msg, track) for msg, track in runtime.live.find(track_id) if rig is None or msg.rig_id == rig]
    if not found:
        where = f" on rig {rig!r}" if rig else ""
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"track {track_id} is not a current track{where}")
    if len(found) > 1:
        rigs = ", ".join(msg.rig_id for msg, _ in found)
        raise HTTPException(status.HTTP_409_CONFLICT,
                            detail=f"track {track_id} exists on rigs {rigs}: pass ?rig= to choose one")
    return TrackPublic.of(*found[0])
