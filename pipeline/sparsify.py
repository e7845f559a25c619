"""Stereo point clouds to sparse pseudo-lidar scans (paper section III-A, after You et al.).

A dense stereo cloud is resampled onto a virtual spinning lidar at the camera: ``n_lines`` scan
lines evenly spaced in elevation over ``[min_elevation_deg, max_elevation_deg]`` (paper: 128 lines
over -35..+35 deg, the ZED 2 vertical field of view) times ``n_azimuth_bins`` evenly spaced azimuth
cells over the camera's horizontal field of view. Each (line, azimuth) cell keeps one point, the
nearest to the camera, as a lidar return would.

Angles are taken in our camera frame (x forward, y left, z up): elevation
``atan2(z, hypot(x, y))`` and azimuth ``atan2(y, x)`` (positive to the left). Unlike the upstream
pseudo-lidar code, azimuth is not clamped to +-45 deg and out-of-range points are dropped, never
piled into the edge columns. "Nearest" compares the squared range ``x*x + y*y + z*z`` computed in
the cloud's precision (float32 for a float32 cloud); equal ranges go to the lower input index.

Fast path. A stereo cloud is organized, ``(H, W, 3)``, and back-projected through a pinhole camera,
so every point lies on its pixel's ray ``(1, (cx - u) / fx, (cy - v) / fy)``: its elevation and
azimuth depend on the pixel, not on the depth. Given the full intrinsics (``fx_px``, ``fy_px``,
``cx_px``, ``cy_px``) and a float32 organized cloud, the cell of every pixel is worked out once per
(image size, intrinsics, config) and cached, as padded tables of the pixels of each cell; a frame
then costs its squared ranges, one gather of them through the tables and column-wise minima.
Pixels whose ray lies within ``2 * RAY_TOLERANCE_RAD`` of a cell edge (0.4 % of a ZED 2 720p
frame) are binned from their point every frame, like the general path does; every other point
within :data:`RAY_TOLERANCE_RAD` of its ray lands in its ray's cell either way. So the output is
identical to the general path's: same points, same order, same ties.

Before each frame takes the fast path, a fixed grid of 32 x 32 pixels is checked: every sampled
point with a range must lie within :data:`RAY_TOLERANCE_RAD` of its pixel's ray, in elevation and
in azimuth, and at least 16 of them must have a range (unless the grid is the whole cloud).
Otherwise, and for unorganized, non-float32 or partly calibrated clouds, the general path runs.
The check is a sample: an organized cloud given with intrinsics is taken to be a depth map
back-projected through them (as ``pipeline.io.depth`` and the ZED SDK do); pass no principal point
for anything else.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = [
    "EDGE_TOLERANCE_RAD",
    "RAY_TOLERANCE_RAD",
    "SparsifyConfig",
    "StoredFrameSparsifier",
    "sparsify",
    "sparsify_indices",
]

# Points this close (rad) outside an angular edge count as on it: float32 coordinates carry
# ~1e-7 rad of round-off, so a point placed exactly on an edge would otherwise flicker out.
EDGE_TOLERANCE_RAD = 1e-6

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
# Rows per chunk of the squared-range loop (384 KiB of float32 squares).
_CHUNK_ROWS = 32_768
_LOW_32 = np.uint64(0xFFFFFFFF)


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


@dataclass(frozen=True)
class SparsifyConfig:
    """The virtual lidar a stereo cloud is resampled onto.

    Parameters
    ----------
    n_lines : int, default=128
        Scan lines, evenly spaced in elevation (line ``i`` covers
        ``[min + i * step, min + (i + 1) * step)`` with ``step = (max - min) / n_lines``; the top
        edge belongs to the last line).
    min_elevation_deg, max_elevation_deg : float, default=-35.0, 35.0
        Elevation range (deg, positive up); points outside it are dropped.
    azimuth_fov_deg : float or None, default=None
        Horizontal field of view (deg), centred on the optical axis (azimuth 0). None derives it
        from the camera (``2 atan(W / (2 fx))``) when ``fx_px`` and an image width are given to
        :func:`sparsify`, else from the azimuth extent of the frame's points.
    n_azimuth_bins : int or None, default=512
        Azimuth cells across the whole field of view. The default keeps the upstream code's 512
        columns (a 720p frame shrinks more than tenfold, as the paper reports) but spreads them over
        the camera's full view instead of clamping to +-45 deg. None uses the image width (one cell
        per pixel column; an organized ``(H, W, 3)`` cloud gives ``W``), else, for an unorganized
        cloud with no width, ``ceil(fov / line spacing)`` (square angular cells).
    max_range_m : float or None, default=None
        Drop points farther than this (m, Euclidean: squared range above ``max_range_m ** 2`` in
        the cloud's precision) before sparsifying; None keeps all. The paper drops stereo points
        past 15 m when building its training set.
    """

    n_lines: int = 128
    min_elevation_deg: float = -35.0
    max_elevation_deg: float = 35.0
    azimuth_fov_deg: float | None = None
    n_azimuth_bins: int | None = 512
    max_range_m: float | None = None

    def __post_init__(self) -> None:
        if not _is_int(self.n_lines) or self.n_lines < 1:
            raise ValueError(f"n_lines must be an integer >= 1, got {self.n_lines!r}")
        lo, hi = self.min_elevation_deg, self.max_elevation_deg
        if not all(math.isfinite(v) and -90.0 <= v <= 90.0 for v in (lo, hi)):
            raise ValueError(
                f"elevation limits must be finite and in [-90, 90] deg, got {lo}, {hi}"
            )
        if lo >= hi:
            raise ValueError(f"min_elevation_deg ({lo}) must be < max_elevation_deg ({hi})")
        fov = self.azimuth_fov_deg
        if fov is not None and not (math.isfinite(fov) and 0.0 < fov <= 360.0):
            raise ValueError(f"azimuth_fov_deg must be in (0, 360], got {fov}")
        bins = self.n_azimuth_bins
        if bins is not None and (not _is_int(bins) or bins < 1):
            raise ValueError(f"n_azimuth_bins must be an integer >= 1 or None, got {bins!r}")
        rng = self.max_range_m
        if rng is not None and not (math.isfinite(rng) and rng > 0):
            raise ValueError(f"max_range_m must be > 0 or None, got {rng}")


@dataclass(frozen=True)
class _Camera:
    """Validated camera arguments of one call."""

    fx_px: float | None
    width_px: int | None  # for the field of view and the default cell count
    intrinsics: tuple[float, float, float, float] | None  # (fx, fy, cx, cy) when all are given


def _camera(
    fx_px: float | None,
    image_width_px: int | None,
    grid_width: int | None,
    cx_px: float | None,
    cy_px: float | None,
    fy_px: float | None,
) -> _Camera:
    for name, value in (("fx_px", fx_px), ("fy_px", fy_px)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be > 0, got {value}")
    for name, value in (("cx_px", cx_px), ("cy_px", cy_px)):
        if value is not None and not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value}")
    if image_width_px is not None and (not _is_int(image_width_px) or image_width_px < 1):
        raise ValueError(f"image_width_px must be an integer >= 1, got {image_width_px!r}")
    width = int(image_width_px) if image_width_px is not None else grid_width
    intrinsics = None
    if fx_px is not None and fy_px is not None and cx_px is not None and cy_px is not None:
        intrinsics = (float(fx_px), float(fy_px), float(cx_px), float(cy_px))
    return _Camera(None if fx_px is None else float(fx_px), width, intrinsics)


def _as_points(points: npt.ArrayLike) -> npt.NDArray[np.floating]:
    """The cloud as an array of shape (H, W, 3) or (N, 3), floating point, in its own dtype."""
    pts = np.asarray(points)
    if not ((pts.ndim == 3 or pts.ndim == 2) and pts.shape[-1] == 3):
        raise ValueError(f"points must have shape (H, W, 3) or (N, 3), got {pts.shape}")
    if not np.issubdtype(pts.dtype, np.floating):
        raise ValueError(f"points must be floating point, got dtype {pts.dtype}")
    return pts


def _squared_range(
    flat: npt.NDArray[np.floating], out: npt.NDArray[np.floating] | None = None
) -> npt.NDArray[np.floating]:
    """``(x*x + y*y) + z*z`` per row, in the cloud's precision (at least float32).

    Elementwise IEEE operations (each correctly rounded, no fused multiply-add), so a row gets
    the same value whichever path, chunk or subset computes it. NaN or infinite coordinates give
    NaN or inf; so does an overflow (|coordinate| > 1.8e19 m in float32): such points are skipped.
    Works in chunks of :data:`_CHUNK_ROWS` rows, so that the squares stay in cache.
    """
    dtype = np.promote_types(flat.dtype, np.float32)
    n = len(flat)
    s = np.empty(n, dtype=dtype) if out is None else out
    squares = np.empty((min(n, _CHUNK_ROWS), 3), dtype=dtype)
    with np.errstate(over="ignore"):
        for start in range(0, n, _CHUNK_ROWS):
            rows = slice(start, min(start + _CHUNK_ROWS, n))
            q = np.multiply(flat[rows], flat[rows], out=squares[: rows.stop - start], dtype=dtype)
            chunk = s[rows]
            np.add(q[:, 0], q[:, 1], out=chunk)
            chunk += q[:, 2]
    return s


def _squared_range_limit(config: SparsifyConfig, dtype: np.dtype) -> np.floating | None:
    """``max_range_m ** 2`` in ``dtype`` (capped at its largest finite value), or None."""
    if config.max_range_m is None:
        return None
    r = config.max_range_m
    limit: np.floating = dtype.type(min(r * r, float(np.finfo(dtype).max)))
    return limit


def _angles(
    p: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Elevation ``atan2(z, hypot(x, y))`` and azimuth ``atan2(y, x)`` (rad) of float64 rows."""
    return np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])), np.arctan2(p[:, 1], p[:, 0])


