"""Clusters seeded by a tree map: each mapped trunk's circle cuts its tree out of the global map.

A tree map (:mod:`pipeline.tracking.tree_map`: one row per confirmed track, trunk centre and
diameter in the world frame) proposes the trees of a sequence without DBSCAN. A mapped tree's
cluster is the set of non-ground map points whose x-y position lies within its trunk circle
(radius ``diameter / 2 + margin_m``) and whose height above the ground lies within
``[min_height_m, max_height_m]``; its box is the tightest axis-aligned box around those points
(:func:`pipeline.geometry.boxes.axis_aligned_from_points`). A point inside two circles goes to the
tree whose centre is nearer. Trees left with fewer than ``min_points`` points are skipped and
counted (their points stay unlabelled): a track of a tree the map did not see well, or a false
tree of the detector.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from pipeline.geometry.boxes import Box3D, axis_aligned_from_points
from pipeline.tracking.tree_map import TREE_MAP_COLUMNS

__all__ = ["SeedConfig", "SeedResult", "SeededTree", "clusters_from_tree_map"]

_ID, _X, _Y, _D = (TREE_MAP_COLUMNS.index(c) for c in ("id", "x", "y", "diameter_m"))


@dataclass(frozen=True)
class SeedConfig:
    """Parameters of :func:`clusters_from_tree_map`.

    Parameters
    ----------
    margin_m : float, default=0.1
        Added to each mapped trunk's radius (half its diameter), metres: room for the tracker's
        position and diameter errors and for bark the stereo map smears outwards.
    min_height_m : float, default=0.0
        Lowest height above the ground of a tree's points, metres.
    max_height_m : float or None, default=None
        Highest height above the ground of a tree's points, metres; None: no upper limit.
    min_points : int, default=50
        Trees with fewer points inside their circle and height range are skipped.
    """

    margin_m: float = 0.1
    min_height_m: float = 0.0
    max_height_m: float | None = None
    min_points: int = 50

    def __post_init__(self) -> None:
        if not (np.isfinite(self.margin_m) and self.margin_m >= 0):
            raise ValueError(f"margin_m must be a finite number >= 0, got {self.margin_m}")
        if not np.isfinite(self.min_height_m):
            raise ValueError(f"min_height_m must be finite, got {self.min_height_m}")
        if self.max_height_m is not None and not self.max_height_m > self.min_height_m:
            raise ValueError(
                f"max_height_m must be above min_height_m ({self.min_height_m} m), "
                f"got {self.max_height_m}"
            )
        if self.min_points < 1:
            raise ValueError(f"min_points must be >= 1, got {self.min_points}")


@dataclass(frozen=True)
class SeededTree:
    """One mapped tree's cluster: its label in :attr:`SeedResult.labels`, the tree map's id, the
    number of its points and its box (world frame)."""

    label: int
    tree_id: int
    point_count: int
    box: Box3D


@dataclass(frozen=True, eq=False)
class SeedResult:
    """Label per map point (shape (N,), int32; -1: no tree), the clusters in tree-map order
    (labels 0..K-1) and the ids of the trees skipped for too few points."""

    labels: npt.NDArray[np.int32]
    trees: tuple[SeededTree, ...]
    skipped_tree_ids: tuple[int, ...]

    def summary(self) -> str:
        """One line: how many mapped trees became clusters and how many were skipped."""
        total = len(self.trees) + len(self.skipped_tree_ids)
        return (
            f"{len(self.trees)} of {total} mapped trees proposed, "
            f"{len(self.skipped_tree_ids)} skipped for too few map points"
        )


def clusters_from_tree_map(
    points: npt.ArrayLike,
    *,
    ground: npt.ArrayLike,
    height_m: npt.ArrayLike,
    tree_map: npt.ArrayLike,
    config: SeedConfig | None = None,
) -> SeedResult:
    """Cut each mapped tree's points out of the global map (module docstring).

    Parameters
    ----------
    points : array-like of shape (N, 3)
        Map points in the world frame, metres.
    ground : array-like of shape (N,), bool
        True for ground points (never part of a tree).
    height_m : array-like of shape (N,)
        Height of each point above the ground, metres.
    tree_map : array-like of shape (T, 8)
        Rows of :data:`pipeline.tracking.TREE_MAP_COLUMNS` (id, x, y, diameter_m, ...), world
        frame, metres.
    config : SeedConfig, optional

    Returns
    -------
    SeedResult
    """
    cfg = config or SeedConfig()
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    n = len(pts)
    is_ground = np.asarray(ground, dtype=bool)
    heights = np.asarray(height_m, dtype=np.float64)
    if is_ground.shape != (n,) or heights.shape != (n,):
        raise ValueError(
            f"ground and height_m must have shape ({n},), got {is_ground.shape}, {heights.shape}"
        )
    rows = np.asarray(tree_map, dtype=np.float64)
    if rows.size == 0:
        rows = rows.reshape(0, len(TREE_MAP_COLUMNS))
    if rows.ndim != 2 or rows.shape[1] != len(TREE_MAP_COLUMNS):
        raise ValueError(f"tree_map must have shape (T, {len(TREE_MAP_COLUMNS)}), got {rows.shape}")
    if not np.all(np.isfinite(rows[:, [_X, _Y, _D]])) or np.any(rows[:, _D] <= 0):
        raise ValueError("tree_map rows need finite positions and positive diameters")

    eligible = ~is_ground & np.all(np.isfinite(pts), axis=1) & (heights >= cfg.min_height_m)
    if cfg.max_height_m is not None:
        eligible &= heights <= cfg.max_height_m
    index = np.flatnonzero(eligible)
    best_tree = np.full(len(index), -1, dtype=np.int64)
    best_dist = np.full(len(index), np.inf)
    if len(index) and len(rows):
        xy = pts[index, :2]
        kd = cKDTree(xy)
        for t, row in enumerate(rows):
            centre = row[[_X, _Y]]
            hits = np.asarray(kd.query_ball_point(centre, row[_D] / 2 + cfg.margin_m), dtype=int)
            if len(hits) == 0:
                continue
            dist = np.hypot(*(xy[hits] - centre).T)
            nearer = dist < best_dist[hits]
            best_tree[hits[nearer]] = t
            best_dist[hits[nearer]] = dist[nearer]

    labels = np.full(n, -1, dtype=np.int32)
    trees: list[SeededTree] = []
    skipped: list[int] = []
    for t, row in enumerate(rows):
        members = index[best_tree == t]
        if len(members) < cfg.min_points:
            skipped.append(int(row[_ID]))
            continue
        label = len(trees)
        labels[members] = label
        box = axis_aligned_from_points(pts[members])
        trees.append(SeededTree(label, int(row[_ID]), len(members), box))
    return SeedResult(labels, tuple(trees), tuple(skipped))
