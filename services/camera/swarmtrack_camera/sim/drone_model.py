"""3D quadcopter geometry (an X-frame: body, 4 arms, 4 motors, 4 legs, 4 rotor discs) and attitude.

The model is built for a drone 1 unit from rotor tip to rotor tip and scaled per drone. Body frame:
x forward, y left, z up (right-handed), origin at the body centre. Every solid part is a convex
polyhedron made of quads, so its front-facing quads never overlap each other in an image: the
renderer only has to order parts, not faces (painter's algorithm per part).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Materials of the solid parts (indices into a drone's colour table); rotors are drawn separately.
BODY, ARM, MOTOR, LEG = range(4)
N_MATERIALS = 4

# Proportions for a unit tip-to-tip size (a 0.3 m drone: 6 cm rotor radius, 9.6 x 6.6 x 3.6 cm body).
ROTOR_RADIUS = 0.19
MOTOR_DISTANCE = 0.5 - ROTOR_RADIUS  # rotor tips then lie 0.5 from the centre along the diagonals
BODY_HALF = (0.16, 0.11, 0.06)
ARM_HALF_WIDTH, ARM_HALF_HEIGHT = 0.026, 0.02
MOTOR_HALF = (0.045, 0.045, 0.05)
MOTOR_Z = 0.02
ROTOR_Z = MOTOR_Z + MOTOR_HALF[2] + 0.012
ROTOR_SEGMENTS = 16
ARM_ANGLES_DEG = (45.0, 135.0, 225.0, 315.0)

# Box corners indexed by (sx > 0) * 4 + (sy > 0) * 2 + (sz > 0); faces as boundary cycles.
_BOX_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
_BOX_FACES = (  # (vertex cycle, outward normal in the box frame)
    ((4, 6, 7, 5), (1, 0, 0)),
    ((0, 1, 3, 2), (-1, 0, 0)),
    ((2, 3, 7, 6), (0, 1, 0)),
    ((0, 4, 5, 1), (0, -1, 0)),
    ((1, 5, 7, 3), (0, 0, 1)),
    ((0, 2, 6, 4), (0, 0, -1)),
)


@dataclass(frozen=True)
class QuadcopterModel:
    """Unit-size quadcopter mesh; arrays are read-only by convention."""

    vertices: np.ndarray  # (V, 3) body frame
    quads: np.ndarray  # (F, 4) vertex indices, boundary order
    quad_normals: np.ndarray  # (F, 3) unit outward normals, body frame
    quad_centres: np.ndarray  # (F, 3)
    quad_two_sided: np.ndarray  # (F,) bool: thin plates seen from both sides
    quad_part: np.ndarray  # (F,) index of the convex part the quad belongs to
    part_centres: np.ndarray  # (P, 3)
    part_material: np.ndarray  # (P,) BODY/ARM/MOTOR/LEG
    discs: np.ndarray  # (4, ROTOR_SEGMENTS) vertex indices of the rotor disc polygons

    @property
    def quad_material(self) -> np.ndarray:  # (F,)
        return self.part_material[self.quad_part]


def _rotation_z(angle_rad: float) -> np.ndarray:  # (3, 3)
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def build_quadcopter(legs: bool = True) -> QuadcopterModel:
    vertices: list[np.ndarray] = []
    quads: list[tuple[int, ...]] = []
    normals: list[np.ndarray] = []
    two_sided: list[bool] = []
    quad_part: list[int] = []
    part_material: list[int] = []
    part_vertex_ranges: list[tuple[int, int]] = []

    def add_box(centre, half, yaw_rad: float, material: int, skip_faces: tuple[int, ...] = ()) -> None:
        rotation = _rotation_z(yaw_rad)
        base = len(vertices)
        corners = np.asarray(centre) + (_BOX_SIGNS * np.asarray(half)) @ rotation.T  # (8, 3)
        vertices.extend(corners)
        part = len(part_material)
        for face_index, (cycle, normal) in enumerate(_BOX_FACES):
            if face_index in skip_faces:
                continue
            quads.append(tuple(base + i for i in cycle))
            normals.append(rotation @ np.asarray(normal, dtype=float))
            two_sided.append(False)
            quad_part.append(part)
        part_material.append(material)
        part_vertex_ranges.append((base, len(vertices)))

    add_box((0.0, 0.0, 0.0), BODY_HALF, 0.0, BODY)
    # Arms run from just inside the body to just inside the motor; their end caps are hidden.
    arm_start = BODY_HALF[1] * np.sqrt(2.0) - 0.02
    arm_end = MOTOR_DISTANCE - MOTOR_HALF[0] + 0.01
    for angle in np.radians(ARM_ANGLES_DEG):
        mid = (arm_start + arm_end) / 2.0
        centre = (mid * np.cos(angle), mid * np.sin(angle), 0.0)
        add_box(centre, ((arm_end - arm_start) / 2.0, ARM_HALF_WIDTH, ARM_HALF_HEIGHT), angle, ARM, skip_faces=(0, 1))
    for angle in np.radians(ARM_ANGLES_DEG):
        centre = (MOTOR_DISTANCE * np.cos(angle), MOTOR_DISTANCE * np.sin(angle), MOTOR_Z)
        add_box(centre, MOTOR_HALF, angle, MOTOR)
    if legs:
        # Slanted plates from the body's bottom corners down and out, facing outward.
        for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
            top = np.array([0.1 * sx, 0.07 * sy, -BODY_HALF[2]])
            foot = np.array([0.14 * sx, 0.11 * sy, -0.19])
            tangent = np.array([-sy, sx, 0.0]) / np.sqrt(2.0) * 0.014
            base = len(vertices)
            vertices.extend([top - tangent, top + tangent, foot + tangent, foot - tangent])
            normal = np.cross(foot - top, tangent)
            quads.append((base, base + 1, base + 2, base + 3))
            normals.append(normal / np.linalg.norm(normal))
            two_sided.append(True)
            quad_part.append(len(part_material))
            part_material.append(LEG)
            part_vertex_ranges.append((base, len(vertices)))

    discs = []
    ring = np.linspace(0.0, 2.0 * np.pi, ROTOR_SEGMENTS, endpoint=False)
    for angle in np.radians(ARM_ANGLES_DEG):
        hub = np.array([MOTOR_DISTANCE * np.cos(angle), MOTOR_DISTANCE * np.sin(angle), ROTOR_Z])
        base = len(vertices)
        vertices.extend(hub + ROTOR_RADIUS * np.stack([np.cos(ring), np.sin(ring), np.zeros_like(ring)], axis=1))
        discs.append(np.arange(base, base + ROTOR_SEGMENTS))

    vertex_array = np.asarray(vertices, dtype=float)
    quad_array = np.asarray(quads, dtype=np.int64)
    return QuadcopterModel(
        vertices=vertex_array,
        quads=quad_array,
        quad_normals=np.asarray(normals, dtype=float),
        quad_centres=vertex_array[quad_array].mean(axis=1),
        quad_two_sided=np.asarray(two_sided, dtype=bool),
        quad_part=np.asarray(quad_part, dtype=np.int64),
        part_centres=np.array([vertex_array[a:b].mean(axis=0) for a, b in part_vertex_ranges]),
        part_material=np.asarray(part_material, dtype=np.int64),
        discs=np.asarray(discs, dtype=np.int64),
    )


def attitude_rotations(yaw_rad: np.ndarray, thrust_dir: np.ndarray) -> np.ndarray:
    """World-from-body rotations (N, 3, 3): yaw about Z, then tilt Z onto the thrust direction.

    ``yaw_rad`` (N,), ``thrust_dir`` (N, 3) unit vectors with a positive Z component.
    """
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    n = len(yaw_rad)
    r_yaw = np.zeros((n, 3, 3))
    r_yaw[:, 0, 0], r_yaw[:, 0, 1], r_yaw[:, 1, 0], r_yaw[:, 1, 1], r_yaw[:, 2, 2] = c, -s, s, c, 1.0
    # Rodrigues about axis z x t (unnormalised: |axis| = sin(tilt)); K^2 (1 - cos) / sin^2 keeps
    # the formula finite for level drones.
    axis = np.stack([-thrust_dir[:, 1], thrust_dir[:, 0], np.zeros(n)], axis=1)  # (N, 3)
    cos_tilt = thrust_dir[:, 2]
    skew = np.zeros((n, 3, 3))
    skew[:, 0, 1], skew[:, 0, 2] = -axis[:, 2], axis[:, 1]
    skew[:, 1, 0], skew[:, 1, 2] = axis[:, 2], -axis[:, 0]
    skew[:, 2, 0], skew[:, 2, 1] = -axis[:, 1], axis[:, 0]
    factor = 1.0 / (1.0 + cos_tilt)  # (1 - cos) / sin^2
    r_tilt = np.eye(3) + skew + (skew @ skew) * factor[:, None, None]
    return r_tilt @ r_yaw
