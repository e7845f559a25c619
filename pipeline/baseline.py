"""The paper's baseline detector: DBSCAN on each single stereo frame.

Each frame (camera frame, x forward, y left, z up) gets its own RANSAC ground plane (the paper used 50
iterations for single frames), the rest is clustered with DBSCAN (eps 0.1 m, 10 samples), and every cluster
of at least ``min_cluster_points`` becomes a detection: its axis-aligned box in the camera frame. Stereo
noise makes this work near the camera only; far trunks smear into blobs and false clusters, which is what
the paper's comparison shows.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial

import numpy as np
import numpy.typing as npt

from pipeline.cluster.dbscan import dbscan
from pipeline.executor import Executor, SerialExecutor
from pipeline.geometry.boxes import Box3D, axis_aligned_from_points
from pipeline.ground.ransac import RansacConfig, ransac_ground
from pipeline.types import ProgressCallback

FrameLoader = Callable[[int], npt.NDArray[np.floating]]


@dataclass(frozen=True)
class BaselineConfig:
    """Parameters of the single-frame baseline (defaults: the paper's).

    Parameters
    ----------
    ransac : RansacConfig
        50 iterations, 0.5 m.
    eps_m, min_samples : float, int
        DBSCAN, 0.1 m and 10.
    min_cluster_points : int, default=2000
        Smallest cluster reported as a tree.
    max_range_m : float, default=15.0
        Points farther (horizontally) are ignored.
    """

    ransac: RansacConfig = field(default_factory=lambda: RansacConfig(iterations=50))
    eps_m: float = 0.1
    min_samples: int = 10
    min_cluster_points: int = 2000
    max_range_m: float = 15.0

    def __post_init__(self) -> None:
        if self.min_cluster_points < 1:
            raise ValueError(f"min_cluster_points must be >= 1, got {self.min_cluster_points}")
        if self.max_range_m <= 0:
            raise ValueError(f"max_range_m must be > 0, got {self.max_range_m}")


@dataclass(frozen=True)
class Detection:
    """One detected tree: box in the camera frame and the cluster's size as its score."""

    box: Box3D
    point_count: int


def detect_frame(
    points: npt.ArrayLike, config: BaselineConfig | None = None
) -> tuple[Detection, ...]:
    """Detect trees in one camera-frame cloud ((H, W, 3) or (N, 3), NaN where no depth)."""
    cfg = config or BaselineConfig()
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= cfg.max_range_m]
    if len(pts) < max(3, cfg.min_cluster_points):
        return ()
    plane = ransac_ground(pts, cfg.ransac)
    rest = pts[~plane.ground]
    if len(rest) < cfg.min_cluster_points:
        return ()
    labels = dbscan(rest, eps_m=cfg.eps_m, min_samples=cfg.min_samples).labels
    if not np.any(labels >= 0):
        return ()
    sizes = np.bincount(labels[labels >= 0])
    order = np.argsort(labels, kind="stable")
    starts = np.searchsorted(labels[order], np.arange(len(sizes)))
    found = []
    for label in np.flatnonzero(sizes >= cfg.min_cluster_points):
        members = order[starts[label] : starts[label] + sizes[label]]
        found.append(Detection(axis_aligned_from_points(rest[members]), int(sizes[label])))
    return tuple(found)


def _detect_indexed(load: FrameLoader, config: BaselineConfig, index: int) -> tuple[Detection, ...]:
    return detect_frame(load(index), config)


def detect_sequence(
    load: FrameLoader,
    frame_indices: Sequence[int],
    *,
    config: BaselineConfig | None = None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
) -> tuple[tuple[Detection, ...], ...]:
    """Run :func:`detect_frame` on every frame (frame-parallel; ``load`` must pickle)."""
    cfg = config or BaselineConfig()
    run = executor or SerialExecutor()
    return tuple(
        run.map(partial(_detect_indexed, load, cfg), list(frame_indices), on_progress=on_progress)
    )


def detections_to_array(
    frame_indices: Sequence[int], detections: Sequence[Sequence[Detection]]
) -> npt.NDArray[np.float64]:
    """Rows ``[frame, x, y, z, dx, dy, dz, yaw, point_count]`` (M, 9)."""
    rows = [
        [float(frame), *d.box.as_array(), float(d.point_count)]
        for frame, found in zip(frame_indices, detections, strict=True)
        for d in found
    ]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 9)
