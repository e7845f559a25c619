"""Per-cluster measures of tree candidates: box, base, height, trunk position and DBH.

For one cluster of world points (z up, metres):

* ``box``: the axis-aligned world box of the points (:func:`axis_aligned_from_points`).
* ``low_xy``: the median (x, y) of the cluster's lowest :data:`LOW_BAND_M` (points with
  ``z <= min z + 1 m``), robust to branches and foliage higher up.
* ``base_z_m``: the ground height at ``low_xy`` when a ground model is given, else the cluster's
  lowest z. (Clusters of a ground-removed map start some 0.15 m above the ground, so without a
  ground model the base and the breast-height slice sit that much too high.)
* ``height_m``: the cluster's top z minus ``base_z_m``.
* DBH: the points with ``z - base_z_m`` in ``breast_height_m +- slice_half_thickness_m`` (a
  horizontal slice, also on sloped ground) get a robust circle fit of their (x, y)
  (:func:`fit_circle`); ``dbh_m = 2 r`` and ``trunk_xy`` is the circle's centre. When the slice has
  fewer than ``min_slice_points`` points or the fit fails (collinear, too few inliers, diameter
  above ``max_dbh_m``), ``dbh_m``, ``dbh_fit_rms_m`` and ``arc_deg`` are None and ``trunk_xy`` is
  ``low_xy``: the candidate still gets its box, base and height.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np
import numpy.typing as npt

from pipeline.geometry.boxes import Box3D, axis_aligned_from_points
from pipeline.geometry.circle import fit_circle

__all__ = ["GroundHeight", "TreeGeometry", "measure_cluster", "measure_clusters"]

# Ground height (M,) under (M, 2) world positions, e.g. ``GroundModel.height_at``.
GroundHeight = Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]]

# The band above a cluster's lowest point whose median (x, y) stands for the trunk's foot, metres.
LOW_BAND_M = 1.0


@dataclass(frozen=True, eq=False)
class TreeGeometry:
    """Measures of one tree candidate (world frame, z up, metres).

    Attributes
    ----------
    box : Box3D
        Axis-aligned (yaw 0) box of the cluster's points.
    point_count : int
        Points in the cluster.
    base_z_m : float
        Ground height at the trunk's foot (the cluster's lowest z without a ground model).
    height_m : float
        Top of the cluster minus ``base_z_m``.
    trunk_xy : ndarray of shape (2,) or None
        Trunk centre: the breast-height circle's centre, else the median (x, y) of the lowest
        ``LOW_BAND_M`` of the cluster. Always set by :func:`measure_cluster`.
    dbh_m : float or None
        Diameter at breast height, None when the slice is too small or the fit failed.
    dbh_fit_rms_m : float or None
        RMS radial residual of the circle fit's inliers.
    arc_deg : float or None
        Angular coverage of the fit's inliers around the centre (deg); a one-sided stereo view
        gives some 60-150 deg, and fewer degrees mean a less certain diameter.
    """

    box: Box3D
    point_count: int
    base_z_m: float
    height_m: float
    trunk_xy: npt.NDArray[np.float64] | None
    dbh_m: float | None
    dbh_fit_rms_m: float | None
    arc_deg: float | None

    def __post_init__(self) -> None:
        if self.point_count < 1:
            raise ValueError(f"point_count must be >= 1, got {self.point_count}")
        fit = (self.dbh_m, self.dbh_fit_rms_m, self.arc_deg)
        if any(v is None for v in fit) and any(v is not None for v in fit):
            raise ValueError("dbh_m, dbh_fit_rms_m and arc_deg must be all set or all None")


def measure_cluster(
    points: npt.ArrayLike,
    *,
    ground_height: GroundHeight | None = None,
    breast_height_m: float = 1.3,
    slice_half_thickness_m: float = 0.1,
    min_slice_points: int = 15,
    max_dbh_m: float = 1.5,
    inlier_m: float = 0.02,
    seed: int = 0,
) -> TreeGeometry:
    """Measure one tree candidate (see the module docstring for the method).

    Parameters
    ----------
    points : array-like of shape (N, 3)
        The cluster's finite world points, metres, z up, N >= 1.
    ground_height : callable, optional
        Maps (M, 2) world positions to (M,) ground heights, e.g. ``GroundModel.height_at``. None
        takes the cluster's lowest z as its base.
    breast_height_m : float, default=1.3
        Height of the DBH slice above the base, metres.
    slice_half_thickness_m : float, default=0.1
        Half the slice's thickness, metres.
    min_slice_points : int, default=15
        Fewest slice points (and circle inliers) for a DBH; at least 3.
    max_dbh_m : float, default=1.5
        Largest diameter accepted, metres; a larger fit counts as failed.
    inlier_m : float, default=0.02
        Circle-fit inlier distance, metres (about 2-3 times the map's noise).
    seed : int, default=0
        RANSAC seed of the circle fit.

    Returns
    -------
    TreeGeometry

    Raises
    ------
    ValueError
        Empty, non-finite or wrongly shaped points, bad parameters, or a ground model that does not
        return one finite height. A failed circle fit never raises.
    """
    _check_parameters(
        breast_height_m, slice_half_thickness_m, min_slice_points, max_dbh_m, inlier_m
    )
    pts = _validated_points(points)
    return _measure(
        pts,
        ground_height=ground_height,
        breast_height_m=breast_height_m,
        slice_half_thickness_m=slice_half_thickness_m,
        min_slice_points=min_slice_points,
        max_dbh_m=max_dbh_m,
        inlier_m=inlier_m,
        seed=seed,
    )


def measure_clusters(
    points: npt.ArrayLike,
    labels: npt.ArrayLike,
    *,
    ground_height: GroundHeight | None = None,
    breast_height_m: float = 1.3,
    slice_half_thickness_m: float = 0.1,
    min_slice_points: int = 15,
    max_dbh_m: float = 1.5,
    inlier_m: float = 0.02,
    seed: int = 0,
) -> dict[int, TreeGeometry]:
    """Measure every cluster of a labelled map.

    The points are sorted by label once and each cluster is a contiguous run of the sorted
    points, so the cost is one sort plus the per-cluster fits (a 2 M-point map with ~500 clusters
    loops 500 times in Python, never per point).

    Parameters
    ----------
    points : array-like of shape (N, 3)
        Finite world points, metres, z up.
    labels : array-like of shape (N,), int
        Cluster label per point; labels < 0 (DBSCAN's noise, -1) are skipped.
    ground_height, breast_height_m, slice_half_thickness_m, min_slice_points, max_dbh_m, \
inlier_m, seed
        As in :func:`measure_cluster`.

    Returns
    -------
    dict of int to TreeGeometry
        One entry per label >= 0, in increasing label order.

    Raises
    ------
    ValueError
        As :func:`measure_cluster`, or labels that are not integers of shape (N,).
    """
    _check_parameters(
        breast_height_m, slice_half_thickness_m, min_slice_points, max_dbh_m, inlier_m
    )
    pts = _validated_points(points)
    lab = np.asarray(labels)
    if lab.shape != (len(pts),):
        raise ValueError(f"labels must have shape ({len(pts)},), got {lab.shape}")
    if not np.issubdtype(lab.dtype, np.integer):
        raise ValueError(f"labels must be integers, got dtype {lab.dtype}")
    keep = np.flatnonzero(lab >= 0)
    order = keep[np.argsort(lab[keep], kind="stable")]
    sorted_labels = lab[order]
    ids, starts, counts = np.unique(sorted_labels, return_index=True, return_counts=True)
    sorted_pts = pts[order]
    measure = partial(
        _measure,
        ground_height=ground_height,
        breast_height_m=breast_height_m,
        slice_half_thickness_m=slice_half_thickness_m,
        min_slice_points=min_slice_points,
        max_dbh_m=max_dbh_m,
        inlier_m=inlier_m,
        seed=seed,
    )
    return {
        int(label): measure(sorted_pts[start : start + count])
        for label, start, count in zip(ids, starts, counts, strict=True)
    }


def _measure(
    pts: npt.NDArray[np.float64],
    *,
    ground_height: GroundHeight | None,
    breast_height_m: float,
    slice_half_thickness_m: float,
    min_slice_points: int,
    max_dbh_m: float,
    inlier_m: float,
    seed: int,
) -> TreeGeometry:
    z = pts[:, 2]
    z_min = float(z.min())
    low_xy = np.median(pts[z <= z_min + LOW_BAND_M, :2], axis=0)
    base_z = z_min if ground_height is None else _ground_at(ground_height, low_xy)
    above = z - base_z
    in_slice = np.abs(above - breast_height_m) <= slice_half_thickness_m
    trunk_xy, dbh, rms, arc = low_xy, None, None, None
    if np.count_nonzero(in_slice) >= min_slice_points:
        try:
            fit = fit_circle(
                pts[in_slice, :2],
                inlier_m=inlier_m,
                min_points=min_slice_points,
                seed=seed,
                max_radius_m=max_dbh_m / 2.0,
            )
        except ValueError:
            pass  # no usable circle: the candidate keeps its box, base and height
        else:
            trunk_xy, dbh, rms, arc = fit.centre_xy, fit.diameter_m, fit.rms_residual_m, fit.arc_deg
    return TreeGeometry(
        box=axis_aligned_from_points(pts),
        point_count=len(pts),
        base_z_m=base_z,
        height_m=float(z.max()) - base_z,
        trunk_xy=trunk_xy,
        dbh_m=dbh,
        dbh_fit_rms_m=rms,
        arc_deg=arc,
    )


def _ground_at(ground_height: GroundHeight, xy: npt.NDArray[np.float64]) -> float:
    height = np.asarray(ground_height(xy[None, :]), dtype=np.float64).reshape(-1)
    if height.shape != (1,) or not math.isfinite(float(height[0])):
        raise ValueError(
            f"ground_height must return one finite height for one position, got {height}"
        )
    return float(height[0])


def _validated_points(points: npt.ArrayLike) -> npt.NDArray[np.float64]:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    if len(pts) == 0:
        raise ValueError("points must not be empty")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points must be finite")
    return pts


def _check_parameters(
    breast_height_m: float,
    slice_half_thickness_m: float,
    min_slice_points: int,
    max_dbh_m: float,
    inlier_m: float,
) -> None:
    for name, value in (
        ("breast_height_m", breast_height_m),
        ("slice_half_thickness_m", slice_half_thickness_m),
        ("max_dbh_m", max_dbh_m),
        ("inlier_m", inlier_m),
    ):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be > 0, got {value}")
    if min_slice_points < 3:
        raise ValueError(f"min_slice_points must be >= 3, got {min_slice_points}")
