"""Numerical core of the triangulator: left/right matching and stereo triangulation.

Detections are rows ``(x1, y1, x2, y2, score, class_id)`` in rectified image pixels (see
swarmtrack_shared.rig for the conventions). Nothing here does I/O.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.optimize import linear_sum_assignment

from swarmtrack_shared import schemas
from swarmtrack_shared.rig import StereoRig

# Cost given to gated-out pairs. Large enough that the assignment first maximises the number
# of admissible pairs, then minimises their cost; such pairs are dropped afterwards.
_GATED_COST = 1.0e6


class StereoMatchConfig(BaseModel):
    """Gates and cost weights of the left/right assignment."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    # Epipolar gate: rectified images put a point on the same row in both views.
    max_row_diff_px: float = Field(4.0, gt=0)
    # Depth range of interest; it bounds the disparity to [fx B / max_depth, fx B / min_depth].
    min_depth_m: float = Field(0.5, gt=0)
    max_depth_m: float = Field(20.0, gt=0)
    # Both views see a drone at (almost) the same depth, so its box has (almost) the same size.
    max_size_ratio: float = Field(1.6, gt=1.0)
    # Off: a multi-class detector's close call may name one object differently in the two views;
    # the pair's class is then the surer view's (points_message).
    require_same_class: bool = False
    # Known physical extent of the targets (metres): a box of extent s px then predicts a
    # disparity of B * s / object_size_m, which tells apart drones on the same image row.
    # None switches that cost term off.
    object_size_m: float | None = Field(0.3, gt=0)
    # Factor by which the observed disparity may differ from the size-predicted one before the
    # cost term reaches 1 (the term is soft: it never gates).
    size_disparity_tolerance: float = Field(2.0, gt=1.0)
    row_weight: float = Field(1.0, ge=0)
    size_weight: float = Field(1.0, ge=0)
    size_disparity_weight: float = Field(1.0, ge=0)
    # A left box may carry the disparity the detector measured by matching its pixels in the
    # right image (sub-pixel, far sharper than box centres). A partner whose box disparity is
    # further than this from it is refused; within, the difference is costed at this scale.
    measured_disparity_gate_px: float = Field(4.0, gt=0)
    measured_disparity_weight: float = Field(4.0, ge=0)
    # 1-sigma error of a measured disparity (px): sets the depth covariance of such points.
    measured_disparity_sigma_px: float = Field(0.1, gt=0)
    # Isotropic error floor (m, 1 sigma) added to every point: a box's centre is not the drone's
    # centre (legs, tilt, yaw and partial views move it by a few percent of the drone's size),
    # an error pixel noise does not describe and that would make the tracker over-confident.
    position_sigma_floor_m: float = Field(0.02, ge=0)
    # A box larger than a drone of object_size_m at its disparity (both its size in px and its
    # disparity go with 1 / depth) most often holds two drones merged into one blob where they
    # cross: its centre lies between them, up to half the excess from either, and so does its
    # depth. Such a pair's box centres get that much more error (1 sigma: half the excess over
    # these factors times a drone's width and height at its disparity, the height from the
    # frame's median aspect), so the tracker neither trusts its point like a clean one nor lets it
    # drag a track off its drone; the depth takes most of it. Heights get more room: a drone's
    # small height changes with its attitude, its width hardly. Of the classical detector's
    # points in the tuning recordings (benchmarks/identity_study.py: the fixed scenarios with
    # seeds 60-62) 2-16% of the boxes up to 1.1x a drone's width were more than 5 cm off their
    # drone, 66% of those 1.1-1.25x as wide and 96-98% of those wider; 3-12% of those up to
    # 1.25x a drone's height, 42% of those 1.25-1.5x and 93% of those taller. Replayed there
    # (identity_study.py score --triangulator) mean MOTA / IDF1 / HOTA / ID switches went
    # 0.950 / 0.934 / 0.831 / 5.2 -> 0.950 / 0.943 / 0.843 / 4.7 (classical) and 0.972 / 0.948 /
    # 0.848 / 5.3 -> 0.972 / 0.953 / 0.852 / 5.0 (int8 model); on the families of seeds 2 and 3
    # IDF1 0.571 -> 0.579 (switches 137 -> 104) and 0.685 -> 0.692 (88 -> 81), MOTA down
    # 0.002-0.003.
    # A frame's median box instead of object_size_m misjudged cluttered scenes (dense_flocking_40
    # against buildings, where most boxes are small fragments); (1.25, 1.5) and (1.1, 1.25) did
    # a little less overall. Needs object_size_m; None switches it off.
    oversize_tolerance: tuple[Annotated[float, Field(ge=1.0)], Annotated[float, Field(ge=1.0)]] | None = Field(
        (1.1, 1.5), description="factors on a drone's (width, height) at its disparity that a box "
        "may reach before its centre errs more; None: off")
    # The frame's median aspect needs a few boxes; with fewer only the width is judged.
    oversize_min_points: int = Field(4, ge=2)

    @model_validator(mode="after")
    def _depth_range_ordered(self) -> "StereoMatchConfig":
        if self.min_depth_m >= self.max_depth_m:
            raise ValueError("min_depth_m must be smaller than max_depth_m")
        return self

    def disparity_range_px(self, rig: StereoRig) -> tuple[float, float]:
        focal_baseline = rig.fx * rig.baseline_m
        return focal_baseline / self.max_depth_m, focal_baseline / self.min_depth_m


