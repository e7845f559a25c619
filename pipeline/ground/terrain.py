"""Terrain-following ground removal: height above a smooth ground model instead of one plane.

A sloped or bumpy plot defeats a single plane: one 0.5 m slab either misses the ground uphill or cuts
trunks downhill. Here the ground height is estimated per grid cell from the lowest points, holes are
filled from neighbours, the surface is smoothed, and a point is ground when it lies less than
``height_m`` above the bilinearly interpolated surface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

MAX_CELLS = 25_000_000  # 5 km x 5 km of 1 m cells: 200 MB of float64 heights


@dataclass(frozen=True)
class TerrainConfig:
    """Parameters of :func:`terrain_ground`.

    Parameters
    ----------
    cell_m : float, default=1.0
        Grid cell edge, metres.
    low_percentile : float, default=5.0
        A cell's ground height is this percentile of its points' z (robust to stray low points),
        percent, in [0, 50].
    min_points_per_cell : int, default=20
        Cells with fewer points take their height from the nearest cell that has enough, >= 1.
    smooth_cells : int, default=3
        Median filter size over the height grid, cells (odd; 1 disables), removes cells whose lowest
        points are a fallen log or a bush.
    height_m : float, default=0.15
        Points less than this above the ground model are ground (also every point below it),
        metres.
    refine_steps : int, default=2
        Passes that re-estimate each cell from the residuals to the interpolated surface, >= 0.
    """

    cell_m: float = 1.0
    low_percentile: float = 5.0
    min_points_per_cell: int = 20
    smooth_cells: int = 3
    height_m: float = 0.15
    refine_steps: int = 2

    def __post_init__(self) -> None:
        for name in ("cell_m", "height_m", "low_percentile"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{name} must be a number, got {value!r}")
        for name in ("min_points_per_cell", "smooth_cells", "refine_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{name} must be an integer, got {value!r}")
        for name in ("cell_m", "height_m"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if not 0 <= self.low_percentile <= 50:
            raise ValueError(f"low_percentile must be in [0, 50], got {self.low_percentile}")
        if self.min_points_per_cell < 1:
            raise ValueError(f"min_points_per_cell must be >= 1, got {self.min_points_per_cell}")
        if self.refine_steps < 0:
            raise ValueError(f"refine_steps must be >= 0, got {self.refine_steps}")
        if self.smooth_cells < 1 or self.smooth_cells % 2 == 0:
            raise ValueError(f"smooth_cells must be odd and >= 1, got {self.smooth_cells}")


@dataclass(frozen=True, eq=False)
class GroundModel:
    """Ground height grid (``heights[i, j]`` at cell centre ``origin + (i + 0.5, j + 0.5) cell``)."""

    origin_xy: npt.NDArray[np.float64]
    cell_m: float
    heights: npt.NDArray[np.float64]
    ground: npt.NDArray[np.bool_]

    def height_at(self, xy: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Bilinear ground height at (N, 2) positions (clamped at the grid edge)."""
        q = (np.asarray(xy, dtype=np.float64) - self.origin_xy) / self.cell_m - 0.5
        coords = np.stack([q[:, 0], q[:, 1]])
        return ndimage.map_coordinates(self.heights, coords, order=1, mode="nearest")

    def height_above(self, points: npt.ArrayLike) -> npt.NDArray[np.float64]:
        pts = np.asarray(points, dtype=np.float64)
        return pts[:, 2] - self.height_at(pts[:, :2])


