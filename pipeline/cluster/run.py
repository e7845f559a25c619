"""The clustering stage of the paper: ground removal, DBSCAN, size threshold, per-cluster measures.

Clusters of at least ``min_cluster_points`` are *proposed* trees (the paper's ``p_min`` = 2000).
Smaller clusters of at least ``min_candidate_points`` are kept as *candidates* instead of thrown away,
so that a reviewer can promote thin trunks (the paper's annotator had to add 12 missed thin trees by
hand); anything smaller is noise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from pipeline.cluster.dbscan import dbscan
from pipeline.cluster.geometry import TreeGeometry, measure_clusters
from pipeline.ground.ransac import GroundPlane, RansacConfig, ransac_ground
from pipeline.ground.terrain import TerrainConfig, terrain_ground

GroundMethod = Literal["ransac", "terrain"]
HeightFn = Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]]


@dataclass(frozen=True)
class ClusterConfig:
    """Parameters of :func:`cluster_map` (defaults: the paper's).

    Parameters
    ----------
    ground : {"ransac", "terrain"}, default="ransac"
        One RANSAC plane (the paper) or a terrain-following ground model (sloped plots).
    ransac : RansacConfig
        1000 iterations, 0.5 m.
    terrain : TerrainConfig
    eps_m : float, default=0.1
    min_samples : int, default=10
    min_cluster_points : int, default=2000
        Clusters this size or larger are proposed trees.
    min_candidate_points : int, default=100
        Smaller clusters down to this size are kept as candidates; below it, noise.
    breast_height_m : float, default=1.3
        Height of the diameter measurement above the ground.
    """

    ground: GroundMethod = "ransac"
    ransac: RansacConfig = field(default_factory=RansacConfig)
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    eps_m: float = 0.1
    min_samples: int = 10
    min_cluster_points: int = 2000
    min_candidate_points: int = 100
    breast_height_m: float = 1.3

    def __post_init__(self) -> None:
        if self.ground not in ("ransac", "terrain"):
            raise ValueError(f"ground must be 'ransac' or 'terrain', got {self.ground!r}")
        if not 1 <= self.min_candidate_points <= self.min_cluster_points:
            raise ValueError(
                "need 1 <= min_candidate_points <= min_cluster_points, got "
                f"{self.min_candidate_points}, {self.min_cluster_points}"
            )
        if self.eps_m <= 0 or self.min_samples < 1:
            raise ValueError(
                f"need eps_m > 0 and min_samples >= 1, got {self.eps_m}, {self.min_samples}"
            )


@dataclass(frozen=True, eq=False)
class ClusterSummary:
    """One kept cluster: its label in :attr:`ClusteringResult.labels` and its measures."""

    label: int
    point_count: int
    is_candidate: bool
    geometry: TreeGeometry


@dataclass(frozen=True, eq=False)
class ClusteringResult:
    """Ground mask and cluster label per map point (-1: ground, noise or a dropped tiny cluster)."""

    ground: npt.NDArray[np.bool_]
    labels: npt.NDArray[np.int32]
    clusters: tuple[ClusterSummary, ...]
    ground_height: HeightFn

    @property
    def proposed(self) -> tuple[ClusterSummary, ...]:
        return tuple(c for c in self.clusters if not c.is_candidate)


def plane_height(plane: GroundPlane) -> HeightFn:
    """Height of a (non-vertical) plane at (M, 2) positions."""
    nx, ny, nz = (float(v) for v in plane.normal)

    def height(xy: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        q = np.asarray(xy, dtype=np.float64)
        return -(nx * q[:, 0] + ny * q[:, 1] + plane.offset) / nz

    return height


def remove_ground(
    points: npt.NDArray[np.float64], config: ClusterConfig
) -> tuple[npt.NDArray[np.bool_], HeightFn]:
    if config.ground == "terrain":
        model = terrain_ground(points, config.terrain)
        return model.ground, model.height_at
    plane = ransac_ground(points, config.ransac)
    return plane.ground, plane_height(plane)


def cluster_map(points: npt.ArrayLike, config: ClusterConfig | None = None) -> ClusteringResult:
    """Remove the ground of a z-up map, cluster the rest, measure every kept cluster.

    Parameters
    ----------
    points : array-like of shape (N, 3)
        World-frame map, metres, finite.
    config : ClusterConfig, optional
    """
    cfg = config or ClusterConfig()
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 3:
        raise ValueError(f"points must have shape (N, 3) with N >= 3, got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("map points must be finite")
    ground, height = remove_ground(pts, cfg)
    above = np.flatnonzero(~ground)
    labels = np.full(len(pts), -1, dtype=np.int32)
    if above.size == 0:
        return ClusteringResult(ground, labels, (), height)
    raw = dbscan(pts[above], eps_m=cfg.eps_m, min_samples=cfg.min_samples).labels
    sizes = np.bincount(raw[raw >= 0]) if np.any(raw >= 0) else np.zeros(0, dtype=np.int64)
    keep = np.flatnonzero(sizes >= cfg.min_candidate_points)
    remap = np.full(len(sizes) + 1, -1, dtype=np.int32)  # index -1 -> last slot -> -1
    remap[keep] = np.arange(len(keep), dtype=np.int32)
    labels[above] = remap[raw]
    measures = measure_clusters(
        pts, labels, ground_height=height, breast_height_m=cfg.breast_height_m
    )
    clusters = tuple(
        ClusterSummary(
            label=int(label),
            point_count=int(sizes[old]),
            is_candidate=bool(sizes[old] < cfg.min_cluster_points),
            geometry=measures[int(label)],
        )
        for label, old in enumerate(keep)
    )
    return ClusteringResult(ground, labels, clusters, height)
