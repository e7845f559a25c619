"""Fusion: posed camera frames into one world-frame map.

Two methods (``FusionConfig.method``):

* ``"tsdf"`` (:mod:`pipeline.mapping.tsdf`): a truncated signed distance function of organized
  frames, which averages the stereo noise along the viewing rays and keeps the zero-crossing
  surface; flying pixels at depth edges are dropped first. The fused trunk surface of a 720p walk
  is some 1 cm thick where the points of a single frame scatter by 5-10 cm.
* ``"voxel_mean"``: each frame's finite points within the range limit are transformed into the
  world frame and binned into cubic voxels; a voxel's output point is the weighted mean of every
  observation that fell into it, over all frames. This keeps the noise of the individual points
  when it exceeds the voxel (it thins isolated points, it does not move points onto the surface).
  With ``weighting="inverse_variance"`` an observation at range ``r`` weighs ``(r0 / r)^4``
  (stereo depth variance grows with ``r^4``), so close views dominate. Works on unorganized frames.

``"auto"`` (the default) takes ``"tsdf"`` when the first frame is an organized cloud of a pinhole
camera and ``"voxel_mean"`` otherwise. Frames are loaded and prepared through an executor
(frame-parallel) and combined in frame order, so the result does not depend on the executor.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt

from pipeline.executor import Executor, SerialExecutor
from pipeline.geometry.transforms import apply
from pipeline.mapping import tsdf
from pipeline.types import ProgressCallback

Weighting = Literal["uniform", "inverse_variance"]
FusionMethod = Literal["auto", "tsdf", "voxel_mean"]
_KEY_BITS = 21  # per axis: 2^21 voxels of 2 cm = 42 km
_KEY_OFFSET = 1 << (_KEY_BITS - 1)


@dataclass(frozen=True)
class FusionConfig:
    """Parameters of :func:`fuse_frames`.

    Parameters
    ----------
    voxel_m : float, default=0.015
        Voxel edge, metres.
    max_range_m : float, default=4.5
        Points farther than this from the camera, measured in the horizontal plane, are ignored
        (stereo noise grows with the square of range: at 6 m a 720p ZED 2 point scatters by
        some 0.17 m, at 10 m by 0.5 m; the paper finds stereo clustering accurate to about
        3-4 m). A shorter range also means each surface is mapped from the frames of a shorter
        stretch of the walk, so less odometry drift smears it: on the simulated full plots 4.5 m
        halves the label error of 6 m (docs/benchmarks.md, "Detection quality").
    min_range_m : float, default=0.3
        Points nearer than this are ignored.
    min_observations : int, default=2
        ``voxel_mean``: voxels seen fewer times are dropped (removes isolated flying pixels).
        ``tsdf``: a surface point needs both voxels of its zero crossing integrated from at least
        this many frames.
    weighting : {"uniform", "inverse_variance"}, default="inverse_variance"
        How observations are weighted within a voxel (``voxel_mean``; the TSDF weighs every frame
        alike and relies on the range limit).
    reference_range_m : float, default=1.0
        ``r0`` of the inverse-variance weights.
    method : {"auto", "tsdf", "voxel_mean"}, default="auto"
        See the module docstring.
    truncation_m, max_truncation_m : float, default=0.05, 0.2
        Smallest and largest TSDF truncation, metres (at least two voxels are used): the band
        around each measured surface in which a frame updates the signed distance. A band much
        wider than a thin trunk leaves surfaces behind it (0.3 m: a "second trunk" behind a
        0.19 m one on the small simulated plot) and blurs trunks into foliage.
    truncation_sigmas : float, default=2.5
        The truncation of a range band is this many times its expected depth noise
        (:mod:`pipeline.mapping.tsdf`), clipped to the two bounds above.
    stereo_noise_px, stereo_baseline_m : float, default=0.3, 0.12
        Disparity noise (pixels) and baseline (metres) of the stereo sensor (a ZED 2), for that
        expected noise ``stereo_noise_px r^2 / (fx stereo_baseline_m)``; ``fx`` comes from the
        frames.
    band_m : float, default=1.0
        Width of the TSDF's range bands, metres.
    supersample : int, default=2
        TSDF surface lines per voxel and axis (1: one point per voxel edge crossing).
    edge_jump : float or None, default=0.3
        Flying-pixel filter of organized frames (both methods): a pixel with a neighbour within
        ``edge_window_px`` nearer by more than this fraction of its own inverse depth is dropped
        (:func:`pipeline.mapping.tsdf.edge_mask`); None keeps every pixel.
    edge_window_px : int, default=3
        Odd side of that neighbourhood, pixels.
    """

    voxel_m: float = 0.015
    max_range_m: float = 4.5
    min_range_m: float = 0.3
    min_observations: int = 2
    weighting: Weighting = "inverse_variance"
    reference_range_m: float = 1.0
    method: FusionMethod = "auto"
    truncation_m: float = 0.05
    max_truncation_m: float = 0.2
    truncation_sigmas: float = 2.5
    stereo_noise_px: float = 0.3
    stereo_baseline_m: float = 0.12
    band_m: float = 1.0
    supersample: int = 2
    edge_jump: float | None = 0.3
    edge_window_px: int = 3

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
        if self.method not in ("auto", "tsdf", "voxel_mean"):
            raise ValueError(f"unknown method {self.method!r}")
        if not self.max_truncation_m >= self.truncation_m > 0:
            raise ValueError("need max_truncation_m >= truncation_m > 0")
        for name in ("truncation_sigmas", "stereo_noise_px", "stereo_baseline_m", "band_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value}")
        if not 1 <= self.supersample <= 8:
            raise ValueError(f"supersample must be in 1..8, got {self.supersample}")
        if self.edge_jump is not None and not (
            math.isfinite(self.edge_jump) and self.edge_jump > 0
        ):
            raise ValueError(f"edge_jump must be > 0 or None, got {self.edge_jump}")
        if self.edge_window_px < 3 or self.edge_window_px % 2 == 0:
            raise ValueError(f"edge_window_px must be odd and >= 3, got {self.edge_window_px}")

    def tsdf_settings(self) -> tsdf.TsdfSettings:
        return tsdf.TsdfSettings(
            voxel_m=self.voxel_m,
            truncation_m=max(self.truncation_m, 2.0 * self.voxel_m),
            max_truncation_m=max(self.max_truncation_m, 2.0 * self.voxel_m),
            truncation_sigmas=self.truncation_sigmas,
            stereo_noise_px=self.stereo_noise_px,
            stereo_baseline_m=self.stereo_baseline_m,
            band_m=self.band_m,
            supersample=self.supersample,
            min_range_m=self.min_range_m,
            max_range_m=self.max_range_m,
            min_observations=self.min_observations,
            edge_jump=self.edge_jump,
            edge_window_px=self.edge_window_px,
        )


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
    method : {"tsdf", "voxel_mean"}
        The method that made the map.
    """

    points: npt.NDArray[np.float32]
    colors: npt.NDArray[np.uint8] | None
    observations: npt.NDArray[np.int32]
    frames_used: int
    method: str = "voxel_mean"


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
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim == 3 and config.edge_jump is not None:
        edge = tsdf.edge_mask(pts[..., 0], config.edge_jump, config.edge_window_px)
        pts = np.where(edge[..., None], np.float32(np.nan), pts)
    pts = pts.reshape(-1, 3)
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


