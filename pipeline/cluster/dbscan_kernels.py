"""Compiled (numba) kernels of :mod:`pipeline.cluster.dbscan`: core flags and border points, on a
:mod:`~pipeline.cluster.dbscan_grid` grid.

The kernels walk the grid column by column, in parallel blocks of :data:`BLOCK_COLUMNS` columns: a
column's 25 neighbour columns (``dx, dy`` in -2..2) are found once by binary search, and one
pointer per neighbour column follows the column's cells upwards, so a cell's 5 x 5 x 5 block costs
no search. Pruning tests are in cells (a point's position in its cell, ``u`` in [0, 1) per axis,
and integer offsets): ``reach2_skip`` and ``reach2_sure`` are ``(eps / side)^2`` with a relative
margin above (no point of the cell is within eps) and below (all are), far above any rounding.
Exact tests use the input's metres: ``(dx^2 + dy^2) + dz^2 <= eps2`` (see
:func:`~pipeline.cluster.dbscan_grid.eps_squared_bound`).

A point counted to the end without reaching ``min_samples`` has had all its neighbours visited;
the first ``buf.shape[1]`` of them are kept (``buf``, one row per point of a sparse cell), so that
the border step only tests those, and walks the grid again only for points with more neighbours.

Compiled on first use and cached on disk (``cache=True``): only a machine's first call pays it.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

#: Neighbour columns (dx, dy), nearest first (counts reach ``min_samples`` sooner).
DXY = np.array(
    sorted(
        ((dx, dy) for dx in range(-2, 3) for dy in range(-2, 3)),
        key=lambda d: d[0] ** 2 + d[1] ** 2,
    ),
    dtype=np.int64,
)
#: The columns after a column in key order: (dx, dy) > (0, 0).
FORWARD_DXY = np.array(
    [(dx, dy) for dx in range(-2, 3) for dy in range(-2, 3) if (dx, dy) > (0, 0)], dtype=np.int64
)
#: Columns per parallel task.
BLOCK_COLUMNS = 64


@njit(cache=True, inline="always")
def frac(v: float, origin: float, side: float) -> float:
    """Position (cells, in [0, 1)) of a coordinate in its cell: the cell keys' expression."""
    u = (v - origin) / side
    return u - np.floor(u)


@njit(cache=True, inline="always")
def gap(d: int, u: float) -> float:
    """Distance (cells) along one axis from a point at ``u`` in its cell to the cell ``d`` away."""
    if d > 0:
        return d - u
    if d < 0:
        return u - d - 1.0
    return 0.0


@njit(cache=True, inline="always")
def _far(d: int, u: float) -> float:
    """Distance (cells) along one axis to the far side of the cell ``d`` away."""
    if d > 0:
        return d + 1.0 - u
    if d < 0:
        return u - d
    return max(u, 1.0 - u)


@njit(cache=True)
def neighbour_columns(
    col: int,
    col_keys: np.ndarray,
    col_start: np.ndarray,
    dim1: int,
    dxy: np.ndarray,
    pos: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    fresh: bool,
) -> None:
    """Sets ``[lo[k], hi[k])`` to the cells of the neighbour column ``dxy[k]`` (empty if none).

    ``pos[k]`` is where the last search for ``dxy[k]`` ended: columns visited in increasing order
    step on from there (a few steps, then a binary search) instead of searching from scratch;
    ``fresh`` searches from scratch.
    """
    key = col_keys[col]
    n = len(col_keys)
    for k in range(len(dxy)):
        target = key + dxy[k, 0] * dim1 + dxy[k, 1]
        at = pos[k]
        if fresh:
            at = np.searchsorted(col_keys, target)
        else:
            steps = 0
            while at < n and col_keys[at] < target:
                at += 1
                steps += 1
                if steps == 8:
                    at += np.searchsorted(col_keys[at:], target)
                    break
        pos[k] = at
        if at < n and col_keys[at] == target:
            lo[k] = col_start[at]
            hi[k] = col_start[at + 1]
        else:
            lo[k] = 0
            hi[k] = 0


