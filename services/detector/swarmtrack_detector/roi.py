"""Region-of-interest detection: a frame costs what its drones need, not what its pixels do.

The CNN's cost is linear in pixels (benchmarks/bench_roi.py): a whole 1920x1080 frame costs three
times an 800x800 one, whatever it shows. In ROI mode a frame is detected in parts:

- **guided regions**: around every box of the last ``guide_frames`` frames (this worker's own and
  its pool's, from the bus; a box an older frame had where no newer box lies is kept: a drone
  missed or hidden there), a square of ``context`` times the box's longer side, room for the drone
  to move. Each is looked at in a scale that brings its drone down to ``object_px`` (never
  enlarged: a small, far drone is seen in full resolution, a close one downscaled to what the model
  needs), rounded to a scale level; the squares of one level are merged where that costs no extra
  pixel, and a box that a region one level coarser already holds gets none of its own.
- **a discovery band**: one of ``discovery_bands`` horizontal bands of the frame in turn (by frame
  number), at ``discovery_scale``, so that a drone anywhere is found within that many frames. Bands
  overlap by ``band_overlap_px``, so a drone on a border is whole in one of them. The scale is a
  trade: 1 finds the smallest, farthest drones at full cost; "auto" scans at about the pixels of
  an 800x800 frame (1/2 at 1920x1080), which finds drones of 20 px and more.

A box within ``edge_margin_px`` of a region's edge inside the frame is cut by it and dropped; a box
that an earlier region (finer first, the band last) holds whole, with room, is that region's to
answer for; the rest are merged by the backend's NMS and the verifier (if the model has one) looks
at them in the full frame. A frame with no recent frame to guide it (the first, or after a gap)
or whose regions would give the model more than ``max_pixel_fraction`` of its pixels (a swarm that
fills it) is detected whole, as without ROI mode.

Everything here is arithmetic on arrays and images; the service feeds it frames and guides.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from .nms import empty_detections, select_detections


# discovery_scale "auto" scans a frame's bands at the scale that brings it to about this many pixels
# (the paper's 800x800, which the shipped model was made for), rounded down to a scale level.
AUTO_DISCOVERY_PIXELS = 800 * 800
# Every region starts and ends on a grid of this many model pixels (the largest stride of YOLO
# models): a CNN is not shift-invariant below its stride, and a region off the whole frame's grid
# scored the same drone differently (0.16 against 0.73 at full scale). Lone regions then also share
# a few sizes, and each size goes through the model in one batch.
GRID_PX = 32


class RoiSettings(BaseModel):
    """ROI mode of the detector (``SWARMTRACK_DETECTOR_ROI__ENABLED=true``); off by default."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    enabled: bool = Field(False, description="detect in windows around recent detections plus one discovery band "
                          "a frame, instead of the whole frame")
    object_px: float = Field(64.0, ge=8.0, le=1024.0, description="a guided region is downscaled so that its "
                             "drone is at most this large for the model (never enlarged)")
    min_window_px: float = Field(96.0, ge=16.0, description="a guided region is at least this wide for the model")
    context: float = Field(3.0, ge=1.5, le=16.0, description="a guided window's side over its box's longer side "
                           "(room for the drone to move between frames)")
    # A worker of a pool that falls behind sees every fifth frame or so, and the pool's newest boxes
    # are as old: with 3 most frames then had no guide and were detected whole (measured at 25 fps
    # in HD). A drone moves a fraction of its size a frame, so an 8-frame-old box still lies in its window.
    guide_frames: int = Field(8, ge=1, le=50, description="a frame's boxes guide the windows of the frames up to "
                              "this many sequence numbers later")
    # The many boxes at the service's low floor (0.1) are mostly parts and echoes of drones already guided.
    guide_min_score: float = Field(0.3, ge=0.0, le=1.0, description="boxes scoring lower guide no window")
    discovery_bands: int = Field(4, ge=1, le=64, description="the frame is searched for new objects in this many "
                                 "horizontal bands, one a frame")
    discovery_scale: float | Literal["auto"] = Field(
        "auto", description="scale of the discovery band; auto: the frame at about the pixels of the paper's "
        "800x800 (1 there, 1/2 at 1920x1080, 1/4 at 3840x2160); 1 finds the smallest, farthest drones")
    band_overlap_px: int = Field(64, ge=0, description="bands overlap by this many frame pixels (at least the "
                                 "largest drone's height)")
    max_pixel_fraction: float = Field(0.75, gt=0.0, le=1.0, description="a frame whose tiles would give the model "
                                      "more than this fraction of its pixels is detected whole (tiles cost more "
                                      "per pixel: more runs, cutting and merging)")
    edge_margin_px: float = Field(2.0, ge=0.0, description="a box within this many tile pixels of a tile edge "
                                  "inside the frame is cut by it and dropped")

    @field_validator("discovery_scale")
    @classmethod
    def _scale_in_range(cls, value):
        if value != "auto" and not 0.0 < value <= 1.0:
            raise ValueError(f"discovery_scale must be 'auto' or in (0, 1], got {value}")
        return value

    def band_scale(self, image_hw: tuple[int, int]) -> float:
        """The discovery band's scale for frames of ``image_hw``."""
        if self.discovery_scale != "auto":
            return float(self.discovery_scale)
        return float(scale_level(np.sqrt(AUTO_DISCOVERY_PIXELS / (image_hw[0] * image_hw[1]))))


