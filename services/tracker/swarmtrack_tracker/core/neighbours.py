"""Every pair of a query point and a data point within the query's own radius, on a grid.

scipy's cKDTree answers ``query_ball_point`` with one Python list per query, about 2.5 us each
on the 2-core machine: at ten thousand tracks a quarter of an update went there. Here one
compiled loop (numba) answers every query. The data points are sorted by the cell of a uniform
grid over them whose cells along z have consecutive keys, so the points of a run of cells along
z are one slice of the sorted points, found in a table of each cell's first point (by binary
search on a sparse grid); each query takes the runs that cover its ball's bounding box, and the
points in them are cut to the radius exactly. A few queries test every point instead. The cell is
twice a typical radius (the 90th percentile), so most queries take at most 4 runs of 2 cells; a
coasted track's wider ball takes more, and one over more cells than there are points is tested
against every point instead.
"""

from __future__ import annotations

import itertools

import numba
import numpy as np
from scipy.spatial import cKDTree

_EMPTY = np.empty(0, dtype=np.intp)
_TYPICAL_RADIUS_QUANTILE = 0.9
# Points spread over more cells than an int64 key can number (queries with tiny radii over an
# absurd box) fall back to the KD-tree.
_MAX_CELLS = 2.0**62
# Every pair is tested when there are at most this many (the grid's set-up, about 50 us, tests
# as many: 30 tracks' gating took 62 us on the grid, 10 us pair by pair) or at most this many per
# query and point (sorting the points into a grid costs about as much as testing them against 10
# queries: 55 births against nine thousand tracks took 0.44 ms on the grid, 2.4 ms pair by pair).
_BRUTE_FORCE_PAIRS = 10_000
_BRUTE_FORCE_PAIRS_PER_POINT = 8
# Up to this many cells per point, each cell's first sorted point is tabulated; on a sparser grid
# the runs are found by binary search instead.
_DENSE_CELLS_PER_POINT = 8


def pairs_within(queries: np.ndarray, radii: np.ndarray, points: np.ndarray):
    """Indices (query (K,), point (K,)) of every pair with |points[p] - queries[q]| <= radii[q].

    queries (N, 3), radii (N,) > 0, points (M, 3). The pairs come in no particular order.
    """
    num_queries, num_points = queries.shape[0], points.shape[0]
    if num_queries == 0 or num_points == 0:
        return _EMPTY, _EMPTY
    queries, points = np.ascontiguousarray(queries, dtype=float), np.ascontiguousarray(points, dtype=float)
    radii = np.ascontiguousarray(radii, dtype=float)
    pairs = num_queries * num_points
    if pairs <= _BRUTE_FORCE_PAIRS or pairs <= _BRUTE_FORCE_PAIRS_PER_POINT * (num_queries + num_points):
        return _all_pairs_within(queries, radii, points)
    rank = int(_TYPICAL_RADIUS_QUANTILE * (num_queries - 1))
    cell = 2.0 * float(np.partition(radii, rank)[rank])
    low, extent = _cell_bounds(points, cell)
    if not np.prod(extent) < _MAX_CELLS:
        return _tree_pairs(queries, radii, points)
    keys = _cell_keys(points, cell, low, extent)
    total_cells = int(np.prod(extent))
    if total_cells <= _DENSE_CELLS_PER_POINT * num_points:
        # Each cell's first sorted point tabulated, the points sorted by counting: a binary
        # search's unpredictable branches cost more than the rest of a query.
        order, first_of_cell = _counting_order(keys, total_cells)
    else:  # sparse: the runs found by binary search
        order, first_of_cell = np.argsort(keys), None
    return _grid_search(queries, radii, points[order], order, keys[order], first_of_cell, cell, low, extent)


@numba.njit(cache=True, nogil=True)
def _cell_bounds(points, cell):  # pragma: no cover (compiled)
    """The grid over the points (M, 3): its first cell (3,) and cells per axis (3,), whole floats
    (numpy's min over an (M, 3) array's rows is a strided reduction, slower than this)."""
    low, high = np.empty(3), np.empty(3)
    for axis in range(3):
        low[axis], high[axis] = np.inf, -np.inf
    for p in range(points.shape[0]):
        for axis in range(3):
            index = np.floor(points[p, axis] / cell)
            low[axis] = min(low[axis], index)
            high[axis] = max(high[axis], index)
    return low, high - low + 1.0


@numba.njit(cache=True, nogil=True)
def _all_pairs_within(queries, radii, points):  # pragma: no cover (compiled)
    """pairs_within by testing every pair."""
    query_out = np.empty(max(64, 4 * queries.shape[0]), dtype=np.intp)
    point_out = np.empty(query_out.size, dtype=np.intp)
    count = 0
    for q in range(queries.shape[0]):
        if count + points.shape[0] > query_out.size:
            query_out = _grown(query_out, count + points.shape[0])
            point_out = _grown(point_out, count + points.shape[0])
        for p in range(points.shape[0]):
            gap_x, gap_y, gap_z = points[p, 0] - queries[q, 0], points[p, 1] - queries[q, 1], points[p, 2] - queries[q, 2]
            if gap_x * gap_x + gap_y * gap_y + gap_z * gap_z <= radii[q] * radii[q]:
                query_out[count] = q
                point_out[count] = p
                count += 1
    return query_out[:count].copy(), point_out[:count].copy()


