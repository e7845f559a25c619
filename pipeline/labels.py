"""Per-frame box labels from the clustered global map (paper section III-A, label generation).

For every frame ``k`` and every tree cluster ``Z_i`` (world frame) the cluster is moved into the
camera frame with ``T_camera_world = invert(T_world_camera_k)``, an axis-aligned box (yaw 0, axes
of the camera frame: x forward, y left, z up) is fitted around it, and the box is kept only if the
frame's own stereo points fall inside it. The paper's code had this visibility check commented
out; here it is on (``min_points_inside=1``): a tree out of view or fully occluded gets no label.
Boxes whose centre is farther than ``max_range_m`` in the camera's horizontal (x-y) plane, or that
lie entirely behind the camera, are dropped too.

The axis-aligned box of a rigidly transformed point set is the box of its transformed convex-hull
vertices (a linear function takes its extremes at vertices), so :func:`prepare_clusters` reduces
each cluster to its hull once and the per-frame work is tiny. Frame points are counted inside a box
by sorting the frame's finite points by x once and testing only the x-slice of each box.

Organized frames with known intrinsics. A stereo frame ``(H, W, 3)`` is back-projected through a
pinhole camera, so the point at row ``v``, column ``u`` lies (nearly) on that pixel's ray: its
projection ``(cx - fx * y / x, cy - fy * z / x)`` is within a small fraction of a pixel of
``(u, v)`` (1e-4 px for a float32 frame). Given ``fx_px``, ``fy_px``, ``cx_px`` and ``cy_px``, :func:`frame_labels` measures, once
per frame, the largest such offset over the frame's points in front of the camera (columns and
rows separately), projects each box's corners and tests only the pixels of the box's projected
rectangle widened by that offset (plus a rounding margin), clamped to the image. The window holds
every point the box contains whatever the offsets are (large offsets just widen it), so the counts
are those of the full test, without sorting the frame. Boxes reaching behind the camera are
clipped at the frame's nearest point in front of it; when the frame has points at ``x <= 0``
such boxes are counted over the whole frame instead, as are all boxes of unorganized frames.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import ConvexHull, QhullError

from pipeline.executor import Executor, ProgressCallback, SerialExecutor
from pipeline.geometry.boxes import Box3D, axis_aligned_from_points
from pipeline.geometry.transforms import apply, check_transform, invert

__all__ = [
    "LABEL_COLUMNS",
    "FrameLabel",
    "LabelConfig",
    "cluster_boxes",
    "clusters_in_reach",
    "frame_labels",
    "label_sequence",
    "labels_from_array",
    "labels_to_array",
    "prepare_clusters",
]

FloatArray = npt.NDArray[np.float64]

#: Columns of :func:`labels_to_array`.
LABEL_COLUMNS = (
    "frame_index", "cluster_id", "x", "y", "z", "dx", "dy", "dz", "yaw", "points_inside",
)  # fmt: skip
_MIN_HULL_POINTS = 5  # below this a hull saves nothing (and Qhull needs 4 non-coplanar points)


def _is_int(value: object) -> bool:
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
    """

    max_range_m: float = 15.0
    min_points_inside: int = 1

    def __post_init__(self) -> None:
        if not (isinstance(self.max_range_m, int | float) and self.max_range_m > 0):  # NaN too
            raise ValueError(f"max_range_m must be > 0 (inf allowed), got {self.max_range_m!r}")
        if not _is_int(self.min_points_inside) or self.min_points_inside < 0:
            raise ValueError(
                f"min_points_inside must be an integer >= 0, got {self.min_points_inside!r}"
            )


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
        if not _is_int(self.cluster_id):
            raise ValueError(f"cluster_id must be an int, got {self.cluster_id!r}")
        if not isinstance(self.box, Box3D):
            raise ValueError(f"box must be a Box3D, got {type(self.box).__name__}")
        if not _is_int(self.points_inside) or self.points_inside < 0:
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
    if not all(_is_int(c) for c in cluster_ids) or len(set(cluster_ids)) != len(cluster_ids):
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