@dataclass(frozen=True)
class Window:
    """A frame region (x0, y0, width, height, in frame pixels) seen at ``scale`` tile pixels per
    frame pixel."""

    x0: float
    y0: float
    width: float
    height: float
    scale: float

    @property
    def tile_hw(self) -> tuple[int, int]:
        """The tile's size in model pixels (at least one)."""
        return max(round(self.height * self.scale), 1), max(round(self.width * self.scale), 1)

    def contains(self, boxes: np.ndarray, room: float = 0.0) -> np.ndarray:
        """(K,) whether each box (K, 4) lies inside the window with ``room`` times its longer side
        to spare on every side."""
        window = np.array([[self.x0, self.y0, self.x0 + self.width, self.y0 + self.height]])
        return held_by(boxes, window, room)[:, 0]


def held_by(boxes: np.ndarray, rects: np.ndarray, room: float = 0.0) -> np.ndarray:
    """(K, R) whether each box (K, 4) lies inside each rectangle (R, 4) xyxy with ``room`` times
    the box's longer side to spare on every side."""
    inset = (room * np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]))[:, None]
    inner = np.concatenate([boxes[:, :2] - inset, boxes[:, 2:4] + inset], axis=1)
    return ((inner[:, None, :2] >= rects[None, :, :2]) & (inner[:, None, 2:] <= rects[None, :, 2:])).all(axis=2)


def scale_level(scale: np.ndarray) -> np.ndarray:
    """Scales rounded down to the levels 1, 2^-1/2, 1/2, ...: guides of one level share regions."""
    return np.power(2.0, np.floor(2.0 * np.log2(np.minimum(scale, 1.0)) + 1e-9) / 2.0)


