"""Other trackers run on the very frames and detections our tracker got, for a side-by-side score.

Every tracker here takes one recorded frame of triangulated points (``PointsFrame``, built from
the run's PointsMsg: positions, covariances, scores and the left/right boxes) and returns the
ids and 3D positions it reports for that frame (``TrackedFrame``). Wired in only here, never in
the services.

- ``ours``: swarmtrack_tracker.core.Tracker3D with its default TrackerConfig (the service's),
  reporting what the service publishes as live: confirmed and lost (coasting) tracks;
  ``ours-confirmed`` reports the confirmed tracks only (the API's ``status=confirmed``).
- ``norfair``: norfair 2.3.0 on the 3D points, Euclidean distance; its Kalman filter's pixel
  defaults rescaled to metres (below).
- ``motpy``: motpy 0.0.10 on axis-aligned 3D boxes of the drone's size around each point
  (3D IoU matching), constant-velocity model in metres.
- ``stonesoup``, ``stonesoup-jpda``: Stone Soup on the 3D points, each with its own covariance
  as its measurement noise, a 3D constant-velocity Kalman filter and a Mahalanobis gate; GNN or
  JPDA association, each at the setting tuned on a family seed the evaluation never runs (see
  stonesoup_peer.py, which also feeds several rigs' points: ``update_rigs``).
- ``bytetrack``, ``sort``, ``ocsort``: roboflow ``trackers`` 2.6.1 on the left image's boxes, with
  the paper's ByteTrack thresholds where they exist; a tracked box's 3D position is the point
  triangulated from that left box and its matched right box, so these trackers associate in
  the image and report the stereo measurement (they have no 3D state to coast on).

The third-party packages are the optional ``peers`` extra (norfair must be installed with
``--no-deps``: it pins numpy<2 but runs on numpy 2); a peer whose package is missing is left
out by ``available_peers`` with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from swarmtrack_shared import schemas

# Physical scales shared by the peers whose defaults are in pixels.
MEASUREMENT_SIGMA_M = 0.05  # a triangulated point's typical error at 3 m (the rig's depth noise)
ACCEL_STD_MPS2 = 3.0  # the simulated drones' manoeuvres; our TrackerConfig uses the same
LOST_FRAMES = 25  # the paper keeps a lost track 25 frames


@dataclass(frozen=True)
class PointsFrame:
    """One frame's triangulated points. M = number of points."""

    seq: int
    t: float  # capture time, s
    positions: np.ndarray  # (M, 3) world metres
    covariances: np.ndarray  # (M, 3, 3)
    scores: np.ndarray  # (M,)
    left_boxes: np.ndarray  # (M, 4) xyxy pixels
    right_boxes: np.ndarray  # (M, 4)

    @classmethod
    def from_message(cls, msg: schemas.PointsMsg) -> "PointsFrame":
        m = len(msg.points)
        return cls(
            seq=msg.seq, t=msg.capture_time_s,
            positions=np.array([p.position for p in msg.points], float).reshape(m, 3),
            covariances=np.array([p.covariance for p in msg.points], float).reshape(m, 3, 3),
            scores=np.array([p.score for p in msg.points], float).reshape(m),
            left_boxes=np.array([p.left_box for p in msg.points], float).reshape(m, 4),
            right_boxes=np.array([p.right_box for p in msg.points], float).reshape(m, 4),
        )


@dataclass(frozen=True)
class TrackedFrame:
    """What a tracker reports for one frame. K = number of reported tracks."""

    ids: np.ndarray  # (K,) int64, unique
    positions: np.ndarray  # (K, 3) world metres

    @classmethod
    def empty(cls) -> "TrackedFrame":
        return cls(np.zeros(0, np.int64), np.zeros((0, 3)))


class FrameTracker(Protocol):
    name: str

    def update(self, frame: PointsFrame) -> TrackedFrame: ...


def _tracked(ids, positions) -> TrackedFrame:
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    return TrackedFrame(ids, np.asarray(positions, float).reshape(len(ids), 3))


class OursTracker:
    """Our tracker core; reports confirmed tracks and, if asked, lost (coasting) ones too."""

    def __init__(self, config=None, statuses: tuple[str, ...] = ("confirmed", "lost"), name: str = "ours") -> None:
        from swarmtrack_tracker.core import Tracker3D, TrackerConfig, TrackStatus

        unknown = set(statuses) - {"tentative", "confirmed", "lost"}
        if unknown:
            raise ValueError(f"unknown track statuses {sorted(unknown)}")
        self.name = name
        self._tracker = Tracker3D(config or TrackerConfig())
        self._statuses = np.array([int(TrackStatus[s.upper()]) for s in statuses])

    def update(self, frame: PointsFrame) -> TrackedFrame:
        snap = self._tracker.update(frame.t, frame.positions, frame.covariances, frame.scores)
        keep = np.isin(snap.status, self._statuses) & snap.reported  # what the service publishes
        return _tracked(snap.ids[keep], snap.positions[keep])


