"""Robust 2-D circle fitting for the one-sided trunk arcs a stereo camera sees.

A camera sees a trunk from one side only: a slice at breast height is an arc of typically 60-150
degrees, noisy, with outliers from branches and foliage. The default ``method="robust"`` is:

1. *RANSAC* over circles through 3 sample points (all candidates computed at once) with the MSAC
   cost ``sum(min(residual^2, inlier_m^2))``; candidates through (near-)collinear samples or with
   a radius above ``max_radius_m`` are skipped.
2. *Taubin's algebraic fit* (Taubin 1991, in Chernov's SVD form) on the inliers as the starting
   point. The plain Kasa fit (least squares on ``x^2 + y^2 + D x + E y + F``) is biased towards small
   circles on short arcs; Taubin's normalisation removes most of that bias.
3. *Geometric least squares* on the inliers (``scipy.optimize.least_squares`` on the distances
   ``|p - c| - r``), then re-selecting the inliers of the refined circle, until they no longer
   change (at most :data:`MAX_REFITS` times).

Residuals are radial distances ``| |p - c| - r |`` in the units of the input (metres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

__all__ = ["CircleFit", "CircleMethod", "fit_circle"]

CircleMethod = Literal["robust", "geometric", "taubin", "kasa"]
METHODS: tuple[str, ...] = ("robust", "geometric", "taubin", "kasa")

# Inlier re-selection rounds after the RANSAC step.
MAX_REFITS = 5
# A 3-point sample is degenerate when 2 (b - a) x (c - a) is below this fraction of
# |b - a|^2 + |c - a|^2 (the sine of the angle at ``a``, give or take a factor 2).
COLLINEAR_TOLERANCE = 1e-9
# RANSAC scores candidates in blocks of at most this many candidate-point residuals.
BLOCK_ELEMENTS = 4_000_000

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class CircleFit:
    """A fitted circle.

    Attributes
    ----------
    centre_xy : ndarray of shape (2,)
        Centre, in the units of the input (metres).
    radius_m : float
        Radius (> 0).
    rms_residual_m : float
        Root mean square radial residual ``| |p - c| - r |`` of the inliers.
    inlier_mask : ndarray of shape (N,), bool
        The points the final fit used (all of them unless ``method="robust"``).
    arc_deg : float
        Angular coverage of the inliers around the centre: 360 minus the largest angular gap between
        angularly consecutive inliers (deg, in [0, 360)). A full, densely sampled circle gives
        nearly 360; a one-sided trunk view typically 60-150.
    """

    centre_xy: FloatArray
    radius_m: float
    rms_residual_m: float
    inlier_mask: npt.NDArray[np.bool_]
    arc_deg: float

    @property
    def diameter_m(self) -> float:
        return 2.0 * self.radius_m

    @property
    def inlier_count(self) -> int:
        return int(np.count_nonzero(self.inlier_mask))


def fit_circle(
    xy: npt.ArrayLike,
    *,
    method: CircleMethod = "robust",
    ransac_iterations: int = 200,
    inlier_m: float = 0.02,
    min_points: int = 10,
    seed: int = 0,
    max_radius_m: float = 1.0,
) -> CircleFit:
    """Fit a circle to 2-D points, robustly by default.

    Parameters
    ----------
    xy : array-like of shape (N, 2)
        Finite points, metres.
    method : {"robust", "geometric", "taubin", "kasa"}, default="robust"
        ``"robust"``: RANSAC, then Taubin and geometric least squares on the inliers (see the module
        docstring). ``"geometric"``: Taubin then geometric least squares on all points.
        ``"taubin"`` / ``"kasa"``: the algebraic fit alone on all points (Kasa is biased on short
        arcs and is offered for comparison only).
    ransac_iterations : int, default=200
        RANSAC candidate circles (``method="robust"`` only).
    inlier_m : float, default=0.02
        A point is an inlier when its radial residual is at most this, metres
        (``method="robust"`` only). About 2-3 times the noise standard deviation works well.
    min_points : int, default=10
        Fewest points (and, for ``"robust"``, fewest inliers) accepted; at least 3.
    seed : int, default=0
        Seed of the RANSAC sampling; the result is deterministic for a given seed.
    max_radius_m : float, default=1.0
        Largest radius accepted, metres; RANSAC skips larger candidates.

    Returns
    -------
    CircleFit

    Raises
    ------
    ValueError
        Bad shape or parameters, non-finite points, fewer than ``min_points`` points or inliers,
        collinear points (no finite circle), or a fitted radius above ``max_radius_m``.
    """
    pts = _validated(xy, method, ransac_iterations, inlier_m, min_points, max_radius_m)
    origin = pts.mean(axis=0)
    local = pts - origin  # conditioning: world coordinates can be hundreds of metres
    if method == "robust":
        centre, radius, mask = _robust(
            local, ransac_iterations, inlier_m, min_points, seed, max_radius_m
        )
    else:
        mask = np.ones(len(local), dtype=bool)
        if method == "kasa":
            centre, radius = _kasa(local)
        else:
            centre, radius = _taubin(local)
            if method == "geometric":
                centre, radius = _geometric(local, centre, radius)
    _check_radius(radius, max_radius_m)
    residual = _residuals(local[mask], centre, radius)
    return CircleFit(
        centre_xy=centre + origin,
        radius_m=float(radius),
        rms_residual_m=float(np.sqrt(np.mean(residual**2))),
        inlier_mask=mask,
        arc_deg=_arc_deg(local[mask], centre),
    )


def _validated(
    xy: npt.ArrayLike,
    method: str,
    ransac_iterations: int,
    inlier_m: float,
    min_points: int,
    max_radius_m: float,
) -> FloatArray:
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if ransac_iterations < 1:
        raise ValueError(f"ransac_iterations must be >= 1, got {ransac_iterations}")
    if not (math.isfinite(inlier_m) and inlier_m > 0):
        raise ValueError(f"inlier_m must be > 0, got {inlier_m}")
    if min_points < 3:
        raise ValueError(f"min_points must be >= 3, got {min_points}")
    if not (math.isfinite(max_radius_m) and max_radius_m > 0):
        raise ValueError(f"max_radius_m must be > 0, got {max_radius_m}")
    pts = np.asarray(xy, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"xy must have shape (N, 2), got {pts.shape}")
    if len(pts) < min_points:
        raise ValueError(f"need at least {min_points} points for a circle, got {len(pts)}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("xy must be finite")
    return pts


def _robust(
    pts: FloatArray,
    iterations: int,
    inlier_m: float,
    min_points: int,
    seed: int,
    max_radius_m: float,
) -> tuple[FloatArray, float, npt.NDArray[np.bool_]]:
    centre, radius = _ransac(pts, iterations, inlier_m, seed, max_radius_m)
    mask = _residuals(pts, centre, radius) <= inlier_m
    if np.count_nonzero(mask) < min_points:
        raise ValueError(
            f"only {np.count_nonzero(mask)} inliers within {inlier_m} m, need {min_points}"
        )
    used = mask
    for _ in range(MAX_REFITS):
        used = mask
        centre, radius = _taubin(pts[used])
        centre, radius = _geometric(pts[used], centre, radius)
        mask = _residuals(pts, centre, radius) <= inlier_m
        if np.array_equal(mask, used) or np.count_nonzero(mask) < min_points:
            break  # converged, or keep the last fit with enough support
    return centre, radius, used


def _ransac(
    pts: FloatArray, iterations: int, inlier_m: float, seed: int, max_radius_m: float
) -> tuple[FloatArray, float]:
    """Best 3-point circle by the MSAC cost, shape ((2,), float)."""
    rng = np.random.default_rng(seed)
    triples = rng.integers(0, len(pts), size=(iterations, 3))
    a, b, c = pts[triples[:, 0]], pts[triples[:, 1]], pts[triples[:, 2]]
    ab, ac = b - a, c - a
    ab2, ac2 = np.einsum("ij,ij->i", ab, ab), np.einsum("ij,ij->i", ac, ac)
    det = 2.0 * (ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0])
    proper = np.abs(det) > COLLINEAR_TOLERANCE * (ab2 + ac2)
    if not np.any(proper):
        raise ValueError("points are collinear: no finite circle fits them")
    a, ab, ac, ab2, ac2, det = (v[proper] for v in (a, ab, ac, ab2, ac2, det))
    offset = np.column_stack(
        [(ac[:, 1] * ab2 - ab[:, 1] * ac2) / det, (ab[:, 0] * ac2 - ac[:, 0] * ab2) / det]
    )
    centres = a + offset
    radii = np.hypot(offset[:, 0], offset[:, 1])
    small = radii <= max_radius_m
    if not np.any(small):
        raise ValueError(
            f"no candidate circle with radius <= {max_radius_m} m (points nearly collinear?)"
        )
    centres, radii = centres[small], radii[small]

    costs = np.empty(len(radii))
    block = max(1, BLOCK_ELEMENTS // len(pts))
    for start in range(0, len(radii), block):
        c_blk, r_blk = centres[start : start + block], radii[start : start + block]
        dist = np.hypot(pts[None, :, 0] - c_blk[:, None, 0], pts[None, :, 1] - c_blk[:, None, 1])
        costs[start : start + block] = np.minimum((dist - r_blk[:, None]) ** 2, inlier_m**2).sum(1)
    best = int(np.argmin(costs))
    return centres[best], float(radii[best])


def _kasa(pts: FloatArray) -> tuple[FloatArray, float]:
    """Kasa's fit: least squares on ``x^2 + y^2 + D x + E y + F = 0`` (biased on short arcs)."""
    design = np.column_stack([pts, np.ones(len(pts))])
    rhs = -(pts**2).sum(axis=1)
    (d, e, f), _, _, singular = np.linalg.lstsq(design, rhs, rcond=None)
    if singular[-1] <= COLLINEAR_TOLERANCE * singular[0]:
        raise ValueError("points are collinear: no finite circle fits them")
    centre = np.array([-d / 2.0, -e / 2.0])
    radius_sq = float(centre @ centre - f)
    if not (math.isfinite(radius_sq) and radius_sq > 0):
        raise ValueError("points are collinear: no finite circle fits them")
    return centre, math.sqrt(radius_sq)


