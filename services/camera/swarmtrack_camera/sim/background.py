"""Static backgrounds, rendered once per view from each camera's own rays (so finite-depth scenery,
the ground and buildings, has the right stereo disparity; sky and clouds are effectively at
infinity).

- sky: a gradient from ``sky_horizon_bgr`` at the horizon to ``sky_zenith_bgr`` straight up or
  down, as if filmed from the air.
- clouds: that sky with soft fractal clouds on a high (and a low) cloud deck, fading at grazing
  angles where they would alias.
- ground: clouds above and a textured ground plane at ``ground_z_m`` below, hazing with distance.
- buildings: the ground with a ring of shaded box buildings (with windows) around the volume.
"""

from __future__ import annotations

import cv2
import numpy as np
from swarmtrack_shared.rig import StereoRig

from .scenario import BackgroundConfig

SUN_DIRECTION = np.array([0.35, -0.55, 0.76]) / np.linalg.norm([0.35, -0.55, 0.76])  # world, toward the sun
TEXTURE_SIZE = 256
CLOUD_DECK_M = 400.0  # height of the cloud decks above/below the camera
CLOUD_TILE_M = 1600.0  # world size of one cloud texture tile
GROUND_COARSE_TILE_M, GROUND_FINE_TILE_M = 60.0, 4.0
GROUND_FOG_M = 150.0
FINE_TEXTURE_FADE_M = 12.0


def fractal_noise(rng: np.random.Generator, size: int = TEXTURE_SIZE, beta: float = 3.0) -> np.ndarray:
    """(size, size) float32 tileable 1/f^beta noise, zero mean and unit std (FFT filtering wraps)."""
    spectrum = np.fft.fft2(rng.standard_normal((size, size)))
    freq = np.fft.fftfreq(size)
    radius = np.hypot(freq[:, None], freq[None, :])
    radius[0, 0] = np.inf  # drop the mean
    field = np.real(np.fft.ifft2(spectrum / radius ** (beta / 2.0)))
    return ((field - field.mean()) / field.std()).astype(np.float32)


def _smoothstep(edge0: float, edge1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _sample(texture: np.ndarray, coords_x: np.ndarray, coords_y: np.ndarray) -> np.ndarray:
    """Bilinear, wrapping lookup of a (S, S) texture at texel coordinates (H, W)."""
    size = texture.shape[0]
    return cv2.remap(texture, np.mod(coords_x, size).astype(np.float32), np.mod(coords_y, size).astype(np.float32),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


def view_rays(rig: StereoRig) -> np.ndarray:
    """(H, W, 3) unit world directions through every pixel centre (same for both views)."""
    u = (np.arange(rig.width) - rig.cx) / rig.fx
    v = (np.arange(rig.height) - rig.cy) / rig.fy
    cam = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((1, 1))), axis=2)  # (H, W, 3)
    world = cam @ rig.R_world_from_left.T
    return world / np.linalg.norm(world, axis=2, keepdims=True)


def camera_centres(rig: StereoRig) -> tuple[np.ndarray, np.ndarray]:
    """World positions of the left and right camera centres."""
    left = rig.t_world_from_left
    return left, left + rig.R_world_from_left[:, 0] * rig.baseline_m


class _Textures:
    def __init__(self, rng: np.random.Generator):
        self.cloud = fractal_noise(rng, beta=3.2)
        self.cloud_detail = fractal_noise(rng, beta=2.8)
        self.ground_coarse = fractal_noise(rng, beta=3.0)
        self.ground_fine = fractal_noise(rng, beta=1.6)