def _elevation_bins(config: SparsifyConfig) -> tuple[float, float, int]:
    lo, hi = math.radians(config.min_elevation_deg), math.radians(config.max_elevation_deg)
    return lo, hi, config.n_lines


def _azimuth_setup(
    azimuth: npt.NDArray[np.float64],
    config: SparsifyConfig,
    fx_px: float | None,
    width: int | None,
) -> tuple[float, float, int]:
    """Azimuth range ``(lo, hi)`` (rad) and cell count for one frame."""
    if config.azimuth_fov_deg is not None:
        half = math.radians(config.azimuth_fov_deg) / 2
        lo, hi = -half, half
    elif fx_px is not None:
        if width is None:
            raise ValueError("fx_px needs image_width_px (or an organized (H, W, 3) cloud)")
        half = math.atan(width / (2 * fx_px))
        lo, hi = -half, half
    elif len(azimuth):
        lo, hi = float(azimuth.min()), float(azimuth.max())
    else:
        lo, hi = 0.0, 0.0
    if config.n_azimuth_bins is not None:
        bins = config.n_azimuth_bins
    elif width is not None:
        bins = width
    else:
        spacing = math.radians(config.max_elevation_deg - config.min_elevation_deg) / config.n_lines
        bins = max(1, math.ceil((hi - lo) / spacing))
    return lo, hi, bins