class NorfairTracker:
    """norfair on 3D points. Its filter runs in units per frame, so variances are in m and m/frame."""

    name = "norfair"

    def __init__(self, fps: float, distance_threshold_m: float = 0.2, score_threshold: float = 0.1) -> None:
        import norfair

        accel_per_frame = ACCEL_STD_MPS2 / fps**2  # m/frame^2
        self._norfair = norfair
        self._tracker = norfair.Tracker(
            distance_function="euclidean", distance_threshold=distance_threshold_m,
            hit_counter_max=LOST_FRAMES, initialization_delay=1, detection_threshold=score_threshold,
            filter_factory=norfair.OptimizedKalmanFilterFactory(
                R=MEASUREMENT_SIGMA_M**2, Q=accel_per_frame**2, pos_variance=MEASUREMENT_SIGMA_M**2,
                vel_variance=(1.0 / fps) ** 2,  # 1 m/s prior, in m/frame
            ),
        )

    def update(self, frame: PointsFrame) -> TrackedFrame:
        detections = [self._norfair.Detection(points=p[None, :], scores=np.array([s]))
                      for p, s in zip(frame.positions, frame.scores)]
        objects = self._tracker.update(detections=detections)
        return _tracked([o.id for o in objects], [o.estimate[0] for o in objects])


class MotpyTracker:
    """motpy on 3D boxes (drone-sized cubes around each point), IoU matching in 3D."""

    name = "motpy"

    def __init__(self, fps: float, drone_size_m: float = 0.3, min_iou: float = 0.1) -> None:
        from motpy import Detection, MultiObjectTracker

        self._detection, self._half = Detection, drone_size_m / 2.0
        model = {"order_pos": 1, "dim_pos": 3, "order_size": 0, "dim_size": 3,
                 "q_var_pos": ACCEL_STD_MPS2**2, "r_var_pos": MEASUREMENT_SIGMA_M**2,
                 "q_var_size": 1e-6, "r_var_size": 1e-4, "p_cov_p0": 1.0}
        self._tracker = MultiObjectTracker(
            dt=1.0 / fps, model_spec=model, matching_fn_kwargs={"min_iou": min_iou},
            tracker_kwargs={"max_staleness": LOST_FRAMES}, active_tracks_kwargs={"min_steps_alive": 2},
        )
        self._ids: dict[str, int] = {}  # motpy's uuid strings -> small ints

    def update(self, frame: PointsFrame) -> TrackedFrame:
        boxes = np.hstack([frame.positions - self._half, frame.positions + self._half])  # (M, 6)
        tracks = self._tracker.step([self._detection(box=b, score=float(s)) for b, s in zip(boxes, frame.scores)])
        ids = [self._ids.setdefault(t.id, len(self._ids) + 1) for t in tracks]
        centres = [(np.asarray(t.box[:3]) + np.asarray(t.box[3:])) / 2.0 for t in tracks]
        return _tracked(ids, centres)


class Ab3dmotTracker:
    """AB3DMOT (Weng et al., IROS 2020: a 3D Kalman filter and Hungarian matching; the
    ``pure-ab-3d-mot`` package) on drone-sized cubes around each point. Its filter steps once a
    frame, so its noises are per frame; matched on the boxes' 3D centre distance (its 3D GIoU of
    two 0.3 m cubes costs a convex hull per pair). The 0.3 m gate was its best HOTA and fewest
    ID switches on the tuning recordings (0.2 m, norfair's, left its crude early velocity
    estimates outside the gate: MOTA 0.67 against 0.76; 0.5 m: 0.79, but HOTA 0.70 against 0.71)."""

    name = "ab3dmot"

    def __init__(self, fps: float, drone_size_m: float = 0.3, gate_m: float = 0.3,
                 score_threshold: float = 0.1) -> None:
        from pure_ab_3d_mot.dist_metrics import MetricKind
        from pure_ab_3d_mot.matching import MatchingAlgorithm
        from pure_ab_3d_mot.tracker import Ab3DMot

        tracker = Ab3DMot()
        tracker.algorithm, tracker.metric, tracker.threshold = MatchingAlgorithm.HUNGARIAN, MetricKind.DIST_3D, -gate_m
        tracker.min_hits, tracker.max_age = 2, LOST_FRAMES
        dt = 1.0 / fps
        tracker.measurement_std_dev = MEASUREMENT_SIGMA_M
        # White acceleration a over one frame, in its per-frame units: 0.5 a dt^2 on the position
        # (m), a dt on the velocity, which is a dt^2 in m/frame.
        tracker.proc_std_dev, tracker.proc_vel_std_dev = 0.5 * ACCEL_STD_MPS2 * dt**2, ACCEL_STD_MPS2 * dt**2
        self._tracker, self._size, self._score_threshold = tracker, drone_size_m, score_threshold

    def update(self, frame: PointsFrame) -> TrackedFrame:
        keep = frame.scores >= self._score_threshold
        points = frame.positions[keep]
        size = np.full((len(points), 3), self._size)
        # KITTI order: h, w, l, x, y, z, heading
        dets = np.hstack([size, points, np.zeros((len(points), 1))]) if len(points) else np.empty((0, 7))
        (result,) = self._tracker.track({"dets": dets, "info": np.zeros((len(points), 1))})
        return _tracked(result[:, 7].astype(np.int64), result[:, 3:6])


