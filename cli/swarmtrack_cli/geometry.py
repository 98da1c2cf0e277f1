"""What every viewer draws the same way, free of any viewer's SDK: the Foxglove views (``views``),
the Rerun logger and the ROS 2 bridge all take it from here, so none imports another's library.

Covariance ellipsoids, arrow orientations, track trails, rigs' view frustums, the colours and
labels of tracks and boxes by status and object class, the world frame's name, a time stamp's (seconds, nanoseconds) and
a frame's two images as JPEG.
"""

from __future__ import annotations

import collections

import numpy as np

from swarmtrack_shared import schemas

WORLD_FRAME = "world"
SIGMAS = 2.0  # ellipsoid half-axes in standard deviations

# How each object class (schemas.OBJECT_CLASSES) is drawn, in every viewer. Drones look as they did
# before there were classes (so drone-only data draws byte for byte the same); the other classes
# have one muted colour each, whatever a track's status, so the eye goes to the drones first, and
# kept apart from the status colours and the detection blue. The class name rides in their labels,
# and the ROS 2 bridge files their markers under namespaces named after the class (``bird/tracks``).
#
#   class       track colour             box colour   track label   box label
#   drone       STATUS_COLOURS[status]   0, 0.6, 1    #7            0.91
#   bird        0.62, 0.47, 0.78 violet  the same     #7 bird       bird 0.91
#   airplane    0.42, 0.62, 0.60 teal    the same     #7 airplane   airplane 0.91
#   helicopter  0.76, 0.52, 0.40 clay    the same     #7 helicopter helicopter 0.91
STATUS_COLOURS = {"confirmed": (0.1, 0.8, 0.2), "tentative": (1.0, 0.75, 0.0), "lost": (0.6, 0.6, 0.6)}
DETECTION_COLOUR = (0.0, 0.6, 1.0)
CLASS_COLOURS = {"bird": (0.62, 0.47, 0.78), "airplane": (0.42, 0.62, 0.60), "helicopter": (0.76, 0.52, 0.40)}


def is_drone(class_id: int) -> bool:
    return class_id == schemas.DRONE_CLASS


def track_colour(track: schemas.Track) -> tuple[float, float, float]:
    """A drone track's status colour; any other track's class colour."""
    return STATUS_COLOURS[track.status] if is_drone(track.class_id) else CLASS_COLOURS[schemas.class_name(track.class_id)]


def detection_colour(class_id: int) -> tuple[float, float, float]:
    """A drone box's blue; any other box's class colour."""
    return DETECTION_COLOUR if is_drone(class_id) else CLASS_COLOURS[schemas.class_name(class_id)]


def track_label(track: schemas.Track) -> str:
    """``#7`` for a drone (as ever), ``#7 bird`` for any other class."""
    return f"#{track.id}" if is_drone(track.class_id) else f"#{track.id} {schemas.class_name(track.class_id)}"


def detection_label(detection: schemas.Detection) -> str:
    """A drone box's score (``0.91``); any other box's class and score (``bird 0.91``)."""
    score = f"{detection.score:.2f}"
    return score if is_drone(detection.class_id) else f"{schemas.class_name(detection.class_id)} {score}"