def terrain_ground(
    points: npt.ArrayLike,
    config: TerrainConfig | None = None,
    *,
    grid_origin_xy: npt.ArrayLike | None = None,
) -> GroundModel:
    """Estimate a ground surface under a z-up map and mark the points near it.

    Parameters
    ----------
    points : array-like of shape (N, 3)
        Finite points, metres (z up).
    config : TerrainConfig, optional
    grid_origin_xy : array-like of shape (2,), optional
        Corner of cell (0, 0), metres; defaults to the points' smallest x and y. A part of a map
        modelled again with the whole map's corner gets the same cells as the whole map had.

    Returns
    -------
    GroundModel
        The height grid and ``ground``, a bool mask of shape (N,).

    Raises
    ------
    ValueError
        Points of the wrong shape or not finite; a grid of more than ``MAX_CELLS`` cells (an
        extent far beyond a plot, e.g. a stray point kilometres away); no cell with
        ``min_points_per_cell`` points.
    """
    cfg = config or TerrainConfig()
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"points must have shape (N, 3) with N >= 1, got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points must be finite")
    low = pts[:, :2].min(axis=0)
    if grid_origin_xy is None:
        origin = low
    else:
        origin = np.asarray(grid_origin_xy, dtype=np.float64)
        if origin.shape != (2,) or not np.all(np.isfinite(origin)):
            raise ValueError(f"grid_origin_xy must be 2 finite numbers, got {grid_origin_xy!r}")
        # Whole cells below the points: the same cell boundaries, no empty rows before them.
        origin = origin + np.floor((low - origin) / cfg.cell_m) * cfg.cell_m
    ij = np.floor((pts[:, :2] - origin) / cfg.cell_m).astype(np.int64)
    shape = tuple(int(v) + 1 for v in ij.max(axis=0))
    if shape[0] * shape[1] > MAX_CELLS:
        extent = pts[:, :2].max(axis=0) - origin
        raise ValueError(
            f"the points span {extent[0]:.0f} x {extent[1]:.0f} m: {shape[0] * shape[1]} cells of "
            f"{cfg.cell_m} m, more than {MAX_CELLS}; remove far outliers or use larger cells"
        )
    flat = ij[:, 0] * shape[1] + ij[:, 1]
    grid = _fill_holes(
        _cell_percentile(flat, pts[:, 2], cfg.low_percentile, shape, cfg.min_points_per_cell)
    )
    if cfg.smooth_cells > 1:
        grid = ndimage.median_filter(grid, size=cfg.smooth_cells, mode="nearest")
    none = np.zeros(len(pts), dtype=bool)
    model = GroundModel(origin_xy=origin, cell_m=cfg.cell_m, heights=grid, ground=none)
    for _ in range(cfg.refine_steps):
        # The lowest points of a sloped cell lie on its downhill side; the low percentile of the
        # residuals to the interpolated surface removes that bias.
        residual = pts[:, 2] - model.height_at(pts[:, :2])
        shift = _cell_percentile(flat, residual, cfg.low_percentile, shape, cfg.min_points_per_cell)
        grid = grid + _fill_holes(shift)
        model = GroundModel(origin_xy=origin, cell_m=cfg.cell_m, heights=grid, ground=none)
    ground = model.height_above(pts) < cfg.height_m
    return GroundModel(origin_xy=origin, cell_m=cfg.cell_m, heights=grid, ground=ground)


def _cell_percentile(
    flat: npt.NDArray[np.int64],
    values: npt.NDArray[np.float64],
    percentile: float,
    shape: tuple[int, ...],
    min_count: int,
) -> npt.NDArray[np.float64]:
    """Per-cell percentile of ``values`` (NaN where a cell has fewer than ``min_count``)."""
    order = np.lexsort((values, flat))
    cells, start, counts = np.unique(flat[order], return_index=True, return_counts=True)
    pick = start + np.floor((counts - 1) * percentile / 100.0).astype(np.int64)
    out = np.full(shape[0] * shape[1], np.nan)
    good = counts >= min_count
    out[cells[good]] = values[order][pick[good]]
    return out.reshape(shape)


def _fill_holes(grid: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Replace NaN cells by the value of the nearest known cell."""
    missing = np.isnan(grid)
    if not np.any(missing):
        return grid
    if np.all(missing):
        raise ValueError("no grid cell has enough points to estimate the ground")
    _, (ii, jj) = ndimage.distance_transform_edt(missing, return_indices=True)
    return grid[ii, jj]
