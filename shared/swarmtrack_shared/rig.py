"""Stereo rig description: intrinsics, baseline, image size and the rig's pose in the world.

Conventions (used by every stage):
- World frame: metres, origin at the centre of the observed volume, Z up (right-handed).
- Camera frame (OpenCV): x right, y down, z forward (optical axis), metres.
- The left camera is the rig's reference. Images are rectified: the right camera sits at +baseline
  along the left camera's x axis, with the same intrinsics and orientation, so a point at depth Z
  appears at x_left - x_right = fx * B / Z (the disparity) and on the same image row.
- ``rotation_world_from_left`` and ``position_world_m`` map camera to world:
  p_world = R @ p_cam + t.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from .schemas import Id


class StereoRig(BaseModel):
    """A rectified, calibrated stereo pair and its pose in the world."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rig_id: Id = "rig0"
    width: int = Field(800, gt=0, le=16384)
    height: int = Field(800, gt=0, le=16384)
    fx: float = Field(600.0, gt=0)
    fy: float = Field(600.0, gt=0)
    cx: float = 400.0
    cy: float = 400.0
    baseline_m: float = Field(0.12, gt=0)
    rotation_world_from_left: tuple[tuple[float, float, float], ...] = (
        (1.0, 0.0, 0.0),
        (0.0, 1.0, 0.0),
        (0.0, 0.0, 1.0),
    )
    position_world_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # 1-sigma error of a box centre in pixels; sets the covariance of triangulated points.
    centre_sigma_px: float = Field(0.5, gt=0)

    @field_validator("rotation_world_from_left")
    @classmethod
    def _rotation_is_proper(cls, value: tuple) -> tuple:
        r = np.asarray(value, dtype=float)
        if r.shape != (3, 3):
            raise ValueError("must be a 3x3 matrix")
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise ValueError("must be a proper rotation (orthonormal, det +1)")
        return value

    @model_validator(mode="after")
    def _principal_point_inside(self) -> "StereoRig":
        if not (0 <= self.cx <= self.width and 0 <= self.cy <= self.height):
            raise ValueError("principal point (cx, cy) must lie inside the image")
        return self

    # ---- matrices -------------------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:  # (3, 3)
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def R_world_from_left(self) -> np.ndarray:  # (3, 3)
        return np.asarray(self.rotation_world_from_left, dtype=float)

    @property
    def t_world_from_left(self) -> np.ndarray:  # (3,)
        return np.asarray(self.position_world_m, dtype=float)

    def projection_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """(P_left, P_right), each (3, 4), in the left camera's frame (OpenCV's convention)."""
        p_left = self.K @ np.hstack([np.eye(3), np.zeros((3, 1))])
        p_right = self.K @ np.hstack([np.eye(3), np.array([[-self.baseline_m], [0.0], [0.0]])])
        return p_left, p_right

    # ---- frame changes --------------------------------------------------------------------
    def camera_to_world(self, points_cam: np.ndarray) -> np.ndarray:
        """(N, 3) left-camera points -> (N, 3) world points."""
        return np.asarray(points_cam) @ self.R_world_from_left.T + self.t_world_from_left

    def world_to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 3) left-camera points."""
        return (np.asarray(points_world) - self.t_world_from_left) @ self.R_world_from_left

    def covariance_to_world(self, cov_cam: np.ndarray) -> np.ndarray:
        """(N, 3, 3) covariances in the camera frame -> (N, 3, 3) in the world frame."""
        r = self.R_world_from_left
        return r @ np.asarray(cov_cam) @ r.T

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World points (N, 3) -> (uv_left (N, 2), uv_right (N, 2), depth (N,)) in pixels/metres.

        Points behind the camera get depth <= 0; callers must mask them.
        """
        pc = self.world_to_camera(np.atleast_2d(points_world))
        z = pc[:, 2]
        safe_z = np.where(np.abs(z) < 1e-9, 1e-9, z)
        u_left = self.fx * pc[:, 0] / safe_z + self.cx
        v = self.fy * pc[:, 1] / safe_z + self.cy
        u_right = self.fx * (pc[:, 0] - self.baseline_m) / safe_z + self.cx
        return np.stack([u_left, v], axis=1), np.stack([u_right, v], axis=1), z

    def triangulate(self, uv_left: np.ndarray, u_right: np.ndarray) -> np.ndarray:
        """The paper's eqs. 1-3 on rectified pixels -> points (N, 3) in the left camera frame.

        uv_left (N, 2) left-image pixels, u_right (N,) the partner's column in the right image.
        D = xL - xR, Z = fx B / D, X = (xL - cx) B / D, Y = (yL - cy) fx B / (fy D) (separate
        focal lengths; with fx = fy the paper's form). The project's one implementation: the
        triangulator and the calibration checks both call it. Zero or negative disparities give
        inf / negative Z; callers mask or refuse them.
        """
        uv_left = np.asarray(uv_left, dtype=np.float64).reshape(-1, 2)  # (N, 2)
        u_right = np.asarray(u_right, dtype=np.float64).reshape(-1)  # (N,)
        if uv_left.shape[0] != u_right.shape[0]:
            raise ValueError(f"{uv_left.shape[0]} left points but {u_right.shape[0]} right abscissae")
        disparity = uv_left[:, 0] - u_right  # (N,)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = self.fx * self.baseline_m / disparity  # (N,)
        x = (uv_left[:, 0] - self.cx) * z / self.fx
        y = (uv_left[:, 1] - self.cy) * z / self.fy
        return np.stack([x, y, z], axis=1)

    def depth_sigma(self, depth_m: float | np.ndarray, disparity_sigma_px: float | None = None):
        """Stereo noise floor: sigma_Z = Z^2 / (f B) * sigma_d."""
        sigma_d = disparity_sigma_px if disparity_sigma_px is not None else np.sqrt(2) * self.centre_sigma_px
        return np.asarray(depth_m) ** 2 / (self.fx * self.baseline_m) * sigma_d

    # ---- field of view ----------------------------------------------------------------------
    def field_of_view_deg(self) -> tuple[float, float]:
        """(horizontal, vertical) full angles of the left camera's view, degrees (the principal
        point need not be centred: each side's half-angle on its own)."""
        horizontal = np.arctan2(self.cx, self.fx) + np.arctan2(self.width - self.cx, self.fx)
        vertical = np.arctan2(self.cy, self.fy) + np.arctan2(self.height - self.cy, self.fy)
        return float(np.degrees(horizontal)), float(np.degrees(vertical))

    def view_corners_world(self, depth_m: float = 1.0) -> np.ndarray:
        """(4, 3) world points where the left image's corners (top-left, top-right, bottom-right,
        bottom-left) see at ``depth_m`` along the optical axis: with ``position_world_m``, the
        edges of the view frustum a viewer draws."""
        corners_px = np.array([[0.0, 0.0], [self.width, 0.0], [self.width, self.height], [0.0, self.height]])
        rays = np.column_stack([(corners_px[:, 0] - self.cx) / self.fx, (corners_px[:, 1] - self.cy) / self.fy,
                                np.ones(4)])  # (4, 3) camera frame, depth 1
        return self.camera_to_world(depth_m * rays)

    # ---- construction and files -----------------------------------------------------------
    @classmethod
    def looking_at(
        cls,
        distance_m: float = 3.0,
        azimuth_deg: float = 0.0,
        elevation_deg: float = 0.0,
        target: tuple[float, float, float] = (0.0, 0.0, 0.0),
        **intrinsics,
    ) -> "StereoRig":
        """A rig whose baseline midpoint sits ``distance_m`` from ``target``, looking at it.

        Azimuth turns the rig about the world Z axis (0 deg: the rig stands on -Y looking
        along +Y); elevation raises it above the horizontal (90 deg: looking straight down).
        """
        az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
        target_v = np.asarray(target, dtype=float)
        direction = np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)])
        centre = target_v + distance_m * direction
        rotation = look_at_rotation(centre, target_v)
        baseline = intrinsics.get("baseline_m", cls.model_fields["baseline_m"].default)
        left_position = centre - rotation[:, 0] * baseline / 2.0
        return cls(
            rotation_world_from_left=tuple(tuple(float(x) for x in row) for row in rotation),
            position_world_m=tuple(float(x) for x in left_position),
            **intrinsics,
        )

    @classmethod
    def from_file(cls, path: str | Path) -> "StereoRig":
        """Load a rig from a JSON or YAML file (keys as the fields of this model)."""
        from .settings import load_mapping

        data = load_mapping(path)
        return cls.model_validate(data)

    def to_file(self, path: str | Path) -> None:
        Path(path).write_text(self.model_dump_json(indent=2))


def look_at_rotation(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Rotation world_from_camera (3, 3) of an OpenCV camera at ``eye`` looking at ``target``.

    Columns are the camera's x (right), y (down) and z (forward) axes in world coordinates.
    """
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    up_v = np.asarray(up, dtype=float)
    if abs(float(forward @ up_v)) > 0.999:  # looking straight up or down: pick another "up"
        up_v = np.array([0.0, 1.0, 0.0])
    right = np.cross(forward, up_v)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.stack([right, down, forward], axis=1)
