"""Per-frame label boxes against ground-truth boxes, binned by range.

Ground truth (a decision, documented here)
------------------------------------------
The ground-truth box of tree ``t`` in frame ``k`` is the axis-aligned box, in the TRUE camera frame
of ``k`` (x forward, y left, z up), of the tree's *seen trunk surface*: the world points where a
noise-free ray of some frame of the walk (true pose, true depth) first hit tree ``t``'s trunk within
the range limit of the fusion (:func:`pipeline.sim.truth.seen_trunks`). This is what the label of
the paper is meant to be -- the box around the tree's points in the global map, moved into the frame
-- had the map been perfect:

* *Seen* surface, not the whole trunk: the far side of a trunk is never observed from a path
  past it, and no map can bound what it never saw.
* *Trunk* only, no branches, foliage or crowns: the paper's clusters stand for tree trunks and its
  boxes' size is the tree's diameter; a thin branch reaching a metre out (barely resolved by stereo)
  would make the box's extent, and its error, meaningless.
* The whole walk's surface in one box per tree, like the label (one global cluster per tree).

A label box (estimated pose, fused map) and its tree's ground-truth box (true pose, true geometry)
are both in "the camera frame of frame ``k``", so pose drift shows up as label error, as it would
in the data. The error of a pair is ``max(|dcx|, |dcy|, |ddx|, |ddy|)``: the largest absolute
difference of the box centres' x and y and of the x and y extents (metres); the centre distance
``hypot(dcx, dcy)`` is reported too. ``z`` is left out: the map's trunks start at the ground-removal
threshold and end where the camera's view did, the ground truth's in the ground.

Pairs are binned by the horizontal range ``hypot(x, y)`` of the ground-truth box centre. A tree
that is visible in a frame (``visible[k, t]``: its trunk was seen in that very frame) and lies in a
bin but has no label there is a *missing* label of that bin; a label of a cluster that matches no
tree is a *false* label (binned by its own centre).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import ConvexHull, QhullError

from pipeline.geometry.boxes import Box3D
from pipeline.geometry.transforms import apply, invert
from pipeline.labels import FrameLabel, cluster_boxes

__all__ = [
    "BinStats",
    "LabelEvaluation",
    "bottom_errors",
    "hull_vertices",
    "label_errors",
    "observable_trees",
]

FloatArray = npt.NDArray[np.float64]
DEFAULT_BINS = (0.0, 5.0, 10.0)


def hull_vertices(points: npt.ArrayLike) -> FloatArray:
    """Convex-hull vertices of (N, 3) points (all of them when fewer than 5 or degenerate).

    The axis-aligned box of a rigidly moved point set is the box of its moved hull vertices.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"points must have shape (N >= 1, 3), got {pts.shape}")
    if len(pts) < 5:
        return pts.copy()
    try:
        return np.ascontiguousarray(pts[np.sort(ConvexHull(pts).vertices)])
    except (QhullError, ValueError):
        return pts.copy()


def observable_trees(
    breast_pixels: npt.ArrayLike, *, min_frames: int = 3, min_pixels: int = 1
) -> npt.NDArray[np.bool_]:
    """Trees whose trunk was seen at breast height in at least ``min_frames`` frames.

    ``breast_pixels`` is (K frames, T trees), e.g. :attr:`pipeline.sim.truth.SeenTrunks.
    breast_pixels`; a frame counts for a tree when it has at least ``min_pixels`` of them.
    """
    counts = np.asarray(breast_pixels)
    if counts.ndim != 2:
        raise ValueError(f"breast_pixels must have shape (K, T), got {counts.shape}")
    if min_frames < 1 or min_pixels < 1:
        raise ValueError("min_frames and min_pixels must be >= 1")
    return np.asarray(np.count_nonzero(counts >= min_pixels, axis=0) >= min_frames)


@dataclass(frozen=True)
class BinStats:
    """Label errors of one range bin ``[lo_m, hi_m)`` (errors in metres, NaN without pairs)."""

    lo_m: float
    hi_m: float
    count: int
    p50_m: float
    p95_m: float
    max_m: float
    centre_p95_m: float
    missing: int
    false: int