def on_grid(rects: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Rectangles (K, 4) xyxy grown outwards to the nearest lines of a grid of GRID_PX model pixels
    at each one's scale (K,), whole frame pixels (a union of two on one grid stays on it)."""
    step = (GRID_PX / np.asarray(scales, dtype=np.float64))[:, None]  # frame pixels per grid cell
    return np.concatenate([np.floor(np.floor(rects[:, :2] / step) * step),
                           np.ceil(np.ceil(rects[:, 2:] / step) * step)], axis=1)


def merge_rectangles(rects: np.ndarray) -> np.ndarray:
    """Rectangles (K, 4) xyxy merged pairwise into their bounding box while that covers no more
    area than the two did apart (overlapping or side-by-side windows become one run of the
    model, which then costs no more pixels), the most overlapping pair first (of equals, the pair
    of the earliest rectangles, a merged one counting as after every rectangle still apart)."""
    count = rects.shape[0]
    if count < 2:
        return rects.astype(np.float64)
    # Each merge fills a new slot after the others (slot order is the tie rule's order), and only
    # the new rectangle's savings are computed, each slot keeping its best partner: a swarm_60
    # frame (a hundred guides) plans in 2 ms on average, where recomputing every pair after each
    # merge took 12 (benchmarks/bench_roi.py plan, results/hd/roi_plan/).
    size = 2 * count - 1
    slots = np.zeros((size, 4))
    slots[:count] = rects
    area = np.zeros(size)
    area[:count] = (slots[:count, 2] - slots[:count, 0]) * (slots[:count, 3] - slots[:count, 1])
    alive = np.zeros(size, dtype=bool)
    alive[:count] = True
    saving = np.full((size, size), -np.inf)  # [a, b], a < b: pixels their union saves
    first = slots[:count]
    union = np.concatenate([np.minimum(first[:, None, :2], first[None, :, :2]),
                            np.maximum(first[:, None, 2:], first[None, :, 2:])], axis=2)
    pair = area[:count, None] + area[None, :count] - (union[..., 2] - union[..., 0]) * (union[..., 3] - union[..., 1])
    saving[:count, :count] = np.where(np.triu(np.ones((count, count), dtype=bool), 1), pair, -np.inf)
    partner = np.argmax(saving, axis=1)  # each slot's first best later slot
    best = saving[np.arange(size), partner]
    for new in range(count, size):
        i = int(np.argmax(best))
        j = int(partner[i])
        if best[i] < 0.0:
            break
        slots[new, :2] = np.minimum(slots[i, :2], slots[j, :2])
        slots[new, 2:] = np.maximum(slots[i, 2:], slots[j, 2:])
        area[new] = (slots[new, 2] - slots[new, 0]) * (slots[new, 3] - slots[new, 1])
        alive[[i, j]] = False
        saving[[i, j], :] = -np.inf
        saving[:, [i, j]] = -np.inf
        best[[i, j]] = -np.inf
        others = np.flatnonzero(alive[:new])
        merged = np.concatenate([np.minimum(slots[new, :2], slots[others, :2]),
                                 np.maximum(slots[new, 2:], slots[others, 2:])], axis=1)
        saving[others, new] = area[new] + area[others] - (merged[:, 2] - merged[:, 0]) * (merged[:, 3] - merged[:, 1])
        for row in others[(partner[others] == i) | (partner[others] == j)]:  # their best partner is gone
            partner[row] = np.argmax(saving[row])
            best[row] = saving[row, partner[row]]
        better = others[saving[others, new] > best[others]]  # the new slot is the latest: ties keep the earlier
        partner[better], best[better] = new, saving[better, new]
        alive[new] = True
    return slots[alive]


def guide_squares(boxes: np.ndarray, image_hw: tuple[int, int], settings: RoiSettings) -> tuple[np.ndarray, np.ndarray]:
    """The squares the guide boxes (G, 4) xyxy call for, (S, 4) xyxy, and their scale levels (S,):
    around each box a square of ``context`` times its longer side (at least ``min_window_px`` model
    pixels), on its level's grid, clipped to the image; each box at the scale that brings it down to
    ``object_px`` (never enlarged), rounded to a scale level. A box that a square one level coarser
    holds gets none."""
    height, width = image_hw
    if boxes.shape[0] == 0:
        return np.zeros((0, 4)), np.zeros(0)
    sizes = np.maximum(np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]), 1.0)
    levels = scale_level(settings.object_px / sizes)
    sides = np.maximum(settings.context * sizes, settings.min_window_px / levels)
    centres = (boxes[:, :2] + boxes[:, 2:4]) / 2.0
    squares = on_grid(np.concatenate([centres - sides[:, None] / 2.0, centres + sides[:, None] / 2.0], axis=1),
                      levels)
    squares[:, [0, 2]] = np.clip(squares[:, [0, 2]], 0.0, width)  # (fancy indexing copies: no out=)
    squares[:, [1, 3]] = np.clip(squares[:, [1, 3]], 0.0, height)
    # A box that a coarser level's square (guided by a larger drone) already holds with room gets no
    # square of its own when that level is at most one step coarser: the model sees it well there.
    # Coarsest level first: whether a square's own box was covered (then it holds nothing) is known
    # before the finer boxes are tried against it.
    covered = np.zeros(boxes.shape[0], dtype=bool)
    for level in np.unique(levels):
        holders = squares[(levels >= level / np.sqrt(2.0) - 1e-9) & (levels < level - 1e-9) & ~covered]
        if holders.shape[0] == 0:
            continue
        members = np.flatnonzero(levels == level)
        covered[members] = held_by(boxes[members, :4], holders, room=OWNED_ROOM).any(axis=1)
    return squares[~covered], levels[~covered]