def box_centres(detections: np.ndarray) -> np.ndarray:
    """(N, >=4) xyxy rows -> (N, 2) box centres (u, v) in pixels."""
    d = np.atleast_2d(np.asarray(detections, dtype=np.float64))
    return np.stack([(d[:, 0] + d[:, 2]) * 0.5, (d[:, 1] + d[:, 3]) * 0.5], axis=1)


def pair_costs(
    left_dets: np.ndarray, right_dets: np.ndarray, rig: StereoRig, cfg: StereoMatchConfig,
    left_disparities: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Cost (L, R) of pairing each left with each right detection, and the admissible mask (L, R).

    ``left_disparities`` (L,): measured disparity of each left box, NaN where none.
    """
    left = np.asarray(left_dets, dtype=np.float64)
    right = np.asarray(right_dets, dtype=np.float64)
    centre_l, centre_r = box_centres(left), box_centres(right)  # (L, 2), (R, 2)
    size_l = np.clip(left[:, 2:4] - left[:, 0:2], 1e-6, None)  # (L, 2) widths, heights
    size_r = np.clip(right[:, 2:4] - right[:, 0:2], 1e-6, None)  # (R, 2)

    row_diff = np.abs(centre_l[:, None, 1] - centre_r[None, :, 1])  # (L, R)
    disparity = centre_l[:, None, 0] - centre_r[None, :, 0]  # (L, R)
    # Worst of the width and height log-ratios, so a box must agree in both dimensions.
    log_size_ratio = np.max(np.abs(np.log(size_l[:, None, :] / size_r[None, :, :])), axis=2)  # (L, R)

    d_min, d_max = cfg.disparity_range_px(rig)
    admissible = (
        (row_diff <= cfg.max_row_diff_px)
        & (disparity >= d_min)
        & (disparity <= d_max)
        & (log_size_ratio <= np.log(cfg.max_size_ratio))
    )
    if cfg.require_same_class:
        admissible &= left[:, None, 5] == right[None, :, 5]

    cost = cfg.row_weight * (row_diff / cfg.max_row_diff_px) ** 2
    cost += cfg.size_weight * (log_size_ratio / np.log(cfg.max_size_ratio)) ** 2
    if cfg.object_size_m is not None:
        # Extent in px of each pair: the mean of both boxes' larger side.
        extent_px = 0.5 * (size_l.max(axis=1)[:, None] + size_r.max(axis=1)[None, :])  # (L, R)
        predicted_disparity = rig.baseline_m * extent_px / cfg.object_size_m
        safe_disparity = np.clip(disparity, 1e-6, None)
        log_disparity_error = np.log(safe_disparity / predicted_disparity)
        cost += cfg.size_disparity_weight * (log_disparity_error / np.log(cfg.size_disparity_tolerance)) ** 2
    if left_disparities is not None:
        measured = np.asarray(left_disparities, dtype=np.float64).reshape(-1)[:, None]  # (L, 1)
        has = np.isfinite(measured)
        gap = np.where(has, np.abs(disparity - np.where(has, measured, 0.0)), 0.0)  # (L, R)
        admissible &= gap <= cfg.measured_disparity_gate_px
        cost += cfg.measured_disparity_weight * (gap / cfg.measured_disparity_gate_px) ** 2
    return cost, admissible


def match_stereo(left_dets: np.ndarray, right_dets: np.ndarray, rig: StereoRig, cfg: StereoMatchConfig,
                 left_disparities: np.ndarray | None = None) -> np.ndarray:
    """One global left/right assignment for a frame -> pairs (P, 2) int64 (left row, right row).

    ``left_disparities`` (L,), optional: disparities measured for the left boxes (NaN: none),
    which must agree with a partner's box disparity (see StereoMatchConfig).

    Pairs outside the gates (row difference, disparity range, size ratio, class) are never
    returned; detections without an admissible partner stay unmatched (see :func:`unmatched`).
    Pairs are sorted by left row.
    """
    left = np.asarray(left_dets, dtype=np.float64).reshape(-1, 6)  # (L, 6)
    right = np.asarray(right_dets, dtype=np.float64).reshape(-1, 6)  # (R, 6)
    if left.shape[0] == 0 or right.shape[0] == 0:
        return np.zeros((0, 2), dtype=np.int64)
    cost, admissible = pair_costs(left, right, rig, cfg, left_disparities)
    assignment_cost = np.where(admissible, cost, _GATED_COST)
    rows, cols = linear_sum_assignment(assignment_cost)
    keep = admissible[rows, cols]
    pairs = np.stack([rows[keep], cols[keep]], axis=1).astype(np.int64)
    return pairs[np.argsort(pairs[:, 0], kind="stable")]


def unmatched(pairs: np.ndarray, n_left: int, n_right: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows of the left and right detections that ``pairs`` leaves without a partner."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    left_free = np.setdiff1d(np.arange(n_left), pairs[:, 0])
    right_free = np.setdiff1d(np.arange(n_right), pairs[:, 1])
    return left_free, right_free


def oversize_sigma_px(left_boxes: np.ndarray, right_boxes: np.ndarray, disparity: np.ndarray,
                      width_per_disparity: float, tolerance: tuple[float, float], min_points: int) -> np.ndarray:
    """Extra 1-sigma error (P,) px of each pair's box centres: half the larger excess of its
    width or height over ``tolerance`` (width, height factors) times a drone's at its disparity
    (see StereoMatchConfig.oversize_tolerance).

    ``left_boxes``, ``right_boxes`` (P, >=4) xyxy rows of the pairs; ``disparity`` (P,) px > 0;
    ``width_per_disparity``: a drone's width in px per px of disparity (object size / baseline).
    A drone's height is its width times the median aspect of the pairs, judged only with at
    least ``min_points`` of them.
    """
    left = np.atleast_2d(np.asarray(left_boxes, dtype=np.float64))  # (P, >=4)
    right = np.atleast_2d(np.asarray(right_boxes, dtype=np.float64))  # (P, >=4)
    disparity = np.asarray(disparity, dtype=np.float64).reshape(-1)  # (P,)
    size = 0.5 * ((left[:, 2:4] - left[:, 0:2]) + (right[:, 2:4] - right[:, 0:2]))  # (P, 2) w, h
    drone_width = width_per_disparity * disparity  # (P,)
    excess = size[:, 0] - tolerance[0] * drone_width  # (P,)
    if size.shape[0] >= min_points:
        aspect = float(np.median(size[:, 1] / np.maximum(size[:, 0], 1e-6)))
        excess = np.maximum(excess, size[:, 1] - tolerance[1] * aspect * drone_width)
    return 0.5 * np.clip(excess, 0.0, None)


def triangulate(uv_left: np.ndarray, u_right: np.ndarray, rig: StereoRig,
                disparity_sigma_px: np.ndarray | None = None,
                centre_extra_sigma_px: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Rectified stereo triangulation -> (xyz_cam (P, 3), cov_cam (P, 3, 3)) in the left camera frame.

    The position is the paper's eqs. 1-3 (:meth:`StereoRig.triangulate`). The covariance is first order, J S J^T with
    J the Jacobian with respect to (xL, yL, D). By default xL, yL and xR carry independent
    errors of ``rig.centre_sigma_px`` (so D = xL - xR shares xL's error); where
    ``disparity_sigma_px`` (P,) is finite, D was measured on its own with that error.
    ``centre_extra_sigma_px`` (P,): more error on each of xL, yL and xR (as with
    ``centre_sigma_px``), so D errs too; a measured D gets that (twice the variance) on its own.
    Raises ValueError for non-positive disparities (points at or beyond infinity).
    """
    uv_left = np.asarray(uv_left, dtype=np.float64).reshape(-1, 2)  # (P, 2)
    u_right = np.asarray(u_right, dtype=np.float64).reshape(-1)  # (P,)
    if uv_left.shape[0] != u_right.shape[0]:
        raise ValueError(f"{uv_left.shape[0]} left points but {u_right.shape[0]} right abscissae")
    disparity = uv_left[:, 0] - u_right  # (P,)
    if np.any(~(disparity > 0)):
        raise ValueError("disparity xL - xR must be positive for every point")
    xyz = rig.triangulate(uv_left, u_right)  # (P, 3)

    baseline, fx, fy = rig.baseline_m, rig.fx, rig.fy
    dx = uv_left[:, 0] - rig.cx  # (P,)
    dy = uv_left[:, 1] - rig.cy  # (P,)
    inv_d = 1.0 / disparity
    aspect = fx / fy  # converts a row offset into the column-pixel units of the disparity

    # Jacobian (P, 3, 3) of (X, Y, Z) with respect to (xL, yL, D).
    b_over_d = baseline * inv_d
    b_over_d2 = baseline * inv_d**2
    jac = np.zeros((uv_left.shape[0], 3, 3))
    jac[:, 0, 0] = b_over_d
    jac[:, 0, 2] = -dx * b_over_d2
    jac[:, 1, 1] = aspect * b_over_d
    jac[:, 1, 2] = -dy * aspect * b_over_d2
    jac[:, 2, 2] = -fx * b_over_d2
    # Input covariance (P, 3, 3) of (xL, yL, D).
    s2 = rig.centre_sigma_px**2
    inputs = np.tile(np.array([[s2, 0.0, s2], [0.0, s2, 0.0], [s2, 0.0, 2.0 * s2]]), (uv_left.shape[0], 1, 1))
    if disparity_sigma_px is not None:
        sigma_d = np.asarray(disparity_sigma_px, dtype=np.float64).reshape(-1)  # (P,)
        measured = np.isfinite(sigma_d)
        inputs[measured, 0, 2] = inputs[measured, 2, 0] = 0.0
        inputs[measured, 2, 2] = sigma_d[measured] ** 2
    if centre_extra_sigma_px is not None:
        # Like centre_sigma_px: xL, yL and xR each err on their own, so D errs too; a measured
        # D as much (the detector matched a merged blob's pixels), on its own.
        e2 = np.asarray(centre_extra_sigma_px, dtype=np.float64).reshape(-1) ** 2  # (P,)
        from_boxes = ~measured if disparity_sigma_px is not None else np.ones_like(e2, dtype=bool)
        inputs[:, 0, 0] += e2
        inputs[:, 1, 1] += e2
        inputs[:, 2, 2] += 2.0 * e2
        inputs[from_boxes, 0, 2] += e2[from_boxes]
        inputs[from_boxes, 2, 0] += e2[from_boxes]
    cov = jac @ inputs @ jac.transpose(0, 2, 1)  # (P, 3, 3)
    return xyz, cov


# ---- messages ---------------------------------------------------------------------------
def detections_array(dets: list[schemas.Detection]) -> tuple[np.ndarray, np.ndarray]:
    """Message detections -> rows (K, 6) float x1, y1, x2, y2, score, class_id, and the
    measured disparities (K,) (NaN where the detector measured none)."""
    rows = np.zeros((len(dets), 6), dtype=np.float64)
    disparities = np.full(len(dets), np.nan)
    for i, det in enumerate(dets):
        rows[i, :4], rows[i, 4], rows[i, 5] = det.box, det.score, det.class_id
        if det.disparity_px is not None:
            disparities[i] = det.disparity_px
    return rows, disparities


def triangulate_pairs(left_boxes: np.ndarray, right_boxes: np.ndarray, measured_disparity: np.ndarray,
                      rig: StereoRig, cfg: StereoMatchConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Matched boxes -> (world positions (P, 3), world covariances (P, 3, 3), disparities (P,)).

    ``left_boxes``, ``right_boxes`` (P, >=4) xyxy rows of the pairs; ``measured_disparity`` (P,)
    the detector's measurement for the left box, NaN where none.
    """
    pl, pr = np.atleast_2d(left_boxes), np.atleast_2d(right_boxes)
    pm = np.asarray(measured_disparity, dtype=np.float64).reshape(-1)  # (P,)
    uv_left = np.stack([(pl[:, 0] + pl[:, 2]) / 2, (pl[:, 1] + pl[:, 3]) / 2], axis=1)  # (P, 2)
    has = np.isfinite(pm)
    # Depth from the measured disparity where there is one (sub-pixel), else from box centres.
    u_right = np.where(has, uv_left[:, 0] - np.where(has, pm, 0.0), (pr[:, 0] + pr[:, 2]) / 2)  # (P,)
    sigma_d = np.where(has, cfg.measured_disparity_sigma_px, np.nan)
    disparity = uv_left[:, 0] - u_right  # (P,)
    extra = None
    if cfg.oversize_tolerance is not None and cfg.object_size_m is not None:
        extra = oversize_sigma_px(pl, pr, disparity, cfg.object_size_m / rig.baseline_m,
                                  cfg.oversize_tolerance, cfg.oversize_min_points)  # (P,)
    xyz_cam, cov_cam = triangulate(uv_left, u_right, rig, sigma_d, extra)
    xyz, cov = rig.camera_to_world(xyz_cam), rig.covariance_to_world(cov_cam)  # (P, 3), (P, 3, 3)
    return xyz, cov + cfg.position_sigma_floor_m**2 * np.eye(3), disparity


def points_message(msg: schemas.DetectionsMsg, rig: StereoRig, cfg: StereoMatchConfig,
                   producer: str) -> schemas.PointsMsg:
    """One frame's detections -> its PointsMsg in world coordinates (the service's whole work, no I/O)."""
    (left, measured), (right, _) = detections_array(msg.left), detections_array(msg.right)
    pairs = match_stereo(left, right, rig, cfg, measured)  # (P, 2)
    points: list[schemas.Point3D] = []
    if len(pairs):
        pl, pr = left[pairs[:, 0]], right[pairs[:, 1]]
        xyz, cov, disparity = triangulate_pairs(pl, pr, measured[pairs[:, 0]], rig, cfg)
        scores = np.minimum(pl[:, 4], pr[:, 4])  # a point is as sure as its weaker view
        classes = np.where(pr[:, 4] > pl[:, 4], pr[:, 5], pl[:, 5]).astype(int)  # the surer view's class
        for i in range(len(pairs)):
            points.append(schemas.Point3D(
                position=tuple(map(float, xyz[i])), covariance=tuple(tuple(map(float, r)) for r in cov[i]),
                score=float(scores[i]), class_id=int(classes[i]), disparity_px=float(disparity[i]),
                left_box=tuple(map(float, pl[i, :4])), right_box=tuple(map(float, pr[i, :4])),
            ))
    return schemas.PointsMsg(
        **schemas.carried_header(msg, producer), points=points, unmatched_left=len(left) - len(pairs), unmatched_right=len(right) - len(pairs),
    )