def _taubin(pts: FloatArray) -> tuple[FloatArray, float]:
    """Taubin's fit (Chernov's SVD form) of points centred near the origin."""
    mean = pts.mean(axis=0)
    x, y = pts[:, 0] - mean[0], pts[:, 1] - mean[1]
    z = x**2 + y**2
    z_mean = float(z.mean())
    if z_mean <= 0:
        raise ValueError("points coincide: no circle fits them")
    scale = 2.0 * math.sqrt(z_mean)
    _, _, vt = np.linalg.svd(np.column_stack([(z - z_mean) / scale, x, y]), full_matrices=False)
    a_z, a_x, a_y = vt[2]
    a_z /= scale
    a_1 = -z_mean * a_z
    # The circle is a_z (x^2 + y^2) + a_x x + a_y y + a_1 = 0; a_z -> 0 is a straight line.
    if abs(a_z) * math.sqrt(z_mean) < COLLINEAR_TOLERANCE * math.hypot(a_x, a_y):
        raise ValueError("points are collinear: no finite circle fits them")
    centre = np.array([-a_x / (2.0 * a_z), -a_y / (2.0 * a_z)]) + mean
    radius = math.sqrt(a_x**2 + a_y**2 - 4.0 * a_z * a_1) / (2.0 * abs(a_z))
    return centre, radius


