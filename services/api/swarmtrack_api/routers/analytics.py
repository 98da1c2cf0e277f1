"""Swarm analytics of the current tracks, per rig (see analytics.py for the definitions)."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from fastapi import APIRouter, Query
from pydantic import BaseModel, ConfigDict, Field
from swarmtrack_shared.schemas import OBJECT_CLASSES, TrackStatusName, Vec3

from ..analytics import analyse_frame
from ..classes import CLASS_QUERY_DESCRIPTION, ClassValues, ObjectClassName, class_ids
from ..settings import RigId
from .deps import GUARDED, GUARDED_RESPONSES, Runtime

router = APIRouter(prefix="/api/v1", tags=["analytics"], dependencies=GUARDED,
                   responses=GUARDED_RESPONSES)


class CloseApproachPublic(BaseModel):
    model_config = ConfigDict(extra="forbid")

    track_a: int
    track_b: int
    time_to_closest_s: float = Field(description="from the frame's capture time, within the horizon")
    closest_distance_m: float
    distance_now_m: float


class SwarmAnalyticsPublic(BaseModel):
    model_config = ConfigDict(extra="forbid")

    rig_id: str
    seq: int
    updated_at: float = Field(description="capture time of the frame analysed")
    count: int = Field(description="tracks analysed (after the status and class filters)")
    classes: list[ObjectClassName] = Field(description="the classes counted")
    centroid: Vec3 | None
    extent: Vec3 | None = Field(description="axis-aligned bounding box size, m")
    bbox_volume_m3: float | None
    density_per_m3: float | None = Field(description="count / bounding-box volume; null when the box is flat")
    mean_nearest_neighbour_m: float | None
    polarisation: float | None = Field(description="|mean unit velocity|: 1 aligned, ~0 disordered; "
                                                   "null when no track moves")
    close_approaches: list[CloseApproachPublic] = Field(description="pairs predicted (constant velocity) to "
                                                                    "come within separation_m inside horizon_s, "
                                                                    "soonest first, at most max_alerts")
    close_approaches_total: int = Field(description="all such pairs, including those beyond max_alerts")


class AnalyticsPublic(BaseModel):
    model_config = ConfigDict(extra="forbid")

    data: list[SwarmAnalyticsPublic]
    count: int


@router.get("/analytics", response_model=AnalyticsPublic)
def analytics(
    runtime: Runtime,
    rig: Annotated[tuple[RigId, ...], Query(description="only these rigs; every rig when omitted")] = (),
    status_: Annotated[tuple[TrackStatusName, ...],
                       Query(alias="status", description="tracks to include; confirmed only when omitted")] = (),
    separation_m: Annotated[float, Query(gt=0.0, le=100.0, description="alert distance")] = 0.5,
    horizon_s: Annotated[float, Query(ge=0.0, le=60.0, description="how far ahead to predict")] = 2.0,
    max_alerts: Annotated[int, Query(ge=0, le=10_000, description="close approaches listed per rig")] = 100,
    class_: Annotated[ClassValues, Query(alias="class", description=f"{CLASS_QUERY_DESCRIPTION}; the "
                                                                   "service's analytics_classes (drone unless "
                                                                   "configured) when omitted")] = (),
) -> AnalyticsPublic:
    """Count, centroid, extent, density, mean nearest-neighbour distance, polarisation and
    close-approach alerts of each fresh rig's latest frame (confirmed drones by default)."""
    statuses = set(status_ or ["confirmed"])
    classes = class_ids(class_ or runtime.settings.analytics_classes)
    counted = list(OBJECT_CLASSES) if classes is None else [OBJECT_CLASSES[i] for i in classes]
    data = []
    for rig_id, snapshot in runtime.live.current().items():
        if rig and rig_id not in rig:
            continue
        msg, total = analyse_frame(snapshot.message, statuses, classes, separation_m, horizon_s, max_alerts)
        stats = msg.model_dump(exclude={"schema_version", "producer", "capture_time_s", "separation_m", "horizon_s"})
        volume = None if msg.extent is None else float(np.prod(msg.extent))
        data.append(SwarmAnalyticsPublic(
            **stats, classes=counted, updated_at=msg.capture_time_s, bbox_volume_m3=volume,
            close_approaches_total=total))
    return AnalyticsPublic(data=data, count=len(data))
