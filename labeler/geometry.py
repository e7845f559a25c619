"""Pure geometry of the review view: re-centred view coordinates, level of detail, box edges, picking.

The browser gets positions relative to :attr:`ViewFrame.origin` (the map's centre rounded to whole
metres, float64), so that large world coordinates (UTM, a long walk) keep their precision in the
client's float32/float16 buffers; every edit converts back with :meth:`ViewFrame.to_world` in float64.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.geometry.boxes import Box3D
from pipeline.types import FloatArray

PICK_SLACK_M = 0.25

# Edges of Box3D.corners(): bottom ring, top ring, verticals.
BOX_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]]
)


@dataclass(frozen=True)
class ViewFrame:
    """World <-> view coordinates: ``view = world - origin`` (float64, a pure translation)."""

    origin: tuple[float, float, float]

    @classmethod
    def around(cls, points: npt.ArrayLike) -> ViewFrame:
        """The frame centred on the bounding box of (N, 3) world points (whole metres; 0 if none)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        finite = pts[np.all(np.isfinite(pts), axis=1)]
        if len(finite) == 0:
            return cls((0.0, 0.0, 0.0))
        centre = np.round((finite.min(axis=0) + finite.max(axis=0)) / 2.0)
        return cls((float(centre[0]), float(centre[1]), float(centre[2])))

    @property
    def offset(self) -> FloatArray:
        return np.asarray(self.origin, dtype=np.float64)

    def to_view(self, world: npt.ArrayLike) -> FloatArray:
        return np.asarray(world, dtype=np.float64) - self.offset

    def to_world(self, view: npt.ArrayLike) -> FloatArray:
        return np.asarray(view, dtype=np.float64) + self.offset

    def box_to_view(self, box: Box3D) -> Box3D:
        x, y, z = self.to_view(box.center)
        return Box3D(float(x), float(y), float(z), box.dx, box.dy, box.dz, box.yaw)

    def box_to_world(self, box: Box3D) -> Box3D:
        x, y, z = self.to_world(box.center)
        return Box3D(float(x), float(y), float(z), box.dx, box.dy, box.dz, box.yaw)


MORTON_BITS = 21  # per axis: 3 x 21 bits fit an unsigned 64-bit code


def voxel_downsample(
    points: npt.NDArray[np.floating], budget: int, *, start_voxel_m: float = 0.01
) -> npt.NDArray[np.int64]:
    """Indices (sorted) of at most ``budget`` points: one per voxel, evenly thinned. Deterministic.

    One sort does it: the points are ordered by the Morton code of their ``start_voxel_m`` cell, so
    the cells of every coarser power-of-two grid are runs of that order. The finest grid whose
    cells exceed the budget keeps one point per cell, then every k-th cell along the Morton curve
    (which is local in space), so the result is close to the budget with an even density.
    """
    if budget < 1:
        raise ValueError(f"point budget must be >= 1, got {budget}")
    n = len(points)
    if n <= budget:
        return np.arange(n, dtype=np.int64)
    pts = np.asarray(points, dtype=np.float64)
    lo = pts.min(axis=0)
    extent = float(np.max(pts.max(axis=0) - lo))
    voxel = max(start_voxel_m, extent / (2**MORTON_BITS - 1))
    cells = np.minimum(np.floor((pts - lo) / voxel), 2**MORTON_BITS - 1).astype(np.uint64)
    codes = _spread(cells[:, 0]) | (_spread(cells[:, 1]) << 1) | (_spread(cells[:, 2]) << 2)
    order = np.argsort(codes, kind="stable")
    ordered = codes[order]
    finer = None
    for level in range(MORTON_BITS + 1):
        prefix = ordered >> np.uint64(3 * level)
        starts = np.flatnonzero(np.concatenate([[True], prefix[1:] != prefix[:-1]]))
        if len(starts) <= budget:
            break
        finer = starts
    if finer is None:  # the finest cells fit already
        return np.sort(order[starts]).astype(np.int64)
    stride = math.ceil(len(finer) / budget)
    return np.sort(order[finer[::stride]]).astype(np.int64)


def _spread(v: npt.NDArray[np.uint64]) -> npt.NDArray[np.uint64]:
    """The 21 low bits of each value, spread to every third bit (for Morton codes)."""
    x = v & np.uint64(0x1FFFFF)
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):  # fmt: skip
        x = (x | (x << np.uint64(shift))) & np.uint64(mask)
    return x


