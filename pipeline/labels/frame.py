"""Per-frame box labels from the clustered global map (paper section III-A, label generation).

This module labels one frame; :mod:`pipeline.labels.sequence` labels a sequence frame-parallel and
:mod:`pipeline.labels.arrays` stores labels as one array.

For every frame ``k`` and every tree cluster ``Z_i`` (world frame) the cluster is moved into the
camera frame with ``T_camera_world = invert(T_world_camera_k)``, an axis-aligned box (yaw 0, axes
of the camera frame: x forward, y left, z up) is fitted around it, and the box is kept only if the
frame's own stereo points fall inside it. The paper's code had this visibility check commented
out; here it is on (``min_points_inside=1``): a tree out of view or fully occluded gets no label.
Boxes whose centre is farther than ``max_range_m`` in the camera's horizontal (x-y) plane, or that
lie entirely behind the camera, are dropped too.

Boxes stand on the ground. Given the tree's foot (``feet``: the world point of the trunk's centre
at the ground height of the clustering run's ground model, the ``base_z_m`` of its cluster), the
box's bottom is the foot's height in the camera frame, not the cluster's lowest point (ground
removal cuts the trunk base off the map's clusters), and its top is the highest of the frame's own
points inside the column from ``ground_clearance_m`` above the foot to the top of the cluster:
the top of the tree as that frame sees it. Those points are the ones the visibility check counts
(points just above the ground are the ground's, not the tree's). Without a foot the box is the
cluster's own box, counted whole.

The axis-aligned box of a rigidly transformed point set is the box of its transformed convex-hull
vertices (a linear function takes its extremes at vertices), so :func:`prepare_clusters` reduces
each cluster to its hull once and the per-frame work is tiny.

Points are counted inside boxes by :class:`pipeline.box_counts.PointCounter`: pixel windows for
organized frames with known intrinsics, x-slices of the sorted frame otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import ConvexHull, QhullError

from pipeline.box_counts import PointCounter, pinhole
from pipeline.geometry.boxes import Box3D, axis_aligned_from_points
from pipeline.geometry.transforms import apply, check_transform, invert

__all__ = [
    "FrameLabel",
    "LabelConfig",
    "check_feet",
    "cluster_boxes",
    "frame_labels",
    "is_int",
    "prepare_clusters",
]

FloatArray = npt.NDArray[np.float64]

_MIN_HULL_POINTS = 5  # below this a hull saves nothing (and Qhull needs 4 non-coplanar points)


def is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


@dataclass(frozen=True)
class LabelConfig:
    """Which fitted boxes become labels.

    Parameters
    ----------
    max_range_m : float, default=15.0
        Largest distance (m) from the camera to the box centre, measured in the camera's
        horizontal plane (``hypot(x, y)`` in the camera frame); farther boxes are dropped. The
        paper trains on stereo points up to 15 m. ``math.inf`` keeps every range.
    min_points_inside : int, default=1
        Least number of the frame's own points inside the box for it to count as visible
        (paper: at least one). 0 disables the visibility check.
    ground_clearance_m : float, default=0.2
        Boxes standing on a foot (module notes): frame points less than this (m) above the foot
        are left out of the count and of the top, >= 0.
    """

    max_range_m: float = 15.0
    min_points_inside: int = 1
    ground_clearance_m: float = 0.2

    def __post_init__(self) -> None:
        if not (isinstance(self.max_range_m, int | float) and self.max_range_m > 0):  # NaN too
            raise ValueError(f"max_range_m must be > 0 (inf allowed), got {self.max_range_m!r}")
        if not is_int(self.min_points_inside) or self.min_points_inside < 0:
            raise ValueError(
                f"min_points_inside must be an integer >= 0, got {self.min_points_inside!r}"
            )
        clearance = self.ground_clearance_m
        if not (isinstance(clearance, int | float) and math.isfinite(clearance) and clearance >= 0):
            raise ValueError(f"ground_clearance_m must be finite and >= 0, got {clearance!r}")


@dataclass(frozen=True)
class FrameLabel:
    """One tree's box in one frame.

    Parameters
    ----------
    cluster_id : int
        Id of the tree's cluster in the global map.
    box : Box3D
        Axis-aligned box (yaw 0) in the camera frame (x forward, y left, z up; m).
    points_inside : int
        Number of the frame's own stereo points inside ``box`` (boundary included), >= 0.
    """

    cluster_id: int
    box: Box3D
    points_inside: int

    def __post_init__(self) -> None:
        if not is_int(self.cluster_id):
            raise ValueError(f"cluster_id must be an int, got {self.cluster_id!r}")
        if not isinstance(self.box, Box3D):
            raise ValueError(f"box must be a Box3D, got {type(self.box).__name__}")
        if not is_int(self.points_inside) or self.points_inside < 0:
            raise ValueError(f"points_inside must be an integer >= 0, got {self.points_inside!r}")
        object.__setattr__(self, "cluster_id", int(self.cluster_id))
        object.__setattr__(self, "points_inside", int(self.points_inside))


def _hull_vertices(points: FloatArray) -> FloatArray:
    """Convex-hull vertices of (n, 3) points; all points for small or degenerate (flat) sets."""
    if len(points) < _MIN_HULL_POINTS:
        return points.copy()
    try:
        hull = ConvexHull(points)
    except (QhullError, ValueError):
        return points.copy()
    return np.ascontiguousarray(points[np.sort(hull.vertices)])


def prepare_clusters(
    points: npt.ArrayLike, labels: npt.ArrayLike, cluster_ids: Sequence[int]
) -> dict[int, FloatArray]:
    """Reduce each cluster of the global map to its convex-hull vertices.

    Parameters
    ----------
    points : array-like of shape (N, 3)
        Map points (m) in the world frame; non-finite rows are ignored.
    labels : array-like of shape (N,), int
        Cluster id per point (e.g. a cluster set's ``labels``; -1 = noise).
    cluster_ids : sequence of int
        The clusters to keep (distinct); each must own at least one finite point.

    Returns
    -------
    dict of int to ndarray of shape (M_i, 3), float64
        Per cluster id (in the given order) the hull vertices, world frame; all its points when
        there are fewer than 5 or they are degenerate (coplanar, collinear). ``ValueError`` for
        wrong shapes, repeated ids or a cluster without finite points.
    """
    pts = np.asarray(points, dtype=np.float64)
    lab = np.asarray(labels)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    if lab.shape != (len(pts),) or not np.issubdtype(lab.dtype, np.integer):
        raise ValueError(
            f"labels must be integers of shape ({len(pts)},), got {lab.dtype} {lab.shape}"
        )
    if not all(is_int(c) for c in cluster_ids) or len(set(cluster_ids)) != len(cluster_ids):
        raise ValueError(f"cluster_ids must be distinct integers, got {list(cluster_ids)}")
    ids = [int(c) for c in cluster_ids]
    finite = np.all(np.isfinite(pts), axis=1)
    pts, lab = pts[finite], lab[finite]
    order = np.argsort(lab, kind="stable")
    sorted_labels = lab[order]
    out: dict[int, FloatArray] = {}
    for cid in ids:
        lo = int(np.searchsorted(sorted_labels, cid, side="left"))
        hi = int(np.searchsorted(sorted_labels, cid, side="right"))
        if hi <= lo:
            raise ValueError(f"cluster {cid} has no finite points")
        out[cid] = _hull_vertices(pts[order[lo:hi]])
    return out


def cluster_boxes(
    hulls: Mapping[int, npt.ArrayLike], pose_world_camera: npt.ArrayLike
) -> dict[int, Box3D]:
    """Axis-aligned camera-frame box of every cluster for one camera pose.

    Parameters
    ----------
    hulls : mapping of int to array-like of shape (M_i, 3)
        World-frame hull vertices (or any points) per cluster id, as from
        :func:`prepare_clusters`.
    pose_world_camera : array-like of shape (4, 4)
        ``T_world_camera`` of the frame.

    Returns
    -------
    dict of int to Box3D
        Per cluster id (ascending) the tightest box (yaw 0) around its points in the camera frame.
    """
    pose = check_transform(pose_world_camera, name="pose_world_camera")
    camera_world = invert(pose)
    boxes: dict[int, Box3D] = {}
    for cid in sorted(hulls):
        vertices = np.asarray(hulls[cid], dtype=np.float64)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise ValueError(f"hull of cluster {cid} must have shape (M, 3), got {vertices.shape}")
        boxes[int(cid)] = axis_aligned_from_points(apply(camera_world, vertices))
    return boxes


def _frame_array(frame_points: npt.ArrayLike) -> npt.NDArray[np.generic]:
    pts = np.asarray(frame_points)
    if pts.shape[-1:] != (3,) or pts.ndim not in (2, 3):
        raise ValueError(f"frame points must have shape (H, W, 3) or (N, 3), got {pts.shape}")
    return pts


def check_feet(feet: Mapping[int, npt.ArrayLike] | None) -> dict[int, FloatArray]:
    """The feet as ``{cluster id: (3,) float64}``; ``ValueError`` for a non-finite or bad one."""
    out: dict[int, FloatArray] = {}
    for cid, value in (feet or {}).items():
        foot = np.asarray(value, dtype=np.float64)
        if foot.shape != (3,) or not np.all(np.isfinite(foot)):
            raise ValueError(f"foot of cluster {cid} must be 3 finite numbers, got {value!r}")
        out[int(cid)] = foot
    return out


def _standing(
    cid: int, box: Box3D, foot_z: float, counter: PointCounter, config: LabelConfig
) -> FrameLabel:
    """The label of a box standing on ``foot_z`` (camera frame; module notes)."""
    hull_top = box.z + box.dz / 2
    low = foot_z + config.ground_clearance_m
    seen = np.zeros((0, 3))
    if hull_top > low:
        column = Box3D(box.x, box.y, (low + hull_top) / 2, box.dx, box.dy, hull_top - low)
        seen = counter.inside(column)
    top = float(seen[:, 2].max()) if len(seen) else max(hull_top, foot_z)
    standing = Box3D(box.x, box.y, (foot_z + top) / 2, box.dx, box.dy, top - foot_z)
    return FrameLabel(cid, standing, len(seen))


def frame_labels(
    hulls: Mapping[int, npt.ArrayLike],
    pose_world_camera: npt.ArrayLike,
    frame_points: npt.ArrayLike,
    config: LabelConfig | None = None,
    *,
    feet: Mapping[int, npt.ArrayLike] | None = None,
    fx_px: float | None = None,
    fy_px: float | None = None,
    cx_px: float | None = None,
    cy_px: float | None = None,
) -> tuple[FrameLabel, ...]:
    """The labels of one frame: visible clusters' axis-aligned boxes in the camera frame.

    Parameters
    ----------
    hulls : mapping of int to array-like of shape (M_i, 3)
        World-frame hull vertices per cluster id (:func:`prepare_clusters`).
    pose_world_camera : array-like of shape (4, 4)
        ``T_world_camera`` of the frame.
    frame_points : array-like of shape (H, W, 3) or (N, 3)
        The frame's stereo points (m) in the camera frame; NaN rows (no depth) are ignored.
    config : LabelConfig, default=LabelConfig()
    feet : mapping of int to array-like of shape (3,), optional
        World-frame foot of a cluster's tree (trunk centre at ground height): its box stands on
        it (module notes). Clusters without one keep their own box.
    fx_px, fy_px, cx_px, cy_px : float, optional
        Pinhole intrinsics (px) of an organized frame (``u = cx - fx * y / x``,
        ``v = cy - fy * z / x``). With all four, each box is tested only over the pixels of its
        projected rectangle (see the module notes); the counts are the same as without them.
        Partial intrinsics, or an (N, 3) frame, test the whole frame.

    Returns
    -------
    tuple of FrameLabel
        Ascending cluster id. A box is dropped when its centre's horizontal range
        ``hypot(x, y)`` exceeds ``config.max_range_m``, when it lies entirely behind the camera
        (every x <= 0), or when fewer than ``config.min_points_inside`` frame points are inside.
    """
    config = LabelConfig() if config is None else config
    cam = pinhole(fx_px, fy_px, cx_px, cy_px)
    counter = PointCounter(_frame_array(frame_points), cam)  # validates the frame
    foot_of = check_feet(feet)
    boxes = cluster_boxes(hulls, pose_world_camera).items()
    in_front = [(c, b) for c, b in boxes if b.x + b.dx / 2 > 0]
    near = [(c, b) for c, b in in_front if math.hypot(b.x, b.y) <= config.max_range_m]
    standing = [c for c, _ in near if c in foot_of]
    camera_world = invert(check_transform(pose_world_camera, name="pose_world_camera"))
    moved = apply(camera_world, np.array([foot_of[c] for c in standing]).reshape(-1, 3))
    foot_z = {c: float(z) for c, z in zip(standing, moved[:, 2], strict=True)}
    counted = [
        _standing(c, b, foot_z[c], counter, config)
        if c in foot_z
        else FrameLabel(c, b, counter.count(b))
        for c, b in near
    ]
    return tuple(f for f in counted if f.points_inside >= config.min_points_inside)
