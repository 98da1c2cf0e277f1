"""Between the bus's messages and the filter's arrays: PointsMsg in, TracksMsg out (pure, no I/O)."""

from __future__ import annotations

import numpy as np
from swarmtrack_shared import schemas

from .tracker import TrackSnapshot, TrackStatus

STATUS_NAMES = {int(TrackStatus.TENTATIVE): "tentative", int(TrackStatus.CONFIRMED): "confirmed",
                int(TrackStatus.LOST): "lost"}


def measurement_arrays(msg: schemas.PointsMsg) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """PointsMsg -> positions (M, 3), covariances (M, 3, 3), scores (M,), classes (M,)."""
    m = len(msg.points)
    positions = np.array([p.position for p in msg.points], dtype=float).reshape(m, 3)
    covariances = np.array([p.covariance for p in msg.points], dtype=float).reshape(m, 3, 3)
    scores = np.array([p.score for p in msg.points], dtype=float).reshape(m)
    classes = np.array([p.class_id for p in msg.points], dtype=np.int64).reshape(m)
    return positions, covariances, scores, classes


def tracks_message(snap: TrackSnapshot, msg: schemas.PointsMsg, producer: str) -> schemas.TracksMsg:
    """The tracker's state after ``msg`` -> its TracksMsg (a track's box is its matched point's left box).

    Only the snapshot's reported tracks are published: a lost track whose prediction is no
    longer plausible (TrackerConfig.report_lost_max_std_m, report_lost_frames) stays live in
    the tracker, and comes back with its id when it is matched again, but is left out of the
    message, so the API and dashboard never show a prediction that has drifted off its drone.
    """
    return schemas.TracksMsg(**schemas.carried_header(msg, producer), tracks=snapshot_tracks(
        snap, lambda row: msg.points[row].left_box))


def snapshot_tracks(snap: TrackSnapshot, box_of) -> list[schemas.Track]:
    """The snapshot's reported tracks as messages; ``box_of(row)``: the left box of the input row a
    track was matched to this frame (None where the input has no image box, e.g. fused points)."""
    return [
        schemas.Track(
            id=int(snap.ids[i]), status=STATUS_NAMES[int(snap.status[i])], predicted=bool(snap.predicted[i]),
            position=tuple(map(float, snap.positions[i])), velocity=tuple(map(float, snap.velocities[i])),
            covariance=tuple(tuple(map(float, row)) for row in snap.covariances[i]),
            age=int(snap.ages[i]), hits=int(snap.hits[i]), last_seen_s=float(snap.last_seen[i]),
            box_left=box_of(int(snap.det_index[i])) if snap.det_index[i] >= 0 else None,
            class_id=int(snap.class_ids[i]), class_score=min(float(snap.class_scores[i]), 1.0),
        )
        for i in np.flatnonzero(snap.reported)
    ]
