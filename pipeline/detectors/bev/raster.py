"""A sparse frame as a bird's-eye-view grid of per-cell statistics (vectorised, no loops).

Channels of the ``(C, H, W)`` grid (``C = N_CHANNELS``; row ``i`` is x, column ``j`` is y, cell
``(i, j)`` covers ``x_min + i * cell <= x < x_min + (i + 1) * cell`` and
``-y_half + j * cell <= y < ...``):

0. ``log1p(count) / 4``: points in the cell;
1. occupancy (1 where the cell has a point);
2. highest point, 3. lowest point, 4. mean height: ``(z - z_min) / (z_max - z_min)``, 0 where
   empty;
5. mean intensity (0 unless ``config.use_intensity``);
6. horizontal range of the cell centre divided by ``x_max`` (where in the field of view the cell
   is: point density and stereo noise depend on it).

Points outside the grid, outside ``[z_min_m, z_max_m]`` or non-finite are ignored.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import torch

from pipeline.detectors.bev.config import BevConfig

__all__ = ["N_CHANNELS", "rasterize"]

N_CHANNELS = 7


def _range_channel(config: BevConfig) -> torch.Tensor:
    h, w = config.grid_shape
    x = config.x_min_m + (torch.arange(h, dtype=torch.float32) + 0.5) * config.cell_m
    y = -config.y_half_width_m + (torch.arange(w, dtype=torch.float32) + 0.5) * config.cell_m
    return torch.hypot(x[:, None], y[None, :]) / config.x_max_m


def rasterize(points: npt.ArrayLike, config: BevConfig) -> torch.Tensor:
    """The BEV grid of one frame.

    Parameters
    ----------
    points : array-like of shape (N, 3) or (N, 4)
        x, y, z (m, camera frame) [, intensity]; a missing intensity is 0.
    config : BevConfig

    Returns
    -------
    Tensor of shape (N_CHANNELS, H, W), float32
        See the module docstring; ``(H, W) = config.grid_shape``.
    """
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] not in (3, 4):
        raise ValueError(f"points must have shape (N, 3) or (N, 4), got {pts.shape}")
    h, w = config.grid_shape
    t = torch.from_numpy(np.ascontiguousarray(pts))
    i = torch.floor((t[:, 0] - config.x_min_m) / config.cell_m)
    j = torch.floor((t[:, 1] + config.y_half_width_m) / config.cell_m)
    z = t[:, 2]
    keep = (i >= 0) & (i < h) & (j >= 0) & (j < w) & (z >= config.z_min_m) & (z <= config.z_max_m)
    keep &= torch.isfinite(t).all(dim=1)
    cell = (i[keep] * w + j[keep]).long()
    zn = (z[keep] - config.z_min_m) / (config.z_max_m - config.z_min_m)
    use = pts.shape[1] == 4 and config.use_intensity
    inten = t[keep, 3] if use else torch.zeros_like(zn)
    n = h * w
    count = torch.zeros(n).index_add_(0, cell, torch.ones_like(zn))
    occupied = count > 0
    safe = count.clamp(min=1.0)
    zmax = torch.zeros(n).scatter_reduce_(0, cell, zn, reduce="amax", include_self=False)
    zmin = torch.zeros(n).scatter_reduce_(0, cell, zn, reduce="amin", include_self=False)
    zmean = torch.zeros(n).index_add_(0, cell, zn) / safe
    imean = torch.zeros(n).index_add_(0, cell, inten) / safe
    grid = torch.stack(
        [torch.log1p(count) / 4.0, occupied.float(), zmax, zmin, zmean, imean]
    ).reshape(N_CHANNELS - 1, h, w)
    return torch.cat([grid, _range_channel(config)[None]], dim=0)
