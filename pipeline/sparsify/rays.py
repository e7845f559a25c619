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
    _add_squares,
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
# Pixels per chunk of the key loop (whole image rows, about 768 KiB of float32 squares).
_CHUNK_PIXELS = 65_536

_LOW_32 = np.uint64(0xFFFFFFFF)


@dataclass(frozen=True, eq=False)
class _Table:
    """The cells of one padded size ``L``: ``entries[:, i]`` are the entries of the ``i``-th cell
    of the table (cell ``_RayGrid.cells[start + i]``), ascending, padded with the sentinel entry
    (a view of :attr:`_RayGrid.entries`); ``countdown`` is ``L - slot`` for the ``L`` slots.
    """

    entries: npt.NDArray[np.intp]
    countdown: npt.NDArray[np.unsignedinteger]
    start: int
    stop: int


@dataclass(frozen=True, eq=False)
class _RayGrid:
    """Cells of the pixels of an organized cloud whose points lie on their pinhole rays.

    A frame's keys live in one ``uint32`` array (see :func:`_frame_keys`): the key of pixel ``p``
    at ``p``, a sentinel above every key at ``n_pixels``, and at ``pair_offset + p`` the smaller
    key of pixels ``p`` and ``p + 1`` (only read where both are in one cell and one image row).
    The entries of a cell cover its pixels, in runs along image rows, by pair entries (a run of
    ``r >= 2`` pixels by ``ceil(r / 2)`` pairs, the last two may overlap) and single entries (a
    run of one), sorted by their first pixel: so the first entry holding the cell's least key
    holds the first pixel with it. ``tables`` hold the entries of the cells, padded to a few sizes
    with the sentinel, in ``entries``; ``cells[k]`` is the ``k``-th cell of the tables, and
    ``pick_base[k] - (L - slot) * stride[k]`` is the index in ``entries`` of its slot ``slot``.
    ``band`` holds the pixels whose ray is too close to a cell edge to bin without looking at
    the point; pixels on neither are outside the scan. ``sample`` pixels are checked against
    their rays.
    """

    n_pixels: int
    width: int
    n_cells: int
    pair_offset: int
    slot_dtype: np.dtype
    elevation_bins: tuple[float, float, int]
    azimuth_bins: tuple[float, float, int]
    entries: npt.NDArray[np.intp]
    tables: tuple[_Table, ...]
    cells: npt.NDArray[np.intp]
    pick_base: npt.NDArray[np.intp]
    stride: npt.NDArray[np.intp]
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