def _bin(
    angle: npt.NDArray[np.float64], lo: float, hi: float, n: int
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.int64]]:
    """Mask of angles in ``[lo, hi]`` (with :data:`EDGE_TOLERANCE_RAD`) and their bin index.

    Both are monotone in the angle (the mask is an interval), which the fast path relies on.
    """
    keep = (angle >= lo - EDGE_TOLERANCE_RAD) & (angle <= hi + EDGE_TOLERANCE_RAD)
    span = hi - lo
    if span <= 0:
        return keep, np.zeros(len(angle), dtype=np.int64)
    index = np.floor((angle - lo) / span * n).astype(np.int64)
    return keep, np.clip(index, 0, n - 1)


def sparsify_indices(
    points: npt.ArrayLike,
    *,
    config: SparsifyConfig | None = None,
    fx_px: float | None = None,
    image_width_px: int | None = None,
    cx_px: float | None = None,
    cy_px: float | None = None,
    fy_px: float | None = None,
) -> npt.NDArray[np.int64]:
    """Indices of the points :func:`sparsify` keeps, into the flattened ``(H * W)`` or ``N`` cloud.

    Ordered by scan line (lowest elevation first), then azimuth (ascending, right to left).
    Parameters as in :func:`sparsify`.
    """
    pts = _as_points(points)
    return _select(pts, config, fx_px, image_width_px, cx_px, cy_px, fy_px)