def box_segments(boxes: npt.NDArray[np.float64]) -> npt.NDArray[np.float32]:
    """The 12 edges of each ``[x y z dx dy dz yaw]`` row, as (12 K, 2, 3) float32 segments."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    if len(boxes) == 0:
        return np.zeros((0, 2, 3), dtype=np.float32)
    half = boxes[:, 3:6] / 2.0
    signs = np.array(
        [
            [1, 1, -1],
            [-1, 1, -1],
            [-1, -1, -1],
            [1, -1, -1],
            [1, 1, 1],
            [-1, 1, 1],
            [-1, -1, 1],
            [1, -1, 1],
        ],
        dtype=np.float64,
    )  # the order of Box3D.corners()
    local = signs[None, :, :] * half[:, None, :]  # (K, 8, 3)
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    x = c[:, None] * local[..., 0] - s[:, None] * local[..., 1]
    y = s[:, None] * local[..., 0] + c[:, None] * local[..., 1]
    corners = np.stack([x, y, local[..., 2]], axis=-1) + boxes[:, None, 0:3]
    return corners[:, BOX_EDGES, :].reshape(-1, 2, 3).astype(np.float32)


def pick_box(
    boxes: npt.NDArray[np.float64], origin: npt.ArrayLike, direction: npt.ArrayLike
) -> int | None:
    """Row of the first box (``[x y z dx dy dz yaw]``, view frame) the ray hits; None if none.

    A ray that misses every box picks the box whose centre is nearest the ray (in front of it) when
    that is within half its diagonal plus :data:`PICK_SLACK_M`, so clicks near a box's thin edges or
    a small cluster still select it.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    if len(boxes) == 0:
        return None
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    norm = np.linalg.norm(d)
    if not np.isfinite(norm) or norm == 0:
        return None
    d = d / norm
    rel = o[None, :] - boxes[:, 0:3]
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    # Into each box's own axes (rotate by -yaw).
    o_local = np.stack(
        [c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], 1
    )
    d_local = np.stack([c * d[0] + s * d[1], -s * d[0] + c * d[1], np.full_like(c, d[2])], 1)
    half = boxes[:, 3:6] / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d_local
        t1 = (-half - o_local) * inv
        t2 = (half - o_local) * inv
    t1 = np.where(np.isnan(t1), -np.inf, t1)
    t2 = np.where(np.isnan(t2), np.inf, t2)
    t_near = np.max(np.minimum(t1, t2), axis=1)
    t_far = np.min(np.maximum(t1, t2), axis=1)
    hit = (t_near <= t_far) & (t_far >= 0)
    if np.any(hit):
        entry = np.where(hit, np.maximum(t_near, 0.0), np.inf)
        return int(np.argmin(entry))
    along = np.einsum("ij,j->i", boxes[:, 0:3] - o[None, :], d)
    closest = o[None, :] + np.maximum(along, 0.0)[:, None] * d[None, :]
    distance = np.linalg.norm(boxes[:, 0:3] - closest, axis=1)
    reach = 0.5 * np.linalg.norm(boxes[:, 3:6], axis=1) + PICK_SLACK_M
    distance = np.where((along > 0) & (distance <= reach), distance, np.inf)
    best = int(np.lexsort((along, np.round(distance, 6)))[0])  # ties: the nearer along the ray
    return best if np.isfinite(distance[best]) else None


@dataclass(frozen=True)
class CameraView:
    """A client's camera (view frame): OpenCV convention (x right, y down, z forward)."""

    wxyz: tuple[float, float, float, float]
    position: tuple[float, float, float]
    fov_y: float
    aspect: float
    look_at: tuple[float, float, float] | None = None

    def project(self, points: npt.ArrayLike) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
        """Normalised image coordinates (0..1, (0, 0) top left) of (N, 3) points, and in-front mask."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        rot = quaternion_matrix(self.wxyz)
        cam = (pts - np.asarray(self.position, dtype=np.float64)) @ rot  # R^T (p - t)
        z = cam[:, 2]
        front = z > 1e-6
        tan = math.tan(self.fov_y / 2.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = cam[:, 0] / (z * 2.0 * tan * self.aspect) + 0.5
            v = cam[:, 1] / (z * 2.0 * tan) + 0.5
        return np.stack([u, v], axis=1), front

    def in_rectangle(
        self, points: npt.ArrayLike, lo: tuple[float, float], hi: tuple[float, float]
    ) -> npt.NDArray[np.bool_]:
        """Mask of the points (in front of the camera) whose projection falls in the rectangle."""
        uv, front = self.project(points)
        (u0, v0), (u1, v1) = lo, hi
        u0, u1 = min(u0, u1), max(u0, u1)
        v0, v1 = min(v0, v1), max(v0, v1)
        return front & (uv[:, 0] >= u0) & (uv[:, 0] <= u1) & (uv[:, 1] >= v0) & (uv[:, 1] <= v1)


def quaternion_matrix(wxyz: tuple[float, float, float, float]) -> FloatArray:
    """Rotation matrix of a unit quaternion ``(w, x, y, z)``."""
    w, x, y, z = (float(v) for v in wxyz)
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