def _cell_entries(
    pixels: npt.NDArray[np.intp], cells: npt.NDArray[np.int64], width: int, pair_offset: int
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.int64]]:
    """Entries (pixel ``p`` or pair ``pair_offset + p``) and their cells, by cell then pixel.

    ``pixels`` are sorted by cell, then pixel. A run of consecutive pixels of one cell in one
    image row of ``r >= 2`` pixels becomes the pairs starting at ``p0, p0 + 2, ...`` and, for an
    odd ``r``, ``p0 + r - 2`` (overlapping the one before it); a run of one stays a pixel.
    """
    if len(pixels) == 0:
        return pixels, cells
    run_break = np.ones(len(pixels), dtype=bool)
    run_break[1:] = (cells[1:] != cells[:-1]) | (pixels[1:] != pixels[:-1] + 1)
    run_break |= pixels % width == 0  # a run never crosses an image row
    run_first = np.flatnonzero(run_break)
    run_length = np.diff(np.append(run_first, len(pixels)))
    n_entries = np.where(run_length == 1, 1, (run_length + 1) // 2)
    run_of = np.repeat(np.arange(len(run_first)), n_entries)
    within = np.arange(len(run_of)) - np.repeat(np.cumsum(n_entries) - n_entries, n_entries)
    first, length = pixels[run_first][run_of], run_length[run_of]
    pair_start = np.minimum(first + 2 * within, first + length - 2)
    entries = np.where(length == 1, first, pair_offset + pair_start).astype(np.intp)
    return entries, cells[run_first][run_of]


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

    Cached: about 6 MB for a 720p camera (the padded tables, 8 bytes per entry).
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

    n_pixels = height * width
    pair_offset = 1 << n_pixels.bit_length()  # > n_pixels (the sentinel); a power of two
    pixels = np.flatnonzero(sure)
    cells = line[pixels] * az_bins[2] + column[pixels]
    order = np.argsort(cells, kind="stable")  # by cell, then pixel
    entries, cells = _cell_entries(pixels[order], cells[order], width, pair_offset)
    cell_ids, starts, counts = np.unique(cells, return_index=True, return_counts=True)
    picks = [((counts >= lo) & (counts <= hi), hi) for lo, hi in _table_groups(counts)]
    padded = np.full(sum(hi * int(pick.sum()) for pick, hi in picks), n_pixels, dtype=np.intp)
    tables, table_cells, pick_base, stride = [], [], [], []
    start = done = 0
    for pick, high in picks:
        n = int(pick.sum())
        table = padded[start : start + high * n].reshape(high, n)
        slot = np.arange(high)[:, None]
        filled = slot < counts[pick][None, :]
        table[filled] = entries[(starts[pick][None, :] + slot)[filled]]
        countdown = np.arange(high, 0, -1, dtype=np.min_scalar_type(high))[:, None]
        tables.append(_Table(table, countdown, done, done + n))
        table_cells.append(cell_ids[pick])
        pick_base.append(start + high * n + np.arange(n))
        stride.append(np.full(n, n))
        start += high * n
        done += n

    def joined(parts: list[npt.NDArray[np.int64]]) -> npt.NDArray[np.intp]:
        return np.concatenate(parts).astype(np.intp) if parts else np.zeros(0, dtype=np.intp)

    rows = np.unique(np.linspace(0, height - 1, _SAMPLE_GRID).round().astype(np.intp))
    cols = np.unique(np.linspace(0, width - 1, _SAMPLE_GRID).round().astype(np.intp))
    sample = (rows[:, None] * width + cols[None, :]).ravel()
    grid = _RayGrid(
        n_pixels=n_pixels,
        width=width,
        n_cells=el_bins[2] * az_bins[2],
        pair_offset=pair_offset,
        slot_dtype=np.result_type(np.uint8, *(entry.countdown.dtype for entry in tables)),
        elevation_bins=el_bins,
        azimuth_bins=az_bins,
        entries=padded,
        tables=tuple(tables),
        cells=joined(table_cells),
        pick_base=joined(pick_base),
        stride=joined(stride),
        band=band,
        sample=sample,
        sample_elevation=elevation[sample],
        sample_azimuth=azimuth[sample],
    )
    arrays: list[np.ndarray] = [padded, grid.cells, grid.pick_base, grid.stride, band, sample]
    arrays += [grid.sample_elevation, grid.sample_azimuth]
    arrays += [entry.countdown for entry in tables]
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


def _frame_keys(flat: npt.NDArray[np.floating], grid: _RayGrid) -> npt.NDArray[np.uint32]:
    """The keys of a float32 frame, laid out as :class:`_RayGrid` describes.

    The key of a pixel is the bit pattern of its squared range ``(x*x + y*y) + z*z`` (as
    :func:`_squared_range` computes it, but for the sign of a NaN): in the order of the ranges,
    NaN and inf above every finite range, the sentinel above all; 0 is a point at the origin
    (see :func:`_without_origin`). Works in chunks of whole image rows, so that the keys are
    still in cache for the pairs. About 8 MB for a 720p frame (``pair_offset + n_pixels``).
    """
    n, width, offset = grid.n_pixels, grid.width, grid.pair_offset
    keys = np.empty(offset + n, dtype=np.uint32)
    keys[n] = _NO_KEY
    ranges = keys[:n].view(np.float32)
    chunk = max(1, _CHUNK_PIXELS // width) * width
    square = np.empty(min(n, chunk), dtype=np.float32)
    with np.errstate(over="ignore"):
        for start in range(0, n, chunk):
            stop = min(start + chunk, n)
            _add_squares(flat[start:stop], ranges[start:stop], square[: stop - start])
            k = keys[start:stop]
            np.minimum(k[:-1], k[1:], out=keys[offset + start : offset + stop - 1])
    return keys


def _without_origin(
    keys: npt.NDArray[np.uint32], grid: _RayGrid, low: npt.NDArray[np.uint32]
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.uint32], npt.NDArray[np.intp]]:
    """The cells (positions in ``grid.cells``) whose least key is 0, their least key and first
    pixel with it among their other pixels: a point at the origin has no direction, it must not
    win (nor hide its pair's other pixel)."""
    mask = grid.pair_offset - 1
    where, least, winner = [], [], []
    for table in grid.tables:
        at = np.flatnonzero(low[table.start : table.stop] == 0)
        if not len(at):
            continue
        entry = table.entries[:, at]
        pixel = entry & mask
        second = np.where(entry > mask, pixel + 1, grid.n_pixels)  # a single: the sentinel
        # Slot by slot, a pair's pixels in order: ascending, but for the sentinels.
        pixels = np.stack([pixel, second], axis=1).reshape(-1, len(at))
        held = keys[pixels]
        held[held == 0] = _NO_KEY
        lowest = held.min(axis=0)
        first = np.argmax(held == lowest, axis=0)
        where.append(table.start + at)
        least.append(lowest)
        winner.append(pixels[first, np.arange(len(at))])
    return np.concatenate(where), np.concatenate(least), np.concatenate(winner)


def _select_on_rays(
    flat: npt.NDArray[np.floating], grid: _RayGrid, config: SparsifyConfig
) -> npt.NDArray[np.int64]:
    """The fast path: the nearest pixel of every cell, from precomputed cells (float32 cloud)."""
    limit = _squared_range_limit(config, np.dtype(np.float32))
    limit_key = (
        _FLOAT32_MAX_BITS if limit is None else int(np.array(limit, np.float32).view(np.uint32))
    )
    keys = _frame_keys(flat, grid)

    # Per table: the least key of every cell and its first slot (the largest countdown).
    low = np.empty(len(grid.cells), dtype=np.uint32)
    first = np.empty(len(grid.cells), dtype=grid.slot_dtype)
    for table in grid.tables:
        # (L, n): slot by cell. Every index is in range; mode='wrap' only skips numpy's
        # separate bounds-check pass over the indices (same result, faster).
        held = np.take(keys, table.entries, mode="wrap")
        least = low[table.start : table.stop]
        np.minimum.reduce(held, axis=0, out=least)
        hit = np.equal(held, least)
        if table.countdown.dtype == np.uint8:
            slot: npt.NDArray[np.unsignedinteger] = hit.view(np.uint8)
            np.multiply(slot, table.countdown, out=slot)
        else:  # more than 255 slots
            slot = np.multiply(hit, table.countdown)
        np.maximum.reduce(slot, axis=0, out=first[table.start : table.stop])
    # The first entry holding the least key holds the first pixel with it: the pair's first
    # pixel unless only its second one has that key.
    pick = np.multiply(first, grid.stride, dtype=np.intp)
    np.subtract(grid.pick_base, pick, out=pick)
    winner = np.take(grid.entries, pick, mode="wrap")
    winner &= grid.pair_offset - 1
    winner += np.take(keys, winner, mode="wrap") != low
    if not low.all():  # a point at the origin
        at, least, pixel = _without_origin(keys, grid, low)
        low[at], winner[at] = least, pixel

    # Per cell: (key << 32) | pixel of its winner, so that the band can be merged by a minimum.
    packed = low.astype(np.uint64)
    packed <<= np.uint64(32)
    packed |= winner.view(np.uint64)
    best = np.full(grid.n_cells, np.iinfo(np.uint64).max, dtype=np.uint64)
    best[grid.cells] = packed

    band_key = np.take(keys, grid.band, mode="wrap")
    band_key -= np.uint32(1)  # 0 < key <= limit_key: key - 1 < limit_key (0 wraps to the top)
    has_point = np.flatnonzero(band_key < limit_key)
    if len(has_point):
        band = grid.band[has_point]
        elevation, azimuth = _angles(np.take(flat, band, axis=0).astype(np.float64))
        in_el, line = _bin(elevation, *grid.elevation_bins)
        in_az, column = _bin(azimuth, *grid.azimuth_bins)
        line *= grid.azimuth_bins[2]
        line += column
        packed = band_key[has_point].astype(np.uint64)
        packed += np.uint64(1)
        packed <<= np.uint64(32)
        packed |= band.view(np.uint64)
        keep = in_el & in_az
        np.minimum.at(best, line[keep], packed[keep])

    kept = best[best <= np.uint64((limit_key << 32) | 0xFFFFFFFF)]
    kept &= _LOW_32
    return kept.view(np.int64)