def _sky(config: BackgroundConfig, rays: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 gradient by |elevation|."""
    elevation = np.arcsin(np.clip(np.abs(rays[..., 2]), 0.0, 1.0))
    t = np.sqrt(elevation / (np.pi / 2.0))[..., None]
    horizon = np.asarray(config.sky_horizon_bgr, np.float32)
    zenith = np.asarray(config.sky_zenith_bgr, np.float32)
    return (horizon + (zenith - horizon) * t).astype(np.float32)


def _add_clouds(config: BackgroundConfig, image: np.ndarray, rays: np.ndarray, centre: np.ndarray,
                textures: _Textures, include_lower_deck: bool) -> None:
    dz = rays[..., 2]
    upward = dz > 0
    deck = np.where(upward, CLOUD_DECK_M, -CLOUD_DECK_M)
    distance = deck / np.where(np.abs(dz) < 1e-3, np.copysign(1e-3, dz), dz)  # (H, W) along the ray
    scale = TEXTURE_SIZE / CLOUD_TILE_M
    # The lower deck reads the texture shifted so the two decks do not mirror each other.
    shift = np.where(upward, 0.0, 0.37 * TEXTURE_SIZE)
    tx = (centre[0] + distance * rays[..., 0]) * scale + shift
    ty = (centre[1] + distance * rays[..., 1]) * scale + shift
    field = _sample(textures.cloud, tx, ty)
    detail = _sample(textures.cloud_detail, tx * 3.0, ty * 3.0)
    threshold = float(np.quantile(textures.cloud, 1.0 - config.cloud_cover)) if config.cloud_cover > 0 else np.inf
    density = _smoothstep(threshold - 0.3, threshold + 0.9, field + 0.2 * detail)
    density *= _smoothstep(0.03, 0.25, np.abs(dz))  # grazing rays: fade instead of aliasing
    if not include_lower_deck:
        density *= upward
    cloud = np.asarray(config.cloud_bgr, np.float32) * (0.88 + 0.06 * np.clip(detail, -2, 2))[..., None]
    image += (cloud - image) * density[..., None]


def _add_ground(config: BackgroundConfig, image: np.ndarray, rays: np.ndarray, centre: np.ndarray,
                textures: _Textures) -> None:
    height = config.ground_z_m - centre[2]  # negative: the camera is above the ground
    dz = rays[..., 2]
    hits = dz < -1e-4
    distance = np.where(hits, height / np.where(hits, dz, -1.0), 0.0)  # (H, W), metres along the ray
    gx = centre[0] + distance * rays[..., 0]
    gy = centre[1] + distance * rays[..., 1]
    coarse_scale, fine_scale = TEXTURE_SIZE / GROUND_COARSE_TILE_M, TEXTURE_SIZE / GROUND_FINE_TILE_M
    coarse = np.clip(_sample(textures.ground_coarse, gx * coarse_scale, gy * coarse_scale), -2.5, 2.5)
    fine = np.clip(_sample(textures.ground_fine, gx * fine_scale, gy * fine_scale), -2.5, 2.5)
    # Fine grain fades out with distance, where it would only alias.
    brightness = 1.0 + 0.22 * coarse + 0.1 * fine * np.exp(-distance / FINE_TEXTURE_FADE_M)
    ground = np.asarray(config.ground_bgr, np.float32) * brightness[..., None]
    fog = (1.0 - np.exp(-distance / GROUND_FOG_M))[..., None]
    ground = ground + (np.asarray(config.sky_horizon_bgr, np.float32) - ground) * fog
    image[hits] = ground[hits]


def _building_boxes(config: BackgroundConfig, volume_centre: np.ndarray, rng: np.random.Generator):
    """List of (corners (8, 3), face colour (3,)) boxes standing on the ground around the volume."""
    palette = np.array([[150, 155, 160], [120, 130, 140], [165, 175, 185], [105, 110, 118], [140, 150, 170]], float)
    boxes = []
    for _ in range(config.n_buildings):
        azimuth = rng.uniform(0.0, 2.0 * np.pi)
        distance = rng.uniform(*config.building_distance_m)
        half_w, half_d = rng.uniform(4.0, 10.0, 2)
        height = rng.uniform(6.0, 40.0)
        yaw = rng.uniform(0.0, np.pi)
        centre = volume_centre[:2] + distance * np.array([np.cos(azimuth), np.sin(azimuth)])
        c, s = np.cos(yaw), np.sin(yaw)
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (0, 1)], float)
        local = signs * np.array([half_w, half_d, height])
        corners = np.stack([centre[0] + c * local[:, 0] - s * local[:, 1],
                            centre[1] + s * local[:, 0] + c * local[:, 1],
                            config.ground_z_m + local[:, 2]], axis=1)
        colour = palette[rng.integers(len(palette))] + rng.uniform(-12, 12, 3)
        boxes.append((corners, colour, rng.uniform(0.0, 1.0, 4096)))
    return boxes


# Box faces for corners indexed (sx > 0) * 4 + (sy > 0) * 2 + (top), no floor. Sides run
# (bottom, top, top, bottom) so that cross(q1 - q0, q3 - q0) points outward, as for the roof.
_BUILDING_FACES = ((6, 7, 5, 4), (0, 1, 3, 2), (2, 3, 7, 6), (4, 5, 1, 0), (1, 5, 7, 3))
FLOOR_HEIGHT_M, WINDOW_SPACING_M = 3.3, 3.0
WINDOW_WIDTH_M, WINDOW_HEIGHT_M = 1.5, 1.7


def _draw_buildings(image: np.ndarray, boxes, rig: StereoRig, camera: np.ndarray, haze_bgr: np.ndarray) -> None:
    """Painter's algorithm (far to near) on the uint8 image; front faces of one box never overlap."""
    rotation = rig.R_world_from_left
    shift = 4

    def project(points: np.ndarray):  # (M, 3) world -> (M, 2) fixed-point pixels, or None if behind
        cam = (points - camera) @ rotation
        if cam[:, 2].min() < 1.0:
            return None
        uv = np.stack([rig.fx * cam[:, 0] / cam[:, 2] + rig.cx, rig.fy * cam[:, 1] / cam[:, 2] + rig.cy], axis=1)
        return np.round(uv * (1 << shift)).astype(np.int32)

    order = sorted(boxes, key=lambda box: -np.linalg.norm(box[0].mean(axis=0) - camera))
    for corners, colour, window_random in order:
        distance = np.linalg.norm(corners.mean(axis=0) - camera)
        fog = 1.0 - np.exp(-distance / 250.0)
        for face in _BUILDING_FACES:
            quad = corners[list(face)]
            normal = np.cross(quad[1] - quad[0], quad[3] - quad[0])
            normal /= np.linalg.norm(normal)
            if normal @ (quad.mean(axis=0) - camera) >= 0:
                continue
            shade = 0.62 + 0.38 * max(0.0, float(normal @ SUN_DIRECTION))
            pts = project(quad)
            if pts is None:
                continue
            face_colour = colour * shade * (1 - fog) + haze_bgr * fog
            cv2.fillConvexPoly(image, pts, face_colour.tolist(), cv2.LINE_AA, shift)
            if abs(normal[2]) > 0.5:
                continue  # roofs have no windows
            # Windows: a grid on the facade; quad[0] is a bottom corner, quad[1] the top above it.
            along = quad[3] - quad[0]
            width = np.linalg.norm(along)
            along /= width
            facade_height = quad[1][2] - quad[0][2]
            columns = int(width // WINDOW_SPACING_M)
            rows = int((facade_height - 1.0) // FLOOR_HEIGHT_M)
            margin = (width - columns * WINDOW_SPACING_M) / 2.0
            for row in range(rows):
                for column in range(columns):
                    lower_left = (quad[0] + along * (margin + column * WINDOW_SPACING_M + 0.75)
                                  + np.array([0.0, 0.0, 1.0 + row * FLOOR_HEIGHT_M]))
                    window = np.array([lower_left, lower_left + [0, 0, WINDOW_HEIGHT_M],
                                       lower_left + [0, 0, WINDOW_HEIGHT_M] + along * WINDOW_WIDTH_M,
                                       lower_left + along * WINDOW_WIDTH_M])
                    window_pts = project(window)
                    if window_pts is None:
                        continue
                    glow = window_random[(row * 64 + column) % len(window_random)]
                    glass = np.array([95.0, 82.0, 70.0]) + 70.0 * glow**3  # mostly dark, some sky glare
                    glass = glass * (1 - fog) + haze_bgr * fog
                    cv2.fillConvexPoly(image, window_pts, glass.tolist(), cv2.LINE_AA, shift)


def render_backgrounds(config: BackgroundConfig, rig: StereoRig, volume_centre: np.ndarray,
                       rng: np.random.Generator, gain: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) (H, W, 3) uint8 BGR backgrounds, brightness scaled by ``gain``."""
    textures = _Textures(rng)
    buildings = _building_boxes(config, volume_centre, rng) if config.type == "buildings" else []
    rays = view_rays(rig)
    images = []
    for centre in camera_centres(rig):
        image = _sky(config, rays)
        if config.type != "sky":
            _add_clouds(config, image, rays, centre, textures, include_lower_deck=not config.has_ground)
        if config.has_ground:
            _add_ground(config, image, rays, centre, textures)
        image_u8 = np.clip(image, 0, 255).astype(np.uint8)
        if buildings:
            _draw_buildings(image_u8, buildings, rig, centre, np.asarray(config.sky_horizon_bgr, float))
        if gain != 1.0:
            image_u8 = cv2.convertScaleAbs(image_u8, alpha=gain)
        images.append(image_u8)
    return images[0], images[1]