def _sorted_by_x(frame_points: npt.ArrayLike) -> FloatArray:
    pts = np.asarray(frame_points)
    if pts.shape[-1:] != (3,) or pts.ndim not in (2, 3):
        raise ValueError(f"frame points must have shape (H, W, 3) or (N, 3), got {pts.shape}")
    flat = pts.reshape(-1, 3).astype(np.float64)
    flat = flat[np.all(np.isfinite(flat), axis=1)]
    return flat[np.argsort(flat[:, 0], kind="stable")]


def _count_inside(box: Box3D, by_x: FloatArray) -> int:
    """Points of ``by_x`` (sorted by x) inside ``box``, exactly as :meth:`Box3D.contains`."""
    half = box.dx / 2
    slack = 1e-9 * (1.0 + abs(box.x) + half)  # a superset of the slice; contains() decides
    lo = int(np.searchsorted(by_x[:, 0], box.x - half - slack, side="left"))
    hi = int(np.searchsorted(by_x[:, 0], box.x + half + slack, side="right"))
    return int(np.count_nonzero(box.contains(by_x[lo:hi]))) if hi > lo else 0


@dataclass(frozen=True)
class _Pinhole:
    fx: float
    fy: float
    cx: float
    cy: float


def _pinhole(
    fx_px: float | None, fy_px: float | None, cx_px: float | None, cy_px: float | None
) -> _Pinhole | None:
    """The camera of the window test; None unless all four intrinsics are given."""
    values = (fx_px, fy_px, cx_px, cy_px)
    if any(v is None for v in values):
        return None
    for name, v in zip(("fx_px", "fy_px", "cx_px", "cy_px"), values, strict=True):
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            raise ValueError(f"{name} must be a number, got {v!r}")
        if not math.isfinite(float(v)) or (name in ("fx_px", "fy_px") and float(v) <= 0):
            raise ValueError(f"{name} must be finite (and > 0 for fx_px, fy_px), got {v!r}")
    fx, fy, cx, cy = (float(v) for v in values)  # type: ignore[arg-type]
    return _Pinhole(fx, fy, cx, cy)


@dataclass(frozen=True)
class _RayOffsets:
    """Per organized frame: how far its points in front of the camera lie off their pixels."""

    margin_u: float  # px: |column - projected u| of every point with x > 0, plus rounding
    margin_v: float  # px: the same for rows
    min_x: float  # least x > 0 of a point (inf for none)
    any_behind: bool  # some point has x <= 0


def _ray_offsets(points: npt.NDArray[np.generic], cam: _Pinhole) -> _RayOffsets | None:
    """Offsets of an organized ``(H, W, 3)`` frame; None when they are not finite.

    The ratios ``y / x`` and ``z / x`` are computed in the frame's precision (float32 for a
    float32 frame: off by at most 2**-24 relative), their extremes per column and per row are
    exact, and the offsets at those extremes are taken in float64. So the true largest offset
    ``d`` exceeds the computed one by less than ``2**-23 * (|c| + n + d)`` px (``c`` the
    principal point, ``n`` the image size); the margins add ``1e-5 * (|c| + n + d)``, over 80
    times that, and 1 px for the float64 projection of the box corners.
    """
    dtype = np.float32 if points.dtype == np.float32 else np.float64
    height, width = points.shape[:2]
    flat = np.asarray(points, dtype=dtype).reshape(-1, 3)
    x, y, z = np.ascontiguousarray(flat.T).reshape(3, height, width)  # contiguous planes
    with np.errstate(all="ignore"):
        any_behind = bool(np.any(x <= 0))
        if any_behind:
            x = np.where(x > 0, x, np.nan)  # NaN is skipped by fmax / fmin
        min_x = float(np.fmin.reduce(x, axis=None))
        ratio = np.divide(y, x)
        col_extremes = (np.fmin.reduce(ratio, axis=0), np.fmax.reduce(ratio, axis=0))
        np.divide(z, x, out=ratio)
        row_extremes = (np.fmin.reduce(ratio, axis=1), np.fmax.reduce(ratio, axis=1))
        offsets = []
        for extremes, f, c, n in (
            (col_extremes, cam.fx, cam.cx, width),
            (row_extremes, cam.fy, cam.cy, height),
        ):
            index = np.arange(n, dtype=np.float64)  # |index - (c - f * ratio)|, per extreme
            dev = [np.abs(index - c + f * e.astype(np.float64)) for e in extremes]
            offsets.append(float(np.fmax.reduce(np.concatenate(dev))))
    du, dv = offsets
    if not (math.isfinite(du) and math.isfinite(dv)):  # no point in front, or overflow
        return None
    return _RayOffsets(
        du + 1.0 + 1e-5 * (abs(cam.cx) + width + du),
        dv + 1.0 + 1e-5 * (abs(cam.cy) + height + dv),
        min_x,
        any_behind,
    )


