"""Every pair of a query point and a data point within the query's own radius, on a grid.

scipy's cKDTree answers ``query_ball_point`` with one Python list per query, about 2.5 us each
on the 2-core machine: at ten thousand tracks a quarter of an update went there. Here numpy
answers every query at once. The data points are sorted by the cell of a uniform grid whose
cells along z have consecutive keys, so the points of a run of cells along z are one slice of
the sorted points; each query takes the runs that cover its ball's bounding box, and the
points in them are cut to the radius exactly. The cell is twice a typical radius (the 90th
percentile), so most queries take at most 4 runs of 2 cells; a coasted track's wider ball takes
more, and one over more cells than there are points is tested against every point instead
(as every pair is when there are few).
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial import cKDTree

_EMPTY = np.empty(0, dtype=np.intp)
_TYPICAL_RADIUS_QUANTILE = 0.9
# A grid whose cell keys would not be exact in a float64 (queries spread over an absurd box for
# their radii) falls back to the KD-tree.
_MAX_CELLS = 2**52
# Up to this many cells per query and point, each cell's first sorted point is tabulated (a
# bincount); on a sparser grid the runs are found by binary search instead.
_DENSE_CELLS_PER_POINT = 8
# Up to this many query-point pairs, every pair is tested: a grid's few dozen numpy calls cost
# more than that (about a hundred targets; measured on the bench scene).
_BRUTE_FORCE_PAIRS = 12_000
# Queries are answered this many at a time, so that the candidates' arrays stay small (as the
# filter's steps do, see kalman.CHUNK_TRACKS).
_CHUNK_QUERIES = 2048


def pairs_within(queries: np.ndarray, radii: np.ndarray, points: np.ndarray):
    """Indices (query (K,), point (K,)) of every pair with |points[p] - queries[q]| <= radii[q].

    queries (N, 3), radii (N,) > 0, points (M, 3). The pairs come in no particular order.
    """
    num_queries, num_points = queries.shape[0], points.shape[0]
    if num_queries == 0 or num_points == 0:
        return _EMPTY, _EMPTY
    if num_queries * num_points <= _BRUTE_FORCE_PAIRS:
        gaps = queries[:, None, :] - points[None, :, :]  # (N, M, 3)
        return np.nonzero(np.einsum("nmi,nmi->nm", gaps, gaps) <= radii[:, None] ** 2)
    rank = int(_TYPICAL_RADIUS_QUANTILE * (num_queries - 1))
    cell = 2.0 * float(np.partition(radii, rank)[rank])
    # Cell coordinates are whole floats until they become keys (exact below 2**53).
    scaled_queries, scaled_radii = queries / cell, (radii / cell)[:, None]
    first_cells = np.floor(scaled_queries - scaled_radii)  # (N, 3) each ball's box
    spans = np.floor(scaled_queries + scaled_radii) - first_cells + 1  # (N, 3) its cells per axis
    wide = spans[:, 0] * spans[:, 1] * spans[:, 2] > num_points
    narrow = np.flatnonzero(~wide)
    grid = _Grid(points / cell, first_cells[narrow], spans[narrow]) if narrow.size else None
    if grid is not None and not grid.feasible:
        return _tree_pairs(queries, radii, points)

    # Per axis: a gather from a contiguous column is several times faster than one of (C, 3) rows.
    query_axes = [np.ascontiguousarray(queries[:, axis]) for axis in range(3)]
    point_axes = [np.ascontiguousarray(points[:, axis]) for axis in range(3)]

    def within(query_idx, point_idx):
        distance_sq = sum((point_axes[axis][point_idx] - query_axes[axis][query_idx]) ** 2 for axis in range(3))
        inside = distance_sq <= radii[query_idx] ** 2
        return query_idx[inside], point_idx[inside]

    found = []
    for start in range(0, narrow.size, _CHUNK_QUERIES):
        rows = narrow[start:start + _CHUNK_QUERIES]
        query_idx, point_idx = grid.candidates(first_cells[rows], spans[rows])
        found.append(within(rows[query_idx], point_idx))
    for row in np.flatnonzero(wide):  # every point is a candidate of these few
        found.append(within(np.full(num_points, row), np.arange(num_points)))
    return np.concatenate([q for q, _ in found]), np.concatenate([p for _, p in found])


class _Grid:
    """The points (M, 3), in cell units, sorted by cell on a grid over the given boxes of cells
    (their first cells (N, 3) and cells per axis (N, 3)), and one cell more on every side, where
    every point outside all the boxes is put (clipped): no box reaches it."""

    def __init__(self, scaled_points: np.ndarray, first_cells: np.ndarray, spans: np.ndarray) -> None:
        self.low = first_cells.min(axis=0) - 1
        extent = (first_cells + spans).max(axis=0) - self.low + 1  # (3,)
        self.feasible = bool(np.prod(extent) < _MAX_CELLS)
        if not self.feasible:
            return
        self.strides = (extent[1] * extent[2], extent[2], 1.0)
        point_keys = _keys(np.clip(np.floor(scaled_points) - self.low, 0, extent - 1), self.strides).astype(np.intp)
        self.order = np.argsort(point_keys)  # the points by cell (within a cell in no order)
        total_cells = int(np.prod(extent))
        if total_cells <= _DENSE_CELLS_PER_POINT * (point_keys.size + first_cells.shape[0]):
            self.first_of_cell = np.zeros(total_cells + 1, dtype=np.intp)
            np.cumsum(np.bincount(point_keys, minlength=total_cells), out=self.first_of_cell[1:])
        else:
            self.first_of_cell, self.sorted_keys = None, point_keys[self.order]

    def candidates(self, first_cells: np.ndarray, spans: np.ndarray):
        """(query (C,), point (C,)): every point in each query's box of cells."""
        # Every run of z-cells of every box: (query, x step, y step), a box's runs x-major.
        run_query, within = _ranges((spans[:, 0] * spans[:, 1]).astype(np.intp))  # (R,)
        span_y = spans[run_query, 1]
        x_step = np.floor(within / span_y)  # whole numbers: exact
        run_keys = (_keys(first_cells - self.low, self.strides)[run_query] + x_step * self.strides[0]
                    + (within - x_step * span_y) * self.strides[1]).astype(np.intp)
        run_ends = run_keys + spans[run_query, 2].astype(np.intp)  # (R,) one past the run's last cell
        if self.first_of_cell is not None:
            starts, stops = self.first_of_cell[run_keys], self.first_of_cell[run_ends]
        else:
            starts, stops = np.searchsorted(self.sorted_keys, run_keys), np.searchsorted(self.sorted_keys, run_ends)
        run, offset = _ranges(stops - starts)  # (C,) one candidate per point of each run
        return run_query[run], self.order[starts[run] + offset]


def _keys(cells: np.ndarray, strides) -> np.ndarray:
    """(K,) keys of cells (K, 3) (whole floats): elementwise, as numpy has no fast integer matmul."""
    return cells[:, 0] * strides[0] + cells[:, 1] * strides[1] + cells[:, 2]


def _ranges(counts: np.ndarray):
    """For counts (N,): (owner (T,), position (T,)) listing 0..counts[i]-1 for every i in turn."""
    owner = np.repeat(np.arange(counts.size), counts)
    return owner, np.arange(owner.size) - (np.cumsum(counts) - counts)[owner]


def _tree_pairs(queries: np.ndarray, radii: np.ndarray, points: np.ndarray):
    neighbours = cKDTree(points).query_ball_point(queries, radii)
    counts = np.fromiter(map(len, neighbours), dtype=np.intp, count=len(neighbours))  # (N,)
    point_idx = np.fromiter(itertools.chain.from_iterable(neighbours), dtype=np.intp, count=int(counts.sum()))
    return np.repeat(np.arange(queries.shape[0]), counts), point_idx
