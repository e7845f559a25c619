"""The long-range evidence map: every frame's points to ``max_range_m`` (15 m), binned in the world.

The fused map (:mod:`pipeline.mapping.fusion`) stops at 4.5 m because stereo depth noise grows with
the square of the range (``sigma(r) = stereo_noise_px r^2 / (fx stereo_baseline_m)``: 0.12 m at 5 m,
0.5 m at 10 m, 1 m at 15 m for a 720p ZED 2), so a tree that the camera sees at 5-15 m but never
passes closely is not in it. This map keeps those trees, for discovery
(:mod:`pipeline.cluster.far`), without pretending to their surface: each voxel of ``voxel_m`` keeps

* ``evidence``: the sum, over its observations, of ``r^2 sigma_eff(r) sqrt(2 pi) / (fx^2
  voxel_m^3)`` (``sigma_eff = max(sigma(r), voxel_m / sqrt(2 pi))``). A surface seen face-on at
  range ``r`` puts ``fx^2 voxel_m^2 / r^2`` pixels through a voxel's face and smears them over
  some ``sigma_eff sqrt(2 pi)`` of depth, a ``voxel_m / (sigma_eff sqrt(2 pi))`` of them into the
  voxel, so with this weight one frame's view of a surface through a voxel adds a number of the
  order of 1 to it (1 at the peak of the smear; oblique and curved surfaces add more), the same
  whatever the range, the resolution (``fx``) or the noise: summed over the frames, the evidence
  is proportional to the number of frames that saw a surface there, and a rule on it does not
  depend on the recording's density;
* ``info`` and the ``info``-weighted mean of its points (``points``) and of the camera positions
  that saw them (``camera_xy``), with the inverse-variance weight ``(reference_range_m / r)^4``:
  the nearest observations dominate, so a tree's geometry comes from its nearest views;
* ``nearest_m``: the smallest horizontal range at which it was seen.

Frames are voxelised through an executor (frame-parallel) and merged in frame order.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np
import numpy.typing as npt

from pipeline.executor import Executor, SerialExecutor
from pipeline.geometry.transforms import apply
from pipeline.mapping.tsdf import edge_mask
from pipeline.mapping.weighted_voxels import voxel_keys
from pipeline.types import FloatArray, ProgressCallback

__all__ = ["FarMap", "FarMapConfig", "far_map"]

#: ``load(index)`` -> the frame's camera-frame points, (H, W, 3) or (N, 3), NaN = no depth.
PointLoader = Callable[[int], npt.NDArray[np.floating]]
_SQRT_2PI = math.sqrt(2.0 * math.pi)
# Columns of a voxel row: evidence, info, info * x, y, z, info * camera x, y, count.
_COLUMNS = 8


@dataclass(frozen=True)
class FarMapConfig:
    """Parameters of :func:`far_map`.

    Parameters
    ----------
    fx_px : float
        Focal length of the frames, pixels (> 0).
    max_range_m : float, default=15.0
        Points farther than this from the camera in the horizontal plane are ignored, metres.
    min_range_m : float, default=0.3
        Points nearer than this are ignored, metres.
    voxel_m : float, default=0.05
        Voxel edge, metres.
    stereo_noise_px, stereo_baseline_m : float, default=0.3, 0.12
        Disparity noise (pixels) and baseline (metres) of the sensor, for ``sigma(r)``.
    reference_range_m : float, default=1.0
        ``r0`` of the inverse-variance weights ``(r0 / r)^4``, metres.
    edge_jump : float or None, default=0.3
        Flying-pixel filter of organized frames, as in :class:`~pipeline.mapping.fusion.
        FusionConfig`; None keeps every pixel.
    edge_window_px : int, default=3
        Odd side of its neighbourhood, pixels.
    """

    fx_px: float
    max_range_m: float = 15.0
    min_range_m: float = 0.3
    voxel_m: float = 0.05
    stereo_noise_px: float = 0.3
    stereo_baseline_m: float = 0.12
    reference_range_m: float = 1.0
    edge_jump: float | None = 0.3
    edge_window_px: int = 3

    def __post_init__(self) -> None:
        for name in ("fx_px", "max_range_m", "voxel_m", "stereo_noise_px", "stereo_baseline_m",
                     "reference_range_m"):  # fmt: skip
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ValueError(
                f"need 0 <= min_range_m < max_range_m, got {self.min_range_m}, {self.max_range_m}"
            )
        if self.edge_jump is not None and not (
            math.isfinite(self.edge_jump) and self.edge_jump > 0
        ):
            raise ValueError(f"edge_jump must be > 0 or None, got {self.edge_jump}")
        if self.edge_window_px < 3 or self.edge_window_px % 2 == 0:
            raise ValueError(f"edge_window_px must be odd and >= 3, got {self.edge_window_px}")

    def sigma_m(self, range_m: FloatArray) -> FloatArray:
        """Expected depth noise (m) at ``range_m``: ``stereo_noise_px r^2 / (fx baseline)``."""
        return np.asarray(
            self.stereo_noise_px * np.square(range_m) / (self.fx_px * self.stereo_baseline_m)
        )


@dataclass(frozen=True, eq=False)
class FarMap:
    """The long-range evidence map (module docstring); one row per occupied voxel.

    Attributes
    ----------
    points : ndarray of shape (M, 3), float64
        ``info``-weighted mean point of each voxel, world frame, metres.
    evidence : ndarray of shape (M,), float64
        Range-normalised evidence: about the number of frames that saw a surface through it.
    info : ndarray of shape (M,), float64
        Summed inverse-variance weights ``(r0 / r)^4``.
    camera_xy : ndarray of shape (M, 2), float64
        ``info``-weighted mean world (x, y) of the cameras that saw the voxel, metres.
    nearest_m : ndarray of shape (M,), float64
        Smallest horizontal range at which the voxel was seen, metres.
    counts : ndarray of shape (M,), int64
        Points that fell into the voxel.
    voxel_m : float
    frames_used : int
        Frames that contributed at least one point.
    """

    points: FloatArray
    evidence: FloatArray
    info: FloatArray
    camera_xy: FloatArray
    nearest_m: FloatArray
    counts: npt.NDArray[np.int64]
    voxel_m: float
    frames_used: int


@dataclass(frozen=True, eq=False)
class _Part:
    keys: npt.NDArray[np.int64]
    table: FloatArray  # (K, _COLUMNS)
    nearest: FloatArray  # (K,)


def _empty() -> _Part:
    return _Part(np.zeros(0, np.int64), np.zeros((0, _COLUMNS)), np.zeros(0))


def _reduce(keys: npt.NDArray[np.int64], table: FloatArray, nearest: FloatArray) -> _Part:
    order = np.argsort(keys, kind="stable")
    keys, table, nearest = keys[order], table[order], nearest[order]
    uniq, starts = np.unique(keys, return_index=True)
    if len(uniq) == 0:
        return _empty()
    return _Part(uniq, np.add.reduceat(table, starts, axis=0),
                 np.minimum.reduceat(nearest, starts))  # fmt: skip


def _voxelise(load: PointLoader, poses: FloatArray, config: FarMapConfig, index: int) -> _Part:
    pts = np.asarray(load(index), dtype=np.float32)
    if pts.shape[-1:] != (3,) or pts.ndim not in (2, 3):
        raise ValueError(f"frame {index}: points must have shape (H, W, 3) or (N, 3), got "
                         f"{pts.shape}")  # fmt: skip
    if pts.ndim == 3 and config.edge_jump is not None:
        edge = edge_mask(pts[..., 0], config.edge_jump, config.edge_window_px)
        pts = np.where(edge[..., None], np.float32(np.nan), pts)
    flat = pts.reshape(-1, 3).astype(np.float64)
    horizontal = np.hypot(flat[:, 0], flat[:, 1])
    keep = np.all(np.isfinite(flat), axis=1)
    keep &= (horizontal >= config.min_range_m) & (horizontal <= config.max_range_m)
    if not np.any(keep):
        return _empty()
    local, r_h = flat[keep], horizontal[keep]
    r = np.linalg.norm(local, axis=1)
    pose = poses[index]
    world = np.asarray(apply(pose, local), dtype=np.float64)
    sigma = np.maximum(config.sigma_m(r), config.voxel_m / _SQRT_2PI)
    evidence = np.square(r) * sigma * _SQRT_2PI / (config.fx_px**2 * config.voxel_m**3)
    info = (config.reference_range_m / np.maximum(r, 1e-3)) ** 4
    table = np.empty((len(world), _COLUMNS))
    table[:, 0] = evidence
    table[:, 1] = info
    table[:, 2:5] = world * info[:, None]
    table[:, 5:7] = pose[:2, 3][None, :] * info[:, None]
    table[:, 7] = 1.0
    return _reduce(voxel_keys(world, config.voxel_m), table, r_h)


def _merge(parts: list[_Part]) -> _Part:
    return _reduce(
        np.concatenate([p.keys for p in parts]),
        np.concatenate([p.table for p in parts]),
        np.concatenate([p.nearest for p in parts]),
    )


def far_map(
    load: PointLoader,
    poses: npt.ArrayLike,
    config: FarMapConfig,
    *,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
    merge_every: int = 32,
) -> FarMap:
    """The long-range evidence map of frames ``0 .. len(poses) - 1`` (module docstring).

    Parameters
    ----------
    load : callable of int returning an array of shape (H, W, 3) or (N, 3)
        Frame ``k``'s camera-frame points (x forward, y left, z up; NaN = no depth); must pickle
        for a process pool.
    poses : array-like of shape (K, 4, 4)
        ``T_world_camera`` per frame.
    config : FarMapConfig
    executor : Executor, default=SerialExecutor()
    on_progress : callable of (done, total), optional
    merge_every : int, default=32
        Partial grids are merged after this many frames (bounds memory).
    """
    pose_arr = np.asarray(poses, dtype=np.float64)
    if pose_arr.ndim != 3 or pose_arr.shape[1:] != (4, 4) or len(pose_arr) == 0:
        raise ValueError(f"poses must have shape (K, 4, 4) with K >= 1, got {pose_arr.shape}")
    if not np.all(np.isfinite(pose_arr)):
        raise ValueError("poses contain NaN or inf")
    if merge_every < 1:
        raise ValueError(f"merge_every must be >= 1, got {merge_every}")
    run = executor or SerialExecutor()
    task = partial(_voxelise, load, pose_arr, config)
    n = len(pose_arr)
    merged = _empty()
    used = 0
    for start in range(0, n, merge_every):
        indices = list(range(start, min(start + merge_every, n)))

        def progress(done: int, _total: int, base: int = start) -> None:
            if on_progress is not None:
                on_progress(base + done, n)

        parts = run.map(task, indices, on_progress=progress)
        used += sum(1 for p in parts if len(p.keys))
        merged = _merge([merged, *parts])
    info = merged.table[:, 1]
    return FarMap(
        points=merged.table[:, 2:5] / info[:, None],
        evidence=merged.table[:, 0].copy(),
        info=info.copy(),
        camera_xy=merged.table[:, 5:7] / info[:, None],
        nearest_m=merged.nearest.copy(),
        counts=merged.table[:, 7].astype(np.int64),
        voxel_m=config.voxel_m,
        frames_used=used,
    )