class ImageBoxTracker:
    """A roboflow ``trackers`` tracker on the left boxes; positions are the tracked boxes' points."""

    def __init__(self, name: str, make: Callable[[], object]) -> None:
        import supervision as sv

        self.name, self._sv, self._tracker = name, sv, make()

    def update(self, frame: PointsFrame) -> TrackedFrame:
        if len(frame.scores) == 0:
            detections = self._sv.Detections.empty()
        else:
            detections = self._sv.Detections(xyxy=frame.left_boxes.astype(np.float32),
                                             confidence=frame.scores.astype(np.float32),
                                             data={"point": np.arange(len(frame.scores))})
        result = self._tracker.update(detections)
        if len(result) == 0:
            return TrackedFrame.empty()
        tracked = result.tracker_id >= 0  # -1: a detection no confirmed track took
        rows = np.asarray(result.data["point"])[tracked]
        return _tracked(result.tracker_id[tracked], frame.positions[rows])


def _bytetrack(fps: float):
    from trackers import ByteTrackTracker

    # The paper's ByteTrack settings: high 0.6, new track 0.7, IoU 0.2, lost kept 25 frames.
    return ByteTrackTracker(lost_track_buffer=LOST_FRAMES, frame_rate=fps, track_activation_threshold=0.7,
                            high_conf_det_threshold=0.6, minimum_iou_threshold=0.2)


def _sort(fps: float):
    from trackers import SORTTracker

    return SORTTracker(lost_track_buffer=LOST_FRAMES, frame_rate=fps)


def _ocsort(fps: float):
    from trackers import OCSORTTracker

    return OCSORTTracker(lost_track_buffer=LOST_FRAMES, frame_rate=fps)


PEER_NAMES = ("ours", "ours-confirmed", "norfair", "motpy", "ab3dmot", "stonesoup", "stonesoup-jpda", "bytetrack",
              "sort", "ocsort")


def make_tracker(name: str, fps: float, drone_size_m: float = 0.3) -> FrameTracker:
    """A fresh tracker by name (see PEER_NAMES); ImportError if its package is missing."""
    if name == "ours":
        return OursTracker()
    if name == "ours-confirmed":
        return OursTracker(statuses=("confirmed",), name=name)
    if name == "norfair":
        return NorfairTracker(fps)
    if name == "motpy":
        return MotpyTracker(fps, drone_size_m)
    if name == "ab3dmot":
        return Ab3dmotTracker(fps, drone_size_m)
    if name in ("stonesoup", "stonesoup-jpda"):
        from .stonesoup_peer import JPDA_CONFIG, StoneSoupConfig, StoneSoupTracker

        return StoneSoupTracker(fps, StoneSoupConfig() if name == "stonesoup" else JPDA_CONFIG, name=name)
    makers = {"bytetrack": _bytetrack, "sort": _sort, "ocsort": _ocsort}
    if name not in makers:
        raise ValueError(f"unknown tracker {name!r}; known: {', '.join(PEER_NAMES)}")
    return ImageBoxTracker(name, lambda: makers[name](fps))


def available_peers(names=PEER_NAMES) -> tuple[list[str], dict[str, str]]:
    """(names that can be built here, {name: why not} for the others)."""
    ok, missing = [], {}
    for name in names:
        try:
            make_tracker(name, 25.0)
            ok.append(name)
        except ImportError as exc:
            missing[name] = f"not installed ({exc.name or exc})"
    return ok, missing
