"""Voxel fusion: posed camera frames into one world-frame map, averaging points per voxel.

Each frame's finite points within the range limit are transformed into the world frame and binned into
cubic voxels. A voxel's output point is the weighted mean of every observation that fell into it, over
all frames, so independent stereo noise shrinks with the number of observations. With
``weighting="inverse_variance"`` an observation at range ``r`` weighs ``(r0 / r)^4`` (stereo depth
variance grows with ``r^4``), so close views dominate.

Frames are voxelised independently (frame-parallel through an executor) and merged in order, so the
result does not depend on the executor.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt

from pipeline.executor import Executor, SerialExecutor
from pipeline.geometry.transforms import apply

ProgressCallback = Callable[[int, int], None]
Weighting = Literal["uniform", "inverse_variance"]
_KEY_BITS = 21  # per axis: 2^21 voxels of 2 cm = 42 km
_KEY_OFFSET = 1 << (_KEY_BITS - 1)


@dataclass(frozen=True)
class FusionConfig:
    """Parameters of :func:`fuse_frames`.

    Parameters
    ----------
    voxel_m : float, default=0.02
        Voxel edge, metres.
    max_range_m : float, default=10.0
        Points farther than this from the camera, measured in the horizontal plane, are ignored
        (stereo noise grows with the square of range).
    min_range_m : float, default=0.3
        Points nearer than this are ignored.
    min_observations : int, default=2
        Voxels seen fewer times are dropped (removes isolated flying pixels).
    weighting : {"uniform", "inverse_variance"}, default="inverse_variance"
        How observations are weighted within a voxel.
    reference_range_m : float, default=1.0
        ``r0`` of the inverse-variance weights.
    """

    voxel_m: float = 0.02
    max_range_m: float = 10.0
    min_range_m: float = 0.3
    min_observations: int = 2
    weighting: Weighting = "inverse_variance"
    reference_range_m: float = 1.0

    def __post_init__(self) -> None:
        for name in ("voxel_m", "max_range_m", "reference_range_m"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ValueError(
                f"need 0 <= min_range_m < max_range_m, got {self.min_range_m}, {self.max_range_m}"
            )
        if self.min_observations < 1:
            raise ValueError(f"min_observations must be >= 1, got {self.min_observations}")
        if self.weighting not in ("uniform", "inverse_variance"):
            raise ValueError(f"unknown weighting {self.weighting!r}")


@dataclass(frozen=True, eq=False)
class FusedMap:
    """The fused map.

    Attributes
    ----------
    points : ndarray of shape (M, 3), float32
        World-frame voxel means, metres.
    colors : ndarray of shape (M, 3), uint8, or None
        Mean colours, when every frame had colours.
    observations : ndarray of shape (M,), int32
        Observations averaged into each point.
    frames_used : int
        Frames that contributed at least one point.
    """

    points: npt.NDArray[np.float32]
    colors: npt.NDArray[np.uint8] | None
    observations: npt.NDArray[np.int32]
    frames_used: int


class FrameLoader(Protocol):
    """Returns frame ``index`` as ``(points (..., 3) float32 camera frame, colors or None)``."""

    def __call__(
        self, index: int
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8] | None]: ...


@dataclass(frozen=True, eq=False)
class _Partial:
    keys: npt.NDArray[np.int64]
    sums: npt.NDArray[np.float64]  # (K, 3) weighted xyz sums
    color_sums: npt.NDArray[np.float64] | None  # (K, 3) weighted colour sums
    weights: npt.NDArray[np.float64]
    counts: npt.NDArray[np.int64]


def voxel_keys(points: npt.NDArray[np.float64], voxel_m: float) -> npt.NDArray[np.int64]:
    """One int64 key per point for its voxel (21 bits per axis)."""
    ijk = np.floor(points / voxel_m).astype(np.int64) + _KEY_OFFSET
    if np.any(ijk < 0) or np.any(ijk >= (1 << _KEY_BITS)):
        raise ValueError("points lie outside the +-20,000 voxel range of the map; re-centre them")
    return (ijk[:, 0] << (2 * _KEY_BITS)) | (ijk[:, 1] << _KEY_BITS) | ijk[:, 2]


def _column_sums(
    inverse: npt.NDArray[np.intp], values: npt.NDArray[np.float64], n: int
) -> npt.NDArray[np.float64]:
    """Per-group sums of each column of (M, C) ``values``."""
    return np.stack(
        [np.bincount(inverse, weights=values[:, c], minlength=n) for c in range(values.shape[1])],
        axis=1,
    )


def _voxelise(
    frame: tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8] | None],
    pose: npt.NDArray[np.float64],
    config: FusionConfig,
) -> _Partial:
    points, colors = frame
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    cols = None if colors is None else np.asarray(colors).reshape(-1, 3)
    horizontal = np.hypot(pts[:, 0], pts[:, 1])
    keep = np.all(np.isfinite(pts), axis=1)
    keep &= (horizontal >= config.min_range_m) & (horizontal <= config.max_range_m)
    pts, rng = pts[keep].astype(np.float64), np.linalg.norm(pts[keep], axis=1).astype(np.float64)
    world = apply(pose, pts)
    if config.weighting == "uniform":
        w = np.ones(len(world))
    else:
        w = (config.reference_range_m / np.maximum(rng, 1e-3)) ** 4
    keys = voxel_keys(world.astype(np.float64, copy=False), config.voxel_m)
    uniq, inverse = np.unique(keys, return_inverse=True)
    sums = _column_sums(inverse, world * w[:, None], len(uniq))
    color_sums = None
    if cols is not None:
        color_sums = _column_sums(inverse, cols[keep].astype(np.float64) * w[:, None], len(uniq))
    return _Partial(
        keys=uniq,
        sums=sums,
        color_sums=color_sums,
        weights=np.bincount(inverse, weights=w, minlength=len(uniq)).astype(np.float64),
        counts=np.bincount(inverse, minlength=len(uniq)).astype(np.int64),
    )


def _merge(parts: Sequence[_Partial]) -> _Partial:
    keys = np.concatenate([p.keys for p in parts])
    uniq, inverse = np.unique(keys, return_inverse=True)
    n = len(uniq)

    def reduce(arrays: list[npt.NDArray[np.float64]]) -> npt.NDArray[np.float64]:
        return _column_sums(inverse, np.concatenate(arrays), n)

    with_colors = all(p.color_sums is not None for p in parts)
    return _Partial(
        keys=uniq,
        sums=reduce([p.sums for p in parts]),
        color_sums=reduce([p.color_sums for p in parts]) if with_colors else None,  # type: ignore[misc]
        weights=np.bincount(
            inverse, weights=np.concatenate([p.weights for p in parts]), minlength=n
        ).astype(np.float64),
        counts=np.bincount(
            inverse, weights=np.concatenate([p.counts for p in parts]), minlength=n
        ).astype(np.int64),
    )


def _voxelise_indexed(
    load: FrameLoader, poses: npt.NDArray[np.float64], config: FusionConfig, index: int
) -> _Partial:
    return _voxelise(load(index), poses[index], config)


def fuse_frames(
    load: FrameLoader,
    poses: npt.ArrayLike,
    *,
    config: FusionConfig | None = None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
    merge_every: int = 64,
) -> FusedMap:
    """Fuse frames ``0 .. len(poses) - 1`` into a voxel-averaged world map.

    Parameters
    ----------
    load : callable (index) -> (points, colors)
        Loads one frame (camera frame, float32, NaN where no depth); must pickle for a process pool.
    poses : array-like of shape (N, 4, 4)
        Camera-to-world poses.
    config : FusionConfig, optional
    executor : Executor, default=SerialExecutor()
    on_progress : callable (done, total), optional
    merge_every : int, default=64
        Partial voxel grids are merged after this many frames, bounding memory.
    """
    cfg = config or FusionConfig()
    pose_arr = np.asarray(poses, dtype=np.float64)
    if pose_arr.ndim != 3 or pose_arr.shape[1:] != (4, 4) or len(pose_arr) == 0:
        raise ValueError(f"poses must have shape (N, 4, 4) with N >= 1, got {pose_arr.shape}")
    if not np.all(np.isfinite(pose_arr)):
        raise ValueError("poses contain NaN or inf")
    run = executor or SerialExecutor()
    n = len(pose_arr)
    merged: _Partial | None = None
    frames_used = 0
    task = partial(_voxelise_indexed, load, pose_arr, cfg)
    for start in range(0, n, merge_every):
        indices = list(range(start, min(start + merge_every, n)))

        def chunk_progress(done: int, _total: int, base: int = start) -> None:
            if on_progress is not None:
                on_progress(base + done, n)

        parts = run.map(task, indices, on_progress=chunk_progress)
        frames_used += sum(1 for p in parts if len(p.keys))
        merged = _merge([merged, *parts] if merged is not None else parts)
    if merged is None:  # pragma: no cover  (n >= 1)
        raise ValueError("no frames")
    keep = merged.counts >= cfg.min_observations
    weights = merged.weights[keep][:, None]
    points = (merged.sums[keep] / weights).astype(np.float32)
    colors = None
    if merged.color_sums is not None:
        colors = np.clip(np.rint(merged.color_sums[keep] / weights), 0, 255).astype(np.uint8)
    return FusedMap(
        points=points,
        colors=colors,
        observations=merged.counts[keep].astype(np.int32),
        frames_used=frames_used,
    )
