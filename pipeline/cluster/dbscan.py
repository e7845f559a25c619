"""Exact DBSCAN for large 3-D point sets, using a fine grid to skip most distance tests.

Same definition as Ester et al. (1996) and scikit-learn: a point is *core* when at least
``min_samples`` points (itself included) lie within ``eps_m`` (distance ``<= eps_m``); core points
within ``eps_m`` of each other share a cluster; a non-core point within ``eps_m`` of a core point is a
*border* point of the cluster of its nearest core point (scikit-learn takes the first one found;
nearest is the deterministic choice); all others are noise (-1).

Points are binned into cubic cells of side ``s`` just under ``eps_m / 3``. Two cells ``d`` apart (in
cells, per axis) hold points at most ``s * |(|d| + 1)|`` apart, so for the *sure* offsets
(``sum((|d| + 1)^2) <= 9``: the 3 x 3 x 3 block less its corners) every pair is within ``eps_m``.
Cells are sorted by key with z fastest, so the sure cells of one ``(x, y)`` column are one run of
consecutive cells, found by two binary searches; prefix sums count their points.

1. *Core flags*: a cell's count plus its sure neighbours' counts is a lower bound of each of its
   points' neighbour count. Only the points of cells below ``min_samples`` are counted exactly, by a
   k-nearest-neighbour query (``k = min_samples``; it also lists every neighbour of the points that
   turn out not to be core, for step 3).
2. *Core connectivity*: core cells that are sure neighbours are joined without a distance test, and
   so are the core neighbours the exact counts found. Points of components still small are linked
   to their nearest core neighbours (k-NN). Then, as two core points within ``eps_m`` lie in the same
   or adjacent *blocks* of side ``eps_m``, only the points of blocks that see more than one
   component (in themselves or next to them) are paired exactly (``cKDTree.query_pairs``), and the
   components they link merge. Every join is a true core pair within ``eps_m``, and every core pair
   within ``eps_m`` in different components is tested, so the clusters are exact.
3. *Border points*: each non-core point takes the cluster of its nearest core neighbour.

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
FloatArray = npt.NDArray[np.float64]
Column = tuple[int, int, int, int]

#: Cell side below ``eps / 3`` by a margin far above rounding, so "sure" pairs are within eps.
_SIDE_FRACTION = (1.0 - 1e-9) / 3.0
#: Blocks a little over eps, so that points within eps are at most one block apart.
_BLOCK_FRACTION = 1.0 + 1e-9
#: Above this ``min_samples`` the exact counts use ball queries (k-NN rows would be too wide).
_KNN_MAX = 64
#: Components of fewer core points than this are linked to their neighbours by a k-NN query.
_SMALL_COMPONENT = 64
_LINK_NEIGHBOURS = 16
#: ... when they hold more than this share of the core points (else the exact pair tests are cheap).
_SMALL_SHARE = 0.02


def _sure_offsets() -> list[tuple[int, int, int]]:
    return [
        (dx, dy, dz) for dx, dy, dz in itertools.product(range(-1, 2), repeat=3)
        if (abs(dx) + 1) ** 2 + (abs(dy) + 1) ** 2 + (abs(dz) + 1) ** 2 <= 9
    ]  # fmt: skip


def _columns(offsets: list[tuple[int, int, int]]) -> list[Column]:
    """Offsets grouped into ``(dx, dy, dz_min, dz_max)`` column runs (each run is contiguous)."""
    runs: dict[tuple[int, int], list[int]] = {}
    for dx, dy, dz in offsets:
        runs.setdefault((dx, dy), []).append(dz)
    out = []
    for (dx, dy), dzs in sorted(runs.items()):
        if sorted(dzs) != list(range(min(dzs), max(dzs) + 1)):  # pragma: no cover
            raise AssertionError("a column of sure offsets is not contiguous")
        out.append((dx, dy, min(dzs), max(dzs)))
    return out


#: The sure offsets after (0, 0, 0) in lexicographic order, as column runs: each sure pair of
#: cells is one cell's forward run (the sure relation is symmetric).
_FORWARD_COLUMNS = _columns([d for d in _sure_offsets() if d > (0, 0, 0)])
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


class _Grid:
    """Occupied cells sorted by key (x-major, z fastest), with per-cell counts."""

    def __init__(self, points: FloatArray, side_m: float) -> None:
        ijk = np.floor((points - points.min(axis=0)) / side_m).astype(np.int64) + 2
        dims = ijk.max(axis=0) + 3
        self.strides = (int(dims[1] * dims[2]), int(dims[2]))
        keys = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
        self.keys, self.cell_of_point, self.counts = np.unique(
            keys, return_inverse=True, return_counts=True
        )
        self.cell_of_point = self.cell_of_point.reshape(-1)

    def runs(self, column: Column) -> tuple[IntArray, IntArray]:
        """For every cell, the ``[lo, hi)`` range of the cells of one column run from it."""
        dx, dy, dz0, dz1 = column
        n = len(self.keys)
        if (dx, dy, dz0, dz1) == (0, 0, 1, 1):  # the next cell up, if occupied: the next cell
            ahead = np.arange(1, n + 1)
            up = np.append(self.keys[1:] == self.keys[:-1] + 1, False)
            return ahead, ahead + up
        base = self.keys + (dx * self.strides[0] + dy * self.strides[1])
        lo = np.searchsorted(self.keys, base + dz0, side="left")
        if dz0 == dz1:  # one cell: an exact match
            found = self.keys[np.minimum(lo, n - 1)] == base + dz0
            return lo, lo + found
        hi = np.searchsorted(self.keys, base + dz1, side="right")
        return lo, hi


class _LazyTree:
    """A k-d tree of all the points, built on first use."""

    def __init__(self, pts: FloatArray) -> None:
        self.pts = pts
        self._tree: cKDTree | None = None

    def get(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.pts, balanced_tree=False, compact_nodes=False)
        return self._tree


@dataclass
class _CoreFlags:
    core: npt.NDArray[np.bool_]
    #: Points whose neighbours were counted exactly, and (k-NN path) their rows of neighbours.
    unsure: IntArray
    knn: tuple[FloatArray, IntArray] | None
    #: Each cell's sure neighbours that come after it, as ``[lo, hi)`` runs of cells.
    forward_runs: list[tuple[IntArray, IntArray]]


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
        Threads for the exact neighbour queries (-1: all cores).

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

    grid = _Grid(pts, eps_m * _SIDE_FRACTION)
    tree = _LazyTree(pts)
    flags = _core_mask(pts, grid, tree, eps_m, min_samples, workers)
    core = flags.core
    core_idx = np.flatnonzero(core)
    if core_idx.size == 0:
        return DbscanResult(labels, core)

    component = _connect(pts, grid, tree, flags, eps_m, workers)  # -1 for non-core points
    border = np.flatnonzero(~core)
    if border.size:
        nearest = _nearest_core(pts, core_idx, flags, border, eps_m, workers)
        hit = nearest >= 0
        component[border[hit]] = component[nearest[hit]]

    assigned = component >= 0
    uniq, first = np.unique(component[assigned], return_index=True)
    remap = np.empty(len(uniq), dtype=np.int32)
    remap[np.argsort(first)] = np.arange(len(uniq), dtype=np.int32)
    labels[assigned] = remap[np.searchsorted(uniq, component[assigned])]
    return DbscanResult(labels, core)


def _core_mask(
    pts: FloatArray, grid: _Grid, tree: _LazyTree, eps_m: float, min_samples: int, workers: int
) -> _CoreFlags:
    # Lower bound: the cell's own count, its forward runs' counts (prefix sums) and, by symmetry,
    # the counts of the cells whose forward runs hold it (range additions, as difference arrays).
    n_cells = len(grid.keys)
    counts = grid.counts.astype(np.float64)
    cum = np.concatenate([[0], np.cumsum(grid.counts)])
    lower = grid.counts.astype(np.int64)
    diff = np.zeros(n_cells + 1)
    forward = []
    for column in _FORWARD_COLUMNS:
        lo, hi = grid.runs(column)
        lower += cum[hi] - cum[lo]
        diff += np.bincount(lo, weights=counts, minlength=n_cells + 1)
        diff -= np.bincount(hi, weights=counts, minlength=n_cells + 1)
        forward.append((lo, hi))
    lower += np.rint(np.cumsum(diff[:n_cells])).astype(np.int64)
    core = (lower >= min_samples)[grid.cell_of_point]
    unsure = np.flatnonzero(~core)
    flags = _CoreFlags(core, unsure, None, forward)
    if unsure.size == 0:
        return flags
    if min_samples <= _KNN_MAX:
        dist, idx = _knn(tree.get(), pts[unsure], min_samples, eps_m, workers)
        core[unsure] = dist[:, -1] <= eps_m
        flags.knn = (dist, idx)
    else:
        counts = tree.get().query_ball_point(
            pts[unsure], r=eps_m, return_length=True, workers=workers
        )
        core[unsure] = np.asarray(counts) >= min_samples
    return flags


def _knn(
    tree: cKDTree, queries: FloatArray, k: int, eps_m: float, workers: int
) -> tuple[FloatArray, IntArray]:
    """(M, k) distances and indices of the nearest points within (just over) ``eps_m``, nearest
    first; missing neighbours have distance inf and index ``tree.n``. ``cKDTree``'s bound is
    strict, so it is raised a hair and callers compare with ``<= eps_m`` themselves."""
    dist, idx = tree.query(queries, k=k, distance_upper_bound=eps_m * (1 + 1e-9), workers=workers)
    return dist.reshape(len(queries), k), idx.reshape(len(queries), k)


def _components(n_nodes: int, edges_a: IntArray, edges_b: IntArray) -> IntArray:
    graph = coo_matrix(
        (np.ones(len(edges_a), dtype=np.int8), (edges_a, edges_b)), shape=(n_nodes, n_nodes)
    ).tocsr()
    return connected_components(graph, directed=False)[1].astype(np.int64)


def _merge(comp: IntArray, a: IntArray, b: IntArray) -> IntArray:
    """``comp`` with the components joined by the edges ``a[i] -- b[i]`` (component ids) merged."""
    differ = a != b
    if not np.any(differ):
        return comp
    a, b = a[differ], b[differ]
    ids, inverse = np.unique(np.concatenate([a, b]), return_inverse=True)
    inverse = inverse.reshape(-1)
    merged = _components(len(ids), inverse[: len(a)], inverse[len(a) :])
    # Each merged group is named after its smallest component id.
    first = np.full(int(merged.max()) + 1, np.iinfo(np.int64).max)
    np.minimum.at(first, merged, ids)
    lookup = np.arange(int(comp.max()) + 1)
    lookup[ids] = first[merged]
    return lookup[comp]


def _expand_runs(lo: IntArray, hi: IntArray) -> tuple[IntArray, IntArray]:
    """Pairs ``(i, j)`` for every ``j`` in ``[lo[i], hi[i])``."""
    length = np.maximum(hi - lo, 0)
    total = int(length.sum())
    starts = np.cumsum(length) - length
    step = np.arange(total, dtype=np.int64) - np.repeat(starts, length)
    return np.repeat(np.arange(len(lo)), length), np.repeat(lo, length) + step


def _connect(
    pts: FloatArray, grid: _Grid, tree: _LazyTree, flags: _CoreFlags, eps_m: float, workers: int
) -> IntArray:
    """Component id of every core point (-1 for the others)."""
    core = flags.core
    core_idx = np.flatnonzero(core)
    has_core = np.bincount(grid.cell_of_point[core_idx], minlength=len(grid.keys)) > 0
    # 1. Sure neighbours are joined without a distance test.
    src, dst = [], []
    for lo, hi in flags.forward_runs:
        a, b = _expand_runs(lo, hi)
        keep = has_core[a] & has_core[b]
        src.append(a[keep])
        dst.append(b[keep])
    comp_of_cell = _components(len(grid.keys), np.concatenate(src), np.concatenate(dst))
    comp = comp_of_cell[grid.cell_of_point[core_idx]]
    out = np.full(len(pts), -1, dtype=np.int64)
    out[core_idx] = comp

    # 2. So are the core neighbours that the exact counts found (true edges), which joins up the
    # sparse spots that sure neighbours leave in pieces.
    if flags.knn is not None:
        dist, idx = flags.knn
        rows = np.flatnonzero(core[flags.unsure])
        dist, idx = dist[rows], idx[rows]
        target = np.append(out, -1)[idx]
        ok = (dist <= eps_m) & (target >= 0)
        comp = _merge(comp, np.broadcast_to(out[flags.unsure[rows]][:, None], ok.shape)[ok],
                      target[ok])  # fmt: skip
        out[core_idx] = comp
    # Small components left over are linked to their nearest core neighbours the same way.
    small = core_idx[np.bincount(comp)[comp] < _SMALL_COMPONENT]
    if small.size > _SMALL_SHARE * len(core_idx):
        dist, idx = _knn(tree.get(), pts[small], _LINK_NEIGHBOURS, eps_m, workers)
        target = np.append(out, -1)[idx]
        ok = (dist <= eps_m) & (target >= 0)
        comp = _merge(comp, np.broadcast_to(out[small][:, None], ok.shape)[ok], target[ok])

    # 3. Blocks of side eps: a core pair within eps is in the same or adjacent blocks. Only blocks
    # that see two components (in themselves or next to them) need exact pair tests.
    frontier = _frontier(pts[core_idx], comp, eps_m)
    if frontier.size:
        pairs = cKDTree(pts[core_idx[frontier]]).query_pairs(eps_m, output_type="ndarray")
        if len(pairs):
            comp = _merge(comp, comp[frontier[pairs[:, 0]]], comp[frontier[pairs[:, 1]]])
    out[core_idx] = comp
    return out


def _frontier(core_pts: FloatArray, comp: IntArray, eps_m: float) -> IntArray:
    """Indices (into ``core_pts``) of the core points in blocks that see two components."""
    ijk = np.floor((core_pts - core_pts.min(axis=0)) / (eps_m * _BLOCK_FRACTION)).astype(np.int64)
    ijk += 1
    dims = ijk.max(axis=0) + 2
    block = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    n_comp = int(comp.max()) + 1
    if (int(block.max()) + 1) * n_comp >= 1 << 62:  # pragma: no cover  (a huge, fragmented map)
        _, comp = np.unique(comp, return_inverse=True)
        comp = comp.reshape(-1).astype(np.int64)
        n_comp = int(comp.max()) + 1
    pair = np.unique(block * n_comp + comp)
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
    return np.flatnonzero(flagged[np.searchsorted(keys, block)])


def _nearest_core(
    pts: FloatArray,
    core_idx: IntArray,
    flags: _CoreFlags,
    border: IntArray,
    eps_m: float,
    workers: int,
) -> IntArray:
    """Index of the nearest core point within ``eps_m`` of each of ``border`` (-1: none)."""
    if flags.knn is not None:
        # Non-core points have fewer than k neighbours within eps, so their k-NN rows hold all of
        # them, nearest first (and every non-core point was counted exactly).
        dist, idx = flags.knn
        rows = np.searchsorted(flags.unsure, border)
        dist, idx = dist[rows], idx[rows]
        ok = (dist <= eps_m) & np.append(flags.core, False)[idx]
        first = np.argmax(ok, axis=1)
        at = np.arange(len(border))
        return np.where(ok[at, first], idx[at, first], -1)
    dist, nearest = cKDTree(pts[core_idx]).query(
        pts[border], k=1, distance_upper_bound=eps_m * (1 + 1e-9), workers=workers
    )
    hit = dist <= eps_m
    return np.where(hit, core_idx[np.minimum(nearest, len(core_idx) - 1)], -1)