@njit(cache=True, parallel=True)
def core_flags(
    xyz: np.ndarray,
    origin: np.ndarray,
    side: float,
    start: np.ndarray,
    cz: np.ndarray,
    col_start: np.ndarray,
    col_keys: np.ndarray,
    dim1: int,
    min_samples: int,
    eps2: float,
    reach2_sure: float,
    reach2_skip: float,
    shortcuts: bool,
    slot_base: np.ndarray,
    buf: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(N,) core flags of the sorted points, and per row of ``buf`` the neighbour count of its
    point (exact below ``min_samples``). With ``shortcuts`` a cell of ``min_samples`` points is
    core as a whole (no row) and cells wholly within eps of a point count without tests. Point
    ``i`` of cell ``c`` has row ``slot_base[c] + i - start[c]``."""
    core = np.zeros(xyz.shape[0], dtype=np.bool_)
    found = np.zeros(buf.shape[0], dtype=np.int64)
    width = buf.shape[1]
    n_cols = len(col_keys)
    for block in prange((n_cols + BLOCK_COLUMNS - 1) // BLOCK_COLUMNS):
        lo = np.zeros(25, dtype=np.int64)
        hi = np.zeros(25, dtype=np.int64)
        pos = np.zeros(25, dtype=np.int64)
        ptr = np.zeros(25, dtype=np.int64)
        fresh = True
        for col in range(block * BLOCK_COLUMNS, min(n_cols, (block + 1) * BLOCK_COLUMNS)):
            c0, c1 = col_start[col], col_start[col + 1]
            sparse = False
            for c in range(c0, c1):
                if shortcuts and start[c + 1] - start[c] >= min_samples:
                    core[start[c] : start[c + 1]] = True
                else:
                    sparse = True
            if not sparse:
                continue
            neighbour_columns(col, col_keys, col_start, dim1, DXY, pos, lo, hi, fresh)
            fresh = False
            ptr[:] = lo
            for c in range(c0, c1):
                own = start[c + 1] - start[c]
                if shortcuts and own >= min_samples:
                    continue
                z = cz[c]
                for k in range(25):
                    while ptr[k] < hi[k] and cz[ptr[k]] < z - 2:
                        ptr[k] += 1
                for i in range(start[c], start[c + 1]):
                    row = slot_base[c] + i - start[c]
                    count = 0
                    if shortcuts:
                        count = own
                        for q in range(start[c], min(start[c + 1], start[c] + width)):
                            buf[row, q - start[c]] = q
                    ux = frac(xyz[i, 0], origin[0], side)
                    uy = frac(xyz[i, 1], origin[1], side)
                    uz = frac(xyz[i, 2], origin[2], side)
                    px, py, pz = xyz[i, 0], xyz[i, 1], xyz[i, 2]
                    for k in range(25):
                        if count >= min_samples:
                            break
                        if ptr[k] == hi[k]:
                            continue
                        gx, gy = gap(DXY[k, 0], ux), gap(DXY[k, 1], uy)
                        gxy = gx * gx + gy * gy
                        if gxy > reach2_skip:
                            continue
                        fx, fy = _far(DXY[k, 0], ux), _far(DXY[k, 1], uy)
                        fxy = fx * fx + fy * fy
                        j = ptr[k]
                        while j < hi[k] and cz[j] <= z + 2 and count < min_samples:
                            if shortcuts and j == c:
                                j += 1
                                continue
                            dz = cz[j] - z
                            gz = gap(dz, uz)
                            if gxy + gz * gz <= reach2_skip:
                                fz = _far(dz, uz)
                                if shortcuts and fxy + fz * fz < reach2_sure:
                                    for q in range(start[j], start[j + 1]):
                                        if count < width:
                                            buf[row, count] = q
                                        count += 1
                                else:
                                    for q in range(start[j], start[j + 1]):
                                        ex = xyz[q, 0] - px
                                        ey = xyz[q, 1] - py
                                        ez = xyz[q, 2] - pz
                                        if (ex * ex + ey * ey) + ez * ez <= eps2:
                                            if count < width:
                                                buf[row, count] = q
                                            count += 1
                                            if count >= min_samples:
                                                break
                            j += 1
                    core[i] = count >= min_samples
                    found[row] = count
    return core, found


@njit(cache=True, inline="always")
def _closer(d: float, idx: int, best_d: float, best_idx: int) -> bool:
    return d < best_d or (d == best_d and idx < best_idx)


@njit(cache=True)
def _nearest_by_walk(
    i: int,
    c: int,
    xyz: np.ndarray,
    origin: np.ndarray,
    side: float,
    order: np.ndarray,
    start: np.ndarray,
    core: np.ndarray,
    cz: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    eps2: float,
    reach2_skip: float,
) -> int:
    """The nearest core point within eps of point ``i`` (of cell ``c``), by walking its block."""
    ux = frac(xyz[i, 0], origin[0], side)
    uy = frac(xyz[i, 1], origin[1], side)
    uz = frac(xyz[i, 2], origin[2], side)
    best_d, best_idx, best_q = np.inf, -1, -1
    z = cz[c]
    for k in range(25):
        gx, gy = gap(DXY[k, 0], ux), gap(DXY[k, 1], uy)
        gxy = gx * gx + gy * gy
        if gxy > reach2_skip or lo[k] == hi[k]:
            continue
        j = lo[k] + np.searchsorted(cz[lo[k] : hi[k]], z - 2)
        while j < hi[k] and cz[j] <= z + 2:
            gz = gap(cz[j] - z, uz)
            if gxy + gz * gz <= reach2_skip:
                for q in range(start[j], start[j + 1]):
                    if core[q]:
                        ex = xyz[q, 0] - xyz[i, 0]
                        ey = xyz[q, 1] - xyz[i, 1]
                        ez = xyz[q, 2] - xyz[i, 2]
                        d2 = (ex * ex + ey * ey) + ez * ez
                        if d2 <= eps2 and _closer(np.sqrt(d2), order[q], best_d, best_idx):
                            best_d, best_idx, best_q = np.sqrt(d2), order[q], q
            j += 1
    return best_q


@njit(cache=True, parallel=True)
def attach_points(
    xyz: np.ndarray,
    origin: np.ndarray,
    side: float,
    order: np.ndarray,
    start: np.ndarray,
    core: np.ndarray,
    cz: np.ndarray,
    col_start: np.ndarray,
    col_keys: np.ndarray,
    dim1: int,
    eps2: float,
    reach2_skip: float,
    slot_base: np.ndarray,
    buf: np.ndarray,
    found: np.ndarray,
    root: np.ndarray,
) -> np.ndarray:
    """(N,) for each sorted point the root cell of the cluster it joins (``root``, per cell): its
    own cell's when core, that of its nearest core point within eps when a border point (ties:
    the lowest input index at equal ``sqrt(d2)``, the distance scikit-learn compares), -1 for
    noise."""
    n = xyz.shape[0]
    out = np.full(n, -1, dtype=np.int64)
    width = buf.shape[1]
    n_cols = len(col_keys)
    for block in prange((n_cols + BLOCK_COLUMNS - 1) // BLOCK_COLUMNS):
        lo = np.zeros(25, dtype=np.int64)
        hi = np.zeros(25, dtype=np.int64)
        pos = np.zeros(25, dtype=np.int64)
        for col in range(block * BLOCK_COLUMNS, min(n_cols, (block + 1) * BLOCK_COLUMNS)):
            have_columns = False
            for c in range(col_start[col], col_start[col + 1]):
                for i in range(start[c], start[c + 1]):
                    if core[i]:
                        out[i] = root[c]
                        continue
                    row = slot_base[c] + i - start[c]
                    if found[row] > width:
                        if not have_columns:
                            neighbour_columns(
                                col, col_keys, col_start, dim1, DXY, pos, lo, hi, True
                            )
                            have_columns = True
                        q = _nearest_by_walk(
                            i, c, xyz, origin, side, order, start, core, cz, lo, hi, eps2,
                            reach2_skip,
                        )  # fmt: skip
                        if q >= 0:
                            out[i] = root[np.searchsorted(start, q, side="right") - 1]
                        continue
                    best_d, best_idx, best_q = np.inf, -1, -1
                    for t in range(found[row]):
                        q = buf[row, t]
                        if core[q]:
                            ex = xyz[q, 0] - xyz[i, 0]
                            ey = xyz[q, 1] - xyz[i, 1]
                            ez = xyz[q, 2] - xyz[i, 2]
                            d = np.sqrt((ex * ex + ey * ey) + ez * ez)
                            if _closer(d, order[q], best_d, best_idx):
                                best_d, best_idx, best_q = d, order[q], q
                    if best_q >= 0:
                        out[i] = root[np.searchsorted(start, best_q, side="right") - 1]
    return out


@njit(cache=True)
def number_by_first_appearance(point_root: np.ndarray, order: np.ndarray) -> np.ndarray:
    """(N,) int32 labels in the input order from the root cell of each sorted point (-1 noise):
    clusters numbered 0, 1, ... by their first point in the input order."""
    n = len(order)
    n_cells = 0
    for s in range(n):
        n_cells = max(n_cells, point_root[s] + 1)
    first = np.full(n_cells, n, dtype=np.int64)
    for s in range(n):
        r = point_root[s]
        if r >= 0 and order[s] < first[r]:
            first[r] = order[s]
    used = np.flatnonzero(first < n)
    number = np.full(n_cells, -1, dtype=np.int32)
    number[used[np.argsort(first[used])]] = np.arange(len(used), dtype=np.int32)
    labels = np.full(n, -1, dtype=np.int32)
    for s in range(n):
        r = point_root[s]
        if r >= 0:
            labels[order[s]] = number[r]
    return labels
