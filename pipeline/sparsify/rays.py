"""The fast path: organized pinhole clouds binned through a cached per-pixel cell table.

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
from pipeline.sparsify.kernels import (
    BAND,
    NO_KEY,
    OUT,
    kept_pixels,
    merge_band,
    nearest_keys,
    range_bits_limit,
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


@dataclass(frozen=True, eq=False)
class _RayGrid:
    """Cells of the pixels of an organized cloud whose points lie on their pinhole rays.

    ``cell[p]`` (int32, shape ``(n_pixels,)``) is the cell (``line * n_azimuth + column``) that
    every point within :data:`RAY_TOLERANCE_RAD` of pixel ``p``'s ray falls in, ``OUT`` where
    every such point is outside the scan, ``BAND`` where the ray is too close to a cell edge to
    tell without looking at the point (those pixels, ascending, are ``band``). ``sample`` pixels
    are checked against their rays (``sample_elevation``, ``sample_azimuth``, rad).
    """

    n_pixels: int
    n_cells: int
    elevation_bins: tuple[float, float, int]
    azimuth_bins: tuple[float, float, int]
    cell: npt.NDArray[np.int32]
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

    Cached: about 3.7 MB for a 720p camera (4 bytes per pixel).
    """
    a = (cx - np.arange(width, dtype=np.float64)) / fx  # y / x on the ray of column u
    b = (cy - np.arange(height, dtype=np.float64)) / fy  # z / x on the ray of row v
    elevation = np.arctan2(b[:, None], np.hypot(1.0, a)[None, :]).ravel()
    azimuth = np.broadcast_to(np.arctan2(a, 1.0), (height, width)).ravel()
    el_bins = _elevation_bins(config)
    az_bins = _azimuth_setup(azimuth, config, fx, fov_width)  # fx given: fixed field of view
    n_cells = el_bins[2] * az_bins[2]
    if n_cells > np.iinfo(np.int32).max:
        raise ValueError(f"{n_cells} cells do not fit the fast path's int32 cell table")
    line = _sure_bin(elevation, *el_bins)
    column = _sure_bin(azimuth, *az_bins)
    sure = (line >= 0) & (column >= 0)
    out = (line == -1) | (column == -1)
    cell = np.where(sure, line * az_bins[2] + column, np.where(out, OUT, BAND)).astype(np.int32)

    rows = np.unique(np.linspace(0, height - 1, _SAMPLE_GRID).round().astype(np.intp))
    cols = np.unique(np.linspace(0, width - 1, _SAMPLE_GRID).round().astype(np.intp))
    sample = (rows[:, None] * width + cols[None, :]).ravel()
    grid = _RayGrid(
        n_pixels=height * width,
        n_cells=n_cells,
        elevation_bins=el_bins,
        azimuth_bins=az_bins,
        cell=cell,
        band=np.flatnonzero(cell == BAND).astype(np.intp),
        sample=sample,
        sample_elevation=elevation[sample],
        sample_azimuth=azimuth[sample],
    )
    for array in (grid.cell, grid.band, sample, grid.sample_elevation, grid.sample_azimuth):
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
    """The fast path: the nearest pixel of every cell, from the cached cells (float32 cloud)."""
    limit = _squared_range_limit(config, np.dtype(np.float32))
    limit_bits = range_bits_limit(np.float32(np.finfo(np.float32).max if limit is None else limit))
    best_key = np.full(grid.n_cells, NO_KEY, dtype=np.uint64)
    band_pixel = np.empty(len(grid.band), dtype=np.int64)
    band_key = np.empty(len(grid.band), dtype=np.uint64)
    n_band = nearest_keys(flat.reshape(-1), grid.cell, limit_bits, best_key, band_pixel, band_key)
    if n_band:
        band = band_pixel[:n_band]
        elevation, azimuth = _angles(np.take(flat, band, axis=0).astype(np.float64))
        in_el, line = _bin(elevation, *grid.elevation_bins)
        in_az, column = _bin(azimuth, *grid.azimuth_bins)
        line *= grid.azimuth_bins[2]
        line += column
        keep = in_el & in_az
        merge_band(band_key[:n_band][keep], line[keep], best_key)
    return kept_pixels(best_key, limit_bits)
