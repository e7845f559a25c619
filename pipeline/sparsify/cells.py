"""Cells of the virtual lidar: configuration, squared ranges, angles and their bins.

Shared by the general path (:mod:`pipeline.sparsify`) and the fast path
(:mod:`pipeline.sparsify.rays`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

# Points this close (rad) outside an angular edge count as on it: float32 coordinates carry
# ~1e-7 rad of round-off, so a point placed exactly on an edge would otherwise flicker out.
EDGE_TOLERANCE_RAD = 1e-6

# Rows per chunk of the squared-range loop (384 KiB of float32 coordinates).
_CHUNK_ROWS = 32_768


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
    the same value whichever path, chunk or subset computes it (but for the sign of a NaN, which
    no caller looks at). NaN or infinite coordinates give NaN or inf; so does an overflow
    (|coordinate| > 1.8e19 m in float32): such points are skipped. Works in chunks of
    :data:`_CHUNK_ROWS` rows, so that they stay in cache; ``np.square`` of a column (strided)
    is vectorised by numpy, unlike a sum of two strided columns.
    """
    dtype = np.promote_types(flat.dtype, np.float32)
    n = len(flat)
    s = np.empty(n, dtype=dtype) if out is None else out
    square = np.empty(min(n, _CHUNK_ROWS), dtype=dtype)
    with np.errstate(over="ignore"):
        for start in range(0, n, _CHUNK_ROWS):
            rows = flat[start : start + _CHUNK_ROWS]
            _add_squares(rows, s[start : start + len(rows)], square[: len(rows)])
    return s


def _add_squares(
    rows: npt.NDArray[np.floating], s: npt.NDArray[np.floating], square: npt.NDArray[np.floating]
) -> None:
    """``s = (x*x + y*y) + z*z`` of ``rows``, with ``square`` (as long) as scratch."""
    np.square(rows[:, 0], out=s, dtype=s.dtype)
    s += np.square(rows[:, 1], out=square, dtype=s.dtype)
    s += np.square(rows[:, 2], out=square, dtype=s.dtype)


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
