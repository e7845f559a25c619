"""The cell grid of :mod:`pipeline.cluster.dbscan`: points sorted by cell, sure neighbours, the
per-point lower bound of the neighbour counts and the exact neighbour pairs (see that module)."""

from __future__ import annotations

import itertools

import numpy as np
import numpy.typing as npt

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
Pairs = tuple[IntArray, IntArray, FloatArray]

#: Cell side below ``eps / 3`` by a margin far above rounding, so "sure" pairs are within eps.
SIDE_FRACTION = (1.0 - 1e-9) / 3.0
#: ``(eps / side)^2`` rounded down: cells whose squared gap (in cells) is over it hold no neighbours.
REACH2 = 9

_KEY_SENTINEL = np.iinfo(np.int64).max

#: Candidate pairs tested at once by the exact counts (bounds their memory).
_PAIR_CHUNK = 1 << 21

#: Each cell's sure neighbours after it (in key order) as ``(dx, dy, dz_min, dz_max)`` runs.
_FORWARD_COLUMNS = ((0, 1, -1, 1), (1, -1, 0, 0), (1, 0, -1, 1), (1, 1, 0, 0))
#: Columns ``(dx, dy)`` of the 5 x 5 x 5 block for the finer bound (the (+-2, +-2) ones rarely fit).
_FINE_COLUMNS = tuple(
    (dx, dy) for dx, dy in itertools.product(range(-2, 3), repeat=2) if abs(dx) + abs(dy) < 4
)
#: Columns ``(dx, dy)`` of the cells that can hold points within eps of a cell's points.
_REACH_DXY = np.array(
    [
        (dx, dy) for dx, dy in itertools.product(range(-4, 5), repeat=2)
        if max(abs(dx) - 1, 0) ** 2 + max(abs(dy) - 1, 0) ** 2 <= REACH2
    ],
    dtype=np.int64,
)  # fmt: skip
#: ``(eps / side)^2`` and a margin far above rounding, for the cells that may hold a neighbour.
_NEAR_REACH2 = REACH2 * (1 + 1e-6)
_POPCOUNT = np.array([bin(b).count("1") for b in range(32)], dtype=np.int64)


