"""Checks of the tracker's input: shapes, finiteness, symmetric positive-definite covariances."""

from __future__ import annotations

import numba
import numpy as np


def validate_classes(classes, count: int, n_classes: int) -> np.ndarray:
    """(M,) int64 class ids of the detections, all 0 (drone) when None; ValueError naming the fault."""
    if classes is None:
        return np.zeros(count, dtype=np.int64)
    classes = np.asarray(classes)
    if classes.shape != (count,) or (count and not np.issubdtype(classes.dtype, np.integer)):
        raise ValueError(f"classes must be ({count},) integers, got {classes.shape} {classes.dtype}")
    if count and (classes.min() < 0 or classes.max() >= n_classes):
        raise ValueError(f"class ids must be in [0, {n_classes}), got {classes.min()}..{classes.max()}")
    return classes.astype(np.int64, copy=False)


def validate_detections(positions, covariances, scores):
    """Detections as float arrays (M, 3), (M, 3, 3), (M,); ValueError naming what is wrong."""
    positions = np.asarray(positions, dtype=float)
    covariances = np.asarray(covariances, dtype=float)
    scores = np.asarray(scores, dtype=float)
    if positions.size == 0 and covariances.size == 0 and scores.size == 0:
        return np.empty((0, 3)), np.empty((0, 3, 3)), np.empty(0)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise ValueError(f"positions must have shape (M, 3), got {positions.shape}")
    count = positions.shape[0]
    if covariances.shape != (count, 3, 3):
        raise ValueError(f"covariances must have shape ({count}, 3, 3), got {covariances.shape}")
    if scores.shape != (count,):
        raise ValueError(f"scores must have shape ({count},), got {scores.shape}")
    for name, values in (("positions", positions), ("covariances", covariances),
                         ("scores", scores)):
        if not np.all(np.isfinite(values)):
            raise ValueError(f"{name} must be finite")
    if not _symmetric(covariances):
        raise ValueError("covariances must be symmetric")
    doubtful = ~_clearly_positive_definite(covariances)
    try:
        if doubtful.any():
            np.linalg.cholesky(covariances[doubtful])
    except np.linalg.LinAlgError:
        bad = int(np.argmin(np.linalg.eigvalsh(covariances)[:, 0]))
        raise ValueError(f"covariances must be positive definite (row {bad} is not)") from None
    return positions, covariances, scores


def _symmetric(matrices: np.ndarray) -> bool:
    """np.allclose(matrices, their transposes, rtol=1e-9, atol=1e-15) for finite (M, 3, 3), on the
    three off-diagonal pairs only (a diagonal always passes), in a compiled loop: allclose's full
    pass cost a tenth of a ten-thousand-point update."""
    return bool(_symmetric_entries(matrices))


@numba.njit(cache=True, nogil=True)
def _symmetric_entries(matrices):  # pragma: no cover (compiled)
    for k in range(matrices.shape[0]):
        for i, j in ((0, 1), (0, 2), (1, 2)):
            upper, lower = matrices[k, i, j], matrices[k, j, i]
            # allclose tests each entry against its mirror, and the mirror against it.
            if not abs(upper - lower) <= 1e-15 + 1e-9 * min(abs(upper), abs(lower)):
                return False
    return True


# A pivot above this share of its diagonal entry is positive whatever the rounding of its
# computation (about 1e-16 of the diagonal).
_PIVOT_MARGIN = 1e-9


def _clearly_positive_definite(matrices: np.ndarray) -> np.ndarray:
    """(M,) bool: the symmetric 3x3 matrices (M, 3, 3) whose Cholesky pivots, in closed form, are
    positive by a margin far above rounding, so np.linalg.cholesky (called on the others only:
    on a stack it is dominated by per-matrix overhead) would accept them too."""
    return _pivots_clearly_positive(matrices, _PIVOT_MARGIN)


# error_model numpy: a zero pivot gives inf or nan (not clearly positive), not an exception.
@numba.njit(cache=True, nogil=True, error_model="numpy")
def _pivots_clearly_positive(matrices, margin):  # pragma: no cover (compiled)
    clear = np.empty(matrices.shape[0], dtype=np.bool_)
    for k in range(matrices.shape[0]):
        a00, a01, a02 = matrices[k, 0, 0], matrices[k, 0, 1], matrices[k, 0, 2]
        a11, a12, a22 = matrices[k, 1, 1], matrices[k, 1, 2], matrices[k, 2, 2]
        pivot_1 = a11 - a01 * a01 / a00
        pivot_2 = a22 - a02 * a02 / a00 - (a12 - a02 * a01 / a00) ** 2 / pivot_1
        clear[k] = (a00 > 0) and (pivot_1 > margin * a11) and (pivot_2 > margin * a22)
    return clear
