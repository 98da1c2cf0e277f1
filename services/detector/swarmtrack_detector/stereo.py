"""Stereo measurement in the detector: sub-pixel disparity of each left box and, for a detector that
saw the left view only, the choice of right-view partners (pure functions: no I/O, no threads).

Depth comes from disparity, and at the paper's geometry one pixel of disparity error is about
12 cm of depth at 3 m (Z^2 / (f B)). Box centres from any detector jitter by a fraction of a
pixel to a pixel between the two views; matching the object's own pixels along the right image's
rows measures the disparity far more sharply. The detector is where both images are at hand,
so it measures; the triangulator still does the matching and decides which pair to trust.
"""

from __future__ import annotations

import cv2
import numpy as np


def stereo_disparities(left: np.ndarray, right: np.ndarray, left_dets: np.ndarray, min_disparity_px: float,
                       max_disparity_px: float, margin_px: int = 2, min_darkness: float = 12.0,
                       row_slack_px: int = 1, return_residuals: bool = False):
    """Sub-pixel disparity of each left box, by matching its object pixels along the right image's rows.

    left, right (H, W, 3) uint8 BGR rectified; left_dets (K, >=4) xyxy -> (K,) disparity px, NaN where
    no match was possible. The template is the left box's patch, masked to its dark (object)
    pixels, so the background, which sits at another depth, does not pull the match; squared
    differences are minimised over the disparity range (and ``row_slack_px`` rows for imperfect
    rectification) and the minimum is refined with a parabola. Measured on the simulated rig:
    median error 0.06 px, 0.1% of boxes over 1 px (box centres alone: 0.5 px median).

    ``return_residuals``: also return (K,) the match's RMS grey-level residual over the object
    pixels divided by the object's mean darkness (0: a perfect match; NaN where no match), which
    tells a true partner from the best of bad ones (an object seen differently by the two views).
    """
    count = len(left_dets)
    out, residuals = np.full(count, np.nan), np.full(count, np.nan)
    if count == 0:
        return (out, residuals) if return_residuals else out
    height, width = left.shape[:2]
    boxes = np.asarray(left_dets, dtype=np.float64).reshape(count, -1)[:, :4]  # (K, 4)
    # Per box: the patch's columns [x0, x1) and rows [y0, y1) with a margin, and the right-image
    # columns [s0, s1) where the patch's left edge may land (x0 - d for d in the range).
    x0 = np.maximum(0, np.floor(boxes[:, 0]).astype(int) - margin_px)
    x1 = np.minimum(width, np.ceil(boxes[:, 2]).astype(int) + margin_px + 1)
    y0 = np.maximum(row_slack_px, np.floor(boxes[:, 1]).astype(int) - margin_px)
    y1 = np.minimum(height - row_slack_px, np.ceil(boxes[:, 3]).astype(int) + margin_px + 1)
    s0 = np.maximum(0, x0 - int(np.ceil(max_disparity_px)))
    s1 = np.minimum(width, x1 - int(np.floor(min_disparity_px)))
    searchable = (y1 - y0 >= 4) & (x1 - x0 >= 4) & (s1 - s0 >= x1 - x0 + 3)
    if not searchable.any():
        return (out, residuals) if return_residuals else out
    # Grey levels once per image: converting a crop per box cost more than the whole frame.
    left_grey = cv2.cvtColor(left, cv2.COLOR_BGR2GRAY)  # (H, W) uint8
    right_grey = cv2.cvtColor(right, cv2.COLOR_BGR2GRAY)
    for i in np.flatnonzero(searchable):
        patch = left_grey[y0[i]:y1[i], x0[i]:x1[i]].astype(np.float32)  # (h, w)
        border = np.concatenate([patch[0], patch[-1], patch[1:-1, 0], patch[1:-1, -1]])
        darkness = float(np.median(border)) - patch  # (h, w) how much darker than the background
        mask = (darkness > min_darkness).astype(np.float32)  # (h, w) object pixels
        area = float(mask.sum())
        if area < 6:
            continue
        strip = right_grey[y0[i] - row_slack_px:y1[i] + row_slack_px, s0[i]:s1[i]].astype(np.float32)
        # Masked squared differences, sum m (s - p)^2 = sum m s^2 - 2 sum (m p) s + sum m p^2:
        # two plain correlations cost less than OpenCV's masked TM_SQDIFF (which adds a third).
        object_pixels = mask * patch
        cost = cv2.matchTemplate(strip * strip, mask, cv2.TM_CCORR)  # (2 slack + 1, n)
        cost -= 2.0 * cv2.matchTemplate(strip, object_pixels, cv2.TM_CCORR)
        cost += float((object_pixels * patch).sum())
        row, col = np.unravel_index(int(np.argmin(cost)), cost.shape)
        offset = 0.0
        if 0 < col < cost.shape[1] - 1:
            before, best, after = cost[row, col - 1], cost[row, col], cost[row, col + 1]
            curvature = before - 2.0 * best + after
            if curvature > 0:
                offset = 0.5 * (before - after) / curvature
        out[i] = x0[i] - (s0[i] + col + offset)
        if return_residuals:
            mean_darkness = float((darkness * mask).sum()) / area
            residuals[i] = np.sqrt(max(float(cost[row, col]), 0.0) / area) / max(mean_darkness, 1e-6)
    return (out, residuals) if return_residuals else out


