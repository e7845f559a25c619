"""Exact DBSCAN for large 3-D point sets, using a fine grid to skip most distance tests.

Same definition as Ester et al. (1996) and scikit-learn: a point is *core* when at least
``min_samples`` points (itself included) lie within ``eps_m``; core points within ``eps_m`` of each
other share a cluster; a non-core point within ``eps_m`` of a core point is a *border* point of the
cluster of its nearest core point (scikit-learn takes the first one found; nearest is the deterministic
choice); all others are noise (-1).

Points are binned into cubic cells of side ``s = eps_m / (2 sqrt(3))``. For a cell offset ``d`` (in
cells), two points of cells ``d`` apart are at most ``s * |(|d| + 1)|`` and at least
``s * |max(|d| - 1, 0)|`` apart. So:

1. *Core flags*: a cell's own count plus the counts of its *sure* neighbours (offsets whose largest
   distance is ``<= eps_m``) is a lower bound of each of its points' neighbour count, and the counts over
   all *reachable* offsets an upper bound. Only points of cells between the bounds are counted exactly
   (``cKDTree.query_ball_point(..., return_length=True)``).
2. *Core connectivity*: cells with core points that are sure neighbours are connected without a distance
   test. Connected components of that cell graph are then joined by exact core-pair tests only between
   cells that are reachable but not sure neighbours and whose components differ (the frontier), which is
   a small part of a dense map.

Labels are numbered by first appearance in the input order, so results are reproducible.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

IntArray = npt.NDArray[np.int64]
_SURE = np.array(
    [d for d in itertools.product(range(-2, 3), repeat=3)
     if d != (0, 0, 0) and sum((abs(v) + 1) ** 2 for v in d) <= 12],
    dtype=np.int64,
)  # fmt: skip
_REACH = np.array(
    [d for d in itertools.product(range(-4, 5), repeat=3)
     if d != (0, 0, 0) and sum(max(abs(v) - 1, 0) ** 2 for v in d) <= 12],
    dtype=np.int64,
)  # fmt: skip
_PAD = 5


@dataclass(frozen=True)
class DbscanResult:
    """Labels per point (-1 noise, else 0..n_clusters-1) and the core mask."""

    labels: npt.NDArray[np.int32]
    core: npt.NDArray[np.bool_]

    @property
    def n_clusters(self) -> int:
        return int(self.labels.max()) + 1 if self.labels.size else 0


class _Grid:
    """Occupied cells with O(log C) lookup of a cell's neighbour at a given offset."""

    def __init__(self, points: npt.NDArray[np.float64], side_m: float) -> None:
        ijk = np.floor((points - points.min(axis=0)) / side_m).astype(np.int64) + _PAD
        dims = ijk.max(axis=0) + _PAD + 1
        self.strides = np.array([dims[1] * dims[2], dims[2], 1], dtype=np.int64)
        keys = ijk @ self.strides
        self.keys, self.cell_of_point, self.counts = np.unique(
            keys, return_inverse=True, return_counts=True
        )
        self.cell_of_point = self.cell_of_point.reshape(-1)

    def neighbour(self, cells: IntArray, offset: npt.NDArray[np.int64]) -> IntArray:
        """Index of the cell at ``offset`` from each of ``cells``, or -1 when unoccupied."""
        target = self.keys[cells] + int(offset @ self.strides)
        pos = np.searchsorted(self.keys, target)
        pos[pos >= len(self.keys)] = 0
        return np.where(self.keys[pos] == target, pos, -1)

    def neighbour_count_sum(self, offsets: npt.NDArray[np.int64]) -> IntArray:
        cells = np.arange(len(self.keys))
        total = self.counts.astype(np.int64).copy()
        for offset in offsets:
            nb = self.neighbour(cells, offset)
            total += np.where(nb >= 0, self.counts[nb], 0)
        return total