def _prepare_indexed(
    load: FrameLoader, settings: tsdf.TsdfSettings, index: int
) -> tsdf.PreparedFrame:
    try:
        return tsdf.prepare_frame(load(index), settings)
    except ValueError as exc:
        raise ValueError(f"frame {index}: {exc}") from exc


def _organized_pinhole(
    frame: tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8] | None],
) -> bool:
    points = np.asarray(frame[0])
    if points.ndim != 3 or points.shape[-1] != 3:
        return False
    try:
        tsdf.recover_pinhole(points)
    except ValueError:
        return False
    return True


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
    """Fuse frames ``0 .. len(poses) - 1`` into one world map (module docstring).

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
        Partial voxel grids are merged (``voxel_mean``), or prepared depth images integrated
        (``tsdf``), after this many frames, bounding memory.
    """
    cfg = config or FusionConfig()
    pose_arr = np.asarray(poses, dtype=np.float64)
    if pose_arr.ndim != 3 or pose_arr.shape[1:] != (4, 4) or len(pose_arr) == 0:
        raise ValueError(f"poses must have shape (N, 4, 4) with N >= 1, got {pose_arr.shape}")
    if not np.all(np.isfinite(pose_arr)):
        raise ValueError("poses contain NaN or inf")
    run = executor or SerialExecutor()
    n = len(pose_arr)
    method = cfg.method
    if method == "auto":
        method = "tsdf" if _organized_pinhole(load(0)) else "voxel_mean"
    if method == "tsdf":
        points, colors, obs, used = tsdf.integrate(
            partial(_prepare_indexed, load, cfg.tsdf_settings()),
            pose_arr,
            cfg.tsdf_settings(),
            run.map,
            on_progress,
            merge_every,
        )
        return FusedMap(points, colors, obs, used, "tsdf")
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
        method="voxel_mean",
    )
