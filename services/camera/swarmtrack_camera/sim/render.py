"""Per-frame drone rendering with ground truth, and pooled sensor noise.

Each drone is rendered on its own into a small BGRA patch (premultiplied alpha, anti-aliased,
sub-pixel vertices), then the patches are composited far to near onto the view (painter's
algorithm per drone; inside a drone, per convex part). Ground truth comes from the same pass:

- box: min/max of the drone's projected vertices (``StereoRig.project``, so exactly the rig's
  camera model), clipped to the pixel area [-0.5, W-0.5] x [-0.5, H-0.5] (pixel centres are at
  integer coordinates, as in OpenCV and ``StereoRig.project``); NaN when no part is in the image.
- visible fraction: the patch's silhouette (alpha >= SILHOUETTE_ALPHA) is the drone's unoccluded
  area, off-image parts included; while compositing, each drone writes its id into a label image
  over its silhouette, nearer drones overwriting farther ones; visible = the drone's pixels left
  in the label image / its silhouette area. So the border and nearer drones both hide.
"""

from __future__ import annotations

import cv2
import numpy as np
from swarmtrack_shared.rig import StereoRig

from .background import SUN_DIRECTION, camera_centres
from .drone_model import QuadcopterModel

SUBPIXEL_SHIFT = 4  # fixed-point vertex coordinates, 1/16 px
SILHOUETTE_ALPHA = 64  # pixels at least a quarter covered count as silhouette
NEAR_PLANE_M = 0.05
AMBIENT, DIFFUSE = 0.55, 0.6


class NoisePool:
    """Gaussian sensor noise read from a precomputed pool at a random offset per image.

    Each pixel's noise is then independent from frame to frame (different offsets read different
    pool entries) at the cost of two saturating uint8 operations instead of drawing fresh normals
    each frame.
    """

    SPARE = 1 << 18  # number of distinct offsets

    def __init__(self, shape: tuple[int, int, int], sigma: float, rng: np.random.Generator):
        self.shape = shape
        self._size = int(np.prod(shape))
        values = np.clip(np.round(rng.normal(0.0, sigma, self._size + self.SPARE)), -127, 127)
        # The noise as its positive and negative parts, each uint8: a pixel's value has only one,
        # so adding one and subtracting the other, each saturating, is the saturating add of the
        # signed value, and OpenCV's uint8 add and subtract are several times faster than its
        # add of an int8 array into a uint8 one (1.9 ms an HD image here).
        self._raise = np.clip(values, 0, None).astype(np.uint8)
        self._lower = np.clip(-values, 0, None).astype(np.uint8)

    def add_to(self, image: np.ndarray, rng: np.random.Generator) -> None:
        """Add noise to a (H, W, 3) uint8 image in place, saturating at 0 and 255."""
        offset = int(rng.integers(0, self.SPARE + 1))
        cv2.add(image, self._raise[offset:offset + self._size].reshape(self.shape), dst=image)
        cv2.subtract(image, self._lower[offset:offset + self._size].reshape(self.shape), dst=image)