class Grid:
    """The points sorted by cell key (x-major, z fastest) and the occupied cells."""

    def __init__(self, points: FloatArray, side_m: float) -> None:
        n = len(points)
        self.side = side_m
        self.origin = np.array([points[:, a].min() for a in range(3)])  # columns: fast
        ijk = points - self.origin
        ijk /= side_m
        np.floor(ijk, out=ijk)
        # Two empty cells of margin on each side, so that offsets never wrap to another column.
        dims = np.array([int(ijk[:, a].max()) for a in range(3)], dtype=np.int64) + 5
        self.dims = dims
        self.strides = (int(dims[1] * dims[2]), int(dims[2]))
        margin = 2 * (self.strides[0] + self.strides[1] + 1)
        n_keys = float(np.prod(dims.astype(np.float64)))
        if n_keys < 2.0**52:  # exact in float64
            weights = np.array([self.strides[0], self.strides[1], 1], dtype=np.float64)
            keys = (ijk @ weights).astype(np.int64)
        elif n_keys < 2.0**62:  # pragma: no cover
            cells = ijk.astype(np.int64)
            keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
        else:  # pragma: no cover
            raise ValueError("points span too many cells of side eps / 3")
        keys += margin
        # int32 keys sort faster where they fit.
        self.order = np.argsort(keys.astype(np.int32) if n_keys < 2.0**31 else keys)
        sorted_keys = keys[self.order]
        new = np.empty(n, dtype=bool)
        new[0] = True
        np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=new[1:])
        starts = np.flatnonzero(new)
        self.keys = sorted_keys[starts]
        self.n = len(self.keys)
        #: Point range ``[start[c], start[c + 1])`` of cell ``c`` in the sorted order.
        self.start = np.append(starts, n)
        self.counts = np.diff(self.start)
        #: Cell of each point, in the sorted order.
        self.cell = np.repeat(np.arange(self.n), self.counts)
        #: Coordinates (3, N) of the points, in the sorted order.
        self.xyz = np.empty((3, n))
        for axis in range(3):
            np.take(points[:, axis], self.order, out=self.xyz[axis])
        self.padded_keys = np.append(self.keys, np.full(6, _KEY_SENTINEL))
        self.padded_counts = np.append(self.counts, 0)

    def fractions(self, idx: IntArray) -> FloatArray:
        """Positions of the (sorted) points ``idx`` within their cells, in [0, 1) per axis."""
        pos = self.points(idx) - self.origin
        pos /= self.side
        return pos - np.floor(pos)

    def points(self, idx: IntArray) -> FloatArray:
        """(M, 3) coordinates of the (sorted) points ``idx``."""
        return np.ascontiguousarray(self.xyz[:, idx].T)

    def ijk(self, cells: IntArray) -> IntArray:
        """(M, 3) cell coordinates (with the margin) of ``cells``."""
        keys = self.keys[cells]
        return np.stack(
            [keys // self.strides[0], keys // self.strides[1] % self.dims[1], keys % self.dims[2]],
            axis=1,
        )

    def forward_slots(self) -> IntArray:
        """(9, cells): each cell's sure neighbours after it, ``self.n`` where there is none; row 0
        is the next cell up, rows 1-8 are in other columns (three rows per 3-cell run)."""
        n, keys, padded = self.n, self.keys, self.padded_keys
        slots = np.empty((9, n), dtype=np.int64)
        ahead = np.arange(1, n + 1)
        slots[0] = np.where(padded[1 : n + 1] == keys + 1, ahead, n)
        row = 1
        for dx, dy, dz0, dz1 in _FORWARD_COLUMNS:
            base = keys + (dx * self.strides[0] + dy * self.strides[1])
            first = np.searchsorted(keys, base + dz0)
            for t in range(dz1 - dz0 + 1):
                slots[row] = np.where(padded[first + t] <= base + dz1, first + t, n)
                row += 1
        return slots

    def column_bases(self, cells: IntArray, dxy: list[tuple[int, int]]) -> IntArray:
        """(M, C): the key of the cell at ``dxy[c]`` (and dz = 0) from each of ``cells``."""
        offsets = np.array([dx * self.strides[0] + dy * self.strides[1] for dx, dy in dxy])
        return self.keys[cells][:, None] + offsets


def expand_runs(lo: IntArray, hi: IntArray) -> tuple[IntArray, IntArray]:
    """Pairs ``(i, j)`` for every ``j`` in ``[lo[i], hi[i])``."""
    length = np.maximum(hi - lo, 0)
    total = int(length.sum())
    starts = np.cumsum(length) - length
    step = np.arange(total, dtype=np.int64) - np.repeat(starts, length)
    return np.repeat(np.arange(len(lo)), length), np.repeat(lo, length) + step


def fine_lower_bound(grid: Grid, cells: IntArray, owner: IntArray, idx: IntArray) -> IntArray:
    """Per point ``idx[k]`` (of cell ``cells[owner[k]]``), the points of the cells of its 5 x 5 x 5
    block that lie wholly within eps of it."""
    # far[k, axis, d + 2]: the farthest extent of the cell d away along the axis, squared (cells).
    u = grid.fractions(idx)
    far = np.stack([2 + u, 1 + u, np.maximum(u, 1 - u), 2 - u, 3 - u], axis=2)
    far *= far
    # Per cell and column, which of the cells at dz = -2..2 are occupied (bits 0..4), from the first
    # cell at or above dz = -2 (``lo``): the cells below dz in the column then start at ``lo`` plus
    # the occupied bits below dz's.
    base = grid.column_bases(cells, list(_FINE_COLUMNS))
    lo = np.searchsorted(grid.keys, base - 2)
    occupied = np.zeros(lo.shape, dtype=np.int64)
    for t in range(5):
        occupied |= 1 << np.minimum(grid.padded_keys[lo + t] - base + 2, 5)
    occupied &= 31
    # Per point and column, the dz range that fits: rem = 9 - far_x^2 - far_y^2, and far_z^2 grows
    # away from dz = 0 on either side; dz = -down .. up - 1 fit.
    dxi = np.array([dx + 2 for dx, _ in _FINE_COLUMNS])
    dyi = np.array([dy + 2 for _, dy in _FINE_COLUMNS])
    rem = REACH2 - far[:, 0, dxi] - far[:, 1, dyi]
    fz = far[:, 2, :]
    up = (fz[:, [2]] <= rem).astype(np.int64)
    up += fz[:, [3]] <= rem
    up += fz[:, [4]] <= rem
    down = (fz[:, [1]] <= rem).astype(np.int64)
    down += fz[:, [0]] <= rem
    at = owner[:, None] * len(_FINE_COLUMNS) + np.arange(len(_FINE_COLUMNS))
    bits = occupied.ravel()[at]
    first = lo.ravel()[at]
    top = first + _POPCOUNT[bits & ((1 << (up + 2)) - 1)]
    bottom = first + _POPCOUNT[bits & ((1 << (2 - down)) - 1)]
    return (grid.start[top] - grid.start[bottom]).sum(axis=1)


def neighbour_pairs(grid: Grid, idx: IntArray, eps_m: float) -> Pairs:
    """Every pair within eps of the (sorted) points ``idx``: ``(k, j, distance)`` for point
    ``idx[k]`` and point ``j``, by testing all points of the cells that can hold one."""
    # Per point and column, the cells whose nearest side is within (a hair over) eps of the point:
    # near[k, axis, d + 4] is that side's distance (cells) along the axis, d cells away.
    u = grid.fractions(idx)
    steps = np.arange(-4, 5, dtype=np.float64)
    near = np.where(
        steps > 0, steps - u[:, :, None], np.where(steps < 0, -steps - 1 + u[:, :, None], 0)
    )
    near *= near
    dx, dy = _REACH_DXY.T
    rem = _NEAR_REACH2 - near[:, 0, dx + 4] - near[:, 1, dy + 4]
    k, c = np.nonzero(rem >= 0)
    reach = np.sqrt(rem[k, c])
    uz = u[k, 2]
    offsets = dx * grid.strides[0] + dy * grid.strides[1]
    base = grid.keys[grid.cell[idx]][k] + offsets[c]
    lo = np.searchsorted(grid.keys, base - np.floor(1 - uz + reach).astype(np.int64))
    hi = np.searchsorted(grid.keys, base + np.floor(uz + reach).astype(np.int64), side="right")
    first, last = grid.start[lo], grid.start[hi]
    per_run = np.cumsum(last - first)
    splits = np.searchsorted(per_run, np.arange(1, 1 + per_run[-1] // _PAIR_CHUNK) * _PAIR_CHUNK)
    found_k, found_j, found_d = [], [], []
    for chunk in np.split(np.arange(len(k)), np.unique(splits)):
        if chunk.size == 0:
            continue
        run, j = expand_runs(first[chunk], last[chunk])
        kk = k[chunk[run]]
        at = idx[kk]
        d2 = np.zeros(len(j))
        for axis in grid.xyz:  # summed in cKDTree's order, for the same distances
            diff = axis[j] - axis[at]
            diff *= diff
            d2 += diff
        dist = np.sqrt(d2)
        ok = dist <= eps_m
        found_k.append(kk[ok])
        found_j.append(j[ok])
        found_d.append(dist[ok])
    return np.concatenate(found_k), np.concatenate(found_j), np.concatenate(found_d)
