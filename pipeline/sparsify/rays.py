"""The fast path: organized pinhole clouds binned through cached per-pixel cell tables.

See :mod:`pipeline.sparsify` for why the result is identical to the general path's.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.sparsify.cells import (
    EDGE_TOLERANCE_RAD,
    SparsifyConfig,
    _angles,
    _azimuth_setup,
    _bin,
    _elevation_bins,
    _squared_range,
    _squared_range_limit,
)

#: How far (rad, in elevation and in azimuth) a point may be off its pixel's ray for the fast path.
#: A float32 back-projection is ~5e-8 rad off (measured on a 720p frame); intrinsics that differ
#: from the cloud's by more than ~0.001 px (at fx = 528 px) fail the check: general path.
RAY_TOLERANCE_RAD = 2e-6

# Rays this close (rad) to a cell edge are binned per frame from their point (twice the tolerance,
# so that the round-off of the band edges themselves cannot matter).
_BAND_RAD = 2 * RAY_TOLERANCE_RAD
# The ray check samples a _SAMPLE_GRID x _SAMPLE_GRID grid of pixels, of which at least
# _MIN_SAMPLED must hold a point.
_SAMPLE_GRID = 32
_MIN_SAMPLED = 16
# Bit pattern of the largest finite float32: positive squared-range keys up to it are valid.
_FLOAT32_MAX_BITS = 0x7F7FFFFF
_NO_KEY = np.uint32(0xFFFFFFFF)
# Cost model of the padded tables (in gathered elements): one table more costs about this much.
_TABLE_COST = 20_000
# Cost model of the padded tables (in gathered elements): one table more costs about this much.
# Rows per chunk of the squared-range loop (384 KiB of float32 squares).

_LOW_32 = np.uint64(0xFFFFFFFF)


@dataclass(frozen=True, eq=False)
class _Table:
    """The cells of one padded size ``L``: ``pixels[:, i]`` are the pixels of cell ``cells[i]``,
    ascending, padded with a sentinel pixel without a point (a view of :attr:`_RayGrid.pixels`);
    ``countdown`` is ``L - slot`` for the ``L`` slots, and ``pick_base[i]`` is ``L * n + i``, so
    that slot ``L - c`` of cell ``i`` is ``pixels.ravel()[pick_base[i] - c * n]`` (``n`` cells).
    """

    pixels: npt.NDArray[np.intp]
    countdown: npt.NDArray[np.unsignedinteger]
    cells: npt.NDArray[np.intp]
    pick_base: npt.NDArray[np.intp]


@dataclass(frozen=True, eq=False)
class _RayGrid:
    """Cells of the pixels of an organized cloud whose points lie on their pinhole rays.

    ``tables`` hold the pixels of the cells, padded to a few sizes (sentinel: ``n_pixels``), in
    ``pixels``. ``band``
    holds the pixels whose ray is too close to a cell edge to bin without looking at the point;
    pixels on neither are outside the scan. ``sample`` pixels are checked against their rays.
    """

    n_pixels: int
    n_cells: int
    elevation_bins: tuple[float, float, int]
    azimuth_bins: tuple[float, float, int]
    pixels: npt.NDArray[np.intp]
    tables: tuple[_Table, ...]
    band: npt.NDArray[np.intp]
    sample: npt.NDArray[np.intp]
    sample_elevation: npt.NDArray[np.float64]
    sample_azimuth: npt.NDArray[np.float64]


def _sure_bin(
    angle: npt.NDArray[np.float64], lo: float, hi: float, n: int
) -> npt.NDArray[np.int64]:
    """Bin of every angle within :data:`_BAND_RAD` of ``angle``: the bin, -1 (out), -2 (unsure)."""
    in_lo, bin_lo = _bin(angle - _BAND_RAD, lo, hi, n)
    in_hi, bin_hi = _bin(angle + _BAND_RAD, lo, hi, n)
    inside = in_lo & in_hi & (bin_lo == bin_hi)  # both ends in one bin: so is all in between
    outside = (angle + _BAND_RAD < lo - EDGE_TOLERANCE_RAD) | (
        angle - _BAND_RAD > hi + EDGE_TOLERANCE_RAD
    )
    return np.where(inside, bin_lo, np.where(outside, -1, -2))


def _table_groups(counts: npt.NDArray[np.int64]) -> list[tuple[int, int]]:
    """Group the cell sizes into ranges ``(smallest, largest)``, one padded table each.

    Minimises the padded elements plus :data:`_TABLE_COST` per table (dynamic programming over
    the sorted distinct sizes).
    """
    sizes, freq = np.unique(counts, return_counts=True)
    n = len(sizes)
    cells_below = np.concatenate([[0], np.cumsum(freq)]).astype(np.float64)
    best = np.zeros(n + 1)  # best[j]: cheapest tables for the j smallest sizes
    cut = np.zeros(n + 1, dtype=np.int64)
    for j in range(1, n + 1):
        # Last table: sizes[i:j], padded to sizes[j - 1].
        cost = best[:j] + _TABLE_COST + (cells_below[j] - cells_below[:j]) * float(sizes[j - 1])
        cut[j] = int(np.argmin(cost))
        best[j] = cost[cut[j]]
    groups: list[tuple[int, int]] = []
    j = n
    while j > 0:
        groups.append((int(sizes[cut[j]]), int(sizes[j - 1])))
        j = int(cut[j])
    return groups[::-1]


@functools.lru_cache(maxsize=4)
def _ray_grid(
    height: int,
    width: int,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    config: SparsifyConfig,
    fov_width: int | None,
) -> _RayGrid:
    """Cell of every pixel from its ray, for one image size, camera and config.

    Cached: about 10 MB for a 720p camera (the padded tables, 8 bytes per pixel).
    """
    a = (cx - np.arange(width, dtype=np.float64)) / fx  # y / x on the ray of column u
    b = (cy - np.arange(height, dtype=np.float64)) / fy  # z / x on the ray of row v
    elevation = np.arctan2(b[:, None], np.hypot(1.0, a)[None, :]).ravel()
    azimuth = np.broadcast_to(np.arctan2(a, 1.0), (height, width)).ravel()
    el_bins = _elevation_bins(config)
    az_bins = _azimuth_setup(azimuth, config, fx, fov_width)  # fx given: fixed field of view
    line = _sure_bin(elevation, *el_bins)
    column = _sure_bin(azimuth, *az_bins)
    sure = (line >= 0) & (column >= 0)
    out = (line == -1) | (column == -1)
    band = np.flatnonzero(~sure & ~out)

    pixels = np.flatnonzero(sure)
    cells = line[pixels] * az_bins[2] + column[pixels]
    order = np.argsort(cells, kind="stable")  # by cell, then pixel
    pixels, cells = pixels[order], cells[order]
    cell_ids, starts, counts = np.unique(cells, return_index=True, return_counts=True)
    n_pixels = height * width
    picks = [((counts >= lo) & (counts <= hi), hi) for lo, hi in _table_groups(counts)]
    padded = np.full(sum(hi * int(pick.sum()) for pick, hi in picks), n_pixels, dtype=np.intp)
    tables = []
    start = 0
    for pick, high in picks:
        n = int(pick.sum())
        table = padded[start : start + high * n].reshape(high, n)
        slot = np.arange(high)[:, None]
        filled = slot < counts[pick][None, :]
        table[filled] = pixels[(starts[pick][None, :] + slot)[filled]]
        countdown = np.arange(high, 0, -1, dtype=np.min_scalar_type(high))[:, None]
        cells_of = cell_ids[pick].astype(np.intp)
        pick_base = high * n + np.arange(n, dtype=np.intp)
        tables.append(_Table(table, countdown, cells_of, pick_base))
        start += high * n

    rows = np.unique(np.linspace(0, height - 1, _SAMPLE_GRID).round().astype(np.intp))
    cols = np.unique(np.linspace(0, width - 1, _SAMPLE_GRID).round().astype(np.intp))
    sample = (rows[:, None] * width + cols[None, :]).ravel()
    grid = _RayGrid(
        n_pixels=n_pixels,
        n_cells=el_bins[2] * az_bins[2],
        elevation_bins=el_bins,
        azimuth_bins=az_bins,
        pixels=padded,
        tables=tuple(tables),
        band=band,
        sample=sample,
        sample_elevation=elevation[sample],
        sample_azimuth=azimuth[sample],
    )
    arrays = [padded, band, sample, grid.sample_elevation, grid.sample_azimuth]
    for entry in tables:
        arrays += [entry.countdown, entry.cells, entry.pick_base]
    for array in arrays:
        array.setflags(write=False)  # shared by every call (cached)
    return grid


def _on_rays(flat: npt.NDArray[np.floating], grid: _RayGrid) -> bool:
    """Whether the sampled points with a range lie within RAY_TOLERANCE_RAD of their rays."""
    p = np.take(flat, grid.sample, axis=0)
    s = _squared_range(p)
    has_point = np.isfinite(s) & (s > 0)
    if int(has_point.sum()) < _MIN_SAMPLED and len(grid.sample) < grid.n_pixels:
        return False
    elevation, azimuth = _angles(p[has_point].astype(np.float64))
    return bool(
        np.all(np.abs(elevation - grid.sample_elevation[has_point]) <= RAY_TOLERANCE_RAD)
        and np.all(np.abs(azimuth - grid.sample_azimuth[has_point]) <= RAY_TOLERANCE_RAD)
    )


def _select_on_rays(
    flat: npt.NDArray[np.floating], grid: _RayGrid, config: SparsifyConfig
) -> npt.NDArray[np.int64]:
    """The fast path: the nearest pixel of every cell, from precomputed cells (float32 cloud)."""
    # Key of a pixel: the bits of its float32 squared range, in the order of the ranges. NaN and
    # inf lie above every finite range, so a pixel without a range never beats one with a range;
    # so does the padding sentinel (NaN). 0 (a point at the origin) is fixed up per table.
    s = np.empty(grid.n_pixels + 1, dtype=np.float32)
    s[-1] = np.nan
    _squared_range(flat, out=s[:-1])
    key = s.view(np.uint32)
    limit = _squared_range_limit(config, np.dtype(np.float32))
    limit_key = (
        _FLOAT32_MAX_BITS if limit is None else int(np.array(limit, np.float32).view(np.uint32))
    )

    # Per cell: (key << 32) | pixel of its winner, so that the band can be merged by a minimum.
    best = np.full(grid.n_cells, np.iinfo(np.uint64).max, dtype=np.uint64)
    for table in grid.tables:
        # (L, n): slot by cell. Every index is in range; mode='wrap' only skips numpy's
        # separate bounds-check pass over the indices (same result, faster).
        keys = np.take(key, table.pixels, mode="wrap")
        low = keys.min(axis=0)
        origin = low == 0
        if origin.any():  # a point at the origin has no direction: it must not win
            held = keys[:, origin]
            held[held == 0] = _NO_KEY
            keys[:, origin] = held
            low[origin] = held.min(axis=0)
        # The first slot holding the minimum (the lowest pixel) has the largest countdown.
        hit = np.equal(keys, low).view(np.uint8)
        np.multiply(hit, table.countdown, out=hit)
        first = hit.max(axis=0).astype(np.intp)
        first *= len(table.cells)
        winner = np.take(table.pixels.ravel(), table.pick_base - first, mode="wrap")
        packed = low.astype(np.uint64)
        packed <<= np.uint64(32)
        packed |= winner.view(np.uint64)
        best[table.cells] = packed

    band = grid.band
    band_key = key[band]
    has_point = (band_key > 0) & (band_key <= limit_key)
    if has_point.any():
        band, band_key = band[has_point], band_key[has_point]
        elevation, azimuth = _angles(np.take(flat, band, axis=0).astype(np.float64))
        in_el, line = _bin(elevation, *grid.elevation_bins)
        in_az, column = _bin(azimuth, *grid.azimuth_bins)
        keep = in_el & in_az
        np.minimum.at(
            best,
            line[keep] * grid.azimuth_bins[2] + column[keep],
            (band_key[keep].astype(np.uint64) << np.uint64(32)) | band[keep].astype(np.uint64),
        )

    cells = np.flatnonzero(best <= np.uint64((limit_key << 32) | 0xFFFFFFFF))
    return (best[cells] & _LOW_32).astype(np.int64)
