"""Exact DBSCAN for large 3-D point sets, using a fine grid to skip most distance tests.

Same definition as Ester et al. (1996) and scikit-learn: a point is *core* when at least
``min_samples`` points (itself included) lie within ``eps_m`` (distance ``<= eps_m``); core points
within ``eps_m`` of each other share a cluster; a non-core point within ``eps_m`` of a core point is a
*border* point of the cluster of its nearest core point (scikit-learn takes the first one found;
nearest is the deterministic choice, the lowest input index among equally near ones); all others are
noise (-1).

Points are binned into cubic cells of side ``s`` just under ``eps_m / 3`` and sorted by cell key (z
fastest), so that each cell's points, and the cells of one ``(x, y)`` column, are consecutive. Two
cells ``d`` apart (in cells, per axis) hold points at most ``s * |(|d| + 1)|`` apart, so for the
*sure* offsets (``sum((|d| + 1)^2) <= 9``: the 3 x 3 x 3 block less its corners) every pair is
within ``eps_m``; points of cells with ``sum(max(|d| - 1, 0)^2) > 9`` are never within ``eps_m``.

1. *Core flags*: a cell's count plus its sure neighbours' counts (each cell's 9 forward sure
   neighbours are found by 4 binary searches, the rest by symmetry) is a lower bound of each of its
   points' neighbour count. For the points of cells below ``min_samples`` a finer bound adds the
   cells of the 5 x 5 x 5 block that lie wholly within ``eps_m`` of the point itself (one binary
   search per cell and column, the column's occupied cells as bits). The points still below it
   are counted exactly (:func:`~pipeline.cluster.dbscan_grid.neighbour_pairs`): every point of every
   cell whose near side is within ``eps_m`` of the point is tested, with the distance computed as
   ``cKDTree`` does (``sqrt((dx^2 + dy^2) + dz^2) <= eps_m``); this also lists every neighbour of
   the points that turn out not to be core, for step 3.
2. *Core connectivity*: core cells that are sure neighbours are joined without a distance test
   (runs of cells one above the other first, then the edges between those runs), and so are the
   core pairs the exact counts found. The smallest components, up to a budget of points, are then
   finished exactly: every pair within ``eps_m`` of their points is tested. Then, as two core
   points within ``eps_m`` lie in the same or adjacent *blocks* of 4 x 4 x 4 cells (side over
   ``eps_m``), only the points of the other components in blocks that see more than one of them
   (in themselves or next to them) are paired exactly (``cKDTree.query_pairs``), and the
   components they link merge. Every join is a true core pair within ``eps_m``, and every core
   pair within ``eps_m`` in different components is tested, so the clusters are exact.
3. *Border points*: each non-core point takes the cluster of its nearest core neighbour.

Labels are numbered by first appearance in the input order, so results are reproducible.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from pipeline.cluster.dbscan_grid import (
    SIDE_FRACTION,
    Grid,
    IntArray,
    Pairs,
    expand_runs,
    fine_lower_bound,
    neighbour_pairs,
)

BoolArray = npt.NDArray[np.bool_]
Int32Array = npt.NDArray[np.int32]

#: Cells of a block (per axis) for the exact pair tests: ``4 * side`` is over ``eps``.
_BLOCK_CELLS = 4
#: The smallest components are finished by exact pair tests, up to this many core points or share.
_EXHAUST_POINTS = 500
_EXHAUST_SHARE = 0.004
_FORWARD_BLOCKS = np.array(
    [d for d in itertools.product(range(-1, 2), repeat=3) if d > (0, 0, 0)], dtype=np.int64
)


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
    labels = np.full(n, -1, dtype=np.int32)
    if n == 0:
        return DbscanResult(labels, np.zeros(0, dtype=bool))
    if not np.isfinite(pts.sum()) and not np.all(np.isfinite(pts)):
        raise ValueError("points must be finite (drop NaN rows first)")

    grid = Grid(pts, eps_m * SIDE_FRACTION)
    slots = grid.forward_slots()
    core, pairs = _core_mask(grid, slots, eps_m, min_samples)
    core_in = np.empty(n, dtype=bool)
    core_in[grid.order] = core
    if not core.any():
        return DbscanResult(labels, core_in)

    comp = _connect(grid, slots, core, pairs, eps_m)  # per cell, -1 without core points
    border, nearest = _nearest_core(grid, core, pairs)
    border_comp = comp[grid.cell[nearest]]

    # Number the clusters by their first point in the input order: per cell its first core point,
    # per cluster its first cell's or border point.
    cell_first = np.minimum.reduceat(np.where(core, grid.order, n), grid.start[:-1])
    has = comp >= 0
    first = np.full(grid.n, n, dtype=np.int64)
    np.minimum.at(first, comp[has], cell_first[has])
    np.minimum.at(first, border_comp, grid.order[border])
    used = np.flatnonzero(first < n)
    remap = np.full(grid.n + 1, -1, dtype=np.int32)
    remap[used[np.argsort(first[used])]] = np.arange(len(used), dtype=np.int32)
    point_label = np.where(core, remap[comp][grid.cell], -1)
    point_label[border] = remap[border_comp]
    labels[grid.order] = point_label
    return DbscanResult(labels, core_in)


def _core_mask(
    grid: Grid, slots: IntArray, eps_m: float, min_samples: int
) -> tuple[BoolArray, Pairs]:
    """Core flags of the sorted points, and the pairs within eps that the exact counts found
    (``(i, j, distance)``, every neighbour of every point that was counted exactly)."""
    # Lower bound per cell: its count, its forward slots' counts and, by symmetry, the counts of
    # the cells whose forward slots hold it.
    counts = grid.counts
    lower = counts.copy()
    weights = counts.astype(np.float64)
    back = np.zeros(grid.n + 1)
    for row in slots:
        lower += grid.padded_counts[row]
        back += np.bincount(row, weights=weights, minlength=grid.n + 1)
    lower += np.rint(back[: grid.n]).astype(np.int64)
    unsure_cells = np.flatnonzero(lower < min_samples)
    core = np.repeat(lower >= min_samples, counts)
    empty: Pairs = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    if unsure_cells.size == 0:
        return core, empty
    owner, unsure = expand_runs(grid.start[unsure_cells], grid.start[unsure_cells + 1])
    fine = fine_lower_bound(grid, unsure_cells, owner, unsure)
    core[unsure] = fine >= min_samples
    exact = unsure[fine < min_samples]
    if exact.size == 0:
        return core, empty
    return core, _exact_counts(grid, core, exact, eps_m, min_samples)


def _exact_counts(
    grid: Grid, core: BoolArray, idx: IntArray, eps_m: float, min_samples: int
) -> Pairs:
    """Sets ``core[idx]`` from exact neighbour counts; returns every pair within eps of them."""
    i, j, d = neighbour_pairs(grid, idx, eps_m)
    core[idx] = np.bincount(i, minlength=len(idx)) >= min_samples
    return idx[i], j, d


def _components(n_nodes: int, indptr: Int32Array, indices: Int32Array) -> IntArray:
    data = np.ones(len(indices))
    graph = csr_matrix((data, indices, indptr), shape=(n_nodes, n_nodes))
    return connected_components(graph, directed=False)[1].astype(np.int64)


def _edge_components(n_nodes: int, a: IntArray, b: IntArray) -> IntArray:
    order = np.argsort(a, kind="stable")
    indptr = np.searchsorted(a[order], np.arange(n_nodes + 1)).astype(np.int32)
    return _components(n_nodes, indptr, b[order].astype(np.int32))


def _merge(comp: IntArray, a: IntArray, b: IntArray) -> IntArray:
    """``comp`` with the components joined by the edges ``a[i] -- b[i]`` (component ids) merged."""
    differ = a != b
    if not np.any(differ):
        return comp
    a, b = a[differ], b[differ]
    ids, inverse = np.unique(np.concatenate([a, b]), return_inverse=True)
    inverse = inverse.reshape(-1)
    merged = _edge_components(len(ids), inverse[: len(a)], inverse[len(a) :])
    # Each merged group is named after its smallest component id.
    first = np.full(int(merged.max()) + 1, np.iinfo(np.int64).max)
    np.minimum.at(first, merged, ids)
    lookup = np.arange(int(comp.max()) + 1)
    lookup[ids] = first[merged]
    return np.where(comp >= 0, lookup[comp], -1)


def _connect(grid: Grid, slots: IntArray, core: BoolArray, pairs: Pairs, eps_m: float) -> IntArray:
    """Component id of every cell that holds core points (-1 for the others)."""
    has_core = np.zeros(grid.n + 1, dtype=bool)
    has_core[grid.cell[core]] = True
    # 1. Sure neighbours are joined without a distance test. Runs of core cells one above the other
    # are joined first (segments); the other slots give edges between segments, less those that
    # repeat the previous slot's or the cell below's.
    n = grid.n
    inside = has_core[:n]
    up = inside & has_core[slots[0]]
    seg_start = np.ones(n, dtype=bool)
    seg_start[1:] = ~up[:-1]
    seg = np.cumsum(seg_start) - 1
    n_seg = int(seg[-1]) + 1
    seg_of = np.append(seg, n_seg)
    target = seg_of[slots[1:]]  # (8, cells)
    keep = inside & has_core[slots[1:]]
    repeat = np.zeros_like(keep)
    repeat[:, 1:] = keep[:, :-1] & ~seg_start[1:] & (target[:, 1:] == target[:, :-1])
    for row in (1, 2, 5, 6):  # the 2nd and 3rd cells of the two 3-cell runs
        repeat[row] |= keep[row - 1] & (target[row] == target[row - 1])
    keep &= ~repeat
    keep_t = keep.T
    indptr = np.zeros(n_seg + 1, dtype=np.int32)
    per_seg = np.bincount(seg, weights=keep_t.sum(axis=1), minlength=n_seg)
    np.cumsum(per_seg.astype(np.int32), out=indptr[1:])
    comp = _components(n_seg, indptr, target.T[keep_t].astype(np.int32))[seg]
    comp[~inside] = -1
    # 2. So are the core pairs that the exact counts found.
    i, j, _ = pairs
    both = core[i] & core[j]
    comp = _merge(comp, comp[grid.cell[i[both]]], comp[grid.cell[j[both]]])
    # The smallest components, up to a budget of points, are finished exactly: every pair within
    # eps of their points is tested (most are specks that no sure neighbour reaches).
    core_idx = np.flatnonzero(core)
    point_comp = comp[grid.cell[core_idx]]
    sizes = np.bincount(point_comp)
    by_size = np.argsort(sizes, kind="stable")
    budget = max(_EXHAUST_POINTS, _EXHAUST_SHARE * len(core_idx))
    small = np.zeros(len(sizes), dtype=bool)
    small[by_size[np.cumsum(sizes[by_size]) <= budget]] = True
    exhaust = core_idx[small[point_comp]]
    if exhaust.size:
        k, j, _ = neighbour_pairs(grid, exhaust, eps_m)
        ok = core[j]
        comp = _merge(comp, comp[grid.cell[exhaust[k[ok]]]], comp[grid.cell[j[ok]]])
    # 3. Blocks of 4 x 4 x 4 cells: a core pair within eps is in the same or adjacent blocks. Pairs
    # with a point of a finished component were tested; of the others only blocks that see two
    # components (in themselves or next to them) need exact pair tests.
    open_cells = has_core[: grid.n].copy()
    open_cells[grid.cell[exhaust]] = False
    frontier = _frontier(grid, np.where(open_cells, comp, -1))
    if frontier.size:
        frontier = frontier[core[frontier]]
        found = cKDTree(grid.points(frontier)).query_pairs(eps_m, output_type="ndarray")
        if len(found):
            cell = grid.cell[frontier]
            comp = _merge(comp, comp[cell[found[:, 0]]], comp[cell[found[:, 1]]])
    return comp


def _frontier(grid: Grid, comp: IntArray) -> IntArray:
    """The (sorted) points of the cells with core points in blocks that see two components."""
    cells = np.flatnonzero(comp >= 0)
    if cells.size == 0:
        return np.zeros(0, dtype=np.int64)
    ijk = grid.ijk(cells) // _BLOCK_CELLS
    dims = grid.dims // _BLOCK_CELLS + 2  # a free block above each axis: offsets never wrap
    block = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    cell_comp = comp[cells]
    n_comp = int(cell_comp.max()) + 1
    if (int(block.max()) + 1) * n_comp >= 1 << 62:  # pragma: no cover  (a huge, fragmented map)
        _, cell_comp = np.unique(cell_comp, return_inverse=True)
        cell_comp = cell_comp.reshape(-1).astype(np.int64)
        n_comp = int(cell_comp.max()) + 1
    pair = np.unique(block * n_comp + cell_comp)
    keys, first, per_block = np.unique(pair // n_comp, return_index=True, return_counts=True)
    single = pair[first] % n_comp
    mixed = per_block > 1
    flagged = mixed.copy()
    strides = np.array([dims[1] * dims[2], dims[2], 1], dtype=np.int64)
    for offset in _FORWARD_BLOCKS:
        target = keys + int(offset @ strides)
        pos = np.searchsorted(keys, target)
        pos[pos >= len(keys)] = 0
        found = np.flatnonzero(keys[pos] == target)
        other = pos[found]
        differ = mixed[found] | mixed[other] | (single[found] != single[other])
        flagged[found[differ]] = True
        flagged[other[differ]] = True
    if not np.any(flagged):
        return np.zeros(0, dtype=np.int64)
    hot = cells[flagged[np.searchsorted(keys, block)]]
    return expand_runs(grid.start[hot], grid.start[hot + 1])[1]


def _nearest_core(grid: Grid, core: BoolArray, pairs: Pairs) -> tuple[IntArray, IntArray]:
    """The non-core points within eps of a core point and their nearest core points (ties: the
    lowest input index). Every non-core point was counted exactly: ``pairs`` lists all its
    neighbours."""
    i, j, d = pairs
    keep = ~core[i] & core[j]
    i, j, d = i[keep], j[keep], d[keep]
    order = np.lexsort((grid.order[j], d, i))
    i, j, d = i[order], j[order], d[order]
    first = np.ones(len(i), dtype=bool)
    first[1:] = i[1:] != i[:-1]
    return i[first], j[first]