@dataclass(frozen=True, eq=False)
class LabelEvaluation:
    """Every matched (frame, label) pair and the per-bin summary.

    Attributes
    ----------
    frame, cluster_id, tree_id : ndarray of shape (P,), int64
    range_m : ndarray of shape (P,)
        Horizontal range of the ground-truth box centre.
    delta : ndarray of shape (P, 4)
        Label minus ground truth: centre x, centre y, extent x, extent y (metres).
    error_m : ndarray of shape (P,)
        ``max(|delta|)`` per pair.
    centre_m : ndarray of shape (P,)
        ``hypot`` of the centre differences.
    bins : tuple of BinStats
    """

    frame: npt.NDArray[np.int64]
    cluster_id: npt.NDArray[np.int64]
    tree_id: npt.NDArray[np.int64]
    range_m: FloatArray
    delta: FloatArray
    error_m: FloatArray
    centre_m: FloatArray
    bins: tuple[BinStats, ...]


def _pct(values: FloatArray, q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else float("nan")


def label_errors(
    per_frame: Sequence[Sequence[FrameLabel]],
    cluster_tree: Mapping[int, int],
    gt_hulls: Mapping[int, npt.ArrayLike],
    poses_true: npt.ArrayLike,
    *,
    visible: npt.ArrayLike | None = None,
    trees: Collection[int] | None = None,
    bins: Sequence[float] = DEFAULT_BINS,
) -> LabelEvaluation:
    """Compare per-frame labels with the ground-truth boxes (module docstring).

    Parameters
    ----------
    per_frame : sequence of K sequences of FrameLabel
        Labels of each frame (camera frame of the estimated pose), as from
        :func:`pipeline.labels.label_sequence`.
    cluster_tree : mapping of int to int
        Cluster id -> ground-truth tree id of the matched clusters.
    gt_hulls : mapping of int to array-like of shape (M_i, 3)
        Tree id -> world points (or hull vertices, :func:`hull_vertices`) of its seen trunk.
    poses_true : array-like of shape (K, 4, 4)
        True camera-to-world poses of the K frames.
    visible : array-like of shape (K, T), optional
        Nonzero where tree ``t`` (column = tree id) was seen in frame ``k``; enables the count
        of missing labels (0 without it).
    trees : collection of int, optional
        Trees whose missing labels count (default: every tree of ``gt_hulls``).
    bins : sequence of float, default=(0, 5, 10)
        Increasing bin edges, metres; pairs outside are left out of the bins.
    """
    poses = np.asarray(poses_true, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) != len(per_frame):
        raise ValueError(f"need one (4, 4) true pose per frame, got {poses.shape} for "
                         f"{len(per_frame)} frames")  # fmt: skip
    edges = np.asarray(bins, dtype=np.float64)
    if edges.ndim != 1 or len(edges) < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"bins must be at least 2 increasing edges, got {list(bins)}")
    hulls = {int(t): np.asarray(v, dtype=np.float64) for t, v in gt_hulls.items()}
    if any(t not in hulls for t in cluster_tree.values()):
        raise ValueError("every matched tree needs a ground-truth hull")
    vis = None if visible is None else np.asarray(visible)
    if vis is not None and (vis.ndim != 2 or len(vis) != len(poses)):
        raise ValueError(f"visible must have shape (K={len(poses)}, T), got {vis.shape}")
    counted = set(hulls) if trees is None else {int(t) for t in trees} & set(hulls)
    rows: list[tuple[int, int, int, float, float, float, float, float]] = []
    n_bins = len(edges) - 1
    missing = np.zeros(n_bins, dtype=np.int64)
    false = np.zeros(n_bins, dtype=np.int64)

    def bin_of(box: Box3D) -> int:
        r = float(np.hypot(box.x, box.y))
        i = int(np.searchsorted(edges, r, side="right")) - 1
        return i if 0 <= i < n_bins else -1

    for k, labels in enumerate(per_frame):
        labelled = {cluster_tree[f.cluster_id]: f for f in labels if f.cluster_id in cluster_tree}
        wanted = set(labelled)
        if vis is not None:
            wanted |= {t for t in counted if t < vis.shape[1] and vis[k, t]}
        gt = cluster_boxes({t: hulls[t] for t in wanted}, poses[k])
        for f in labels:
            if f.cluster_id not in cluster_tree and (b := bin_of(f.box)) >= 0:
                false[b] += 1
        for t, g in gt.items():
            label = labelled.get(t)
            if label is None:
                if t in counted and (b := bin_of(g)) >= 0:
                    missing[b] += 1
                continue
            lb = label.box
            rows.append((k, label.cluster_id, t, float(np.hypot(g.x, g.y)), lb.x - g.x, lb.y - g.y,
                         lb.dx - g.dx, lb.dy - g.dy))  # fmt: skip
    arr = np.array(rows, dtype=np.float64).reshape(-1, 8)
    delta = arr[:, 4:8]
    error = np.abs(delta).max(axis=1) if len(arr) else np.zeros(0)
    centre = np.hypot(delta[:, 0], delta[:, 1])
    stats = []
    for i in range(n_bins):
        sel = (arr[:, 3] >= edges[i]) & (arr[:, 3] < edges[i + 1])
        e, c = error[sel], centre[sel]
        stats.append(BinStats(
            lo_m=float(edges[i]), hi_m=float(edges[i + 1]), count=int(np.count_nonzero(sel)),
            p50_m=_pct(e, 50), p95_m=_pct(e, 95), max_m=float(e.max()) if len(e) else float("nan"),
            centre_p95_m=_pct(c, 95), missing=int(missing[i]), false=int(false[i]),
        ))  # fmt: skip
    return LabelEvaluation(
        frame=arr[:, 0].astype(np.int64),
        cluster_id=arr[:, 1].astype(np.int64),
        tree_id=arr[:, 2].astype(np.int64),
        range_m=arr[:, 3].copy(),
        delta=np.ascontiguousarray(delta),
        error_m=error,
        centre_m=centre,
        bins=tuple(stats),
    )


