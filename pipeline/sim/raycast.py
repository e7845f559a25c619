"""Analytic depth per pixel: cast every camera ray against the ground and the primitives.

Per frame the ground is intersected for all pixels that can reach it; each cone and ellipsoid
is culled by range and then intersected only inside the image rectangle its bounding box
projects to (clipped at a near plane), which keeps a 720p frame fast.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.sim.camera import CameraIntrinsics, pixel_rays
from pipeline.sim.intersect import ray_cone_t, ray_ellipsoid_t, ray_heightfield_t
from pipeline.sim.primitives import SurfaceClass
from pipeline.sim.scene import Scene

SURFACE_NONE = -1
SURFACE_GROUND = 0
_NEAR_M = 0.05
_GROUND_RGB = (105, 90, 62)
_SKY_RGB = (150, 190, 235)
_CORNERS = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], dtype=bool)
_PAIRS = np.array([(i, j) for i in range(8) for j in range(i + 1, 8)])


@dataclass(frozen=True, eq=False)
class RayHits:
    """Result of casting one frame.

    Parameters
    ----------
    depth_m : ndarray of shape (H, W), float32
        True depth (forward camera coordinate) of the first surface, metres; ``inf`` for none
        (sky, or nothing within the cast range).
    surface : ndarray of shape (H, W), int32
        What was hit: ``-1`` none, ``0`` ground, ``1 + i`` cone ``i``,
        ``1 + n_cones + j`` ellipsoid ``j``.
    """

    depth_m: npt.NDArray[np.float32]
    surface: npt.NDArray[np.int32]


def image_boxes(
    corners_cam: npt.NDArray[np.float64], intrinsics: CameraIntrinsics, near_m: float = _NEAR_M
) -> npt.NDArray[np.int64]:
    """Pixel rectangles covering the projections of boxes clipped at ``x = near_m``.

    Parameters
    ----------
    corners_cam : ndarray of shape (P, 8, 3)
        Box corners in the camera frame, metres.
    intrinsics : CameraIntrinsics
        Camera.
    near_m : float, default=0.05
        Near plane, metres.

    Returns
    -------
    ndarray of shape (P, 4), int64
        ``u0, u1, v0, v1`` half-open, clipped to the image; empty boxes have ``u0 >= u1`` or
        ``v0 >= v1``.
    """
    x = corners_cam[..., 0]
    xi, xj = x[:, _PAIRS[:, 0]], x[:, _PAIRS[:, 1]]
    crossing = (xi > near_m) != (xj > near_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(crossing, (near_m - xi) / (xj - xi), np.nan)
    pi, pj = corners_cam[:, _PAIRS[:, 0]], corners_cam[:, _PAIRS[:, 1]]
    clipped = pi + frac[..., None] * (pj - pi)
    clipped[..., 0] = np.where(crossing, near_m, np.nan)
    front = np.where((x > near_m)[..., None], corners_cam, np.nan)
    pts = np.concatenate([front, clipped], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intrinsics.cx_px - intrinsics.fx_px * pts[..., 1] / pts[..., 0]
        v = intrinsics.cy_px - intrinsics.fy_px * pts[..., 2] / pts[..., 0]
    valid = np.isfinite(u).any(axis=1)
    u = np.where(np.isfinite(u), u, np.nan)
    v = np.where(np.isfinite(v), v, np.nan)
    boxes = np.zeros((len(corners_cam), 4), dtype=np.int64)
    if valid.any():
        w, h = intrinsics.width_px, intrinsics.height_px
        lo_u = np.nanmin(u[valid], axis=1)
        hi_u = np.nanmax(u[valid], axis=1)
        lo_v = np.nanmin(v[valid], axis=1)
        hi_v = np.nanmax(v[valid], axis=1)
        boxes[valid, 0] = np.clip(np.floor(lo_u), 0, w)
        boxes[valid, 1] = np.clip(np.ceil(hi_u) + 1, 0, w)
        boxes[valid, 2] = np.clip(np.floor(lo_v), 0, h)
        boxes[valid, 3] = np.clip(np.ceil(hi_v) + 1, 0, h)
    return boxes


def _box_corners(lo: npt.NDArray[np.float64], hi: npt.NDArray[np.float64]) -> np.ndarray:
    return np.where(_CORNERS[None], hi[:, None, :], lo[:, None, :])


class RayCaster:
    """Casts camera rays against a scene.

    Parameters
    ----------
    scene : Scene
        What to render.
    intrinsics : CameraIntrinsics
        Camera.
    cast_range_m : float, default=30.0
        Rays are traced to this ray parameter (depth, metres); primitives farther away are
        culled. Use a value beyond the sensor's maximum range.
    """

    def __init__(self, scene: Scene, intrinsics: CameraIntrinsics, *, cast_range_m: float = 30.0):
        if not (math.isfinite(cast_range_m) and cast_range_m > _NEAR_M):
            raise ValueError(f"cast_range_m must be > {_NEAR_M}, got {cast_range_m!r}")
        self.scene = scene
        self.intrinsics = intrinsics
        self.cast_range_m = float(cast_range_m)
        self._rays_cam = pixel_rays(intrinsics)
        self._rays_sq = np.einsum("...i,...i->...", self._rays_cam, self._rays_cam)
        cones, ells = scene.cones, scene.ellipsoids
        self._cone_lo = np.minimum(cones.start, cones.end)
        self._cone_hi = np.maximum(cones.start, cones.end)
        rmax = np.maximum(cones.radius_start_m, cones.radius_end_m)[:, None]
        self._cone_lo, self._cone_hi = self._cone_lo - rmax, self._cone_hi + rmax
        self._ell_lo = ells.center - ells.radii_m
        self._ell_hi = ells.center + ells.radii_m
        self.instance_lut = np.concatenate([[-1, -1], cones.instance, ells.instance]).astype(
            np.int32
        )
        self.semantic_lut = np.concatenate(
            [[SurfaceClass.SKY, SurfaceClass.GROUND], cones.semantic, ells.semantic]
        ).astype(np.uint8)
        self.color_lut = np.concatenate(
            [[_SKY_RGB, _GROUND_RGB], cones.color.reshape(-1, 3), ells.color.reshape(-1, 3)]
        ).astype(np.uint8)

    def _visible(
        self, lo: np.ndarray, hi: np.ndarray, rot: np.ndarray, origin: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Indices of boxes within range and their image rectangles."""
        if len(lo) == 0:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 4), dtype=np.int64)
        nearest = np.clip(origin, lo, hi)
        in_range = np.linalg.norm(nearest - origin, axis=1) <= self.cast_range_m
        idx = np.flatnonzero(in_range)
        corners_cam = (_box_corners(lo[idx], hi[idx]) - origin) @ rot
        boxes = image_boxes(corners_cam, self.intrinsics)
        keep = (boxes[:, 0] < boxes[:, 1]) & (boxes[:, 2] < boxes[:, 3])
        return idx[keep], boxes[keep]

    def cast(self, pose_c2w: npt.ArrayLike) -> RayHits:
        """Cast all pixels of one frame.

        Parameters
        ----------
        pose_c2w : array-like of shape (4, 4)
            Camera-to-world pose.

        Returns
        -------
        RayHits
        """
        pose = np.asarray(pose_c2w, dtype=np.float64)
        rot, origin = pose[:3, :3], pose[:3, 3]
        dirs = self._rays_cam @ rot.T.astype(np.float32)
        depth = ray_heightfield_t(dirs, origin, self.scene.ground, t_max=self.cast_range_m)
        surface = np.where(np.isfinite(depth), SURFACE_GROUND, SURFACE_NONE).astype(np.int32)
        cones, ells = self.scene.cones, self.scene.ellipsoids
        idx, boxes = self._visible(self._cone_lo, self._cone_hi, rot, origin)
        for i, (u0, u1, v0, v1) in zip(idx, boxes, strict=True):
            block = dirs[v0:v1, u0:u1]
            t = ray_cone_t(
                block,
                cones.start[i] - origin,
                cones.axis[i],
                float(cones.length_m[i]),
                float(cones.radius_start_m[i]),
                float(cones.radius_end_m[i]),
                dirs_sq=self._rays_sq[v0:v1, u0:u1],
            )
            self._merge(depth[v0:v1, u0:u1], surface[v0:v1, u0:u1], t, 1 + int(i))
        idx, boxes = self._visible(self._ell_lo, self._ell_hi, rot, origin)
        for j, (u0, u1, v0, v1) in zip(idx, boxes, strict=True):
            t = ray_ellipsoid_t(dirs[v0:v1, u0:u1], ells.center[j] - origin, ells.radii_m[j])
            self._merge(depth[v0:v1, u0:u1], surface[v0:v1, u0:u1], t, 1 + len(cones) + int(j))
        return RayHits(depth, surface)

    @staticmethod
    def _merge(depth: np.ndarray, surface: np.ndarray, t: np.ndarray, surface_id: int) -> None:
        closer = t < depth
        np.copyto(depth, t, where=closer)
        surface[closer] = surface_id
