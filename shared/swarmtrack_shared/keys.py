"""Every zenoh key expression of the system, built in one place.

No other module formats a key string. Planes are kept apart so that a ``**`` subscriber on data
never sees health traffic:

    swarmtrack/v1/data/<rig>/...     data plane (frames, detections, points, tracks, truth)
    swarmtrack/v1/health/<rig>/...   liveliness tokens of workers and stages, service stats

The schema version is part of every key (``v1``) and of every message (``schema_version``).
"""

from __future__ import annotations

import re

from .schemas import ID_PATTERN

ROOT = "swarmtrack"
VERSION = "v1"
_CHUNK = re.compile(ID_PATTERN)


def _chunk(value: str, what: str) -> str:
    # Keys must not carry wildcards, separators or '@' chunks (AdvancedPublisher reserves those).
    if not _CHUNK.match(value):
        raise ValueError(f"{what} {value!r} must match {_CHUNK.pattern} to be used in a key")
    return value


def _data(rig_id: str) -> str:
    return f"{ROOT}/{VERSION}/data/{_chunk(rig_id, 'rig id')}"


def frames(rig_id: str, worker_id: str) -> str:
    """Stereo frames routed to one detector worker.

    Payload: the left then the right image bytes; attachment: ``FrameHeader`` JSON.
    Published by the camera, each frame to exactly one live detector; consumed by that detector.
    """
    return f"{_data(rig_id)}/frames/{_chunk(worker_id, 'worker id')}"


def frames_any(rig_id: str) -> str:
    """Every frame of a rig, whichever worker it was routed to (recorders, previews)."""
    return f"{_data(rig_id)}/frames/*"


def dropped(rig_id: str) -> str:
    """Frames the camera captured but sent to no detector (``FrameDroppedMsg``, one per frame).

    Published by the camera when every detector is busy; consumed by the tracker, whose reorder
    stage then goes past that seq at once instead of waiting for a frame that never comes.
    """
    return f"{_data(rig_id)}/dropped"


def detections(rig_id: str) -> str:
    """Detections of both views of one frame (``DetectionsMsg``). Detector -> triangulator, camera (acks)."""
    return f"{_data(rig_id)}/detections"


def points(rig_id: str) -> str:
    """Triangulated 3D points in world metres (``PointsMsg``). Triangulator -> tracker."""
    return f"{_data(rig_id)}/points"


def tracks(rig_id: str) -> str:
    """Current 3D tracks of one frame (``TracksMsg``). Tracker -> API and any user subscriber.

    The fusion stage publishes the world view of several rigs here too, under its own id (the
    fusion's ``world_id``, default "world"): one key layout for a rig's tracks and the fused ones.
    """
    return f"{_data(rig_id)}/tracks"


def truth(rig_id: str) -> str:
    """Simulator ground truth of one frame (``TruthMsg``). Camera (simulated) -> evaluation."""
    return f"{_data(rig_id)}/truth"


def analytics(rig_id: str) -> str:
    """Swarm figures of a rig's latest frame (``SwarmAnalyticsMsg``), about once a second.
    Published by the API; consumed by anyone (collision avoidance, dashboards)."""
    return f"{_data(rig_id)}/analytics"


def preview(rig_id: str) -> str:
    """Low-rate preview of the left image: JPEG payload; ``PreviewHeader`` JSON in the attachment
    (frame seq, image size, the scale from full resolution, the detections of that frame).
    Published by detectors every few hundred ms; consumed by the API's dashboard."""
    return f"{_data(rig_id)}/preview"


def rig(rig_id: str) -> str:
    """Queryable served by the camera: the rig's ``StereoRig`` JSON (intrinsics, baseline, pose).

    The camera is the source of truth for its geometry; the triangulator asks it at start-up
    unless it is given a rig file.
    """
    return f"{_data(rig_id)}/rig"


def any_rig(key_of_rig) -> str:
    """The same data key over every rig, e.g. ``any_rig(tracks)`` -> ``swarmtrack/v1/data/*/tracks``."""
    return key_of_rig("__RIG__").replace("__RIG__", "*")