def _select(
    pts: npt.NDArray[np.floating],
    config: SparsifyConfig | None,
    fx_px: float | None,
    image_width_px: int | None,
    cx_px: float | None,
    cy_px: float | None,
    fy_px: float | None,
) -> npt.NDArray[np.int64]:
    config = SparsifyConfig() if config is None else config
    organized = pts.ndim == 3
    camera = _camera(
        fx_px, image_width_px, int(pts.shape[1]) if organized else None, cx_px, cy_px, fy_px
    )
    flat = pts.reshape(-1, 3)
    # The fast path packs a pixel index into 32 bits; it needs native float32.
    if (
        organized
        and camera.intrinsics is not None
        and pts.dtype == np.float32
        and 0 < len(flat) < np.iinfo(np.uint32).max
    ):
        fx, fy, cx, cy = camera.intrinsics
        grid = _ray_grid(
            int(pts.shape[0]), int(pts.shape[1]), fx, fy, cx, cy, config, camera.width_px
        )
        if _on_rays(flat, grid):
            return _select_on_rays(flat, grid, config)
    return _select_general(flat, config, camera)


def _select_general(
    flat: npt.NDArray[np.floating], config: SparsifyConfig, camera: _Camera
) -> npt.NDArray[np.int64]:
    """Any cloud: bin every point with a range from its coordinates, keep the nearest per cell."""
    s = _squared_range(flat)
    valid = np.isfinite(s) & (s > 0)  # the origin has no direction
    limit = _squared_range_limit(config, s.dtype)
    if limit is not None:
        valid &= s <= limit
    index = np.flatnonzero(valid)
    s = s[index]
    elevation, azimuth = _angles(np.take(flat, index, axis=0).astype(np.float64))
    in_el, line = _bin(elevation, *_elevation_bins(config))
    lo_az, hi_az, n_az = _azimuth_setup(azimuth[in_el], config, camera.fx_px, camera.width_px)
    in_az, column = _bin(azimuth, lo_az, hi_az, n_az)
    keep = in_el & in_az
    index, s, cell = index[keep], s[keep], line[keep] * n_az + column[keep]

    order = np.lexsort((index, s, cell))  # by cell, then range, then original index
    cell_sorted = cell[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = cell_sorted[1:] != cell_sorted[:-1]
    return index[order[first]].astype(np.int64)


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


def sparsify(
    points: npt.ArrayLike,
    *,
    config: SparsifyConfig | None = None,
    fx_px: float | None = None,
    image_width_px: int | None = None,
    colors: npt.ArrayLike | None = None,
    cx_px: float | None = None,
    cy_px: float | None = None,
    fy_px: float | None = None,
) -> npt.NDArray[np.float32]:
    """Resample a stereo cloud onto a virtual lidar: one nearest point per (line, azimuth) cell.

    Parameters
    ----------
    points : array-like of shape (H, W, 3) or (N, 3), float
        Points (m) in our camera frame (x forward, y left, z up); NaN rows (no depth) are skipped,
        as is a point at the origin.
    config : SparsifyConfig, default=SparsifyConfig()
        Scan lines, elevation range and azimuth cells.
    fx_px : float, optional
        Horizontal focal length (px). With the image width it gives the horizontal field of
        view ``2 atan(W / (2 fx))``, centred on the optical axis, unless
        ``config.azimuth_fov_deg`` is set. Without it the field of view is the azimuth extent of
        the frame's points (within the elevation range).
    image_width_px : int, optional
        Image width W (px); defaults to the grid width of an organized cloud. Also the default
        number of azimuth cells (one per pixel column).
    colors : array-like of shape (H, W, 3) or (N, 3), optional
        RGB per point, 0..255 (uint8 or float); the intensity column becomes the grey level
        ``mean(RGB) / 255``. Without it intensity is 0: stereo has no lidar intensity.
    cx_px, cy_px, fy_px : float, optional
        Principal point (px) and vertical focal length (px) of the camera the organized cloud was
        back-projected through (pixel ``(u, v)`` on the ray ``(1, (cx - u) / fx, (cy - v) / fy)``
        of our frame). With ``fx_px`` and a float32 ``(H, W, 3)`` cloud they enable the fast path
        (see the module docstring); the result is the same as without them.

    Returns
    -------
    ndarray of shape (M, 4), float32
        ``[x, y, z, intensity]`` rows, ordered by scan line (lowest first), then azimuth. At most
        ``n_lines * n_azimuth_bins`` rows. Deterministic: range ties go to the lower input index.

    Raises
    ------
    ValueError
        For a wrong points or colours shape, a non-positive ``fx_px``, ``fy_px`` or image width,
        a non-finite principal point, or ``fx_px`` with neither ``image_width_px`` nor an
        organized cloud.
    """
    pts = _as_points(points)
    kept = _select(pts, config, fx_px, image_width_px, cx_px, cy_px, fy_px)
    out = np.zeros((len(kept), 4), dtype=np.float32)
    out[:, :3] = np.take(pts.reshape(-1, 3), kept, axis=0)
    if colors is not None:
        rgb = np.asarray(colors)
        if rgb.shape[:-1] != pts.shape[:-1] or rgb.shape[-1:] != (3,):
            raise ValueError(f"colors shape {rgb.shape} must match points shape {pts.shape}")
        picked = np.take(rgb.reshape(-1, 3), kept, axis=0)
        if picked.dtype == np.uint8:  # the exact integer sum: the same float64 mean, faster
            grey = picked.sum(axis=1, dtype=np.uint16).astype(np.float64) / 3.0 / 255.0
        else:
            grey = picked.astype(np.float64).mean(axis=1) / 255.0
        out[:, 3] = grey.astype(np.float32)
    return out


@dataclass(frozen=True)
class StoredFrameSparsifier:
    """Sparsify frame ``i`` of an array store into ``sparse/NNNNNN.points`` (picklable task).

    ``fx_px`` and ``image_width_px`` give the camera's horizontal field of view; with ``cx_px``,
    ``cy_px`` and ``fy_px`` as well, organized float32 frames take the fast path. Colours, when
    stored, become the intensity column.
    """

    store_root: str
    config: SparsifyConfig
    fx_px: float | None = None
    image_width_px: int | None = None
    cx_px: float | None = None
    cy_px: float | None = None
    fy_px: float | None = None

    def __call__(self, index: int) -> int:
        from pipeline.io.arraystore import ArrayStore
        from pipeline.io.layout import frame_key

        store = ArrayStore(self.store_root)
        points = np.asarray(store.read(frame_key("frames", index, "points")))
        colors_key = frame_key("frames", index, "colors")
        colors = np.asarray(store.read(colors_key)) if store.exists(colors_key) else None
        sparse = sparsify(
            points,
            config=self.config,
            fx_px=self.fx_px,
            image_width_px=self.image_width_px,
            colors=colors,
            cx_px=self.cx_px,
            cy_px=self.cy_px,
            fy_px=self.fy_px,
        )
        store.write_frame(index, sparse, kind="sparse")
        return len(sparse)