def _geometric(pts: FloatArray, centre: FloatArray, radius: float) -> tuple[FloatArray, float]:
    """Least squares on the radial distances, started from ``(centre, radius)``."""

    def distances(p: FloatArray) -> FloatArray:
        return np.hypot(pts[:, 0] - p[0], pts[:, 1] - p[1]) - p[2]

    def jacobian(p: FloatArray) -> FloatArray:
        dx, dy = pts[:, 0] - p[0], pts[:, 1] - p[1]
        dist = np.maximum(np.hypot(dx, dy), 1e-12)
        return np.column_stack([-dx / dist, -dy / dist, -np.ones(len(pts))])

    start = np.array([centre[0], centre[1], radius])
    result = least_squares(distances, start, jac=jacobian, method="lm", xtol=1e-12, ftol=1e-12)
    cx, cy, r = (float(v) for v in result.x)
    return np.array([cx, cy]), abs(r)


def _check_radius(radius: float, max_radius_m: float) -> None:
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"no finite circle fits the points (radius {radius})")
    if radius > max_radius_m:
        raise ValueError(f"fitted radius {radius:.3f} m exceeds max_radius_m={max_radius_m} m")


def _residuals(pts: FloatArray, centre: FloatArray, radius: float) -> FloatArray:
    return np.abs(np.hypot(pts[:, 0] - centre[0], pts[:, 1] - centre[1]) - radius)


def _arc_deg(pts: FloatArray, centre: FloatArray) -> float:
    """360 minus the largest angular gap between consecutive points around ``centre``, deg."""
    if len(pts) < 2:
        return 0.0
    angles = np.sort(np.arctan2(pts[:, 1] - centre[1], pts[:, 0] - centre[0]))
    gaps = np.diff(angles, append=angles[0] + 2.0 * math.pi)
    return float(math.degrees(2.0 * math.pi - gaps.max()))
