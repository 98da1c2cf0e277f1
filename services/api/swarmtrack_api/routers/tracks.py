"""Current tracks: the latest TracksMsg of every rig that is not stale."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Path, Query, status
from swarmtrack_shared.schemas import TrackStatusName

from ..models import ErrorPublic, TrackPublic, TracksPublic
from ..settings import RigId
from .deps import Runtime, require_api_key

router = APIRouter(prefix="/api/v1", tags=["tracks"], dependencies=[Depends(require_api_key)])

TrackId = Annotated[int, Path(ge=1, description="track id (unique within a rig)")]
RigQuery = Annotated[RigId | None, Query(description="rig id; needed when the id exists on several rigs")]


@router.get("/tracks", response_model=TracksPublic)
def list_tracks(
    runtime: Runtime,
    rig: Annotated[list[RigId] | None, Query(description="only these rigs (repeatable)")] = None,
    status_: Annotated[list[TrackStatusName] | None, Query(alias="status",
                                                           description="only these statuses (repeatable)")] = None,
) -> TracksPublic:
    """Current tracks of every fresh rig, every status unless filtered, ordered by rig then id."""
    data = []
    for rig_id, snapshot in runtime.current.rigs().items():
        if rig is not None and rig_id not in rig:
            continue
        for track in sorted(snapshot.message.tracks, key=lambda tr: tr.id):
            if status_ is None or track.status in status_:
                data.append(TrackPublic.of(snapshot.message, track))
    return TracksPublic(data=data, count=len(data))


@router.get("/tracks/{track_id}", response_model=TrackPublic,
            responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def get_track(runtime: Runtime, track_id: TrackId, rig: RigQuery = None) -> TrackPublic:
    """One current track. Ids are per rig: if the id is current on several rigs and ``rig`` is not
    given, the answer is 409 naming those rigs (never a silent pick)."""
    found = [(msg, track) for msg, track in runtime.current.find(track_id) if rig is None or msg.rig_id == rig]
    if not found:
        where = f" on rig {rig!r}" if rig else ""
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"track {track_id} is not a current track{where}")
    if len(found) > 1:
        rigs = ", ".join(msg.rig_id for msg, _ in found)
        raise HTTPException(status.HTTP_409_CONFLICT,
                            detail=f"track {track_id} exists on rigs {rigs}: pass ?rig= to choose one")
    return TrackPublic.of(*found[0])
