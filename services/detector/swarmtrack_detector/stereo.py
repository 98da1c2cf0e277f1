"""Stereo measurement in the detector: sub-pixel disparity of each left box (no I/O).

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
                       row_slack_px: int = 1) -> np.ndarray:
    """Sub-pixel disparity of each left box, by matching its object pixels along the right image's rows.

    left, right (H, W, 3) uint8 BGR rectified; left_dets (K, >=4) xyxy -> (K,) disparity px, NaN where
    no match was possible. The template is the left box's patch, masked to its dark (object)
    pixels, so the background, which sits at another depth, does not pull the match; squared
    differences are minimised over the disparity range (and ``row_slack_px`` rows for imperfect
    rectification) and the minimum is refined with a parabola. Measured on the simulated rig:
    median error 0.06 px, 0.1% of boxes over 1 px (box centres alone: 0.5 px median).
    """
    out = np.full(len(left_dets), np.nan)
    if len(left_dets) == 0:
        return out
    gray_l = cv2.cvtColor(left, cv2.COLOR_BGR2GRAY).astype(np.float32)  # (H, W)
    gray_r = cv2.cvtColor(right, cv2.COLOR_BGR2GRAY).astype(np.float32)
    height, width = gray_l.shape
    for i, det in enumerate(left_dets):
        x1, y1, x2, y2 = (float(v) for v in det[:4])
        left_x, right_x = max(0, int(np.floor(x1)) - margin_px), min(width, int(np.ceil(x2)) + margin_px + 1)
        top = max(row_slack_px, int(np.floor(y1)) - margin_px)
        bottom = min(height - row_slack_px, int(np.ceil(y2)) + margin_px + 1)
        patch = gray_l[top:bottom, left_x:right_x]  # (h, w)
        if patch.shape[0] < 4 or patch.shape[1] < 4:
            continue
        border = np.concatenate([patch[0], patch[-1], patch[1:-1, 0], patch[1:-1, -1]])
        mask = ((np.median(border) - patch) > min_darkness).astype(np.float32)  # (h, w) object pixels
        if mask.sum() < 6:
            continue
        # Columns of the right image where the patch's left edge may land: x - d for d in range.
        start = max(0, left_x - int(np.ceil(max_disparity_px)))
        stop = min(width, right_x - int(np.floor(min_disparity_px)))
        if stop - start < patch.shape[1] + 3:
            continue
        strip = gray_r[top - row_slack_px:bottom + row_slack_px, start:stop]
        cost = cv2.matchTemplate(strip, patch, cv2.TM_SQDIFF, mask=mask)  # (2 slack + 1, n)
        row, col = np.unravel_index(int(np.argmin(cost)), cost.shape)
        offset = 0.0
        if 0 < col < cost.shape[1] - 1:
            before, best, after = cost[row, col - 1], cost[row, col], cost[row, col + 1]
            curvature = before - 2.0 * best + after
            if curvature > 0:
                offset = 0.5 * (before - after) / curvature
        out[i] = left_x - (start + col + offset)
    return out