@numba.njit(cache=True, nogil=True)
def _cell_keys(points, cell, low, extent):  # pragma: no cover (compiled)
    """(M,) int64: each point's cell, numbered so that the cells along z are consecutive."""
    keys = np.empty(points.shape[0], dtype=np.int64)
    extent_y, extent_z = np.int64(extent[1]), np.int64(extent[2])
    for p in range(points.shape[0]):
        cell_x = np.int64(np.floor(points[p, 0] / cell) - low[0])
        cell_y = np.int64(np.floor(points[p, 1] / cell) - low[1])
        cell_z = np.int64(np.floor(points[p, 2] / cell) - low[2])
        keys[p] = (cell_x * extent_y + cell_y) * extent_z + cell_z
    return keys


@numba.njit(cache=True, nogil=True)
def _counting_order(keys, total_cells):  # pragma: no cover (compiled)
    """The points by cell (M,) and each cell's first position in that order (total_cells + 1,)."""
    first_of_cell = np.zeros(total_cells + 1, dtype=np.int64)
    for key in keys:
        first_of_cell[key + 1] += 1
    for key in range(1, total_cells + 1):
        first_of_cell[key] += first_of_cell[key - 1]
    order = np.empty(keys.size, dtype=np.int64)
    filled = first_of_cell[:-1].copy()  # each cell's next free position
    for p in range(keys.size):
        order[filled[keys[p]]] = p
        filled[keys[p]] += 1
    return order, first_of_cell


@numba.njit(cache=True, nogil=True)
def _grid_search(queries, radii, sorted_points, order, sorted_keys, first_of_cell, cell, low, extent):  # pragma: no cover
    """pairs_within over the points sorted by cell (``sorted_points`` = points[order], their keys
    ``sorted_keys``); each cell's first position ``first_of_cell``, or None: binary search."""
    num_points = sorted_points.shape[0]
    extent_y, extent_z = np.int64(extent[1]), np.int64(extent[2])
    query_out = np.empty(max(64, 4 * queries.shape[0]), dtype=np.intp)
    point_out = np.empty(query_out.size, dtype=np.intp)
    count = 0
    for q in range(queries.shape[0]):
        radius = radii[q]
        first_x, last_x, cells_x = _cell_range(queries[q, 0], radius, cell, low[0], extent[0])
        first_y, last_y, cells_y = _cell_range(queries[q, 1], radius, cell, low[1], extent[1])
        first_z, last_z, cells_z = _cell_range(queries[q, 2], radius, cell, low[2], extent[2])
        cells = cells_x * cells_y * cells_z
        if cells == 0.0:
            continue
        wide = cells > num_points  # every point is a candidate: one run over them all
        for x in range(0 if wide else first_x, 1 if wide else last_x + 1):
            for y in range(0 if wide else first_y, 1 if wide else last_y + 1):
                if wide:
                    start, stop = 0, num_points
                elif first_of_cell is not None:
                    base = (x * extent_y + y) * extent_z
                    start, stop = first_of_cell[base + first_z], first_of_cell[base + last_z + 1]
                else:
                    base = (x * extent_y + y) * extent_z
                    start = np.searchsorted(sorted_keys, base + first_z)
                    stop = np.searchsorted(sorted_keys, base + last_z + 1)
                if count + stop - start > query_out.size:  # room for every candidate of the run
                    query_out = _grown(query_out, count + stop - start)
                    point_out = _grown(point_out, count + stop - start)
                for s in range(start, stop):
                    gap_x = sorted_points[s, 0] - queries[q, 0]
                    gap_y = sorted_points[s, 1] - queries[q, 1]
                    gap_z = sorted_points[s, 2] - queries[q, 2]
                    if gap_x * gap_x + gap_y * gap_y + gap_z * gap_z <= radius * radius:
                        query_out[count] = q
                        point_out[count] = order[s]
                        count += 1
    return query_out[:count].copy(), point_out[:count].copy()


@numba.njit(cache=True, nogil=True)
def _cell_range(centre, radius, cell, low, extent):  # pragma: no cover (compiled)
    """The grid cells (first, last, how many as a float) a ball's extent along one axis covers."""
    first = max(np.floor((centre - radius) / cell) - low, 0.0)
    last = min(np.floor((centre + radius) / cell) - low, extent - 1.0)
    return np.int64(first), np.int64(last), max(last - first + 1.0, 0.0)


@numba.njit(cache=True, nogil=True)
def _grown(array, needed):  # pragma: no cover (compiled)
    """The index array (intp) with room for at least ``needed`` entries, its entries kept."""
    grown = np.empty(max(2 * array.size, needed), dtype=np.intp)
    for k in range(array.size):  # a loop: a slice assignment takes seconds to compile
        grown[k] = array[k]
    return grown


def _tree_pairs(queries: np.ndarray, radii: np.ndarray, points: np.ndarray):
    neighbours = cKDTree(points).query_ball_point(queries, radii)
    counts = np.fromiter(map(len, neighbours), dtype=np.intp, count=len(neighbours))  # (N,)
    point_idx = np.fromiter(itertools.chain.from_iterable(neighbours), dtype=np.intp, count=int(counts.sum()))
    return np.repeat(np.arange(queries.shape[0]), counts), point_idx