def _span(lo: float, hi: float, margin: float, n: int) -> tuple[int, int]:
    """Pixel indices ``[a, b)`` of ``[lo - margin, hi + margin]`` (widened for rounding) in 0..n."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return 0, n
    margin += 1e-9 * (abs(lo) + abs(hi))
    a, b = lo - margin, hi + margin
    if b < 0 or a >= n:
        return 0, 0
    return max(0, math.ceil(a)), min(n, math.floor(b) + 1)


class _Counter:
    """Counts a frame's points inside boxes (exactly :meth:`Box3D.contains`), lazily set up."""

    def __init__(self, points: npt.NDArray[np.generic], cam: _Pinhole | None) -> None:
        self._points = points
        self._cam = cam if points.ndim == 3 and points.size else None
        self._by_x: FloatArray | None = None
        self._offsets: _RayOffsets | None = None
        self._offsets_done = False

    def _sorted(self) -> FloatArray:
        if self._by_x is None:
            self._by_x = _sorted_by_x(self._points)
        return self._by_x

    def _window(self, box: Box3D) -> tuple[slice, slice] | None:
        """Rows and columns holding every point inside ``box``; None: test the whole frame."""
        if self._cam is None:
            return None
        if not self._offsets_done:
            self._offsets = _ray_offsets(self._points, self._cam)
            self._offsets_done = True
        off, cam = self._offsets, self._cam
        if off is None:
            return None
        # The region contains() accepts, widened by far more than its float64 rounding.
        (x0, x1), (y0, y1), (z0, z1) = (
            (c - h - s, c + h + s)
            for c, h in ((box.x, box.dx / 2), (box.y, box.dy / 2), (box.z, box.dz / 2))
            for s in (1e-9 * (1.0 + abs(c) + h),)
        )
        if x0 <= 0 and off.any_behind:
            return None
        near = max(x0, off.min_x)  # every point inside the box with x > 0 has x >= near
        height, width = self._points.shape[:2]
        if not near <= x1:
            return slice(0, 0), slice(0, 0)
        ry = (y0 / near, y0 / x1, y1 / near, y1 / x1)  # y / x is extreme at the corners
        rz = (z0 / near, z0 / x1, z1 / near, z1 / x1)
        cols = _span(cam.cx - cam.fx * max(ry), cam.cx - cam.fx * min(ry), off.margin_u, width)
        rows = _span(cam.cy - cam.fy * max(rz), cam.cy - cam.fy * min(rz), off.margin_v, height)
        return slice(*rows), slice(*cols)

    def count(self, box: Box3D) -> int:
        window = self._window(box)
        if window is None:
            return _count_inside(box, self._sorted())
        rows, cols = window
        if rows.start >= rows.stop or cols.start >= cols.stop:
            return 0
        cut = np.asarray(self._points[rows, cols], dtype=np.float64)  # contains() casts so too
        inside = box.contains(cut.reshape(-1, 3))
        return int(np.count_nonzero(inside))


def _frame_array(frame_points: npt.ArrayLike) -> npt.NDArray[np.generic]:
    pts = np.asarray(frame_points)
    if pts.shape[-1:] != (3,) or pts.ndim not in (2, 3):
        raise ValueError(f"frame points must have shape (H, W, 3) or (N, 3), got {pts.shape}")
    return pts


