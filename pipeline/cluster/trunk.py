"""Trunk model of a tree cluster: a leaning, tapering cylinder found by per-slice circle fits.

A DBSCAN cluster of the fused map holds a tree's trunk together with whatever touches it: low
foliage, branches, a crown seen from afar, a bush at its foot. The trunk alone is what the paper's
labels stand for (their size is the tree's diameter), and it is also what tells a tree from the
clutter that makes false clusters (bushes and logs are low, foliage and crowns float or bulge).

:func:`fit_trunk` slices a cluster by height above the ground (``slice_m`` thick) and fits a
robust circle (:func:`pipeline.geometry.circle.fit_circle`) to each slice's x-y. A trunk is a
straight, nearly vertical run of such circles: pairs of slices propose an axis (centre linear in
height, lean at most ``max_lean_deg``) and a radius, the proposal with the most slices within
``axis_tolerance_m`` of its axis and ``radius_tolerance_m`` (plus ``radius_tolerance`` of the
radius) of its radius wins, and a weighted least-squares refit of centre and radius (linear taper)
on those slices, re-selected twice, gives the model. The cluster is a tree when the run has at least
``min_slices`` slices spanning ``min_span_m`` of height, starting below ``max_base_height_m``
and reaching ``min_top_height_m`` above the ground: a bush or log (lower), a crown (no trunk below
it) or a foliage blob (its slice radii do not line up over a metre) has none.

:func:`trunk_mask` keeps the cluster's points within the model's radius plus ``margin_m`` of the
axis (radius and axis held constant beyond the supported heights): the trunk without branches,
foliage and the stray surface of far views.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.geometry.circle import fit_circle

__all__ = ["TrunkConfig", "TrunkModel", "fit_trunk", "trunk_mask"]

FloatArray = npt.NDArray[np.float64]
_MIN_PAIR_SPAN_M = 0.4  # two slices closer than this give no useful lean


@dataclass(frozen=True)
class TrunkConfig:
    """Parameters of :func:`fit_trunk` and :func:`trunk_mask` (see the module docstring).

    Parameters
    ----------
    slice_m : float, default=0.2
        Slice thickness, metres.
    min_slice_points : int, default=15
        Fewest points (and circle inliers) of a usable slice.
    max_slice_points : int, default=800
        Slices with more points are thinned (every k-th point) before the fit.
    inlier_m : float, default=0.02
        Circle-fit inlier distance, metres (two to three times the fused surface's noise).
    max_radius_m : float, default=0.6
        Largest trunk radius, metres.
    min_arc_deg : float, default=70.0
        Slices whose circle inliers cover a smaller arc are left out (a flatter arc does not
        determine a radius).
    axis_tolerance_m, radius_tolerance_m : float, default=0.04, 0.03
        A slice supports a model when its centre is within ``axis_tolerance_m`` of the axis and
        its radius within ``radius_tolerance_m + radius_tolerance * r`` of the model's ``r``.
    radius_tolerance : float, default=0.15
    max_lean_deg : float, default=20.0
        Largest lean of the axis from vertical, degrees.
    min_slices : int, default=5
    min_span_m : float, default=1.0
        The supporting slices must span this much height (lowest slice bottom to highest top).
    max_base_height_m : float, default=2.5
        The lowest supporting slice must start below this height above the ground (a trunk
        whose lower part is hidden in low foliage or a bush still counts; on the simulated full
        plot 1.5 m missed 2 of 24 trees whose consistent circles only began at 1.8-2.2 m).
    min_top_height_m : float, default=1.6
        The highest supporting slice must reach this height above the ground (above breast
        height; bushes and logs stay below some 1.1 m).
    margin_m : float, default=0.0
        :func:`trunk_mask` keeps points within ``r + margin_m`` of the axis. At 0 the fitted
        surface bounds the trunk: the fused surface's noise outside it (and the surface a TSDF
        leaves just beside a trunk's silhouettes) is cut, so that a box around the points has
        the trunk's extent rather than the noise's.
    seed : int, default=0
    """

    slice_m: float = 0.2
    min_slice_points: int = 15
    max_slice_points: int = 800
    inlier_m: float = 0.02
    max_radius_m: float = 0.6
    min_arc_deg: float = 70.0
    axis_tolerance_m: float = 0.04
    radius_tolerance_m: float = 0.03
    radius_tolerance: float = 0.15
    max_lean_deg: float = 20.0
    min_slices: int = 5
    min_span_m: float = 1.0
    max_base_height_m: float = 2.5
    min_top_height_m: float = 1.6
    margin_m: float = 0.005
    seed: int = 0

    def __post_init__(self) -> None:
        positive = ("slice_m", "inlier_m", "max_radius_m", "axis_tolerance_m", "min_span_m",
                    "max_base_height_m", "min_top_height_m")  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value}")
        for name in ("radius_tolerance_m", "radius_tolerance", "margin_m", "min_arc_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be >= 0, got {value}")
        if not 0 < self.max_lean_deg < 60:
            raise ValueError(f"max_lean_deg must be in (0, 60), got {self.max_lean_deg}")
        if self.min_slice_points < 3 or self.max_slice_points < self.min_slice_points:
            raise ValueError("need 3 <= min_slice_points <= max_slice_points")
        if self.min_slices < 2:
            raise ValueError(f"min_slices must be >= 2, got {self.min_slices}")


@dataclass(frozen=True, eq=False)
class TrunkModel:
    """A fitted trunk: centre ``c(h) = centre0 + h * lean`` and radius ``r(h) = radius0 + h *
    taper`` at height ``h`` above the ground, both held constant outside ``[h_lo, h_hi]``.

    Attributes
    ----------
    centre0 : ndarray of shape (2,)
    lean : ndarray of shape (2,)
        Horizontal shift of the axis per metre of height.
    radius0, taper : float
    h_lo, h_hi : float
        Lowest slice bottom and highest slice top of the support, metres above the ground.
    slices : int
        Supporting slices.
    rms_m : float
        RMS radial residual of the supporting slices' circle inliers, metres.
    arc_deg : float
        Median angular coverage of the supporting slices' inliers, degrees.
    """

    centre0: FloatArray
    lean: FloatArray
    radius0: float
    taper: float
    h_lo: float
    h_hi: float
    slices: int
    rms_m: float
    arc_deg: float

    def centre_at(self, h: npt.ArrayLike) -> FloatArray:
        hh = np.clip(np.asarray(h, dtype=np.float64), self.h_lo, self.h_hi)
        return self.centre0 + hh[..., None] * self.lean

    def radius_at(self, h: npt.ArrayLike) -> FloatArray:
        hh = np.clip(np.asarray(h, dtype=np.float64), self.h_lo, self.h_hi)
        return np.asarray(self.radius0 + self.taper * hh)


@dataclass(frozen=True, eq=False)
class _Slices:
    h: FloatArray  # slice mid-heights
    centre: FloatArray  # (m, 2)
    radius: FloatArray
    weight: FloatArray  # inlier counts
    rms: FloatArray
    arc: FloatArray


def _fit_slices(xy: FloatArray, h: FloatArray, cfg: TrunkConfig) -> _Slices:
    rows: list[tuple[float, float, float, float, float, float, float]] = []
    start = math.floor(float(h.min()) / cfg.slice_m) * cfg.slice_m
    bins = np.floor((h - start) / cfg.slice_m).astype(np.int64)
    order = np.argsort(bins, kind="stable")
    ids, first, counts = np.unique(bins[order], return_index=True, return_counts=True)
    for b, lo, n in zip(ids, first, counts, strict=True):
        if n < cfg.min_slice_points:
            continue
        members = order[lo : lo + n]
        step = max(1, math.ceil(n / cfg.max_slice_points))
        pts = xy[members[::step]]
        try:
            fit = fit_circle(pts, inlier_m=cfg.inlier_m, min_points=cfg.min_slice_points,
                             seed=cfg.seed, max_radius_m=cfg.max_radius_m)  # fmt: skip
        except ValueError:
            continue
        if fit.arc_deg < cfg.min_arc_deg:
            continue
        mid = start + (b + 0.5) * cfg.slice_m
        rows.append((mid, *fit.centre_xy, fit.radius_m, fit.inlier_count, fit.rms_residual_m,
                     fit.arc_deg))  # fmt: skip
    arr = np.array(rows, dtype=np.float64).reshape(-1, 7)
    return _Slices(arr[:, 0], arr[:, 1:3], arr[:, 3], arr[:, 4], arr[:, 5], arr[:, 6])


def _supporting(
    s: _Slices, centre0: FloatArray, lean: FloatArray, r0: float, taper: float, cfg: TrunkConfig
) -> npt.NDArray[np.bool_]:
    axis = centre0 + s.h[:, None] * lean
    r = r0 + taper * s.h
    near = np.hypot(*(s.centre - axis).T) <= cfg.axis_tolerance_m
    return near & (np.abs(s.radius - r) <= cfg.radius_tolerance_m + cfg.radius_tolerance * r)


def _refit(s: _Slices, mask: npt.NDArray[np.bool_]) -> tuple[FloatArray, FloatArray, float, float]:
    h, w = s.h[mask], s.weight[mask]
    design = np.column_stack([np.ones(len(h)), h]) * np.sqrt(w)[:, None]
    coef_x, *_ = np.linalg.lstsq(design, s.centre[mask, 0] * np.sqrt(w), rcond=None)
    coef_y, *_ = np.linalg.lstsq(design, s.centre[mask, 1] * np.sqrt(w), rcond=None)
    coef_r, *_ = np.linalg.lstsq(design, s.radius[mask] * np.sqrt(w), rcond=None)
    return (np.array([coef_x[0], coef_y[0]]), np.array([coef_x[1], coef_y[1]]),
            float(coef_r[0]), float(coef_r[1]))  # fmt: skip


def fit_trunk(
    points: npt.ArrayLike, height_above_ground: npt.ArrayLike, config: TrunkConfig | None = None
) -> TrunkModel | None:
    """The trunk of one cluster, or None when it has none (module docstring).

    Parameters
    ----------
    points : array-like of shape (N, 3)
        The cluster's world points, metres (only x and y are used).
    height_above_ground : array-like of shape (N,)
        Each point's height above the ground model, metres.
    config : TrunkConfig, optional
    """
    cfg = config or TrunkConfig()
    pts = np.asarray(points, dtype=np.float64)
    h = np.asarray(height_above_ground, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 2 or h.shape != (len(pts),):
        raise ValueError(f"need points (N, 3) and heights (N,), got {pts.shape}, {h.shape}")
    if len(pts) < cfg.min_slices * cfg.min_slice_points:
        return None
    s = _fit_slices(pts[:, :2], h, cfg)
    m = len(s.h)
    if m < cfg.min_slices:
        return None
    i, j = np.triu_indices(m, k=1)
    dh = s.h[j] - s.h[i]
    lean = (s.centre[j] - s.centre[i]) / dh[:, None]
    r_pair = (s.radius[i] + s.radius[j]) / 2.0
    ok = (dh >= _MIN_PAIR_SPAN_M) & (np.hypot(*lean.T) <= math.tan(math.radians(cfg.max_lean_deg)))
    ok &= (
        np.abs(s.radius[i] - s.radius[j]) <= cfg.radius_tolerance_m + cfg.radius_tolerance * r_pair
    )
    if not np.any(ok):
        return None
    i, j, lean, r_pair = i[ok], j[ok], lean[ok], r_pair[ok]
    centre0 = s.centre[i] - s.h[i, None] * lean  # (P, 2): axis at h = 0
    axis = centre0[:, None, :] + s.h[None, :, None] * lean[:, None, :]  # (P, m, 2)
    near = np.hypot(*(s.centre[None] - axis).transpose(2, 0, 1)) <= cfg.axis_tolerance_m
    tol = cfg.radius_tolerance_m + cfg.radius_tolerance * r_pair
    support = near & (np.abs(s.radius[None] - r_pair[:, None]) <= tol[:, None])
    score = support.sum(axis=1) + support @ s.weight / (s.weight.sum() + 1.0)  # ties: more inliers
    best = int(np.argmax(score))
    mask = support[best]
    for _ in range(2):
        if np.count_nonzero(mask) < 2:
            return None
        c0, ln, r0, taper = _refit(s, mask)
        mask = _supporting(s, c0, ln, r0, taper, cfg)
    if np.count_nonzero(mask) < cfg.min_slices:
        return None
    c0, ln, r0, taper = _refit(s, mask)
    h_lo = float(s.h[mask].min()) - cfg.slice_m / 2
    h_hi = float(s.h[mask].max()) + cfg.slice_m / 2
    if h_hi - h_lo < cfg.min_span_m or h_lo > cfg.max_base_height_m:
        return None
    if h_hi < cfg.min_top_height_m:
        return None
    if not (
        0 < r0 + taper * h_lo <= cfg.max_radius_m and 0 < r0 + taper * h_hi <= cfg.max_radius_m
    ):
        return None
    rms = float(np.sqrt(np.average(s.rms[mask] ** 2, weights=s.weight[mask])))
    return TrunkModel(c0, ln, r0, taper, h_lo, h_hi, int(np.count_nonzero(mask)), rms,
                      float(np.median(s.arc[mask])))  # fmt: skip


def trunk_mask(
    points: npt.ArrayLike,
    height_above_ground: npt.ArrayLike,
    model: TrunkModel,
    margin_m: float,
) -> npt.NDArray[np.bool_]:
    """Points within ``r(h) + margin_m`` of the model's axis."""
    pts = np.asarray(points, dtype=np.float64)
    h = np.asarray(height_above_ground, dtype=np.float64)
    d = np.hypot(*(pts[:, :2] - model.centre_at(h)).T)
    return np.asarray(d <= model.radius_at(h) + margin_m)
