"""Ground truth of what a walk saw: the trunk surface of every tree, ray cast with true depth.

For the evaluation of the pipeline (:mod:`pipeline.evaluation`) every camera pose of the walk is
ray cast again, noise-free, from the TRUE pose (``ground_truth/poses_true.txt``), optionally at a
lower resolution than the recording (the surface sampling only has to be dense, not identical).
A pixel counts for tree ``i`` when the first surface on its ray is tree ``i``'s trunk (semantic
``TRUNK``, instance ``i``; branches, foliage and crowns are left out, see
:mod:`pipeline.evaluation.labels` for why) and its horizontal range ``hypot(x, y)`` in the camera
frame is at most ``range_m`` (the range limit of the fusion, measured the same way); surface points
lower than ``min_height_m`` above the tree's base are left out of ``points`` (the paper's clustering
removes everything within 0.5 m of the ground plane with the ground). The result is

* ``points[i]``: tree ``i``'s seen trunk surface in the world frame, one point per occupied
  ``voxel_m`` cube (the first hit in it), and
* ``pixels`` and ``breast_pixels`` (frames x trees): how many trunk pixels of each tree each frame
  saw, in all and within ``breast_band_m`` of breast height above the tree's base, from which the
  evaluation decides which trees were observable at all.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.sim.camera import CameraIntrinsics, pixel_rays
from pipeline.sim.primitives import SurfaceClass
from pipeline.sim.raycast import RayCaster
from pipeline.sim.scene import BREAST_HEIGHT_M, Scene

__all__ = ["SeenTrunks", "seen_trunks"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class SeenTrunks:
    """What :func:`seen_trunks` found.

    Attributes
    ----------
    points : dict of int to ndarray of shape (M_i, 3), float64
        Per tree id with at least one seen pixel: its seen trunk surface, world frame, metres.
    pixels : ndarray of shape (K, T), int32
        Trunk pixels of tree ``t`` (column = tree id) within range in frame ``k``.
    breast_pixels : ndarray of shape (K, T), int32
        The same, only the pixels within ``breast_band_m`` of breast height above the tree base.
    range_m : float
        The horizontal range limit used.
    """

    points: dict[int, FloatArray]
    pixels: npt.NDArray[np.int32]
    breast_pixels: npt.NDArray[np.int32]
    range_m: float


def seen_trunks(
    scene: Scene,
    intrinsics: CameraIntrinsics,
    poses_c2w: npt.ArrayLike,
    *,
    range_m: float,
    voxel_m: float = 0.01,
    breast_band_m: float = 0.3,
    min_height_m: float = 0.0,
    on_progress: Callable[[int, int], None] | None = None,
) -> SeenTrunks:
    """Ray cast every pose and collect each tree's seen trunk surface (module docstring).

    Parameters
    ----------
    scene : Scene
        The simulated plot.
    intrinsics : CameraIntrinsics
        Camera of the truth cast (e.g. the recording's camera, or a lower-resolution copy).
    poses_c2w : array-like of shape (K, 4, 4)
        True camera-to-world poses of the frames.
    range_m : float
        Horizontal range limit (camera frame ``hypot(x, y)``), metres, > 0.
    voxel_m : float, default=0.01
        Resolution of the kept surface points, metres, > 0.
    breast_band_m : float, default=0.3
        Half-height of the breast-height band of ``breast_pixels``, metres, > 0.
    min_height_m : float, default=0.0
        Surface points lower than this above the tree's base are not kept in ``points``.
    on_progress : callable of (done, total), optional
    """
    poses = np.asarray(poses_c2w, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses_c2w must have shape (K, 4, 4), got {poses.shape}")
    for name, value in (
        ("range_m", range_m),
        ("voxel_m", voxel_m),
        ("breast_band_m", breast_band_m),
    ):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be > 0, got {value}")
    n_trees = len(scene.trees)
    caster = RayCaster(scene, intrinsics, cast_range_m=1.5 * range_m + 1.0)
    rays = pixel_rays(intrinsics).reshape(-1, 3).astype(np.float64)
    trunk_lut = caster.instance_lut.copy()
    trunk_lut[caster.semantic_lut != SurfaceClass.TRUNK] = -1
    base_z = np.array([t.base_z_m for t in scene.trees], dtype=np.float64)
    pixels = np.zeros((len(poses), n_trees), dtype=np.int32)
    breast = np.zeros((len(poses), n_trees), dtype=np.int32)
    found: dict[int, list[FloatArray]] = {}
    for k, pose in enumerate(poses):
        hits = caster.cast(pose)
        tree = trunk_lut[hits.surface.reshape(-1) + 1]
        depth = hits.depth_m.reshape(-1).astype(np.float64)
        sel = np.flatnonzero(tree >= 0)
        cam = depth[sel, None] * rays[sel]
        near = np.hypot(cam[:, 0], cam[:, 1]) <= range_m
        sel, cam = sel[near], cam[near]
        ids = tree[sel]
        world = cam @ pose[:3, :3].T + pose[:3, 3]
        above = world[:, 2] - base_z[ids]
        in_band = np.abs(above - BREAST_HEIGHT_M) <= breast_band_m
        pixels[k] = np.bincount(ids, minlength=n_trees)
        breast[k] = np.bincount(ids[in_band], minlength=n_trees)
        high = above >= min_height_m
        for tid in np.unique(ids[high]):
            found.setdefault(int(tid), []).append(world[high & (ids == tid)])
        if on_progress is not None:
            on_progress(k + 1, len(poses))
    points = {tid: _dedupe(np.concatenate(parts), voxel_m) for tid, parts in sorted(found.items())}
    return SeenTrunks(points=points, pixels=pixels, breast_pixels=breast, range_m=float(range_m))


def _dedupe(points: FloatArray, voxel_m: float) -> FloatArray:
    """One point per occupied voxel (the first), in a deterministic order."""
    cells = np.floor(points / voxel_m).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)
    return np.ascontiguousarray(points[np.sort(first)])
