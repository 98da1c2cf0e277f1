"""Rigs seen on the bus, and each rig's camera preview with the tracks of the same frame."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, Query, status
from fastapi.responses import Response
from swarmtrack_shared.rig import StereoRig
from swarmtrack_shared.schemas import BoxXYXY, class_name

from ..live import Preview
from ..models import (
    ErrorPublic,
    PreviewBoxPublic,
    PreviewPublic,
    PreviewTrackPublic,
    RigPosePublic,
    RigPublic,
    RigsPublic,
)
from ..settings import INT64_MAX, RigId
from .deps import GUARDED, GUARDED_RESPONSES, Runtime

router = APIRouter(prefix="/api/v1", tags=["rigs"], dependencies=GUARDED,
                   responses=GUARDED_RESPONSES)

RigPath = Annotated[RigId, Path(description="rig id")]
SeqQuery = Annotated[int | None, Query(ge=0, le=INT64_MAX, description="a kept preview's frame; the newest "
                                                                       "when omitted")]
_NOT_FOUND = {404: {"model": ErrorPublic}}


@router.get("/rigs", response_model=RigsPublic)
def list_rigs(runtime: Runtime) -> RigsPublic:
    """Every rig that sent tracks, previews or stats since the service started, or whose camera
    answered for its pose, sorted by id."""
    activity = runtime.live.activity()
    poses = runtime.rig_poses.rigs()
    current = runtime.live.current(include_stale=True)
    services: dict[str, int] = {}
    for instance in runtime.services.instances():
        services[instance.report.rig_id] = services.get(instance.report.rig_id, 0) + 1
    data = []
    for rig_id in sorted(set(activity) | set(services) | set(poses)):
        seen = activity.get(rig_id)
        snapshot = current.get(rig_id)
        stale = snapshot is None or runtime.live.is_stale(snapshot)
        data.append(RigPublic(
            rig_id=rig_id,
            tracks_messages=seen.tracks_messages if seen else 0,
            current_tracks=0 if stale else len(snapshot.message.tracks),
            last_tracks_seq=seen.last_tracks_seq if seen else None,
            last_tracks_age_s=_age(runtime, seen.last_tracks_monotonic if seen else None),
            stale=stale,
            previews=seen.previews if seen else 0,
            last_preview_seq=seen.last_preview_seq if seen else None,
            last_preview_age_s=_age(runtime, seen.last_preview_monotonic if seen else None),
            services=services.get(rig_id, 0),
            pose=_pose(poses[rig_id]) if rig_id in poses else None))
    return RigsPublic(data=data, count=len(data))


def _pose(rig: StereoRig) -> RigPosePublic:
    horizontal, vertical = rig.field_of_view_deg()
    return RigPosePublic(
        position_world_m=rig.position_world_m, rotation_world_from_left=rig.rotation_world_from_left,
        view_direction=tuple(float(v) for v in rig.R_world_from_left[:, 2]),
        horizontal_fov_deg=horizontal, vertical_fov_deg=vertical,
        view_corners_world_m=[tuple(float(v) for v in corner) for corner in rig.view_corners_world(1.0)],
        width=rig.width, height=rig.height, baseline_m=rig.baseline_m)


def _age(runtime: Runtime, monotonic: float | None) -> float | None:
    return None if monotonic is None else runtime.live.age_s(monotonic)


def _find_preview(runtime: Runtime, rig: str, seq: int | None) -> Preview:
    preview = runtime.live.preview(rig, seq)
    if preview is None:
        which = f"of frame {seq} is kept" if seq is not None else "has arrived yet"
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no preview of rig {rig!r} {which}")
    return preview


def _scaled(box: BoxXYXY, scale: float) -> BoxXYXY:
    return tuple(v * scale for v in box)


@router.get("/rigs/{rig}/preview", response_model=PreviewPublic, responses=_NOT_FOUND)
def preview_meta(runtime: Runtime, rig: RigPath, seq: SeqQuery = None) -> PreviewPublic:
    """The preview's frame, its detections and the tracks of that same frame (every class: it is a
    picture of the frame), all boxes in preview pixels (divide by ``scale`` for full resolution).
    404 until a detector sent a preview."""
    preview = _find_preview(runtime, rig, seq)
    header = preview.header
    frame_tracks = runtime.live.tracks_at(rig, header.seq)
    tracks = None if frame_tracks is None else [
        PreviewTrackPublic(id=t.id, status=t.status, predicted=t.predicted, object_class=class_name(t.class_id),
                           box=None if t.box_left is None else _scaled(t.box_left, header.scale))
        for t in sorted(frame_tracks.tracks, key=lambda t: t.id)]
    return PreviewPublic(
        rig_id=rig, seq=header.seq, capture_time_s=header.capture_time_s, width=header.width, height=header.height,
        scale=header.scale, age_s=runtime.live.age_s(preview.received_monotonic),
        detections=[PreviewBoxPublic(box=_scaled(d.box, header.scale), score=d.score,
                                     object_class=class_name(d.class_id)) for d in header.detections],
        tracks=tracks)


@router.get("/rigs/{rig}/preview.jpg", response_class=Response,
            # OpenAPI 3.1 writes binary bodies as contentMediaType, without a string format.
            responses={200: {"content": {"image/jpeg": {"schema": {"type": "string", "contentMediaType": "image/jpeg"}}},
                             "description": "the left image, downscaled"},
                       **_NOT_FOUND})
def preview_image(runtime: Runtime, rig: RigPath, seq: SeqQuery = None) -> Response:
    """The preview JPEG (newest, or of ``?seq=`` while kept); its frame is in ``X-Preview-Seq``."""
    preview = _find_preview(runtime, rig, seq)
    return Response(preview.jpeg, media_type="image/jpeg",
                    headers={"X-Preview-Seq": str(preview.header.seq), "Cache-Control": "no-store"})