def merged_windows(squares: np.ndarray, levels: np.ndarray) -> list[Window]:
    """The squares (S, 4) of each level (S,) merged where that costs no extra pixel, as windows,
    the finest level first."""
    windows = []
    for level in np.unique(levels)[::-1]:
        for x0, y0, x1, y1 in merge_rectangles(squares[levels == level]):
            windows.append(Window(float(x0), float(y0), float(x1 - x0), float(y1 - y0), float(level)))
    return windows


def union_area(rects: np.ndarray) -> float:
    """The area the rectangles (K, 4) xyxy cover together (overlaps counted once)."""
    if rects.shape[0] == 0:
        return 0.0
    xs, ys = np.unique(rects[:, [0, 2]]), np.unique(rects[:, [1, 3]])
    columns, rows = np.searchsorted(xs, rects[:, [0, 2]]), np.searchsorted(ys, rects[:, [1, 3]])
    inside = np.zeros((ys.size - 1, xs.size - 1), dtype=bool)
    for (x0, x1), (y0, y1) in zip(columns, rows):
        inside[y0:y1, x0:x1] = True
    return float(np.diff(ys) @ inside @ np.diff(xs))


def band_of(seq: int, bands: int) -> int:
    """The discovery band of frame ``seq``: the bands in turn. A pool's workers share their boxes
    (the service subscribes to the rig's detections), so it does not matter which worker scans which."""
    return seq % bands


def band_window(band: int, image_hw: tuple[int, int], settings: RoiSettings) -> Window:
    """Band ``band`` of ``discovery_bands``: the full width, an equal share of the height plus
    ``band_overlap_px`` on each inner side, at ``discovery_scale``."""
    height, width = image_hw
    share = height / settings.discovery_bands
    scale = settings.band_scale(image_hw)
    rows = np.array([[0.0, band * share - settings.band_overlap_px, width, (band + 1) * share + settings.band_overlap_px]])
    _, top, _, bottom = on_grid(rows, np.array([scale]))[0]
    top, bottom = max(0.0, top), min(float(height), bottom)
    return Window(0.0, top, float(width), bottom - top, scale)


def cut_tile(image: np.ndarray, window: Window, pad_value: int = 114) -> np.ndarray:
    """The window's pixels resized to its tile size (area-averaged when downscaled), padded with
    ``pad_value`` where the window reaches past the image."""
    height, width = image.shape[:2]
    x0, y0 = int(round(window.x0)), int(round(window.y0))
    x1, y1 = int(round(window.x0 + window.width)), int(round(window.y0 + window.height))
    region = image[max(y0, 0):min(y1, height), max(x0, 0):min(x1, width)]
    if x0 < 0 or y0 < 0 or x1 > width or y1 > height:
        region = cv2.copyMakeBorder(region, max(-y0, 0), max(y1 - height, 0), max(-x0, 0), max(x1 - width, 0),
                                    cv2.BORDER_CONSTANT, value=(pad_value,) * 3)
    tile_h, tile_w = window.tile_hw
    if (tile_h, tile_w) == region.shape[:2]:
        return np.ascontiguousarray(region)
    interpolation = cv2.INTER_AREA if window.scale < 1.0 else cv2.INTER_LINEAR
    return cv2.resize(region, (tile_w, tile_h), interpolation=interpolation)