class DroneRenderer:
    """Draws N quadcopters into a stereo pair and measures their boxes and visibility."""

    def __init__(self, rig: StereoRig, model: QuadcopterModel, scales_m: np.ndarray, material_bgr: np.ndarray,
                 rotor_bgr: np.ndarray, rotor_opacity: float, gain: float = 1.0):
        """``scales_m`` (N,) tip-to-tip sizes; ``material_bgr`` (N, N_MATERIALS, 3); ``rotor_bgr`` (N, 3)."""
        self.rig = rig
        self.model = model
        self.scales_m = np.asarray(scales_m, dtype=float)
        n = len(self.scales_m)
        if n > 255:
            raise ValueError("at most 255 drones fit the uint8 label image")
        self._face_base_bgr = np.asarray(material_bgr, float)[:, model.quad_material] * gain  # (N, F, 3)
        # Premultiplied rotor colour: the disc covers ``rotor_opacity`` of what lies behind it.
        rotor = np.clip(np.asarray(rotor_bgr, float) * gain, 0, 255) * rotor_opacity
        self._rotor_bgra = [tuple(rotor[i]) + (255.0 * rotor_opacity,) for i in range(n)]
        self._draw_rotors = rotor_opacity > 0
        self._labels = [np.zeros((rig.height, rig.width), np.uint8) for _ in range(2)]
        self._cameras = camera_centres(rig)

    def _face_colours(self, normals_world: np.ndarray) -> np.ndarray:
        """Lambert-shaded opaque BGRA colours (N, F, 4)."""
        lambert = normals_world @ SUN_DIRECTION  # (N, F)
        lambert = np.where(self.model.quad_two_sided, np.abs(lambert), np.clip(lambert, 0.0, None))
        bgr = np.clip(self._face_base_bgr * (AMBIENT + DIFFUSE * lambert)[..., None], 0, 255)
        bgra = np.concatenate([np.round(bgr), np.full(bgr.shape[:2] + (1,), 255.0)], axis=2)
        return bgra

    def render(self, images: tuple[np.ndarray, np.ndarray], positions: np.ndarray, rotations: np.ndarray):
        """Draw into (left, right) uint8 images in place.

        positions (N, 3) world, rotations (N, 3, 3) world-from-body.
        Returns ((boxes_left (N, 4), visible_left (N,)), (boxes_right, visible_right)).
        """
        model, n = self.model, len(positions)
        scaled = rotations * self.scales_m[:, None, None]  # (N, 3, 3)
        world_vertices = positions[:, None, :] + np.einsum("nij,vj->nvi", scaled, model.vertices)  # (N, V, 3)
        uv_left, uv_right, depth = self.rig.project(world_vertices.reshape(-1, 3))
        depth = depth.reshape(n, -1)
        normals = np.einsum("nij,fj->nfi", rotations, model.quad_normals)  # (N, F, 3)
        face_centres = positions[:, None, :] + np.einsum("nij,fj->nfi", scaled, model.quad_centres)  # (N, F, 3)
        part_centres = positions[:, None, :] + np.einsum("nij,pj->npi", scaled, model.part_centres)  # (N, P, 3)
        colours = self._face_colours(normals)
        results = []
        for uv, camera, image, label in zip((uv_left, uv_right), self._cameras, images, self._labels):
            results.append(self._render_view(image, label, uv.reshape(n, -1, 2), depth, camera, positions,
                                             normals, face_centres, part_centres, colours))
        return tuple(results)

    def _render_view(self, image, label, uv, depth, camera, positions, normals, face_centres, part_centres, colours):
        model, rig, n = self.model, self.rig, len(positions)
        # Per coordinate: numpy reduces a trailing axis of 2 an order of magnitude slower.
        low = np.stack([uv[:, :, 0].min(axis=1), uv[:, :, 1].min(axis=1)], axis=1)  # (N, 2)
        high = np.stack([uv[:, :, 0].max(axis=1), uv[:, :, 1].max(axis=1)], axis=1)
        boxes = np.concatenate([low, high], axis=1)
        boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], -0.5, rig.width - 0.5)
        boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], -0.5, rig.height - 0.5)
        in_view = (depth.min(axis=1) > NEAR_PLANE_M) & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        boxes[~in_view] = np.nan

        front = ((face_centres - camera) * normals).sum(axis=2) < 0  # (N, F)
        front |= model.quad_two_sided
        # Parts are convex, so ordering faces by their part's distance is enough (far first).
        face_key = np.linalg.norm(part_centres - camera, axis=2)[:, model.quad_part]  # (N, F)
        face_order = np.argsort(-face_key, axis=1, kind="stable")
        front_in_order = np.take_along_axis(front, face_order, axis=1)

        # The drones to draw, far first (painter's algorithm), and everything the drawing loop
        # reads for all of them at once: beside OpenCV's drawing, Python's per-drone work is most
        # of what the loop costs. Each patch has a pixel of margin for anti-aliasing; a drone's
        # vertices are in fixed point relative to its patch.
        order = np.argsort(-np.linalg.norm(positions - camera, axis=1))
        drawn = order[in_view[order]]  # (D,)
        origins = np.floor(low[drawn]).astype(np.int64) - 1  # (D, 2)
        ends = np.ceil(high[drawn]).astype(np.int64) + 2
        points = np.round((uv[drawn] - origins[:, None, :]) * (1 << SUBPIXEL_SHIFT)).astype(np.int32)  # (D, V, 2)
        # Every drawn drone's front faces in their order, one drone after the other; contiguous,
        # as cv2 wants them (fancy indexing may lay the result's axes out otherwise).
        drawn_front = front_in_order[drawn]  # (D, F)
        faces_per_drone = drawn_front.sum(axis=1)
        faces = face_order[drawn][drawn_front]
        face_drone = np.repeat(np.arange(len(drawn)), faces_per_drone)
        face_points = np.ascontiguousarray(points[face_drone[:, None], model.quads[faces]])  # (faces, 4, 2)
        face_colours = colours[drawn[face_drone], faces].tolist()
        bounds = np.concatenate([[0], np.cumsum(faces_per_drone)]).tolist()
        disc_points = np.ascontiguousarray(points[:, model.discs])  # (D, discs, segments, 2)
        origins, ends = origins.tolist(), ends.tolist()

        fill, line_aa = cv2.fillConvexPoly, cv2.LINE_AA
        label.fill(0)
        area = np.zeros(n)
        regions = {}
        for k, i in enumerate(drawn.tolist()):
            (x0, y0), (x1, y1) = origins[k], ends[k]
            patch = np.zeros((y1 - y0, x1 - x0, 4), np.uint8)
            # Translucent rotors first: solid parts then cover them whichever side they are on.
            if self._draw_rotors:
                rotor_bgra = self._rotor_bgra[i]
                for disc in disc_points[k]:
                    fill(patch, disc, rotor_bgra, line_aa, SUBPIXEL_SHIFT)
            first, last = bounds[k], bounds[k + 1]
            for quad, colour in zip(face_points[first:last], face_colours[first:last]):
                fill(patch, quad, colour, line_aa, SUBPIXEL_SHIFT)
            silhouette = patch[:, :, 3] >= SILHOUETTE_ALPHA
            area[i] = np.count_nonzero(silhouette)
            ix0, iy0, ix1, iy1 = max(x0, 0), max(y0, 0), min(x1, rig.width), min(y1, rig.height)
            inside = (slice(iy0 - y0, iy1 - y0), slice(ix0 - x0, ix1 - x0))
            _composite(image[iy0:iy1, ix0:ix1], patch[inside])
            label[iy0:iy1, ix0:ix1][silhouette[inside]] = i + 1
            regions[i] = (slice(iy0, iy1), slice(ix0, ix1))

        visible = np.zeros(n)
        for i, region in regions.items():
            if area[i] > 0:
                visible[i] = np.count_nonzero(label[region] == i + 1) / area[i]
        return boxes, visible


def _composite(roi: np.ndarray, patch: np.ndarray) -> None:
    """Premultiplied 'over' in place: roi = roi * (1 - alpha) + patch_bgr. roi (h, w, 3), patch (h, w, 4)."""
    transparency = cv2.cvtColor(255 - patch[:, :, 3], cv2.COLOR_GRAY2BGR)
    behind = cv2.multiply(roi, transparency, scale=1.0 / 255.0)
    cv2.add(behind, cv2.cvtColor(patch, cv2.COLOR_BGRA2BGR), dst=roi)