def detector_alive(rig_id: str, worker_id: str) -> str:
    """Liveliness token a detector worker declares while it accepts frames of ``rig_id``."""
    return f"{ROOT}/{VERSION}/health/{_chunk(rig_id, 'rig id')}/detector/{_chunk(worker_id, 'worker id')}"


def detectors_alive(rig_id: str) -> str:
    """Selector of every detector worker's liveliness token for ``rig_id``."""
    return f"{ROOT}/{VERSION}/health/{_chunk(rig_id, 'rig id')}/detector/*"


def stage_alive(rig_id: str, service: str, instance: str) -> str:
    """Liveliness token a triangulator or tracker instance declares once it is subscribed to its
    input for ``rig_id`` (a lossless run starts its camera only when they are there)."""
    return (f"{ROOT}/{VERSION}/health/{_chunk(rig_id, 'rig id')}/stage/{_chunk(service, 'service')}/"
            f"{_chunk(instance, 'instance id')}")


def stages_alive(rig_id: str) -> str:
    """Selector of every ``stage_alive`` token of ``rig_id``."""
    return f"{ROOT}/{VERSION}/health/{_chunk(rig_id, 'rig id')}/stage/*/*"


def stage_alive_any_rig(service: str) -> str:
    """Selector of every rig's ``stage_alive`` tokens of one service (the fusion stage follows
    which rigs have a live triangulator)."""
    return f"{ROOT}/{VERSION}/health/*/stage/{_chunk(service, 'service')}/*"


def rig_of_health_key(key: str) -> str:
    """The rig id of a concrete health-plane key (``swarmtrack/v1/health/<rig>/...``)."""
    parts = str(key).split("/")
    if len(parts) < 5 or parts[:3] != [ROOT, VERSION, "health"] or not _CHUNK.match(parts[3]):
        raise ValueError(f"{key!r} is not a health key")
    return parts[3]


def stats(rig_id: str, service: str, instance: str) -> str:
    """Periodic counters and latency histograms of one service instance (``ServiceStats``).
    Published by every service; consumed by the API's /metrics."""
    return (f"{ROOT}/{VERSION}/health/{_chunk(rig_id, 'rig id')}/stats/{_chunk(service, 'service')}/"
            f"{_chunk(instance, 'instance id')}")


def stats_any() -> str:
    """Selector of every service's stats, over every rig."""
    return f"{ROOT}/{VERSION}/health/*/stats/*/*"


def rig_of_data_key(key: str) -> str:
    """The rig id of a concrete data-plane key (``swarmtrack/v1/data/<rig>/...``)."""
    parts = str(key).split("/")
    if len(parts) < 5 or parts[:3] != [ROOT, VERSION, "data"] or not _CHUNK.match(parts[3]):
        raise ValueError(f"{key!r} is not a data key")
    return parts[3]


def rig_of_frames_key(key: str) -> str:
    """The rig id of a ``frames`` key; checked by building the key again."""
    rig_id, worker_id = rig_of_data_key(key), str(key).rsplit("/", 1)[-1]
    if frames(rig_id, worker_id) != key:
        raise ValueError(f"{key!r} is not a frames key")
    return rig_id


def service_of_stage_key(key: str) -> str:
    """The service ("triangulator", "tracker") of a ``stage_alive`` key."""
    return str(key).rsplit("/", 2)[-2]


def worker_of_detector_key(key: str) -> str:
    """The worker id at the end of a ``detector_alive`` key."""
    return str(key).rsplit("/", 1)[-1]


def recent(key: str) -> str:
    """Queryable beside a cached publisher's ``key`` (``bus.declare_cached_publisher``): each query
    gets the publisher's last samples, one reply each, payload and attachment as published.
    ``key`` may hold wildcards on the querying side (``any_rig(tracks)``); ``?last=N`` asks for the
    newest N only. Consumers: every ``subscribe_decoded(..., history=n)``, right after subscribing
    and, while it hears nothing, for the newest sample (``bus.HistorySubscriber``)."""
    return f"{key}/recent"