def tile_rows_to_frame(rows: np.ndarray, window: Window, image_hw: tuple[int, int], edge_margin_px: float) -> np.ndarray:
    """A tile's detections (K, 6) in frame pixels, without those cut by an edge of the tile that
    lies inside the frame."""
    if rows.shape[0] == 0:
        return rows
    height, width = image_hw
    tile_h, tile_w = window.tile_hw
    boxes = rows[:, :4]
    cut = np.zeros(rows.shape[0], dtype=bool)
    if window.x0 > 0.5:
        cut |= boxes[:, 0] <= edge_margin_px
    if window.y0 > 0.5:
        cut |= boxes[:, 1] <= edge_margin_px
    if window.x0 + window.width < width - 0.5:
        cut |= boxes[:, 2] >= tile_w - edge_margin_px
    if window.y0 + window.height < height - 0.5:
        cut |= boxes[:, 3] >= tile_h - edge_margin_px
    kept = rows[~cut].copy()
    # The tile's own size per axis (its sides are whole pixels: a hair off the nominal scale).
    kept[:, [0, 2]] = kept[:, [0, 2]] * (window.width / tile_w) + window.x0
    kept[:, [1, 3]] = kept[:, [1, 3]] * (window.height / tile_h) + window.y0
    kept[:, [0, 2]] = np.clip(kept[:, [0, 2]], 0.0, width)
    kept[:, [1, 3]] = np.clip(kept[:, [1, 3]], 0.0, height)
    return kept


# A window answers for a box it holds with half the box's size to spare around it (closer to its
# edge the model sees too little of the object's surroundings, and a cut box is dropped).
OWNED_ROOM = 0.5


def owned(found: list[np.ndarray], windows: list[Window]) -> list[np.ndarray]:
    """Each window's rows (frame pixels) without the boxes that an earlier window holds whole:
    that window saw the object entirely, at its own scale, and its answer stands (the same drone
    seen at two scales gives two boxes too different for NMS to take as one)."""
    kept = []
    for index, rows in enumerate(found):
        held = np.zeros(rows.shape[0], dtype=bool)
        for earlier in windows[:index]:
            held |= earlier.contains(rows[:, :4], room=OWNED_ROOM)
        kept.append(rows[~held])
    return kept


@dataclass(frozen=True)
class RoiPlan:
    """What one frame is detected in: guided tiles and a discovery band, or the whole frame."""

    tiles: list[Window]
    band: Window | None
    whole_frame: bool

    @property
    def pixels(self) -> int:
        """Pixels the model sees for this plan (the whole frame's count when ``whole_frame``)."""
        return sum(int(np.prod(w.tile_hw)) for w in self.tiles) + (int(np.prod(self.band.tile_hw)) if self.band else 0)


# Merged windows cover at least the union of their squares, so a frame whose squares' union alone
# gives the model more than the limit is detected whole before the merging, the plan's dearest
# step. The margin covers the tiles' rounding to whole pixels, so that it decides as the full plan.
UNION_MARGIN = 1.02


def plan_frame(guides: np.ndarray | None, seq: int, image_hw: tuple[int, int], settings: RoiSettings) -> RoiPlan:
    """The windows of frame ``seq`` given the guide boxes (G, 4); the whole frame when there
    are no guides (None: no recent frame known) or the windows would give the model more than
    ``max_pixel_fraction`` of its pixels."""
    if guides is None:
        return RoiPlan([], None, whole_frame=True)
    squares, levels = guide_squares(guides, image_hw, settings)
    band = band_window(band_of(seq, settings.discovery_bands), image_hw, settings)
    limit = settings.max_pixel_fraction * image_hw[0] * image_hw[1]
    floor = sum(level ** 2 * union_area(squares[levels == level]) for level in np.unique(levels))
    if floor + np.prod(band.tile_hw) > UNION_MARGIN * limit:
        return RoiPlan([], None, whole_frame=True)
    plan = RoiPlan(merged_windows(squares, levels), band, whole_frame=False)
    if plan.pixels > limit:
        return RoiPlan([], None, whole_frame=True)
    return plan


