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
(image size, intrinsics, config) and cached as a per-pixel table (int32, 3.7 MB at 720p); a frame
then costs two compiled passes over its pixels (:mod:`pipeline.sparsify.kernels`): every
pixel's squared range, then its validity and the least ``(range bits, pixel)`` integer key of its
cell (the nearest pixel, ties to the lower index, with a branch-free minimum).
Pixels whose ray lies within ``2 * RAY_TOLERANCE_RAD`` of a cell edge (0.4 % of a ZED 2 720p
frame) are binned from their point every frame, like the general path does; every other point
within :data:`RAY_TOLERANCE_RAD` of its ray lands in its ray's cell either way. So the output is
identical to the general path's: same points, same order, same ties.

Before each frame takes the fast path, a fixed grid of 32 x 32 pixels is checked: every sampled
point with a range must lie within :data:`RAY_TOLERANCE_RAD` of its pixel's ray, in elevation and
in azimuth, and at least 16 of them must have a range (unless the grid is the whole cloud).
Otherwise, and for unorganized, non-float32 or partly calibrated clouds, the general path runs.
The check is a sample: an organized cloud given with intrinsics is taken to be a depth map
back-projected through them (as ``pipeline.io.formats.depth`` and the ZED SDK do); pass no principal point
for anything else.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.sparsify.cells import (
    EDGE_TOLERANCE_RAD,
    SparsifyConfig,
    _angles,
    _as_points,
    _azimuth_setup,
    _bin,
    _Camera,
    _camera,
    _elevation_bins,
    _squared_range,
    _squared_range_limit,
)
from pipeline.sparsify.kernels import gather_points, grey_from_uint8
from pipeline.sparsify.rays import RAY_TOLERANCE_RAD, _on_rays, _ray_grid, _select_on_rays

__all__ = [
    "EDGE_TOLERANCE_RAD",
    "RAY_TOLERANCE_RAD",
    "SparsifyConfig",
    "StoredFrameSparsifier",
    "sparsify",
    "sparsify_indices",
]

# Native-order float dtypes the compiled row gather takes (others go through np.take).
_COMPILED_FLOATS = (np.dtype(np.float32), np.dtype(np.float64))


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
    # The fast path needs native float32 (its compiled kernel reads float32 coordinates).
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
    flat = pts.reshape(-1, 3)
    if flat.dtype in _COMPILED_FLOATS:
        out = np.empty((len(kept), 4), dtype=np.float32)
        gather_points(flat, kept, out)
    else:
        out = np.zeros((len(kept), 4), dtype=np.float32)
        out[:, :3] = np.take(flat, kept, axis=0)
    if colors is not None:
        rgb = np.asarray(colors)
        if rgb.shape[:-1] != pts.shape[:-1] or rgb.shape[-1:] != (3,):
            raise ValueError(f"colors shape {rgb.shape} must match points shape {pts.shape}")
        if rgb.dtype == np.uint8:  # the exact integer sum: the same float64 mean, faster
            grey_from_uint8(rgb.reshape(-1, 3), kept, out)
        else:
            picked = np.take(rgb.reshape(-1, 3), kept, axis=0)
            out[:, 3] = (picked.astype(np.float64).mean(axis=1) / 255.0).astype(np.float32)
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
        from pipeline.store.arraystore import ArrayStore
        from pipeline.store.layout import frame_key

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