def right_partners(left_dets: np.ndarray, disparities: np.ndarray, residuals: np.ndarray,
                   max_match_residual: float) -> np.ndarray:
    """stereo_mode left_only: the right-view boxes of the left boxes, from each one's measured
    disparity and match residual (both (K,), as ``stereo_disparities`` returns them).

    left_dets (K, 6) -> right rows (J, 6), J <= K, in left order. A box whose best match leaves a
    residual above ``max_match_residual`` (the object looks different in the right view: occluded,
    or two drones merged in one view only) gets no partner, as the right view's detector would give
    none; so does a second box on the same drone (``right_boxes_from_disparities``).
    """
    residuals = np.asarray(residuals, dtype=np.float64).reshape(-1)  # (K,)
    partnered = np.where(residuals <= max_match_residual, disparities, np.nan)  # NaN residual: no partner
    return right_boxes_from_disparities(left_dets, partnered)


def right_boxes_from_disparities(left_dets: np.ndarray, disparities: np.ndarray, max_overlap: float = 0.2,
                                 same_disparity_px: float = 2.0) -> np.ndarray:
    """Each left box's partner in the right image: the box shifted left by its measured disparity.

    left_dets (K, 6) x1, y1, x2, y2, score, class_id; disparities (K,) px, NaN where none was
    measured -> right rows (J, 6) float32, J <= K, in left order, with the left box's rows, size,
    score and class. Rectified views put a point's partner on the same rows, and the disparity was
    measured on the object's own pixels, so the shifted box is where the object lies in the right
    image. No partner (the box stays unmatched in the triangulator, as it would when the right
    view had no box for it):
    - a box without a measured disparity, rather than a guessed partner;
    - a box lying mostly (``max_overlap`` of the smaller box's area) inside a higher-scoring box of
      the same disparity (within ``same_disparity_px``): a second box on the same drone, which a
      detection in the right view would not have repeated, and which would become a second point.
    """
    rows = np.asarray(left_dets, dtype=np.float32).reshape(-1, 6)  # (K, 6)
    disp = np.asarray(disparities, dtype=np.float64).reshape(-1)  # (K,)
    if len(disp) != len(rows):
        raise ValueError(f"{len(rows)} left boxes but {len(disp)} disparities")
    kept: list[int] = []
    for i in np.argsort(-rows[:, 4], kind="stable"):
        if not np.isfinite(disp[i]):
            continue
        if kept:
            others = rows[kept]  # (k, 6)
            iw = np.clip(np.minimum(rows[i, 2], others[:, 2]) - np.maximum(rows[i, 0], others[:, 0]), 0, None)
            ih = np.clip(np.minimum(rows[i, 3], others[:, 3]) - np.maximum(rows[i, 1], others[:, 1]), 0, None)
            area_i = (rows[i, 2] - rows[i, 0]) * (rows[i, 3] - rows[i, 1])
            area_o = (others[:, 2] - others[:, 0]) * (others[:, 3] - others[:, 1])
            contained = iw * ih / np.clip(np.minimum(area_i, area_o), 1e-6, None)
            same_depth = np.abs(disp[kept] - disp[i]) <= same_disparity_px
            if np.any((contained > max_overlap) & same_depth):
                continue
        kept.append(int(i))
    kept.sort()
    right = rows[kept].copy()  # (J, 6)
    shift = disp[kept].astype(np.float32)
    right[:, 0] -= shift
    right[:, 2] -= shift
    return right