class GuideMemory:
    """The boxes of the latest frames (by sequence number), from any thread: this worker's own
    results and its pool's, as they arrive; ``guides(seq)`` gives the boxes of the frames in
    [seq - guide_frames, seq) that score at least guide_min_score, the newest frame's first."""

    def __init__(self, settings: RoiSettings) -> None:
        self._settings = settings
        self._frames: dict[int, np.ndarray] = {}
        self._lock = threading.Lock()

    def remember(self, seq: int, rows: np.ndarray) -> None:
        boxes = np.asarray(rows[rows[:, 4] >= self._settings.guide_min_score, :4], dtype=np.float32)
        with self._lock:
            if self._frames and seq < max(self._frames) - 4 * self._settings.guide_frames:
                self._frames.clear()  # the sequence started again (a replay, a camera reset): the old frames are stale
            self._frames[seq] = boxes
            if len(self._frames) > 4 * self._settings.guide_frames:
                newest = max(self._frames)
                for old in [s for s in self._frames if s < newest - self._settings.guide_frames]:
                    del self._frames[old]

    def guides(self, seq: int) -> np.ndarray | None:
        """The newest frame's boxes, then each older frame's whose centre no box taken before lies
        around (a drone the newer frames missed: occluded, or a miss); None when no frame of the
        last guide_frames is known (a start, or a gap): nothing to say where the drones are."""
        with self._lock:
            recent = [self._frames[s] for s in sorted(self._frames, reverse=True)
                      if seq - self._settings.guide_frames <= s < seq]
        if not recent:
            return None
        taken = np.zeros((0, 4), dtype=np.float32)
        for boxes in recent:
            if taken.shape[0] and boxes.shape[0]:
                cx, cy = (boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2
                inside = ((cx[:, None] >= taken[None, :, 0]) & (cx[:, None] <= taken[None, :, 2])
                          & (cy[:, None] >= taken[None, :, 1]) & (cy[:, None] <= taken[None, :, 3]))
                boxes = boxes[~inside.any(axis=1)]
            taken = np.concatenate([taken, boxes])
        return taken


class RoiDetector:
    """ROI mode around a backend: ``detect(image, seq)`` -> the frame's (K, 6) rows, as the
    backend's ``detect`` would give (class ids of the bus, after NMS and the verifier)."""

    def __init__(self, backend, settings: RoiSettings) -> None:
        self.backend, self.settings = backend, settings
        self.memory = GuideMemory(settings)
        self.last_plan: RoiPlan | None = None

    def detect(self, image: np.ndarray, seq: int) -> np.ndarray:
        image_hw = image.shape[:2]
        plan = plan_frame(self.memory.guides(seq), seq, image_hw, self.settings)
        self.last_plan = plan
        if plan.whole_frame:
            rows = self.backend.detect(image)
        else:
            windows = [*plan.tiles, plan.band]  # finest first, the band last
            tiles = [cut_tile(image, w) for w in windows]
            found = [tile_rows_to_frame(r, w, image_hw, self.settings.edge_margin_px)
                     for r, w in zip(self._propose(tiles), windows)]
            rows = self._merged(owned(found, windows))
            rows = self.backend.verify_frame(image, rows)
        self.memory.remember(seq, rows)
        return rows

    def _propose(self, tiles: Sequence[np.ndarray]) -> list[np.ndarray]:
        """The backend's proposals for every tile; tiles of one size go through it in one batch."""
        results: list[np.ndarray | None] = [None] * len(tiles)
        by_shape: dict[tuple[int, ...], list[int]] = {}
        for index, tile in enumerate(tiles):
            by_shape.setdefault(tile.shape, []).append(index)
        for indices in by_shape.values():
            for index, rows in zip(indices, self.backend.propose_batch([tiles[i] for i in indices])):
                results[index] = rows
        return results

    def _merged(self, found: list[np.ndarray]) -> np.ndarray:
        rows = np.concatenate(found) if found else empty_detections()
        if rows.shape[0] == 0:
            return empty_detections()
        cfg = self.backend.config
        return select_detections(rows[:, :4], rows[:, 4], rows[:, 5].astype(np.int64), score_threshold=0.0,
                                 iou_threshold=self.backend.nms_iou, class_filter=None,
                                 max_detections=cfg.max_detections, class_agnostic=cfg.class_agnostic_nms,
                                 nested_overlap=self.backend.nested_overlap)
