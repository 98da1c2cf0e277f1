"""Classical detector: dark blobs against a brighter sky (the paper's first experiment).

Per image: grey levels -> sky estimate (a morphological closing, which erases dark objects
narrower than its kernel, at reduced resolution) -> darkness = sky - image -> seed threshold
above the measured noise -> connected components -> size/shape gates -> blobs of touching
drones split at their dark cores, and the parts split again -> each part grown over nearby
fainter pixels (edge-on rotor discs) -> boxes, centred on the darkness centroid, scored by their
contrast relative to the background behind them (Weber) and their area -> NMS.
About 25-35 ms per 800x800 image of 10-50 drones on one core of the 2-core development machine
(benchmarks/classical_recall.py), more where many drones clump. Meant for sky backgrounds: on
textured ground the rotor discs (about the ground's grey) are lost and boxes come out too small,
often one for the body and one for the motors. How its settings were tuned, with the numbers:
docs/tuning-classical.md.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from swarmtrack_shared import schemas

from swarmtrack_detector.backends import ClassicalConfig, DetectorBackend
from swarmtrack_detector.nms import empty_detections

# Normal-distribution scale of the median absolute deviation.
_MAD_TO_SIGMA = 1.4826
# Standard deviation of a normal distribution truncated to +-3 sigma, in sigmas.
_STD_WITHIN_3_SIGMA = 0.9866
# Pixels sampled (every n-th row and column) for the noise statistics.
_NOISE_SAMPLE_STEP = 4
# Blobs needed in a frame before their median shape is trusted as "one drone".
_MIN_BLOBS_FOR_SHAPE = 3
# A blob's area score saturates at this many times min_area_px.
_FULL_SCORE_AREAS = 4.0
# How much less typical (in |log aspect|) split parts may look than the whole blob: a drone cut
# in two halves its aspect (log 2 = 0.69), touching drones' parts keep roughly theirs.
_ASPECT_SLACK = 0.35


def _components(mask: np.ndarray) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """8-connected components with stats; Grana's algorithm is about 3x faster than the default
    at computing the stats on 800x800 masks."""
    return cv2.connectedComponentsWithStatsWithAlgorithm(mask, 8, cv2.CV_32S, cv2.CCL_GRANA)


def _odd_reflect_pad(image: np.ndarray, pad: int) -> np.ndarray:
    """Pad (H, W) float by point reflection about the mean of the three edge rows (columns),
    never brighter than that mean.

    A closing near the border otherwise overshoots wherever the sky darkens towards the edge
    (its dilation cannot see the darker sky beyond); point reflection continues such a ramp
    straight on, so the closing reproduces it up to the edge. Reflecting about a mean, not one
    noisy edge pixel, keeps the padding's noise at the image's own level. The cap stops a dark
    drone near the edge, or sky that darkens away from the edge, from reflecting into bright
    ghosts that the closing would spread.
    """
    pad_y, pad_x = min(pad, image.shape[0] - 3), min(pad, image.shape[1] - 3)
    if pad_y > 0:
        # Row -k mirrors row 2 + k through the pivot at row 1 (and likewise at the far edges).
        top_pivot, bottom_pivot = image[:3].mean(axis=0, keepdims=True), image[-3:].mean(axis=0, keepdims=True)
        top = np.minimum(2.0 * top_pivot - image[pad_y + 2 : 2 : -1], top_pivot)
        bottom = np.minimum(2.0 * bottom_pivot - image[-4 : -pad_y - 4 : -1], bottom_pivot)
        image = np.vstack([top, image, bottom])
    if pad_x > 0:
        left_pivot, right_pivot = image[:, :3].mean(axis=1, keepdims=True), image[:, -3:].mean(axis=1, keepdims=True)
        left = np.minimum(2.0 * left_pivot - image[:, pad_x + 2 : 2 : -1], left_pivot)
        right = np.minimum(2.0 * right_pivot - image[:, -4 : -pad_x - 4 : -1], right_pivot)
        image = np.hstack([left, image, right])
    return image


def _grow_regions(
    cores: list[np.ndarray], occupied: np.ndarray, edge_mask: np.ndarray, grow_px: int
) -> list[np.ndarray]:
    """Grow each core (bool mask) over the ``edge_mask`` pixels within ``grow_px`` of it.

    Every pixel goes to the nearest core, or to nobody when another blob (``occupied`` but in no
    core) is nearer, so growing never steals a neighbour's pixels.
    """
    if grow_px == 0:
        return cores
    owners = np.zeros(occupied.shape, dtype=np.int32)
    for i, core in enumerate(cores):
        owners[core] = i + 1
    owners[occupied & (owners == 0)] = -1
    free = (owners == 0).astype(np.uint8)
    # Each zero (owned) pixel of ``free`` gets its own label; the rest take their nearest's.
    distance, nearest = cv2.distanceTransformWithLabels(free, cv2.DIST_L2, 3, labelType=cv2.DIST_LABEL_PIXEL)
    owned = free == 0
    lookup = np.zeros(int(nearest.max()) + 1, dtype=np.int32)
    lookup[nearest[owned]] = owners[owned]
    nearest_owner = lookup[nearest]
    reachable = edge_mask & (distance <= grow_px)
    return [core | (reachable & (nearest_owner == i + 1)) for i, core in enumerate(cores)]


def blob_scores(contrast: np.ndarray, behind: np.ndarray, area_term: np.ndarray, config: ClassicalConfig) -> np.ndarray:
    """Scores (K,) in [0, 1] of blobs of ``contrast`` grey levels against a background of grey
    level ``behind`` (each (K,)): the surer of the relative (Weber) and the absolute contrast
    (each where configured), times the area term."""
    score = np.zeros(len(contrast))
    if config.score_weber_contrast is not None:
        zero, full = config.score_weber_contrast
        weber = contrast / np.maximum(behind, 1.0)
        score = np.clip((weber - zero) / (full - zero), 0.0, 1.0)
    if config.full_score_contrast is not None:
        score = np.maximum(score, np.clip(contrast / config.full_score_contrast, 0.0, 1.0))
    return score * area_term


class ClassicalBackend(DetectorBackend):
    config: ClassicalConfig

    def __init__(self, config: ClassicalConfig) -> None:
        super().__init__(config)
        small_kernel = max(3, config.background_kernel_px // config.downscale) | 1  # odd
        self._background_kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (small_kernel, small_kernel))
        # Joins one-pixel gaps so a drone's thin arms do not split it into several blobs.
        self._bridge_kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3))

    @property
    def class_names(self) -> list[str]:
        return list(schemas.OBJECT_CLASSES)  # its class_id is already the bus's

    def background(self, grey: np.ndarray) -> np.ndarray:
        """(H, W) uint8 -> (H, W) uint8 sky estimate with dark objects closed over."""
        height, width = grey.shape
        ds = self.config.downscale
        if ds > 1:
            small = cv2.resize(grey, (max(1, width // ds), max(1, height // ds)), interpolation=cv2.INTER_AREA)
        else:
            small = grey
        half = self._background_kernel.shape[0] // 2
        padded = _odd_reflect_pad(small.astype(np.float32), half)
        closed = cv2.morphologyEx(padded, cv2.MORPH_CLOSE, self._background_kernel, borderType=cv2.BORDER_REPLICATE)
        pad_y, pad_x = (padded.shape[0] - small.shape[0]) // 2, (padded.shape[1] - small.shape[1]) // 2
        closed = closed[pad_y : pad_y + small.shape[0], pad_x : pad_x + small.shape[1]]
        if ds > 1:
            closed = cv2.resize(closed, (width, height), interpolation=cv2.INTER_LINEAR)
        return np.clip(closed, 0, 255).astype(np.uint8)

    def darkness(self, image: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 BGR -> (H, W) uint8: how much darker than the sky each pixel is."""
        return self._darkness_and_sample(image)[0]

    def _darkness_and_sample(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Darkness (H, W) uint8, a signed float sample of it for the noise statistics, and the
        background estimate (H, W) uint8."""
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"expected (H, W, 3) uint8 BGR, got {image.shape} {image.dtype}")
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        background = self.background(grey)
        # Signed: the saturated (uint8) darkness clips the sky's noise at 0 and would hide it.
        step = _NOISE_SAMPLE_STEP
        sample = background[::step, ::step].astype(np.float32) - grey[::step, ::step]
        return cv2.subtract(background, grey), sample, background  # saturates: brighter than sky -> 0

    def _sky_level_and_thresholds(self, sample: np.ndarray) -> tuple[float, float, float]:
        """(sky level, seed threshold, edge threshold) in darkness grey levels."""
        cfg = self.config
        # The closing sits slightly above the noisy sky, so the sky's darkness has a positive
        # median (its level). Sigma: the spread of the values within 3 robust sigmas of it
        # (the few drone pixels fall outside), corrected for that truncation.
        sky_level = float(np.median(sample))
        deviation = np.abs(sample - sky_level)
        robust_sigma = _MAD_TO_SIGMA * float(np.median(deviation))
        inliers = sample[deviation <= max(3.0 * robust_sigma, 1.0)]
        sigma = float(inliers.std()) / _STD_WITHIN_3_SIGMA
        seed = sky_level + max(cfg.min_contrast, cfg.noise_sigmas * sigma)
        edge = sky_level + min(max(cfg.edge_min_contrast, cfg.edge_noise_sigmas * sigma), seed - sky_level)
        return sky_level, seed, edge

    def detect_image(self, image: np.ndarray) -> np.ndarray:
        boxes, contrast, behind, area_term = self.blobs(image)
        if len(boxes) == 0:
            return empty_detections()
        scores = blob_scores(contrast, behind, area_term, self.config)
        class_ids = np.full(len(boxes), self.config.class_id)
        return self._select(boxes, scores.astype(np.float32), class_ids)

    def blobs(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(H, W, 3) uint8 BGR -> the candidate drones before scoring and NMS: boxes (K, 4) float32
        xyxy, contrasts (K,) (grey levels darker than the background), the background's grey
        level behind each (K,) and area terms (K,) in [0, 1]."""
        cfg = self.config
        darkness, sample, background = self._darkness_and_sample(image)
        sky_level, seed_threshold, edge_threshold = self._sky_level_and_thresholds(sample)
        _, mask = cv2.threshold(darkness, seed_threshold, 255, cv2.THRESH_BINARY)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self._bridge_kernel)
        _, labels, stats, _ = _components(mask)
        stats = stats[1:]  # (count - 1, 5): x, y, w, h, area; label 0 is the sky
        widths, heights, areas = stats[:, 2], stats[:, 3], stats[:, 4]
        aspect = np.maximum(widths, heights) / np.maximum(np.minimum(widths, heights), 1)
        good = (areas >= cfg.min_area_px) & (areas <= cfg.max_area_px) & (aspect <= cfg.max_aspect_ratio)
        labels_kept = np.flatnonzero(good) + 1
        if labels_kept.size == 0:
            return np.zeros((0, 4), np.float32), np.zeros(0), np.zeros(0), np.zeros(0)

        # Most blobs are single drones: their median shape says what one drone looks like in
        # this view, which tells a real split of touching drones from a drone cut in pieces.
        typical_log_aspect = (
            float(np.median(np.log(widths[good] / heights[good]))) if labels_kept.size >= _MIN_BLOBS_FOR_SHAPE else None
        )
        typical_area = float(np.median(areas[good])) if labels_kept.size >= _MIN_BLOBS_FOR_SHAPE else 0.0
        edge_mask = darkness > edge_threshold
        grow = cfg.edge_grow_px
        img_h, img_w = darkness.shape
        boxes: list[tuple[float, float, float, float]] = []
        contrasts: list[float] = []
        behind: list[float] = []
        areas_out: list[int] = []
        for label in labels_kept:
            x, y, w, h, _ = stats[label - 1]
            # The region of interest leaves room to grow the blob by ``grow`` pixels.
            x0, y0 = max(0, x - grow), max(0, y - grow)
            x1, y1 = min(img_w, x + w + grow), min(img_h, y + h + grow)
            roi_labels = labels[y0:y1, x0:x1]
            roi_mask = roi_labels == label
            roi_dark = darkness[y0:y1, x0:x1]
            cores = self._split_regions(roi_dark, roi_mask, sky_level, typical_log_aspect, typical_area,
                                        cfg.split_rounds)
            regions = _grow_regions(cores, roi_labels != 0, edge_mask[y0:y1, x0:x1], grow)
            for core, region in zip(cores, regions):
                ys, xs = np.nonzero(region)
                left, right = x0 + xs.min(), x0 + xs.max() + 1
                if cfg.centre_on_centroid:
                    weights = np.clip(roi_dark[ys, xs].astype(np.float32) - sky_level, 0.0, None)
                    centre = x0 + 0.5 + float(np.dot(weights, xs)) / max(float(weights.sum()), 1e-6)
                    left, right = centre - (right - left) / 2, centre + (right - left) / 2
                boxes.append((left, y0 + ys.min(), right, y0 + ys.max() + 1))
                # A high percentile, not the mean: thin parts blur towards the sky's level.
                contrasts.append(float(np.percentile(roi_dark[core], 90)) - sky_level)
                # The closing sits sky_level above the background.
                behind.append(float(np.median(background[y0:y1, x0:x1][core])) - sky_level)
                areas_out.append(int(core.sum()))
        area_term = np.minimum(1.0, np.asarray(areas_out) / (_FULL_SCORE_AREAS * cfg.min_area_px))
        return np.asarray(boxes, dtype=np.float32).reshape(-1, 4), np.asarray(contrasts), np.asarray(behind), area_term

    def _split_regions(
        self, roi_dark: np.ndarray, roi_mask: np.ndarray, sky_level: float, typical_log_aspect: float | None,
        typical_area: float, rounds: int,
    ) -> list[np.ndarray]:
        """Split a blob holding several touching drones at their dark cores (bodies).

        Thresholds the blob at rising fractions of its contrast (then also erodes the cores, which
        breaks thin necks where drones touch); when at least two sizeable cores appear, every blob
        pixel goes to its nearest core. The split is kept if every part holds enough of the blob
        and, given the frame's typical blob aspect (log width/height), the parts look more like
        one drone than the whole blob does; each part is then split the same way, ``rounds`` in all.
        A blob smaller than split_min_area_ratio times the frame's median blob area
        (``typical_area``, 0 when unknown) stays whole. Returns boolean masks.
        """
        cfg = self.config
        if not cfg.split_merged or rounds < 1:
            return [roi_mask]
        total = int(roi_mask.sum())
        # Parts below the area that earns a full score would be doubtful drones anyway.
        min_part = max(cfg.min_region_fraction * total, _FULL_SCORE_AREAS * cfg.min_area_px)
        if total < 2 * min_part or total < cfg.split_min_area_ratio * typical_area:
            return [roi_mask]
        peak = float(np.percentile(roi_dark[roi_mask], 90))
        level_masks = [
            ((roi_dark > sky_level + level * (peak - sky_level)) & roi_mask).astype(np.uint8)
            for level in cfg.core_levels
        ]
        for _ in range(cfg.max_core_erosions + 1):
            for core in level_masks:
                # Two sizeable cores need at least this many pixels; higher levels have fewer.
                if int(np.count_nonzero(core)) < 2 * cfg.min_area_px:
                    break
                regions = self._regions_of_cores(core, roi_mask, total, min_part, typical_log_aspect)
                if regions is not None:
                    return [part for region in regions
                            for part in self._split_regions(roi_dark, region, sky_level, typical_log_aspect,
                                                                typical_area, rounds - 1)]
            level_masks = [cv2.erode(core, self._bridge_kernel) for core in level_masks]
        return [roi_mask]

    def _regions_of_cores(
        self, core: np.ndarray, roi_mask: np.ndarray, total: int, min_part: float, typical_log_aspect: float | None
    ) -> list[np.ndarray] | None:
        """The blob split among the sizeable cores of ``core``, or None if that split fails."""
        cfg = self.config
        n, core_labels, core_stats, _ = _components(core)
        if n < 3:
            return None
        core_areas = core_stats[1:, 4]
        big = np.flatnonzero(core_areas >= max(cfg.min_area_px, cfg.min_core_fraction * core_areas.max())) + 1
        if big.size < 2:
            return None
        seeds = np.isin(core_labels, big)
        # Every pixel learns the label of its nearest seed (each core is one zero-valued
        # connected component of the input).
        _, nearest = cv2.distanceTransformWithLabels(
            (~seeds).astype(np.uint8), cv2.DIST_L2, 3, labelType=cv2.DIST_LABEL_CCOMP
        )
        regions = [roi_mask & (nearest == value) for value in np.unique(nearest[seeds])]
        if any(r.sum() < min_part for r in regions):
            return None
        if typical_log_aspect is not None and not self._more_typical(roi_mask, regions, typical_log_aspect):
            return None
        return regions

    @staticmethod
    def _more_typical(whole: np.ndarray, parts: list[np.ndarray], typical_log_aspect: float) -> bool:
        def log_aspect(mask: np.ndarray) -> float:
            ys, xs = np.nonzero(mask)
            return float(np.log((xs.max() - xs.min() + 1) / (ys.max() - ys.min() + 1)))

        part_error = max(abs(log_aspect(p) - typical_log_aspect) for p in parts)
        return part_error < abs(log_aspect(whole) - typical_log_aspect) + _ASPECT_SLACK

    def detect_batch(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        return [self.detect_image(image) for image in images]
