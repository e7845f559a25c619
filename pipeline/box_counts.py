"""Counting a frame's points inside boxes, exactly as :meth:`Box3D.contains` counts them.

Unorganized frames: the frame's finite points are sorted by x once and only the x-slice of each box
is tested.

Organized frames with known intrinsics. A stereo frame ``(H, W, 3)`` is back-projected through a
pinhole camera, so the point at row ``v``, column ``u`` lies (nearly) on that pixel's ray: its
projection ``(cx - fx * y / x, cy - fy * z / x)`` is within a small fraction of a pixel of
``(u, v)`` (1e-4 px for a float32 frame). Given the camera (:func:`pinhole`), :class:`PointCounter`
measures, once per frame, the largest such offset over the frame's points in front of the camera (columns and
rows separately), projects each box's corners and tests only the pixels of the box's projected
rectangle widened by that offset (plus a rounding margin), clamped to the image. The window holds
every point the box contains whatever the offsets are (large offsets just widen it), so the counts
are those of the full test, without sorting the frame. Boxes reaching behind the camera are
clipped at the frame's nearest point in front of it; when the frame has points at ``x <= 0``
such boxes are counted over the whole frame instead, as are all boxes of unorganized frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.geometry.boxes import Box3D

__all__ = ["Pinhole", "PointCounter", "pinhole", "sorted_by_x"]

FloatArray = npt.NDArray[np.float64]


def sorted_by_x(frame_points: npt.ArrayLike) -> FloatArray:
    pts = np.asarray(frame_points)
    if pts.shape[-1:] != (3,) or pts.ndim not in (2, 3):
        raise ValueError(f"frame points must have shape (H, W, 3) or (N, 3), got {pts.shape}")
    flat = pts.reshape(-1, 3).astype(np.float64)
    flat = flat[np.all(np.isfinite(flat), axis=1)]
    return flat[np.argsort(flat[:, 0], kind="stable")]


def _count_inside(box: Box3D, by_x: FloatArray) -> int:
    """Points of ``by_x`` (sorted by x) inside ``box``, exactly as :meth:`Box3D.contains`."""
    half = box.dx / 2
    slack = 1e-9 * (1.0 + abs(box.x) + half)  # a superset of the slice; contains() decides
    lo = int(np.searchsorted(by_x[:, 0], box.x - half - slack, side="left"))
    hi = int(np.searchsorted(by_x[:, 0], box.x + half + slack, side="right"))
    return int(np.count_nonzero(box.contains(by_x[lo:hi]))) if hi > lo else 0


@dataclass(frozen=True)
class Pinhole:
    fx: float
    fy: float
    cx: float
    cy: float


def pinhole(
    fx_px: float | None, fy_px: float | None, cx_px: float | None, cy_px: float | None
) -> Pinhole | None:
    """The camera of the window test; None unless all four intrinsics are given."""
    values = (fx_px, fy_px, cx_px, cy_px)
    if any(v is None for v in values):
        return None
    for name, v in zip(("fx_px", "fy_px", "cx_px", "cy_px"), values, strict=True):
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            raise ValueError(f"{name} must be a number, got {v!r}")
        if not math.isfinite(float(v)) or (name in ("fx_px", "fy_px") and float(v) <= 0):
            raise ValueError(f"{name} must be finite (and > 0 for fx_px, fy_px), got {v!r}")
    fx, fy, cx, cy = (float(v) for v in values)  # type: ignore[arg-type]
    return Pinhole(fx, fy, cx, cy)


@dataclass(frozen=True)
class _RayOffsets:
    """Per organized frame: how far its points in front of the camera lie off their pixels."""

    margin_u: float  # px: |column - projected u| of every point with x > 0, plus rounding
    margin_v: float  # px: the same for rows
    min_x: float  # least x > 0 of a point (inf for none)
    any_behind: bool  # some point has x <= 0


def _ray_offsets(points: npt.NDArray[np.generic], cam: Pinhole) -> _RayOffsets | None:
    """Offsets of an organized ``(H, W, 3)`` frame; None when they are not finite.

    The ratios ``y / x`` and ``z / x`` are computed in the frame's precision (float32 for a
    float32 frame: off by at most 2**-24 relative), their extremes per column and per row are
    exact, and the offsets at those extremes are taken in float64. So the true largest offset
    ``d`` exceeds the computed one by less than ``2**-23 * (|c| + n + d)`` px (``c`` the
    principal point, ``n`` the image size); the margins add ``1e-5 * (|c| + n + d)``, over 80
    times that, and 1 px for the float64 projection of the box corners.
    """
    dtype = np.float32 if points.dtype == np.float32 else np.float64
    height, width = points.shape[:2]
    flat = np.asarray(points, dtype=dtype).reshape(-1, 3)
    x, y, z = np.ascontiguousarray(flat.T).reshape(3, height, width)  # contiguous planes
    with np.errstate(all="ignore"):
        any_behind = bool(np.any(x <= 0))
        if any_behind:
            x = np.where(x > 0, x, np.nan)  # NaN is skipped by fmax / fmin
        min_x = float(np.fmin.reduce(x, axis=None))
        ratio = np.divide(y, x)
        col_extremes = (np.fmin.reduce(ratio, axis=0), np.fmax.reduce(ratio, axis=0))
        np.divide(z, x, out=ratio)
        row_extremes = (np.fmin.reduce(ratio, axis=1), np.fmax.reduce(ratio, axis=1))
        offsets = []
        for extremes, f, c, n in (
            (col_extremes, cam.fx, cam.cx, width),
            (row_extremes, cam.fy, cam.cy, height),
        ):
            index = np.arange(n, dtype=np.float64)  # |index - (c - f * ratio)|, per extreme
            dev = [np.abs(index - c + f * e.astype(np.float64)) for e in extremes]
            offsets.append(float(np.fmax.reduce(np.concatenate(dev))))
    du, dv = offsets
    if not (math.isfinite(du) and math.isfinite(dv)):  # no point in front, or overflow
        return None
    return _RayOffsets(
        du + 1.0 + 1e-5 * (abs(cam.cx) + width + du),
        dv + 1.0 + 1e-5 * (abs(cam.cy) + height + dv),
        min_x,
        any_behind,
    )


def _span(lo: float, hi: float, margin: float, n: int) -> tuple[int, int]:
    """Pixel indices ``[a, b)`` of ``[lo - margin, hi + margin]`` (widened for rounding) in 0..n."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return 0, n
    margin += 1e-9 * (abs(lo) + abs(hi))
    a, b = lo - margin, hi + margin
    if b < 0 or a >= n:
        return 0, 0
    return max(0, math.ceil(a)), min(n, math.floor(b) + 1)