def quaternion_from_matrix(r: np.ndarray) -> tuple[float, float, float, float]:
    """Proper rotation (3, 3) -> unit quaternion (x, y, z, w)."""
    r = np.asarray(r, dtype=float)
    trace = np.trace(r)
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = ((r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s)
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = (0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s)
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = ((r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s)
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = ((r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s, (r[1, 0] - r[0, 1]) / s)
    norm = float(np.linalg.norm(q))
    return tuple(float(v) / norm for v in q)  # type: ignore[return-value]


def quaternion_x_to(direction) -> tuple[float, float, float, float]:
    """The rotation (x, y, z, w) that turns +x onto ``direction`` (identity for a zero vector):
    the orientation of an arrow pointing along it."""
    v = np.asarray(direction, dtype=float)
    norm = float(np.linalg.norm(v))
    if norm < 1e-9:
        return (0.0, 0.0, 0.0, 1.0)
    u = v / norm
    axis = np.cross((1.0, 0.0, 0.0), u)
    angle = float(np.arctan2(np.linalg.norm(axis), u[0]))
    axis = axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 1e-9 else np.array((0.0, 0.0, 1.0))
    half = np.sin(angle / 2.0)
    return (float(axis[0] * half), float(axis[1] * half), float(axis[2] * half), float(np.cos(angle / 2.0)))


def ellipsoid(covariance, sigmas: float = SIGMAS) -> tuple[tuple[float, float, float, float], tuple[float, float, float]]:
    """Covariance (3, 3) -> (orientation quaternion xyzw, full axis lengths in metres) of its
    ``sigmas``-sigma ellipsoid (axes along the eigenvectors)."""
    cov = np.asarray(covariance, dtype=float)
    cov = 0.5 * (cov + cov.T)
    values, vectors = np.linalg.eigh(cov)
    if np.linalg.det(vectors) < 0:
        vectors[:, 0] = -vectors[:, 0]
    diameters = 2.0 * sigmas * np.sqrt(np.clip(values, 0.0, None))
    return quaternion_from_matrix(vectors), tuple(float(d) for d in diameters)  # type: ignore[return-value]


class Trails:
    """The last ``length`` positions of every track of each rig; a track gone from a frame's
    message is forgotten (its id is never reused)."""

    def __init__(self, length: int = 50) -> None:
        if length < 1:
            raise ValueError("trail length must be >= 1")
        self.length = length
        self._trails: dict[str, dict[int, collections.deque]] = {}

    def update(self, msg: schemas.TracksMsg) -> tuple[dict[int, list[tuple[float, float, float]]], list[int]]:
        """-> (track id -> its trail, oldest first, ending at this frame's position; ids gone since
        the previous message of the rig)."""
        trails = self._trails.setdefault(msg.rig_id, {})
        present = {t.id for t in msg.tracks}
        gone = sorted(set(trails) - present)
        for track_id in gone:
            del trails[track_id]
        for track in msg.tracks:
            trails.setdefault(track.id, collections.deque(maxlen=self.length)).append(tuple(track.position))
        return {track_id: list(points) for track_id, points in trails.items()}, gone


CAMERA_COLOUR = (0.36, 0.56, 0.78)  # a rig's camera and view frustum (the dashboard's CAMERA_COLOUR)
FRUSTUM_BEYOND_ORIGIN_M = 1.0  # a frustum reaches this far past the world origin (the 2 m cube's half)


def frustum_segments(rig) -> np.ndarray:
    """(8, 2, 3) world line segments of a rig's view (``StereoRig``): the four edges from the left
    camera's centre through its image corners, and the far rectangle, out to just past the world
    origin (where the observed volume is), as the dashboard draws them."""
    centre = rig.t_world_from_left
    depth = float(np.linalg.norm(centre)) + FRUSTUM_BEYOND_ORIGIN_M
    far = rig.view_corners_world(depth)  # (4, 3)
    edges = [(centre, corner) for corner in far]
    rim = [(far[i], far[(i + 1) % 4]) for i in range(4)]
    return np.array(edges + rim)


def seconds_nanoseconds(seconds: float) -> tuple[int, int]:
    """A time in seconds -> (whole seconds, nanoseconds), as the viewers' time stamps hold it
    (negative times clamp to 0)."""
    seconds = max(float(seconds), 0.0)
    sec = int(seconds)
    return sec, min(int(round((seconds - sec) * 1e9)), 999_999_999)


def jpeg(image_bgr: np.ndarray, quality: int) -> bytes:
    import cv2

    ok, data = cv2.imencode(".jpg", image_bgr, [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return data.tobytes()


def frame_jpegs(header: schemas.FrameHeader, left: np.ndarray, right: np.ndarray, payload: bytes | None,
                quality: int) -> tuple[bytes, bytes]:
    """A frame's left and right images as JPEG: a JPEG frame's own bytes (sliced from its
    ``payload``), else each image encoded at ``quality``."""
    if header.encoding == "jpeg" and payload is not None:
        return payload[: header.left_bytes], payload[header.left_bytes:]
    return jpeg(left, quality), jpeg(right, quality)