def frame_labels(
    hulls: Mapping[int, npt.ArrayLike],
    pose_world_camera: npt.ArrayLike,
    frame_points: npt.ArrayLike,
    config: LabelConfig | None = None,
    *,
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
    cam = _pinhole(fx_px, fy_px, cx_px, cy_px)
    counter = _Counter(_frame_array(frame_points), cam)  # validates the frame
    boxes = cluster_boxes(hulls, pose_world_camera).items()
    in_front = [(c, b) for c, b in boxes if b.x + b.dx / 2 > 0]
    near = [(c, b) for c, b in in_front if math.hypot(b.x, b.y) <= config.max_range_m]
    counted = [FrameLabel(c, b, counter.count(b)) for c, b in near]
    return tuple(f for f in counted if f.points_inside >= config.min_points_inside)


@dataclass(frozen=True)
class _FrameTask:
    index: int
    pose: FloatArray
    hulls: Mapping[int, FloatArray]
    load_frame: Callable[[int], npt.NDArray[np.floating]]
    config: LabelConfig
    camera: tuple[float | None, float | None, float | None, float | None]


def _run_frame(task: _FrameTask) -> tuple[FrameLabel, ...]:
    if not task.hulls:  # nothing near this frame: skip loading it
        return ()
    fx, fy, cx, cy = task.camera
    frame = task.load_frame(task.index)
    return frame_labels(
        task.hulls, task.pose, frame, task.config, fx_px=fx, fy_px=fy, cx_px=cx, cy_px=cy
    )


def clusters_in_reach(
    hulls: Mapping[int, FloatArray], poses: FloatArray, max_range_m: float
) -> list[dict[int, FloatArray]]:
    """Per pose the clusters whose box centre can be within range: a cheap, exact superset.

    Every vertex lies within ``r`` of its cluster's bounding-box centre ``p``, so each axis of the
    camera-frame box centre lies within ``r`` of ``T p``; the range is at least
    ``hypot(T p) - sqrt(2) r``.
    """
    if not hulls or math.isinf(max_range_m):
        return [dict(hulls) for _ in poses]
    ids = list(hulls)
    lo = np.array([hulls[c].min(axis=0) for c in ids])
    hi = np.array([hulls[c].max(axis=0) for c in ids])
    centres = (lo + hi) / 2
    reach = math.sqrt(2) * np.linalg.norm(hi - lo, axis=1) / 2 * (1 + 1e-9) + 1e-9
    out = []
    for pose in poses:
        local = apply(invert(pose), centres)
        keep = np.hypot(local[:, 0], local[:, 1]) - reach <= max_range_m
        out.append({c: hulls[c] for c, k in zip(ids, keep, strict=True) if k})
    return out


def label_sequence(
    hulls: Mapping[int, npt.ArrayLike],
    poses: npt.ArrayLike,
    load_frame: Callable[[int], npt.NDArray[np.floating]],
    *,
    config: LabelConfig | None = None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
    fx_px: float | None = None,
    fy_px: float | None = None,
    cx_px: float | None = None,
    cy_px: float | None = None,
) -> tuple[tuple[FrameLabel, ...], ...]:
    """:func:`frame_labels` for every frame of a sequence, frame-parallel.

    Parameters
    ----------
    hulls : mapping of int to array-like of shape (M_i, 3)
        World-frame hull vertices per cluster id (:func:`prepare_clusters`).
    poses : array-like of shape (K, 4, 4)
        ``T_world_camera`` per frame; frame ``k`` is ``load_frame(k)``.
    load_frame : callable of int returning an array of shape (H, W, 3) or (N, 3)
        Loads frame ``k``'s camera-frame points (NaN = no depth). Runs in the executor's workers,
        so it must be picklable for a process pool (a module-level function or
        :class:`pipeline.io.frames.StoredFrames`, its ``points`` method). Not called for a frame with no cluster within range.
    config : LabelConfig, default=LabelConfig()
    executor : Executor, default=SerialExecutor()
    on_progress : callable of (done, total), optional
        Called after each frame (see :class:`~pipeline.executor.Executor`).
    fx_px, fy_px, cx_px, cy_px : float, optional
        Pinhole intrinsics of the frames (px), for the faster, identical count of organized
        frames (see :func:`frame_labels`).

    Returns
    -------
    tuple of K tuples of FrameLabel, in frame order
    """
    config = LabelConfig() if config is None else config
    _pinhole(fx_px, fy_px, cx_px, cy_px)  # validates them here rather than in every worker
    camera = (fx_px, fy_px, cx_px, cy_px)
    pose_arr = np.asarray(poses, dtype=np.float64)
    if pose_arr.ndim != 3 or pose_arr.shape[1:] != (4, 4):
        raise ValueError(f"poses must have shape (K, 4, 4), got {pose_arr.shape}")
    clean: dict[int, FloatArray] = {}
    for cid, v in hulls.items():
        arr = np.asarray(v, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
            raise ValueError(f"hull of cluster {cid} must have shape (M >= 1, 3), got {arr.shape}")
        clean[int(cid)] = arr
    for k, pose in enumerate(pose_arr):
        check_transform(pose, name=f"pose of frame {k}")
    near = clusters_in_reach(clean, pose_arr, config.max_range_m)
    tasks = [
        _FrameTask(k, pose, near[k], load_frame, config, camera) for k, pose in enumerate(pose_arr)
    ]
    runner = SerialExecutor() if executor is None else executor
    return tuple(runner.map(_run_frame, tasks, on_progress=on_progress))


def labels_to_array(per_frame: Sequence[Sequence[FrameLabel]]) -> FloatArray:
    """Flatten per-frame labels into one array for the :class:`ArrayStore`.

    Parameters
    ----------
    per_frame : sequence of sequences of FrameLabel
        Labels of frame 0, 1, ... (as from :func:`label_sequence`).

    Returns
    -------
    ndarray of shape (M, 10), float64
        One row per label, columns :data:`LABEL_COLUMNS`: ``frame_index, cluster_id, x, y, z,
        dx, dy, dz, yaw, points_inside`` (m, rad), in frame order then the given order.
    """
    rows = [
        [float(k), float(label.cluster_id), *label.box.as_array(), float(label.points_inside)]
        for k, labels in enumerate(per_frame)
        for label in labels
    ]
    return np.array(rows, dtype=np.float64).reshape(-1, len(LABEL_COLUMNS))


def labels_from_array(
    array: npt.ArrayLike, n_frames: int | None = None
) -> tuple[tuple[FrameLabel, ...], ...]:
    """Inverse of :func:`labels_to_array`.

    Parameters
    ----------
    array : array-like of shape (M, 10)
        Rows as written by :func:`labels_to_array`.
    n_frames : int, optional
        Number of frames; default ``max(frame_index) + 1`` (0 for no rows). Give it to keep
        trailing frames without labels.

    Returns
    -------
    tuple of n_frames tuples of FrameLabel, each frame's rows in array order
    """
    arr = np.asarray(array, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != len(LABEL_COLUMNS):
        raise ValueError(f"label array must have shape (M, {len(LABEL_COLUMNS)}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("label array contains NaN or inf")
    for col in (0, 1, 9):
        if np.any(arr[:, col] != np.round(arr[:, col])):
            raise ValueError(f"label array column {LABEL_COLUMNS[col]} must hold integers")
    if np.any(arr[:, 0] < 0):
        raise ValueError("label array frame_index must be >= 0")
    needed = int(arr[:, 0].max()) + 1 if len(arr) else 0
    count = needed if n_frames is None else n_frames
    if not _is_int(count) or count < needed:
        raise ValueError(f"n_frames must be an integer >= {needed}, got {n_frames!r}")
    frames: list[list[FrameLabel]] = [[] for _ in range(count)]
    for row in arr:
        box = Box3D.from_array(row[2:9])
        frames[int(row[0])].append(FrameLabel(int(row[1]), box, int(row[9])))
    return tuple(tuple(f) for f in frames)