class PointCounter:
    """Counts a frame's points inside boxes (exactly :meth:`Box3D.contains`), lazily set up."""

    def __init__(self, points: npt.NDArray[np.generic], cam: Pinhole | None) -> None:
        self._points = points
        self._cam = cam if points.ndim == 3 and points.size else None
        self._by_x: FloatArray | None = None
        self._offsets: _RayOffsets | None = None
        self._offsets_done = False

    def _sorted(self) -> FloatArray:
        if self._by_x is None:
            self._by_x = sorted_by_x(self._points)
        return self._by_x

    def _window(self, box: Box3D) -> tuple[slice, slice] | None:
        """Rows and columns holding every point inside ``box``; None: test the whole frame."""
        if self._cam is None:
            return None
        if not self._offsets_done:
            self._offsets = _ray_offsets(self._points, self._cam)
            self._offsets_done = True
        off, cam = self._offsets, self._cam
        if off is None:
            return None
        # The region contains() accepts, widened by far more than its float64 rounding.
        (x0, x1), (y0, y1), (z0, z1) = (
            (c - h - s, c + h + s)
            for c, h in ((box.x, box.dx / 2), (box.y, box.dy / 2), (box.z, box.dz / 2))
            for s in (1e-9 * (1.0 + abs(c) + h),)
        )
        if x0 <= 0 and off.any_behind:
            return None
        near = max(x0, off.min_x)  # every point inside the box with x > 0 has x >= near
        height, width = self._points.shape[:2]
        if not near <= x1:
            return slice(0, 0), slice(0, 0)
        ry = (y0 / near, y0 / x1, y1 / near, y1 / x1)  # y / x is extreme at the corners
        rz = (z0 / near, z0 / x1, z1 / near, z1 / x1)
        cols = _span(cam.cx - cam.fx * max(ry), cam.cx - cam.fx * min(ry), off.margin_u, width)
        rows = _span(cam.cy - cam.fy * max(rz), cam.cy - cam.fy * min(rz), off.margin_v, height)
        return slice(*rows), slice(*cols)

    def inside(self, box: Box3D) -> FloatArray:
        """The frame's points inside ``box`` (exactly :meth:`Box3D.contains`), shape (M, 3)."""
        window = self._window(box)
        if window is None:
            by_x = self._sorted()
            half = box.dx / 2
            slack = 1e-9 * (1.0 + abs(box.x) + half)
            lo = int(np.searchsorted(by_x[:, 0], box.x - half - slack, side="left"))
            hi = int(np.searchsorted(by_x[:, 0], box.x + half + slack, side="right"))
            cut = by_x[lo:hi]
        else:
            rows, cols = window
            if rows.start >= rows.stop or cols.start >= cols.stop:
                return np.zeros((0, 3))
            cut = np.asarray(self._points[rows, cols], dtype=np.float64).reshape(-1, 3)
        return cut[box.contains(cut)] if len(cut) else np.zeros((0, 3))

    def count(self, box: Box3D) -> int:
        window = self._window(box)
        if window is None:
            return _count_inside(box, self._sorted())
        rows, cols = window
        if rows.start >= rows.stop or cols.start >= cols.stop:
            return 0
        cut = np.asarray(self._points[rows, cols], dtype=np.float64)  # contains() casts so too
        inside = box.contains(cut.reshape(-1, 3))
        return int(np.count_nonzero(inside))
