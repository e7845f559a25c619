"""Exact DBSCAN for large 3-D point sets: a grid of cells of side ``eps / sqrt(3)`` and compiled
kernels that never list neighbour pairs.

Same definition as Ester et al. (1996) and scikit-learn: a point is *core* when at least
``min_samples`` points (itself included) lie within ``eps_m`` (distance ``<= eps_m``); core points
within ``eps_m`` of each other share a cluster; a non-core point within ``eps_m`` of a core point is a
*border* point of the cluster of its nearest core point (scikit-learn takes the first one found;
nearest is the deterministic choice, the lowest input index among equally near ones); all others are
noise (-1).

The method is that of the fastest exact algorithms (Gunawan 2013; Gan and Tao 2015; Wang, Gu and
Shun 2020), on the grid of :mod:`pipeline.cluster.dbscan_grid` (any two points of a cell are
within ``eps_m``; a point's neighbours are in the 5 x 5 x 5 cells around its own), with the
kernels of :mod:`pipeline.cluster.dbscan_kernels`:

1. *Core flags*: a cell of at least ``min_samples`` points makes all of them core with no distance
   test. A point of a sparser cell counts its cell, adds whole cells that lie wholly within
   ``eps_m`` of it, tests the points of the cells that are partly within reach, skips the others,
   and stops counting at ``min_samples``. A point that ends below ``min_samples`` has had all its
   neighbours visited: up to 15 of them are kept for step 3.
2. *Core cells* (:mod:`pipeline.cluster.dbscan_connect`): a union-find over the cells that hold
   core points; two neighbour cells are joined by the first core pair within ``eps_m`` found
   (early exit), and not tested at all once they are already in one cluster. No pair is ever
   listed.
3. *Border points*: each non-core point takes the cluster of its nearest core point within
   ``eps_m``, among its kept neighbours (or, when it had more, by walking its block again).

Distances are the input's float64 coordinates, ``sqrt((dx^2 + dy^2) + dz^2) <= eps_m`` (as
``cKDTree`` computes them), compared exactly through squared distances. Labels are numbered by first
appearance in the input order, so results are reproducible.

Memory is linear in the points and cells (:func:`dbscan_memory_bytes`): about 100 bytes per point
beside the input at the paper's ``min_samples`` of 10, and never a list of pairs.

The kernels run on numba's threads (``numba.set_num_threads`` or ``NUMBA_NUM_THREADS``); the result
does not depend on their number.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from pipeline.cluster import dbscan_kernels as kernels
from pipeline.cluster.dbscan_connect import connect_cells
from pipeline.cluster.dbscan_grid import SIDE_FRACTION, Grid, build_grid, eps_squared_bound

if "NUMBA_THREADING_LAYER_PRIORITY" not in os.environ and "NUMBA_THREADING_LAYER" not in os.environ:
    # OpenMP first: safe for kernels launched from several threads at once (the job worker), and
    # numba would otherwise try the older TBB that Open3D loads and warn about it.
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]  # type: ignore[attr-defined]

#: Cell shortcuts of step 1 (dense cells core as a whole, cells wholly within reach counted
#: without tests). Off, every neighbour count is tested point by point (for the tests).
_SHORTCUTS = True
#: Relative margin of the pruning tests in cells (far above rounding, far below any effect).
_REACH_MARGIN = 1e-6
#: Neighbours kept per point of a sparse cell for the border step (at most ``min_samples - 1``).
_KEPT_NEIGHBOURS = 15
#: Blocks of columns a thread takes at a time (dynamic scheduling: a thread that the machine's
#: other work slows down takes fewer).
_CHUNK_BLOCKS = 4
#: Fewer points than this are clustered on one thread: the work is a few tens of milliseconds, and
#: waking and joining the other threads (OpenMP's spinning threads, on a busy machine) costs more.
_PARALLEL_MIN_POINTS = 200_000
#: Parts of the connectivity step per thread, and the fewest columns in a part.
_PARTS_PER_THREAD = 4
_MIN_PART_COLUMNS = 64


@dataclass(frozen=True)
class DbscanResult:
    """Labels per point (-1 noise, else 0..n_clusters-1) and the core mask."""

    labels: npt.NDArray[np.int32]
    core: npt.NDArray[np.bool_]

    @property
    def n_clusters(self) -> int:
        return int(self.labels.max()) + 1 if self.labels.size else 0


def dbscan(points: npt.ArrayLike, *, eps_m: float = 0.1, min_samples: int = 10) -> DbscanResult:
    """Cluster (N, 3) points with DBSCAN.

    Parameters
    ----------
    points : array-like of shape (N, 3)
        Metres; must be finite.
    eps_m : float, default=0.1
        Neighbourhood radius (the paper's 0.1 m).
    min_samples : int, default=10
        Points (including the point itself) within ``eps_m`` for a core point (the paper's 10).

    Returns
    -------
    DbscanResult
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    if not math.isfinite(eps_m) or eps_m <= 0:
        raise ValueError(f"eps_m must be > 0, got {eps_m}")
    if isinstance(min_samples, bool) or not isinstance(min_samples, int) or min_samples < 1:
        raise ValueError(f"min_samples must be an integer >= 1, got {min_samples!r}")
    n = len(pts)
    if n == 0:
        return DbscanResult(np.full(0, -1, dtype=np.int32), np.zeros(0, dtype=bool))
    if not np.isfinite(pts.sum()) and not np.all(np.isfinite(pts)):
        raise ValueError("points must be finite (drop NaN rows first)")

    threads = numba.get_num_threads()
    if n < _PARALLEL_MIN_POINTS and threads > 1:
        numba.set_num_threads(1)  # for this thread's kernel launches only
        try:
            return _dbscan(pts, eps_m, min_samples)
        finally:
            numba.set_num_threads(threads)
    return _dbscan(pts, eps_m, min_samples)


def _dbscan(pts: npt.NDArray[np.float64], eps_m: float, min_samples: int) -> DbscanResult:
    n = len(pts)
    grid = build_grid(pts, eps_m)
    reach2 = (1.0 / SIDE_FRACTION) ** 2
    sure, skip = reach2 * (1 - _REACH_MARGIN), reach2 * (1 + _REACH_MARGIN)
    eps2 = eps_squared_bound(eps_m)
    counts = np.diff(grid.start)
    rows = counts * (counts < min_samples) if _SHORTCUTS else counts
    slot_base = np.cumsum(rows) - rows
    index = np.int32 if n < 2**31 else np.int64
    buf = np.empty((int(rows.sum()), min(min_samples - 1, _KEPT_NEIGHBOURS)), dtype=index)
    del counts, rows
    g = grid
    xyz, origin, side, start, cz = g.xyz, g.origin, g.side_m, g.start, g.cz
    col_start, col_keys, dim1 = g.col_start, g.col_keys, g.dims[1]
    with numba.parallel_chunksize(_CHUNK_BLOCKS):
        core, found = kernels.core_flags(
            xyz, origin, side, start, cz, col_start, col_keys, dim1,
            min_samples, eps2, sure, skip, _SHORTCUTS, slot_base, buf,
        )  # fmt: skip
    core_in = np.empty(n, dtype=bool)
    core_in[grid.order] = core
    with numba.parallel_chunksize(1):
        root = connect_cells(
            xyz, origin, side, start, core, cz, col_start, col_keys, dim1, eps2, skip,
            _parts(grid),
        )  # fmt: skip
    with numba.parallel_chunksize(_CHUNK_BLOCKS):
        point_root = kernels.attach_points(
            xyz, origin, side, g.order, start, core, cz, col_start, col_keys, dim1,
            eps2, skip, slot_base, buf, found, root,
        )  # fmt: skip
    del buf, found, root
    labels = kernels.number_by_first_appearance(point_root, grid.order)
    return DbscanResult(labels, core_in)


def _parts(grid: Grid) -> npt.NDArray[np.int64]:
    """Column boundaries of the connectivity step's parts, of about equal point counts."""
    n_cols = len(grid.col_keys)
    n_parts = max(1, min(numba.get_num_threads() * _PARTS_PER_THREAD, n_cols // _MIN_PART_COLUMNS))
    points = np.cumsum(np.diff(grid.start[grid.col_start]))
    cuts = np.searchsorted(points, points[-1] * np.arange(1, n_parts) / n_parts)
    return np.unique(np.concatenate([[0], cuts, [n_cols]])).astype(np.int64)


def dbscan_memory_bytes(n_points: int, n_cells: int, min_samples: int) -> int:
    """Working memory of :func:`dbscan` beside its float64 input, at most, in bytes: its live
    arrays (the allocator may keep freed pages besides).

    Per point: the sorted copy (24), the input order (8), the core flags (2), the cluster of
    each sorted point (8), the labels (4) and, for a point of a sparse cell, its kept neighbours
    and count (``4 * min(min_samples - 1, 15) + 8``); while the grid is built the cell keys and
    the sort's copy of them (16) instead. Per cell: start, key, ``iz``, counts, slot, parent,
    root, flags, first point and number (about 100).
    """
    kept = 4 * min(min_samples - 1, _KEPT_NEIGHBOURS) + 8
    return (24 + 8 + 2 + 8 + 4 + max(kept, 16)) * n_points + 100 * n_cells
