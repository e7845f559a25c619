"""TSDF fusion of organized stereo frames: depth noise averaged along the viewing rays.

Stereo depth noise lies along the viewing ray and grows with the square of the range, so a cloud
that merely averages the points falling into each voxel stays as thick as the noise (a trunk seen
from 3 m at 720p is a +-10 cm blur). A truncated signed distance function (Curless & Levoy 1996;
the ZED SDK's spatial mapping, which the paper used, works the same way) averages the *signed
distance to the measured surface along each ray* over every frame, so the zero crossing -- the
fused surface -- has the noise of the average of all the frames that saw it.

Per frame (in the executor's workers):

1. The pinhole intrinsics are recovered from the organized cloud itself (every finite pixel
   ``(u, v)`` satisfies ``u = cx - fx y / x`` and ``v = cy - fy z / x``; a least-squares fit that
   must reproduce the pixel grid to 0.05 px), so any organized source works without a calibration.
2. Flying pixels are dropped: a pixel with a neighbour (within its ``edge_window_px`` square) that
   is nearer by more than ``edge_jump`` of its own inverse depth (``max(1/z) - 1/z > edge_jump /
   z``, no depth counting as ``1/z = 0``) lies behind a depth edge, where block matching mixes
   foreground and background into depths in between (the smear trailing behind every trunk's
   silhouette). The foreground side of the edge is kept, so trunks keep their full width.
3. Pixels outside the horizontal range limits are dropped; the rest are put into range bands of
   ``band_m`` (horizontal range).

The frames are then integrated in frame order into an Open3D ``VoxelBlockGrid`` (``tsdf``,
``weight`` and optionally ``color``), each range band with its own truncation: the expected depth
noise at the band's far edge, ``sigma_z(r) = stereo_noise_px r^2 / (fx stereo_baseline_m)``, times
``truncation_sigmas``, clipped to ``[truncation_m, max_truncation_m]``. A truncation well above the
noise keeps the average linear (a noisier ray is not cut off); and since Open3D stores the distance
divided by the truncation, a near (precise) view also weighs more than a far one.

The surface is extracted here, in NumPy, deterministically and with its support: the voxels with a
weight of at least ``min_observations`` (frames) and within two voxels of the surface are read
block by block; every cube of eight such voxels whose values change sign is cut by a grid of
``supersample`` x ``supersample`` lines per axis, and each line whose trilinearly interpolated
value changes sign gives one point at its zero crossing (a denser and smoother sampling than the
voxel edges alone) -- only the lines along the axis most across the surface (the largest
difference between opposite faces of the cube), so that each surface point is sampled once. A
point's ``observations`` are the smallest weight of its cube.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from pipeline.types import FloatArray, ProgressCallback

__all__ = ["PreparedFrame", "TsdfSettings", "extract_surface", "integrate", "prepare_frame",
           "recover_pinhole"]  # fmt: skip

# Our camera frame (x forward, y left, z up) -> optical (x right, y down, z forward).
CAMERA_TO_OPTICAL = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0],
                              [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])  # fmt: skip
_PINHOLE_TOLERANCE_PX = 0.05
_PINHOLE_SAMPLES = 4000
_MIN_PIXELS = 10
_BLOCK_RESOLUTION = 8
_SHELL_VOXELS = 2.0  # voxels farther than this from the surface (|sdf|) cannot hold a crossing
_BLOCKS_PER_CHUNK = 20_000
_CUBES_PER_CHUNK = 1_000_000


@dataclass(frozen=True)
class TsdfSettings:
    """The parts of :class:`~pipeline.mapping.fusion.FusionConfig` the TSDF needs."""

    voxel_m: float
    truncation_m: float
    max_truncation_m: float
    truncation_sigmas: float
    stereo_noise_px: float
    stereo_baseline_m: float
    band_m: float
    min_range_m: float
    max_range_m: float
    min_observations: int
    edge_jump: float | None
    edge_window_px: int
    supersample: int

    def truncation(self, band: int, fx_px: float) -> float:
        """Truncation of range band ``band`` (module docstring), metres."""
        far = min(self.min_range_m + (band + 1) * self.band_m, self.max_range_m)
        sigma = self.stereo_noise_px * far**2 / (fx_px * self.stereo_baseline_m)
        return float(np.clip(self.truncation_sigmas * sigma, self.truncation_m,
                             self.max_truncation_m))  # fmt: skip


@dataclass(frozen=True, eq=False)
class PreparedFrame:
    """A frame ready to integrate: depth (H, W) float32 (0 = none), range band per pixel (uint8),
    colours and intrinsics (``fx, fy, cx, cy``; None when no pixel is valid)."""

    depth: npt.NDArray[np.float32]
    band: npt.NDArray[np.uint8]
    colors: npt.NDArray[np.uint8] | None
    intrinsics: tuple[float, float, float, float] | None


def recover_pinhole(points: npt.NDArray[np.float32]) -> tuple[float, float, float, float] | None:
    """``(fx, fy, cx, cy)`` of an organized (H, W, 3) cloud; None with fewer than 10 pixels.

    Raises ``ValueError`` when the pixels do not follow one pinhole camera.
    """
    x = points[..., 0]
    valid = np.isfinite(points).all(axis=-1) & (x > 0)
    v_idx, u_idx = np.nonzero(valid)
    if len(u_idx) < _MIN_PIXELS:
        return None
    step = max(1, len(u_idx) // _PINHOLE_SAMPLES)
    v_idx, u_idx = v_idx[::step], u_idx[::step]
    p = points[v_idx, u_idx].astype(np.float64)
    out = []
    for pix, ratio in ((u_idx, p[:, 1] / p[:, 0]), (v_idx, p[:, 2] / p[:, 0])):
        design = np.column_stack([np.ones(len(ratio)), -ratio])
        (c, f), *_ = np.linalg.lstsq(design, pix.astype(np.float64), rcond=None)
        if not (f > 0 and np.max(np.abs(design @ [c, f] - pix)) <= _PINHOLE_TOLERANCE_PX):
            raise ValueError("organized points do not follow a pinhole camera (x forward)")
        out.append((float(f), float(c)))
    (fx, cx), (fy, cy) = out
    return fx, fy, cx, cy


def edge_mask(depth: npt.NDArray[np.float32], jump: float, window_px: int) -> npt.NDArray[np.bool_]:
    """Pixels behind a depth edge (module docstring, step 2); NaN depth counts as infinitely far."""
    inv = np.zeros(depth.shape, dtype=np.float32)
    np.divide(1.0, depth, out=inv, where=np.isfinite(depth) & (depth > 0))
    kernel = np.ones((window_px, window_px), dtype=np.uint8)
    nearer = cv2.dilate(inv, kernel) - inv
    return np.asarray(nearer > np.float32(jump) * inv)


def prepare_frame(
    frame: tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8] | None], settings: TsdfSettings
) -> PreparedFrame:
    """Depth image of one organized frame (module docstring, steps 1-3)."""
    points, colors = frame
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 3 or pts.shape[-1] != 3:
        raise ValueError(f"TSDF fusion needs organized (H, W, 3) frames, got {pts.shape}")
    intrinsics = recover_pinhole(pts)
    depth = pts[..., 0]
    keep = np.isfinite(pts).all(axis=-1) & (depth > 0)
    horizontal = np.hypot(pts[..., 0], pts[..., 1])
    keep &= (horizontal >= settings.min_range_m) & (horizontal <= settings.max_range_m)
    if settings.edge_jump is not None:
        keep &= ~edge_mask(depth, settings.edge_jump, settings.edge_window_px)
    out = np.where(keep, depth, np.float32(0.0)).astype(np.float32)
    band = np.floor((horizontal - settings.min_range_m) / settings.band_m)
    band = np.where(keep, np.clip(band, 0, 254), 255).astype(np.uint8)
    cols = None if colors is None else np.ascontiguousarray(np.asarray(colors, dtype=np.uint8))
    return PreparedFrame(out, band, cols, intrinsics if np.any(keep) else None)


class Integrator:
    """An Open3D voxel block grid that integrates :class:`PreparedFrame` s in order."""

    def __init__(self, settings: TsdfSettings, with_colors: bool) -> None:
        import open3d as o3d  # imported here: it costs ~250 MB in every process that loads it
        import open3d.core as o3c

        self._o3d, self._o3c = o3d, o3c
        self.settings = settings
        self.with_colors = with_colors
        names, dtypes = ["tsdf", "weight"], [o3c.float32, o3c.float32]
        channels: list[Any] = [1, 1]
        if with_colors:
            names.append("color")
            dtypes.append(o3c.float32)
            channels.append(3)
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=tuple(names), attr_dtypes=tuple(dtypes), attr_channels=tuple(channels),
            voxel_size=settings.voxel_m, block_resolution=_BLOCK_RESOLUTION, block_count=10_000,
            device=o3c.Device("CPU:0"),
        )  # fmt: skip

    def add(self, frame: PreparedFrame, pose_world_camera: FloatArray) -> bool:
        """Integrate one frame, band by band; False when it had no valid depth."""
        if frame.intrinsics is None:
            return False
        if self.with_colors and frame.colors is None:
            raise ValueError("every frame needs colours once the first one has them")
        o3d, o3c = self._o3d, self._o3c
        fx, fy, cx, cy = frame.intrinsics
        k = o3c.Tensor(np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), o3c.float64)
        extrinsic = o3c.Tensor(CAMERA_TO_OPTICAL @ np.linalg.inv(pose_world_camera), o3c.float64)
        color = None
        if self.with_colors and frame.colors is not None:
            color = o3d.t.geometry.Image(o3c.Tensor(frame.colors.astype(np.float32) / 255.0))
        for band in np.unique(frame.band[frame.band < 255]):
            trunc = self.settings.truncation(int(band), fx)
            depth_max = float(frame.depth.max()) + trunc
            band_depth = np.where(frame.band == band, frame.depth, np.float32(0.0))
            depth = o3d.t.geometry.Image(o3c.Tensor(band_depth))
            mult = trunc / self.settings.voxel_m
            coords = self._blocks(band_depth, k, extrinsic, trunc, depth_max)
            if coords.shape[0] == 0:  # no depth in this band: Open3D refuses to touch no block
                continue
            if color is not None:
                self.grid.integrate(coords, depth, color, k, k, extrinsic, 1.0, depth_max, mult)
            else:
                self.grid.integrate(coords, depth, k, extrinsic, 1.0, depth_max, mult)
        return True

    def _blocks(
        self,
        depth: npt.NDArray[np.float32],
        k: Any,
        extrinsic: Any,
        trunc: float,
        depth_max: float,
    ) -> Any:
        """The blocks within ``trunc`` of the depth image's surface (module docstring).

        Open3D's ``compute_unique_block_coordinates`` samples each ray at a few depths only, and
        for a truncation beyond some 1.5 blocks it skips blocks -- the very block of the surface
        among them (Open3D 0.19: a flat depth of 2 m, 2 cm voxels of 8-voxel blocks and a 0.3 m
        truncation touch the blocks at 1.6-1.92 m and 2.08-2.4 m, not 1.92-2.08 m), whose voxels
        that frame then never updates. So the band ``[d - trunc, d + trunc]`` is covered by
        calls of half a block each, on the depth image shifted in steps of one block.
        """
        o3d, o3c = self._o3d, self._o3c
        half_m = 0.5 * _BLOCK_RESOLUTION * self.settings.voxel_m
        calls = max(1, math.ceil(trunc / half_m))
        valid = depth > 0
        parts = []
        for step in range(calls):
            shift = -trunc + half_m * (2 * step + 1)
            shifted = np.where(valid, depth + np.float32(shift), np.float32(0.0))
            shifted = np.where(shifted > 0, shifted, np.float32(0.0)).astype(np.float32)
            if not shifted.any():  # Open3D aborts on an image that touches no block
                continue
            image = o3d.t.geometry.Image(o3c.Tensor(shifted))
            mult = half_m / self.settings.voxel_m
            try:
                coords = self.grid.compute_unique_block_coordinates(
                    image, k, extrinsic, 1.0, depth_max + trunc, mult
                )
            except RuntimeError as exc:
                # Open3D samples the image with a stride: a few scattered pixels (a small or
                # sparse frame) can touch no block there. Their back-projected points do.
                if "No block is touched" not in str(exc):
                    raise
                coords = self._blocks_of_pixels(shifted, k, extrinsic, depth_max + trunc, mult)
                if coords is None:
                    continue
            parts.append(coords.numpy())
        if not parts:
            return o3c.Tensor(np.zeros((0, 3), dtype=np.int32))
        unique = np.unique(np.concatenate(parts).reshape(-1, 3), axis=0)
        return o3c.Tensor(np.ascontiguousarray(unique, dtype=np.int32))

    def _blocks_of_pixels(
        self, depth: npt.NDArray[np.float32], k: Any, extrinsic: Any, depth_max: float, mult: float
    ) -> Any:
        """Blocks of every pixel with depth in ``(0, depth_max]``, back-projected; None if none."""
        o3d, o3c = self._o3d, self._o3c
        v, u = np.nonzero((depth > 0) & (depth <= depth_max))
        if u.size == 0:
            return None
        z = depth[v, u].astype(np.float64)
        kk = k.numpy()
        optical = np.stack(
            [(u - kk[0, 2]) * z / kk[0, 0], (v - kk[1, 2]) * z / kk[1, 1], z, np.ones_like(z)]
        )
        world = (np.linalg.inv(extrinsic.numpy()) @ optical)[:3].T.astype(np.float32)
        cloud = o3d.t.geometry.PointCloud(o3c.Tensor(np.ascontiguousarray(world)))
        return self.grid.compute_unique_block_coordinates(cloud, mult)

    def voxels(
        self, min_weight: float
    ) -> tuple[npt.NDArray[np.int64], FloatArray, FloatArray, FloatArray | None]:
        """The voxels near the surface: weight >= ``min_weight`` and |tsdf| within the shell.

        Integer voxel indices (M, 3), tsdf (M,), weight (M,) and colour (M, 3); read block by
        block, so that memory follows the surface, not the truncation band.
        """
        res = _BLOCK_RESOLUTION
        hashmap = self.grid.hashmap()
        active = hashmap.active_buf_indices().numpy()
        keys = hashmap.key_tensor().numpy()
        tsdf_all = self.grid.attribute("tsdf").numpy().reshape(-1, res, res, res)
        weight_all = self.grid.attribute("weight").numpy().reshape(-1, res, res, res)
        color_all = None
        if self.with_colors:
            color_all = self.grid.attribute("color").numpy().reshape(-1, res, res, res, 3)
        shell = min(0.99, _SHELL_VOXELS * self.settings.voxel_m / self.settings.truncation_m)
        parts: list[tuple[npt.NDArray[np.int64], FloatArray, FloatArray, FloatArray | None]] = []
        for start in range(0, len(active), _BLOCKS_PER_CHUNK):
            bufs = np.sort(active[start : start + _BLOCKS_PER_CHUNK])
            tsdf, weight = tsdf_all[bufs], weight_all[bufs]
            b, z, y, x = np.nonzero((weight >= min_weight) & (np.abs(tsdf) <= shell))
            ijk = keys[bufs[b]].astype(np.int64) * res + np.column_stack([x, y, z])
            color = None if color_all is None else color_all[bufs][b, z, y, x].astype(np.float64)
            parts.append((ijk, tsdf[b, z, y, x].astype(np.float64),
                          weight[b, z, y, x].astype(np.float64), color))  # fmt: skip
        if not parts:
            return np.zeros((0, 3), np.int64), np.zeros(0), np.zeros(0), None
        colors = None if color_all is None else np.concatenate([p[3] for p in parts])
        return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                np.concatenate([p[2] for p in parts]), colors)  # fmt: skip


_CORNERS = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], dtype=np.int64)


def _face(values: FloatArray, axis: int, side: int, u: float, v: float) -> FloatArray:
    """Bilinear value on the face ``axis = side`` of each cube at the face coordinates (u, v)
    of the two other axes (in increasing axis order); ``values`` is (M, 8) by corner bits."""
    a, b = (ax for ax in range(3) if ax != axis)
    out = np.zeros(values.shape[:1] + values.shape[2:], dtype=np.float64)
    for corner in range(8):
        bits = _CORNERS[corner]
        if bits[axis] != side:
            continue
        w = (u if bits[a] else 1.0 - u) * (v if bits[b] else 1.0 - v)
        out += w * values[:, corner]
    return out


def extract_surface(
    ijk: npt.NDArray[np.int64],
    tsdf: FloatArray,
    weight: FloatArray,
    color: FloatArray | None,
    voxel_m: float,
    supersample: int = 2,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8] | None, npt.NDArray[np.int32]]:
    """Zero crossings of the supersampled cubes (module docstring); deterministic order."""
    empty = (np.zeros((0, 3), np.float32), None, np.zeros(0, np.int32))
    if len(ijk) == 0:
        return empty
    lo = ijk.min(axis=0)
    span = ijk.max(axis=0) - lo + 2
    strides = np.array([span[1] * span[2], span[2], 1], dtype=np.int64)
    keys = (ijk - lo) @ strides
    order = np.argsort(keys, kind="stable")
    keys, ijk = keys[order], ijk[order]
    tsdf32, weight32 = tsdf[order].astype(np.float32), weight[order].astype(np.float32)
    color = None if color is None else color[order].astype(np.float32)
    offsets = _CORNERS @ strides
    points, colors, counts = [], [], []
    for start in range(0, len(keys), _CUBES_PER_CHUNK):
        chunk = slice(start, min(start + _CUBES_PER_CHUNK, len(keys)))
        idx = np.empty((chunk.stop - chunk.start, 8), dtype=np.int64)
        present = np.ones(len(idx), dtype=bool)
        for c in range(8):
            target = keys[chunk] + offsets[c]
            pos = np.minimum(np.searchsorted(keys, target), len(keys) - 1)
            present &= keys[pos] == target
            idx[:, c] = pos
        vals = tsdf32[idx]
        keep = present & (vals.min(axis=1) < 0) & (vals.max(axis=1) >= 0)  # 0 counts as outside
        idx, vals = idx[keep], vals[keep].astype(np.float64)
        origin = ijk[chunk][keep].astype(np.float64)
        support = weight32[idx].min(axis=1)
        cols = None if color is None else color[idx].astype(np.float64)
        # The axis most across the surface: the largest mean difference between opposite faces.
        grad = np.stack([np.abs(vals[:, _CORNERS[:, a] == 1].sum(1) - vals[:, _CORNERS[:, a] == 0].sum(1))
                         for a in range(3)], axis=1)  # fmt: skip
        dominant = np.argmax(grad, axis=1)
        for axis in range(3):
            on = np.flatnonzero(dominant == axis)
            a, b = (ax for ax in range(3) if ax != axis)
            for u in (np.arange(supersample) + 0.5) / supersample:
                for v in (np.arange(supersample) + 0.5) / supersample:
                    v0 = _face(vals[on], axis, 0, u, v)
                    v1 = _face(vals[on], axis, 1, u, v)
                    hit = (v0 < 0) != (v1 < 0)
                    t = v0[hit] / (v0[hit] - v1[hit])
                    p = origin[on][hit]
                    p[:, axis] += t
                    p[:, a] += u
                    p[:, b] += v
                    points.append((p * voxel_m).astype(np.float32))
                    counts.append(support[on][hit])
                    if cols is not None:
                        c0 = _face(cols[on][hit], axis, 0, u, v)
                        c1 = _face(cols[on][hit], axis, 1, u, v)
                        colors.append(c0 + t[:, None] * (c1 - c0))
    if not points:
        return empty
    pts = np.concatenate(points)
    obs = np.rint(np.concatenate(counts)).astype(np.int32)
    out_cols = None
    if color is not None:
        out_cols = np.clip(np.rint(np.concatenate(colors) * 255.0), 0, 255).astype(np.uint8)
    return pts, out_cols, obs


def integrate(
    prepare: Callable[[int], PreparedFrame],
    poses: FloatArray,
    settings: TsdfSettings,
    run_map: Callable[[Callable[[int], PreparedFrame], Sequence[int]], list[PreparedFrame]],
    on_progress: ProgressCallback | None,
    chunk: int,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8] | None, npt.NDArray[np.int32], int]:
    """Prepare frames in chunks (``run_map``), integrate them in order, extract the surface."""
    n = len(poses)
    integrator: Integrator | None = None
    used = 0
    for start in range(0, n, chunk):
        frames = run_map(prepare, list(range(start, min(start + chunk, n))))
        for offset, frame in enumerate(frames):
            if integrator is None:
                integrator = Integrator(settings, with_colors=frame.colors is not None)
            used += integrator.add(frame, poses[start + offset])
            if on_progress is not None:
                on_progress(start + offset + 1, n)
    if integrator is None:  # pragma: no cover  (n >= 1)
        raise ValueError("no frames")
    min_weight = max(1.0, float(settings.min_observations))
    ijk, tsdf, weight, color = integrator.voxels(min_weight)
    points, colors, obs = extract_surface(
        ijk, tsdf, weight, color, settings.voxel_m, settings.supersample
    )
    return points, colors, obs, used