def bottom_errors(
    per_frame: Sequence[Sequence[FrameLabel]],
    cluster_tree: Mapping[int, int],
    feet_true: Mapping[int, npt.ArrayLike],
    poses_true: npt.ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """Label box bottoms against the true ground under their trees.

    Parameters
    ----------
    per_frame : sequence of K sequences of FrameLabel
        Labels of each frame (camera frame of the estimated pose).
    cluster_tree : mapping of int to int
        Cluster id -> ground-truth tree id of the matched clusters.
    feet_true : mapping of int to array-like of shape (3,)
        Tree id -> world point of the trunk's centre at the true ground height.
    poses_true : array-like of shape (K, 4, 4)
        True camera-to-world poses of the K frames.

    Returns
    -------
    delta_m : ndarray of shape (P,)
        Per matched (frame, label) pair: the box's bottom ``z - dz / 2`` minus the true foot's z
        in the true camera frame of that frame (metres).
    range_m : ndarray of shape (P,)
        Horizontal range of the true foot in that frame.
    """
    poses = np.asarray(poses_true, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) != len(per_frame):
        raise ValueError(f"need one (4, 4) true pose per frame, got {poses.shape} for "
                         f"{len(per_frame)} frames")  # fmt: skip
    feet = {int(t): np.asarray(v, dtype=np.float64).reshape(3) for t, v in feet_true.items()}
    delta: list[float] = []
    ranges: list[float] = []
    for k, labels in enumerate(per_frame):
        matched = [f for f in labels if f.cluster_id in cluster_tree]
        if not matched:
            continue
        world = np.array([feet[cluster_tree[f.cluster_id]] for f in matched])
        local = apply(invert(poses[k]), world)
        for f, foot in zip(matched, local, strict=True):
            delta.append(f.box.z - f.box.dz / 2 - float(foot[2]))
            ranges.append(float(np.hypot(foot[0], foot[1])))
    return np.array(delta, dtype=np.float64), np.array(ranges, dtype=np.float64)