def dbscan(
    points: npt.ArrayLike, *, eps_m: float = 0.1, min_samples: int = 10, workers: int = -1
) -> DbscanResult:
    """Cluster (N, 3) points with DBSCAN.

    Parameters
    ----------
    points : array-like of shape (N, 3)
        Metres; must be finite.
    eps_m : float, default=0.1
        Neighbourhood radius (the paper's 0.1 m).
    min_samples : int, default=10
        Points (including the point itself) within ``eps_m`` for a core point (the paper's 10).
    workers : int, default=-1
        Threads for the exact neighbour counts and nearest-core queries (-1: all cores).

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
    labels = np.full(n, -1, dtype=np.int32)
    if n == 0:
        return DbscanResult(labels, np.zeros(0, dtype=bool))
    if not np.all(np.isfinite(pts)):
        raise ValueError("points must be finite (drop NaN rows first)")

    side = eps_m / (2.0 * math.sqrt(3.0))
    grid = _Grid(pts, side)
    core = _core_mask(pts, grid, eps_m, min_samples, workers)
    core_idx = np.flatnonzero(core)
    if core_idx.size == 0:
        return DbscanResult(labels, core)

    core_grid = _Grid(pts[core_idx], side)
    component_of_cell = _connect(pts[core_idx], core_grid, eps_m)
    core_component = component_of_cell[core_grid.cell_of_point]

    component = np.full(n, -1, dtype=np.int64)
    component[core_idx] = core_component
    border_idx = np.flatnonzero(~core)
    if border_idx.size:
        dist, nearest = cKDTree(pts[core_idx]).query(
            pts[border_idx], k=1, distance_upper_bound=eps_m * (1 + 1e-12), workers=workers
        )
        hit = np.isfinite(dist)
        component[border_idx[hit]] = core_component[nearest[hit]]

    assigned = component >= 0
    uniq, first = np.unique(component[assigned], return_index=True)
    remap = np.empty(len(uniq), dtype=np.int32)
    remap[np.argsort(first)] = np.arange(len(uniq), dtype=np.int32)
    labels[assigned] = remap[np.searchsorted(uniq, component[assigned])]
    return DbscanResult(labels, core)


def _core_mask(
    pts: npt.NDArray[np.float64], grid: _Grid, eps_m: float, min_samples: int, workers: int
) -> npt.NDArray[np.bool_]:
    lower = grid.neighbour_count_sum(_SURE)
    sure_cell = lower >= min_samples
    core = sure_cell[grid.cell_of_point]
    unsure_cells = ~sure_cell
    if np.any(unsure_cells):
        upper = grid.neighbour_count_sum(_REACH)
        maybe_cell = unsure_cells & (upper >= min_samples)
        maybe = np.flatnonzero(maybe_cell[grid.cell_of_point])
        if maybe.size:
            counts = cKDTree(pts).query_ball_point(
                pts[maybe], r=eps_m, return_length=True, workers=workers
            )
            core[maybe] = np.asarray(counts) >= min_samples
    return core


def _components(n_cells: int, edges: IntArray) -> IntArray:
    graph = coo_matrix(
        (np.ones(len(edges), dtype=np.int8), (edges[:, 0], edges[:, 1])), shape=(n_cells, n_cells)
    )
    return connected_components(graph, directed=False)[1].astype(np.int64)


def _connect(core_pts: npt.NDArray[np.float64], grid: _Grid, eps_m: float) -> IntArray:
    """Component id of every occupied core cell."""
    n_cells = len(grid.keys)
    cells = np.arange(n_cells)
    edges = []
    for offset in _SURE:
        nb = grid.neighbour(cells, offset)
        ok = nb > cells
        edges.append(np.stack([cells[ok], nb[ok]], axis=1))
    component = _components(n_cells, np.concatenate(edges))

    # Frontier: reachable, not-sure neighbour cells in different components.
    frontier = np.zeros(n_cells, dtype=bool)
    sure = {tuple(d) for d in _SURE}
    for offset in _REACH:
        if tuple(offset) in sure:
            continue
        nb = grid.neighbour(cells, offset)
        ok = nb >= 0
        differ = np.zeros(n_cells, dtype=bool)
        differ[ok] = component[cells[ok]] != component[nb[ok]]
        frontier |= differ
    if not np.any(frontier):
        return component
    members = np.flatnonzero(frontier[grid.cell_of_point])
    pairs = cKDTree(core_pts[members]).query_pairs(eps_m, output_type="ndarray")
    if len(pairs) == 0:
        return component
    ca = grid.cell_of_point[members[pairs[:, 0]]]
    cb = grid.cell_of_point[members[pairs[:, 1]]]
    keep = component[ca] != component[cb]
    extra = np.stack([component[ca[keep]], component[cb[keep]]], axis=1)
    if len(extra) == 0:
        return component
    merged = _components(int(component.max()) + 1, extra)
    return merged[component]
