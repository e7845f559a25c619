"""The one box convention, and every conversion from or to it.

A :class:`Box3D` is centre ``(x, y, z)``, size ``(dx, dy, dz)`` along the box's own axes, and ``yaw``
(rad, counter-clockwise about +z), in a frame with z up (our camera frame: x forward, y left, z up;
or the world frame). ``dx`` lies along the box's heading. Nothing else in the code base converts boxes:
KITTI labels (rectified camera: x right, y down, z forward; ``h w l``, bottom centre, ``ry`` about +y)
go through :func:`to_kitti` and :func:`from_kitti`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.geometry.transforms import apply

# Our camera frame (x fwd, y left, z up) -> KITTI rectified camera (x right, y down, z fwd).
CAM_TO_KITTI = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class Box3D:
    """Oriented box: centre (m), size (m) and yaw (rad) about +z."""

    x: float
    y: float
    z: float
    dx: float
    dy: float
    dz: float
    yaw: float = 0.0

    def __post_init__(self) -> None:
        values = (self.x, self.y, self.z, self.dx, self.dy, self.dz, self.yaw)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"box values must be finite, got {values}")
        if min(self.dx, self.dy, self.dz) < 0:
            raise ValueError(f"box sizes must be >= 0, got {(self.dx, self.dy, self.dz)}")

    @property
    def center(self) -> npt.NDArray[np.float64]:
        return np.array([self.x, self.y, self.z])

    @property
    def size(self) -> npt.NDArray[np.float64]:
        return np.array([self.dx, self.dy, self.dz])

    def as_array(self) -> npt.NDArray[np.float64]:
        """``[x, y, z, dx, dy, dz, yaw]``."""
        return np.array([self.x, self.y, self.z, self.dx, self.dy, self.dz, self.yaw])

    @classmethod
    def from_array(cls, values: npt.ArrayLike) -> Box3D:
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        if v.shape != (7,):
            raise ValueError(f"a box needs 7 values (x y z dx dy dz yaw), got {v.shape[0]}")
        return cls(*(float(a) for a in v))

    def corners(self) -> npt.NDArray[np.float64]:
        """The 8 corners, shape (8, 3): bottom face first (counter-clockwise from +x +y), then top."""
        hx, hy, hz = self.dx / 2, self.dy / 2, self.dz / 2
        local = np.array(
            [[hx, hy, -hz], [-hx, hy, -hz], [-hx, -hy, -hz], [hx, -hy, -hz],
             [hx, hy, hz], [-hx, hy, hz], [-hx, -hy, hz], [hx, -hy, hz]]
        )  # fmt: skip
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return local @ rot.T + self.center

    def contains(self, points: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Mask of (N, 3) points inside the box (boundary included); NaN points are outside."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        d = pts - self.center
        local_x = c * d[:, 0] + s * d[:, 1]
        local_y = -s * d[:, 0] + c * d[:, 1]
        with np.errstate(invalid="ignore"):
            return (
                (np.abs(local_x) <= self.dx / 2)
                & (np.abs(local_y) <= self.dy / 2)
                & (np.abs(d[:, 2]) <= self.dz / 2)
            )

    def transformed(self, transform: npt.ArrayLike) -> Box3D:
        """The box in another z-up frame (``transform`` maps this frame's points into it).

        Only rotations about z keep a box a box; a tilted transform raises ``ValueError``.
        """
        t = np.asarray(transform, dtype=np.float64)
        if not np.allclose(t[2, :3], [0.0, 0.0, 1.0], atol=1e-6):
            raise ValueError("transform tilts the z axis; the box would not stay upright")
        centre = apply(t, self.center[None])[0]
        yaw = self.yaw + math.atan2(t[1, 0], t[0, 0])
        x, y, z = (float(v) for v in centre)
        return Box3D(x, y, z, self.dx, self.dy, self.dz, _wrap(yaw))


def _wrap(angle: float) -> float:
    """Angle in [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def footprint_overlap(a: Box3D, b: Box3D) -> float:
    """Overlap of two upright boxes' x-y footprints, relative to the smaller footprint (0..1).

    The yaw is ignored (both footprints taken axis-aligned); 0 when either footprint is empty.
    """
    ax0, ax1, ay0, ay1 = a.x - a.dx / 2, a.x + a.dx / 2, a.y - a.dy / 2, a.y + a.dy / 2
    bx0, bx1, by0, by1 = b.x - b.dx / 2, b.x + b.dx / 2, b.y - b.dy / 2, b.y + b.dy / 2
    w = max(0.0, min(ax1, bx1) - max(ax0, bx0))
    h = max(0.0, min(ay1, by1) - max(ay0, by0))
    smaller = min(a.dx * a.dy, b.dx * b.dy)
    return (w * h) / smaller if smaller > 0 else 0.0


def axis_aligned_from_points(points: npt.ArrayLike) -> Box3D:
    """The tightest axis-aligned box (yaw 0) around (N, 3) points; NaN rows are ignored."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        raise ValueError("cannot fit a box to zero finite points")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, size = (lo + hi) / 2, hi - lo
    (x, y, z), (dx, dy, dz) = (float(v) for v in centre), (float(v) for v in size)
    return Box3D(x, y, z, dx, dy, dz, 0.0)


@dataclass(frozen=True)
class KittiBox:
    """A KITTI ``label_2`` box: ``h w l`` (m), bottom centre ``x y z`` in rectified camera
    coordinates (x right, y down, z forward), and ``ry`` (rad) about +y."""

    h: float
    w: float
    l: float  # noqa: E741  (KITTI's name)
    x: float
    y: float
    z: float
    ry: float

    @property
    def alpha(self) -> float:
        """Observation angle: ``ry - atan2(x, z)``, wrapped to [-pi, pi)."""
        return _wrap(self.ry - math.atan2(self.x, self.z))


def to_kitti(box: Box3D) -> KittiBox:
    """Convert a box in our camera frame into a KITTI box in the rectified camera frame.

    Heading ``(cos yaw, sin yaw, 0)`` (ours) is ``(-sin yaw, 0, cos yaw)`` in KITTI axes, and KITTI's
    heading for ``ry`` is ``(cos ry, 0, -sin ry)``, so ``ry = -yaw - pi/2``; ``l = dx``, ``w = dy``,
    ``h = dz``; the bottom centre is at our ``z - dz/2``.
    """
    bottom = CAM_TO_KITTI @ np.array([box.x, box.y, box.z - box.dz / 2])
    return KittiBox(
        h=box.dz, w=box.dy, l=box.dx,
        x=float(bottom[0]), y=float(bottom[1]), z=float(bottom[2]),
        ry=_wrap(-box.yaw - math.pi / 2),
    )  # fmt: skip


def to_kitti_upright(box: Box3D) -> KittiBox:
    """KITTI box of an upright box that has no heading (a tree trunk): ``ry = 0``.

    An axis-aligned box (yaw 0) is the same box as one with yaw ``-pi/2`` and ``dx``, ``dy``
    swapped, whose :func:`to_kitti` has ``ry = 0``: ``l = dy`` (along KITTI x, our -y),
    ``w = dx`` (along KITTI z, our x), ``h = dz``. ``ValueError`` unless ``box.yaw == 0``.
    """
    if box.yaw != 0.0:
        raise ValueError(f"an upright box without heading has yaw 0, got {box.yaw!r}")
    turned = Box3D(box.x, box.y, box.z, box.dy, box.dx, box.dz, -math.pi / 2)
    return to_kitti(turned)


def from_kitti(kitti: KittiBox) -> Box3D:
    """Inverse of :func:`to_kitti`."""
    bottom = CAM_TO_KITTI.T @ np.array([kitti.x, kitti.y, kitti.z])
    return Box3D(
        float(bottom[0]), float(bottom[1]), float(bottom[2]) + kitti.h / 2,
        kitti.l, kitti.w, kitti.h, _wrap(-kitti.ry - math.pi / 2),
    )  # fmt: skip


def kitti_corners(kitti: KittiBox) -> npt.NDArray[np.float64]:
    """The 8 corners of a KITTI box in rectified camera coordinates, shape (8, 3)."""
    return from_kitti(kitti).corners() @ CAM_TO_KITTI.T


def project_box_2d(
    corners_rect: npt.ArrayLike, p2: npt.ArrayLike, image_wh: tuple[int, int] | None = None
) -> tuple[float, float, float, float] | None:
    """2-D box ``(x1, y1, x2, y2)`` of corners projected with the 3 x 4 matrix ``p2``.

    Returns None when every corner is behind the camera (z <= 0.1 m). Clipped to the image
    when ``image_wh = (width, height)`` is given.
    """
    c = np.asarray(corners_rect, dtype=np.float64)
    front = c[c[:, 2] > 0.1]
    if len(front) == 0:
        return None
    hom = np.hstack([front, np.ones((len(front), 1))]) @ np.asarray(p2, dtype=np.float64).T
    uv = hom[:, :2] / hom[:, 2:3]
    x1, y1 = uv.min(axis=0)
    x2, y2 = uv.max(axis=0)
    if image_wh is not None:
        w, h = image_wh
        x1, x2 = float(np.clip(x1, 0, w - 1)), float(np.clip(x2, 0, w - 1))
        y1, y2 = float(np.clip(y1, 0, h - 1)), float(np.clip(y2, 0, h - 1))
    return float(x1), float(y1), float(x2), float(y2)
