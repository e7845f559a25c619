"""Stereo point clouds to sparse pseudo-lidar scans (paper section III-A, after You et al.).

A dense stereo cloud is resampled onto a virtual spinning lidar at the camera: ``n_lines`` scan
lines evenly spaced in elevation over ``[min_elevation_deg, max_elevation_deg]`` (paper: 128 lines
over -35..+35 deg, the ZED 2 vertical field of view) times ``n_azimuth_bins`` evenly spaced azimuth
cells over the camera's horizontal field of view. Each (line, azimuth) cell keeps one point, the
nearest to the camera, as a lidar return would.

Angles are taken in our camera frame (x forward, y left, z up): elevation
``atan2(z, hypot(x, y))`` and azimuth ``atan2(y, x)`` (positive to the left). Unlike the upstream
pseudo-lidar code, azimuth is not clamped to +-45 deg and out-of-range points are dropped, never
piled into the edge columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["SparsifyConfig", "sparsify", "sparsify_indices"]

# Points this close (rad) outside an angular edge count as on it: float32 coordinates carry
# ~1e-7 rad of round-off, so a point placed exactly on an edge would otherwise flicker out.
EDGE_TOLERANCE_RAD = 1e-6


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
        Drop points farther than this (m, Euclidean) before sparsifying; None keeps all. The paper
        drops stereo points past 15 m when building its training set.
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


def _flat_points(points: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], int | None]:
    """(N, 3) float64 view of the cloud, and the grid width of an organized cloud."""
    pts = np.asarray(points)
    if pts.ndim == 3 and pts.shape[2] == 3:
        width: int | None = int(pts.shape[1])
    elif pts.ndim == 2 and pts.shape[1] == 3:
        width = None
    else:
        raise ValueError(f"points must have shape (H, W, 3) or (N, 3), got {pts.shape}")
    if not np.issubdtype(pts.dtype, np.floating):
        raise ValueError(f"points must be floating point, got dtype {pts.dtype}")
    return pts.reshape(-1, 3).astype(np.float64), width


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
    """Mask of angles in ``[lo, hi]`` (with :data:`EDGE_TOLERANCE_RAD`) and their bin index."""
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
) -> npt.NDArray[np.int64]:
    """Indices of the points :func:`sparsify` keeps, into the flattened ``(H * W)`` or ``N`` cloud.

    Ordered by scan line (lowest elevation first), then azimuth (ascending, right to left).
    Parameters as in :func:`sparsify`.
    """
    pts, grid_width = _flat_points(points)
    return _select(pts, grid_width, config, fx_px, image_width_px)


def _select(
    pts: npt.NDArray[np.float64],
    grid_width: int | None,
    config: SparsifyConfig | None,
    fx_px: float | None,
    image_width_px: int | None,
) -> npt.NDArray[np.int64]:
    config = SparsifyConfig() if config is None else config
    if fx_px is not None and not (math.isfinite(fx_px) and fx_px > 0):
        raise ValueError(f"fx_px must be > 0, got {fx_px}")
    if image_width_px is not None and (not _is_int(image_width_px) or image_width_px < 1):
        raise ValueError(f"image_width_px must be an integer >= 1, got {image_width_px!r}")
    width = image_width_px if image_width_px is not None else grid_width

    index = np.flatnonzero(np.all(np.isfinite(pts), axis=1))
    p = pts[index]
    rng = np.linalg.norm(p, axis=1)
    keep = rng > 0  # the origin has no direction
    if config.max_range_m is not None:
        keep &= rng <= config.max_range_m
    index, p, rng = index[keep], p[keep], rng[keep]

    elevation = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
    azimuth = np.arctan2(p[:, 1], p[:, 0])
    lo_el, hi_el = math.radians(config.min_elevation_deg), math.radians(config.max_elevation_deg)
    in_el, line = _bin(elevation, lo_el, hi_el, config.n_lines)
    lo_az, hi_az, n_az = _azimuth_setup(azimuth[in_el], config, fx_px, width)
    in_az, column = _bin(azimuth, lo_az, hi_az, n_az)
    keep = in_el & in_az
    index, rng, cell = index[keep], rng[keep], line[keep] * n_az + column[keep]

    order = np.lexsort((index, rng, cell))  # by cell, then range, then original index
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

    Returns
    -------
    ndarray of shape (M, 4), float32
        ``[x, y, z, intensity]`` rows, ordered by scan line (lowest first), then azimuth. At most
        ``n_lines * n_azimuth_bins`` rows. Deterministic: range ties go to the lower input index.

    Raises
    ------
    ValueError
        For a wrong points or colours shape, a non-positive ``fx_px`` or image width, or
        ``fx_px`` with neither ``image_width_px`` nor an organized cloud.
    """
    pts, grid_width = _flat_points(points)
    kept = _select(pts, grid_width, config, fx_px, image_width_px)
    out = np.zeros((len(kept), 4), dtype=np.float32)
    out[:, :3] = pts[kept]
    if colors is not None:
        rgb = np.asarray(colors)
        if rgb.shape[:-1] != np.shape(points)[:-1] or rgb.shape[-1:] != (3,):
            raise ValueError(f"colors shape {rgb.shape} must match points shape {np.shape(points)}")
        grey = rgb.reshape(-1, 3)[kept].astype(np.float64).mean(axis=1) / 255.0
        out[:, 3] = grey.astype(np.float32)
    return out


@dataclass(frozen=True)
class StoredFrameSparsifier:
    """Sparsify frame ``i`` of an array store into ``sparse/NNNNNN.points`` (picklable task).

    ``fx_px`` and ``image_width_px`` give the camera's horizontal field of view; colours, when
    stored, become the intensity column.
    """

    store_root: str
    config: SparsifyConfig
    fx_px: float | None = None
    image_width_px: int | None = None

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
        )
        store.write_frame(index, sparse, kind="sparse")
        return len(sparse)
