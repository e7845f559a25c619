"""The cell grid of :mod:`pipeline.cluster.dbscan`: points sorted by cell, cells grouped in columns.

Cells are cubes of side just under ``eps / sqrt(3)``, so any two points of one cell are within
``eps``; a point's neighbours lie in the 5 x 5 x 5 block of cells around its own. Cells are keyed
x-major, z fastest, with two empty cells of margin on every side (an offset of up to two cells
never wraps into another column). The points are sorted by key, so a cell's points, and the cells
of one ``(x, y)`` column, are consecutive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numba import njit, prange

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

#: Cell side as a fraction of eps: under ``1 / sqrt(3)`` by a margin far above rounding.
SIDE_FRACTION = (1.0 - 1e-9) / math.sqrt(3.0)
#: Margin cells on each side of the occupied range (the reach of a cell is two cells).
MARGIN_CELLS = 2


@dataclass(frozen=True, eq=False)
class Grid:
    """Points sorted by cell key and the occupied cells and columns.

    Attributes
    ----------
    order : ndarray of shape (N,)
        Input index of each sorted point.
    xyz : ndarray of shape (N, 3)
        The points in the sorted order (the input's float64 coordinates, unchanged).
    start : ndarray of shape (cells + 1,)
        Cell ``c`` holds the sorted points ``start[c]:start[c + 1]``.
    keys : ndarray of shape (cells,)
        Cell keys, increasing; ``key = (ix * dims[1] + iy) * dims[2] + iz``.
    cz : ndarray of shape (cells,)
        ``iz`` of each cell (``keys % dims[2]``).
    col_start : ndarray of shape (columns + 1,)
        Column ``k`` holds the cells ``col_start[k]:col_start[k + 1]``.
    col_keys : ndarray of shape (columns,)
        Column keys ``ix * dims[1] + iy``, increasing.
    origin : ndarray of shape (3,)
        Corner of cell (0, 0, 0) less the margin, metres: a point's cell along an axis is
        ``floor((v - origin) / side_m) + MARGIN_CELLS``.
    dims : tuple of int
        Cells per axis, margins included.
    side_m : float
        Cell side, metres.
    """

    order: IntArray
    xyz: FloatArray
    start: IntArray
    keys: IntArray
    cz: IntArray
    col_start: IntArray
    col_keys: IntArray
    origin: FloatArray
    dims: tuple[int, int, int]
    side_m: float

    @property
    def n_cells(self) -> int:
        return len(self.keys)

    @property
    def nbytes(self) -> int:
        """Bytes held by the grid's arrays."""
        arrays = (self.order, self.xyz, self.start, self.keys, self.cz, self.col_start)
        return sum(a.nbytes for a in arrays) + self.col_keys.nbytes


def build_grid(points: FloatArray, eps_m: float) -> Grid:
    """Bin finite (N, 3) float64 points (N >= 1) into cells of side ``eps_m * SIDE_FRACTION``."""
    side = eps_m * SIDE_FRACTION
    origin = points.min(axis=0)
    # floor((v - origin) / side) is monotonic in v: the largest cell is the largest point's.
    top = np.floor((points.max(axis=0) - origin) / side)
    dims_f = top + 1 + 2 * MARGIN_CELLS
    if float(np.prod(dims_f)) >= 2.0**62:
        raise ValueError(
            f"the points span too many cells of side eps / sqrt(3) ({side:.3g} m): "
            f"{dims_f.astype(np.int64).tolist()} per axis"
        )
    dims = (int(dims_f[0]), int(dims_f[1]), int(dims_f[2]))
    keys = cell_keys(points, origin, side, dims[1], dims[2])
    order = np.argsort(keys)
    xyz, sorted_keys = gather(points, keys, order)
    new = np.empty(len(keys), dtype=bool)
    new[0] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=new[1:])
    starts = np.flatnonzero(new)
    cell_key = sorted_keys[starts]
    columns = cell_key // dims[2]
    new_col = np.empty(len(columns), dtype=bool)
    new_col[0] = True
    np.not_equal(columns[1:], columns[:-1], out=new_col[1:])
    col_first = np.flatnonzero(new_col)
    return Grid(
        order=order,
        xyz=xyz,
        start=np.append(starts, len(keys)),
        keys=cell_key,
        cz=cell_key % dims[2],
        col_start=np.append(col_first, len(columns)),
        col_keys=columns[col_first],
        origin=origin,
        dims=dims,
        side_m=side,
    )


@njit(cache=True, parallel=True)
def cell_keys(
    points: FloatArray, origin: FloatArray, side: float, dim1: int, dim2: int
) -> IntArray:
    """(N,) cell key of each point."""
    keys = np.empty(points.shape[0], dtype=np.int64)
    m = MARGIN_CELLS
    for i in prange(points.shape[0]):
        ix = np.int64(np.floor((points[i, 0] - origin[0]) / side)) + m
        iy = np.int64(np.floor((points[i, 1] - origin[1]) / side)) + m
        iz = np.int64(np.floor((points[i, 2] - origin[2]) / side)) + m
        keys[i] = (ix * dim1 + iy) * dim2 + iz
    return keys


@njit(cache=True, parallel=True)
def gather(points: FloatArray, keys: IntArray, order: IntArray) -> tuple[FloatArray, IntArray]:
    """The points and keys in the sorted order."""
    n = len(order)
    xyz = np.empty((n, 3), dtype=np.float64)
    sorted_keys = np.empty(n, dtype=np.int64)
    for i in prange(n):
        k = order[i]
        xyz[i, 0] = points[k, 0]
        xyz[i, 1] = points[k, 1]
        xyz[i, 2] = points[k, 2]
        sorted_keys[i] = keys[k]
    return xyz, sorted_keys


def eps_squared_bound(eps_m: float) -> float:
    """The largest float64 ``t`` with ``sqrt(t) <= eps_m``: ``d2 <= t`` iff ``sqrt(d2) <= eps_m``
    (``sqrt`` is correctly rounded and monotonic), so squared distances give the same neighbours
    as the distances that scikit-learn and ``cKDTree`` compare."""
    t = eps_m * eps_m
    while math.sqrt(t) > eps_m:
        t = math.nextafter(t, 0.0)
    while math.sqrt(math.nextafter(t, math.inf)) <= eps_m:
        t = math.nextafter(t, math.inf)
    return t
