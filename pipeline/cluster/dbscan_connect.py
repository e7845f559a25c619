"""Compiled (numba) connectivity of the core cells of :mod:`pipeline.cluster.dbscan`.

A union-find over the cells that hold core points: two neighbour cells (within the 5 x 5 x 5 block)
are joined by the first core pair within eps found (early exit), and not tested at all once they are
in one set. Only forward neighbours are visited (larger keys: the cells above in the same column
and the 12 columns after it), so each pair of cells is seen once.

In parallel: the columns are split into parts of about equal point counts; each part joins the
pairs inside it in its own range of the parent array (no two threads write the same entry), then
the pairs that cross into a later part (from the last two x-slabs of columns of each part) are
joined in one pass. Every pair of neighbour core cells is tested or already joined, so the sets are
exactly DBSCAN's clusters of core points.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from pipeline.cluster.dbscan_kernels import FORWARD_DXY as _FORWARD
from pipeline.cluster.dbscan_kernels import frac, gap, neighbour_columns


@njit(cache=True, inline="always")
def _find(parent: np.ndarray, a: int) -> int:
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@njit(cache=True)
def _witness(
    xyz: np.ndarray,
    origin: np.ndarray,
    side: float,
    start: np.ndarray,
    core: np.ndarray,
    a: int,
    b: int,
    dx: int,
    dy: int,
    dz: int,
    eps2: float,
    reach2_skip: float,
) -> bool:
    """Is a core point of cell ``a`` within eps of a core point of cell ``b`` (``dx, dy, dz``
    cells away)? Stops at the first such pair; skips the points of ``a`` out of reach of ``b``."""
    for i in range(start[a], start[a + 1]):
        if not core[i]:
            continue
        gx = gap(dx, frac(xyz[i, 0], origin[0], side))
        gy = gap(dy, frac(xyz[i, 1], origin[1], side))
        gz = gap(dz, frac(xyz[i, 2], origin[2], side))
        if gx * gx + gy * gy + gz * gz > reach2_skip:
            continue
        px, py, pz = xyz[i, 0], xyz[i, 1], xyz[i, 2]
        for q in range(start[b], start[b + 1]):
            if core[q]:
                ex = xyz[q, 0] - px
                ey = xyz[q, 1] - py
                ez = xyz[q, 2] - pz
                if (ex * ex + ey * ey) + ez * ez <= eps2:
                    return True
    return False


@njit(cache=True)
def _join_columns(
    first_col: int,
    end_col: int,
    j_min_cell: int,
    j_end_cell: int,
    xyz: np.ndarray,
    origin: np.ndarray,
    side: float,
    start: np.ndarray,
    core: np.ndarray,
    has_core: np.ndarray,
    cz: np.ndarray,
    col_start: np.ndarray,
    col_keys: np.ndarray,
    dim1: int,
    eps2: float,
    reach2_skip: float,
    parent: np.ndarray,
) -> None:
    """Joins the core cells of the columns ``first_col:end_col`` with their forward neighbours
    among the cells ``j_min_cell:j_end_cell``."""
    lo = np.zeros(len(_FORWARD), dtype=np.int64)
    hi = np.zeros(len(_FORWARD), dtype=np.int64)
    pos = np.zeros(len(_FORWARD), dtype=np.int64)
    ptr = np.zeros(len(_FORWARD), dtype=np.int64)
    for col in range(first_col, end_col):
        c0, c1 = col_start[col], col_start[col + 1]
        fresh = col == first_col
        neighbour_columns(col, col_keys, col_start, dim1, _FORWARD, pos, lo, hi, fresh)
        ptr[:] = lo
        for c in range(c0, c1):
            if not has_core[c]:
                continue
            z = cz[c]
            for k in range(-1, len(_FORWARD)):
                if k < 0:  # the same column, up to two cells up
                    j, end, dx, dy = c + 1, c1, 0, 0
                else:
                    while ptr[k] < hi[k] and cz[ptr[k]] < z - 2:
                        ptr[k] += 1
                    j, end, dx, dy = ptr[k], hi[k], _FORWARD[k, 0], _FORWARD[k, 1]
                while j < end and cz[j] <= z + 2:
                    if has_core[j] and j_min_cell <= j < j_end_cell:
                        ra, rb = _find(parent, c), _find(parent, j)
                        if ra != rb and _witness(
                            xyz, origin, side, start, core, c, j, dx, dy, cz[j] - z, eps2,
                            reach2_skip,
                        ):  # fmt: skip
                            parent[max(ra, rb)] = min(ra, rb)
                    j += 1


@njit(cache=True, parallel=True)
def connect_cells(
    xyz: np.ndarray,
    origin: np.ndarray,
    side: float,
    start: np.ndarray,
    core: np.ndarray,
    cz: np.ndarray,
    col_start: np.ndarray,
    col_keys: np.ndarray,
    dim1: int,
    eps2: float,
    reach2_skip: float,
    part_cols: np.ndarray,
) -> np.ndarray:
    """(cells,) the root cell of each cell's cluster, -1 for cells without core points.
    ``part_cols`` (parts + 1,) are increasing column indices from 0 to the number of columns."""
    n_cells = len(start) - 1
    parent = np.arange(n_cells)
    has_core = np.zeros(n_cells, dtype=np.bool_)
    for c in range(n_cells):
        for i in range(start[c], start[c + 1]):
            if core[i]:
                has_core[c] = True
                break
    n_parts = len(part_cols) - 1
    args = (xyz, origin, side, start, core, has_core, cz, col_start, col_keys, dim1, eps2)
    for p in prange(n_parts):
        c0, c1 = part_cols[p], part_cols[p + 1]
        _join_columns(c0, c1, col_start[c0], col_start[c1], *args, reach2_skip, parent)
    for p in range(n_parts - 1):
        c0, c1 = part_cols[p], part_cols[p + 1]
        # Forward columns are at most 2 * dim1 + 2 keys on: only these reach the next part.
        reach = max(c0, np.searchsorted(col_keys, col_keys[c1] - 2 * dim1 - 2))
        _join_columns(reach, c1, col_start[c1], n_cells, *args, reach2_skip, parent)
    root = np.full(n_cells, -1, dtype=np.int64)
    for c in range(n_cells):
        if has_core[c]:
            root[c] = _find(parent, c)
    return root
