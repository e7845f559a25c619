"""Ground truth of a sequence: the world's trees and the trees each frame really shows.

The trees come from the simulator (``ground_truth/trees.csv``, below) or from a field inventory
(:mod:`pipeline.io.formats.inventory`; :func:`inventory_trees`, then
:func:`frame_truth_of_trees` with the recording's own poses and the ``"points"`` method).

Two sources hold the same ground truth:

* a **sequence folder** written by the simulator (:mod:`pipeline.io.sequence.folder`):
  ``ground_truth/trees.csv``, ``ground_truth/poses_true.txt`` and frames whose ``instance`` and
  ``semantic`` arrays label every pixel;
* an **ingested store** (:mod:`pipeline.ingest.run`, layout :mod:`pipeline.store.layout`): ingest
  copies the two ground-truth files and stores the frames' points (and colours) only, **not**
  their per-pixel labels.

Where a tree is
    A tree's position is its trunk axis at breast height (1.3 m above its base, the height of
    its ``dbh_m``): the stem base of ``trees.csv`` moved along the lean, ``1.3 * tan(lean)``
    towards the lean azimuth. In a frame's TRUE camera frame (``poses_true.txt``; never the
    possibly drifted ``poses.txt``) it is that axis point taken at the camera's own height,
    rotated and shifted into the camera frame (x forward, y left): the camera is carried at about
    breast height, so this is where the trunk crosses the camera's horizon, and the small
    downward pitch of a handheld camera does not move it by ``height * sin(pitch)``.

Which trees a frame shows (``method``)
    ``"labels"`` (a sequence folder; the default there): a tree is shown when at least
    ``min_trunk_points`` pixels of the frame are labelled with its id in ``instance``, with
    ``semantic == TRUNK`` (:class:`pipeline.sim.primitives.SurfaceClass`) and with a finite
    point (pixels the stereo sensor gave no depth show nothing to a detector).

    ``"points"`` (a store, whose frames have no labels; also available for a folder): the
    frame's finite points within ``height_band_m`` of the camera's height (world z; the trunk
    near breast height: no ground, no crown) are compared with each tree as the camera sees it.
    A point counts for a tree when its bearing from the camera falls within the trunk's angular
    extent (its circle of diameter ``dbh_m``, widened by ``surface_tolerance_m``) and its
    horizontal range within the trunk's seen surface (from ``range - r`` to ``range``) give or
    take ``surface_tolerance_m + depth_tolerance_per_m * range**2``: stereo depth errors grow
    with the square of the range, bearings stay sharp. A point in reach of several trees counts
    for the one whose surface it is closest to; a tree is shown with at least
    ``min_trunk_points`` such points. This approximates the labels: a bush or a trunk right
    in front of or behind a trunk, within that depth window, counts for it. On 45 frames of a
    640 x 360 simulated plot (seed 11, rows) it found 513 of the 541 (frame, tree) pairs of the
    labels and 13 others.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from pipeline.io.formats.inventory import Inventory
from pipeline.io.sequence.files import (
    CALIBRATION_FILE,
    POSES_TRUE_FILE,
    TREES_FILE,
    read_poses,
    read_trees_csv,
)
from pipeline.io.sequence.folder import read_sequence_folder
from pipeline.sim.primitives import SurfaceClass
from pipeline.sim.scene import BREAST_HEIGHT_M
from pipeline.store.arraystore import ArrayStore
from pipeline.store.frames import StoredFrames
from pipeline.store.layout import POSES_KEY

__all__ = [
    "FrameTruth",
    "TruthMethod",
    "TruthTrees",
    "frame_truth",
    "frame_truth_of_trees",
    "inventory_trees",
    "world_trees",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
TruthMethod = Literal["auto", "labels", "points"]
_METHODS = ("auto", "labels", "points")


@dataclass(frozen=True, eq=False)
class TruthTrees:
    """The trees of a simulated plot, world frame (z up), metres.

    Attributes
    ----------
    ids : ndarray of shape (T,), int64
        Tree ids (the values of the ``instance`` labels), in the order of ``trees.csv``.
    x_m, y_m : ndarray of shape (T,)
        Trunk axis at breast height (module docstring), world frame, metres.
    diameter_m : ndarray of shape (T,)
        Diameter at breast height, metres.
    height_m : ndarray of shape (T,)
        Tree height above its base, metres.
    """

    ids: IntArray
    x_m: FloatArray
    y_m: FloatArray
    diameter_m: FloatArray
    height_m: FloatArray

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def xy(self) -> FloatArray:
        """Positions, shape (T, 2), metres."""
        return np.column_stack([self.x_m, self.y_m]).reshape(-1, 2)

    def rows(self) -> FloatArray:
        """``[x_m, y_m, diameter_m]`` per tree, shape (T, 3)."""
        return np.column_stack([self.x_m, self.y_m, self.diameter_m]).reshape(-1, 3)


@dataclass(frozen=True, eq=False)
class FrameTruth:
    """The trees one frame shows, in that frame's true camera frame.

    Attributes
    ----------
    ids : ndarray of shape (K,), int64
        Tree ids, increasing.
    trees : ndarray of shape (K, 3)
        ``[x_m, y_m, diameter_m]`` per tree: camera-frame position (x forward, y left, metres,
        module docstring) and diameter at breast height (metres); the ``truth`` rows of
        :meth:`pipeline.evaluation.range_bins.FramePair.of`.
    trunk_points : ndarray of shape (K,), int64
        The labelled trunk pixels (``"labels"``) or trunk-surface points (``"points"``) that made
        each tree count as shown.
    method : {"labels", "points"}
        How the trees were found (module docstring).
    """

    ids: IntArray
    trees: FloatArray
    trunk_points: IntArray
    method: str

    def __len__(self) -> int:
        return len(self.ids)


def _is_folder(root: Path) -> bool:
    return (root / CALIBRATION_FILE).is_file()


def _is_store(root: Path) -> bool:
    return ArrayStore(root).exists(POSES_KEY)


def _check_root(path: Path | str) -> Path:
    root = Path(path)
    if not root.is_dir():
        raise ValueError(f"{root}: no such directory")
    if not (_is_folder(root) or _is_store(root)):
        raise ValueError(
            f"{root}: neither a sequence folder ({CALIBRATION_FILE}) nor an ingested store "
            f"({POSES_KEY}.npy)"
        )
    return root


def world_trees(path: Path | str) -> TruthTrees:
    """The trees of ``ground_truth/trees.csv`` of a sequence folder or an ingested store.

    Parameters
    ----------
    path : path-like
        A simulated sequence folder or the store directory of an ingested one.

    Returns
    -------
    TruthTrees
        Breast-height positions (module docstring), diameters and heights.

    Raises
    ------
    ValueError
        When ``path`` is neither, has no ``ground_truth/trees.csv`` (not simulated), or the file
        is malformed (the message names the file and line).
    """
    root = _check_root(path)
    trees_path = root / TREES_FILE
    if not trees_path.is_file():
        raise ValueError(f"{trees_path}: missing (no simulator ground truth in {root})")
    records = read_trees_csv(trees_path)
    lean = np.radians([t.lean_deg for t in records])
    azimuth = np.radians([t.lean_azimuth_deg for t in records])
    shift = BREAST_HEIGHT_M * np.tan(lean)
    return TruthTrees(
        ids=np.array([t.tree_id for t in records], dtype=np.int64),
        x_m=np.array([t.x_m for t in records], dtype=np.float64) + shift * np.cos(azimuth),
        y_m=np.array([t.y_m for t in records], dtype=np.float64) + shift * np.sin(azimuth),
        diameter_m=np.array([t.dbh_m for t in records], dtype=np.float64),
        height_m=np.array([t.height_m for t in records], dtype=np.float64),
    )


def trees_in_camera(trees: TruthTrees, camera_to_world: npt.ArrayLike) -> FloatArray:
    """``[x_m, y_m, diameter_m]`` of every tree in the camera frame of one pose, shape (T, 3).

    The breast-height axis point is taken at the camera's height (module docstring).
    ``camera_to_world`` is a (4, 4) rigid transform.
    """
    pose = np.asarray(camera_to_world, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise ValueError(f"camera_to_world must be a finite (4, 4) matrix, got shape {pose.shape}")
    world = np.column_stack([trees.x_m, trees.y_m, np.full(len(trees), pose[2, 3])])
    cam = (world - pose[:3, 3]) @ pose[:3, :3]
    return np.column_stack([cam[:, :2], trees.diameter_m]).reshape(-1, 3)


def _true_poses(root: Path, n_frames: int) -> FloatArray:
    path = root / POSES_TRUE_FILE
    if not path.is_file():
        raise ValueError(f"{path}: missing (the true poses of a simulated sequence are needed)")
    _, poses = read_poses(path)
    if len(poses) != n_frames:
        raise ValueError(f"{path}: {len(poses)} poses for {n_frames} frames")
    return poses


def _store_frame_indices(root: Path) -> list[int]:
    keys = ArrayStore(root).keys("frames/")
    indices = sorted(int(k.split("/")[1].split(".")[0]) for k in keys if k.endswith(".points"))
    if indices != list(range(len(indices))) or not indices:
        raise ValueError(f"{root}: stored frames must be numbered 0..N-1, found {len(indices)}")
    return indices


def _select(indices: list[int], frames: npt.ArrayLike | None, root: Path) -> list[int]:
    if frames is None:
        return indices
    wanted = [int(f) for f in np.asarray(frames, dtype=np.int64).reshape(-1)]
    bad = [f for f in wanted if not 0 <= f < len(indices)]
    if bad:
        raise ValueError(f"{root}: frames {bad[:5]} out of range 0..{len(indices) - 1}")
    return sorted(set(wanted))


def _check_params(min_trunk_points: int, surface_tolerance_m: float, height_band_m: float) -> None:
    if isinstance(min_trunk_points, bool) or not isinstance(min_trunk_points, int | np.integer):
        raise ValueError(f"min_trunk_points must be an integer >= 1, got {min_trunk_points!r}")
    if min_trunk_points < 1:
        raise ValueError(f"min_trunk_points must be an integer >= 1, got {min_trunk_points!r}")
    for name, value in (
        ("surface_tolerance_m", surface_tolerance_m),
        ("height_band_m", height_band_m),
    ):
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a number > 0, got {value!r}")


def frame_truth(
    path: Path | str,
    *,
    frames: npt.ArrayLike | None = None,
    min_trunk_points: int = 30,
    method: TruthMethod = "auto",
    surface_tolerance_m: float = 0.15,
    height_band_m: float = 1.0,
    depth_tolerance_per_m: float = 0.005,
) -> dict[int, FrameTruth]:
    """The trees each frame really shows, in that frame's true camera frame (module docstring).

    Parameters
    ----------
    path : path-like
        A simulated sequence folder or the store directory of an ingested one.
    frames : array-like of int, optional
        Frame indices to evaluate (0-based); all frames when omitted.
    min_trunk_points : int, default=30
        Trunk pixels (or trunk-surface points) a tree needs in a frame to count as shown, >= 1.
    method : {"auto", "labels", "points"}, default="auto"
        ``"auto"`` is ``"labels"`` for a folder whose frames carry ``instance`` and ``semantic``
        and ``"points"`` for a store. ``"labels"`` on a store, or on a folder without labels,
        is an error.
    surface_tolerance_m : float, default=0.15
        ``"points"`` only: angular and range slack of a trunk point, metres, > 0.
    height_band_m : float, default=1.0
        ``"points"`` only: largest height difference of a point from the camera, metres, > 0.
    depth_tolerance_per_m : float, default=0.005
        ``"points"`` only: extra range slack per square metre of range, 1/m, >= 0 (0.005:
        0.5 m at 10 m).

    Returns
    -------
    dict of int to FrameTruth
        One entry per evaluated frame (frames that show no tree have an empty one).

    Raises
    ------
    ValueError
        For a path that is neither kind, missing or malformed ground truth, a pose count that
        does not match the frames, missing labels for ``"labels"``, or bad parameters.
    """
    _check_params(min_trunk_points, surface_tolerance_m, height_band_m)
    if not (
        isinstance(depth_tolerance_per_m, int | float)
        and math.isfinite(depth_tolerance_per_m)
        and depth_tolerance_per_m >= 0
    ):
        raise ValueError(
            f"depth_tolerance_per_m must be a number >= 0, got {depth_tolerance_per_m!r}"
        )
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    root = _check_root(path)
    trees = world_trees(root)
    if _is_folder(root):
        folder = read_sequence_folder(root)
        indices = _select(list(range(len(folder))), frames, root)
        poses = _true_poses(root, len(folder))
        out: dict[int, FrameTruth] = {}
        for i in indices:
            frame = folder.load_frame(i)
            use = method
            if method == "auto":
                has_labels = frame.instance is not None and frame.semantic is not None
                use = "labels" if has_labels else "points"
            if use == "labels":
                if frame.instance is None or frame.semantic is None:
                    raise ValueError(
                        f"{folder.frame_paths[i]}: no instance/semantic labels (method='labels')"
                    )
                counts = _label_counts(trees, frame.points, frame.instance, frame.semantic)
            else:
                counts = _point_counts(
                    trees, frame.points, poses[i], surface_tolerance_m, height_band_m,
                    depth_tolerance_per_m,
                )  # fmt: skip
            out[i] = _frame_truth(trees, counts, poses[i], min_trunk_points, str(use))
        return out
    if method == "labels":
        raise ValueError(
            f"{root}: an ingested store keeps no per-pixel labels; use method='points' or the "
            "simulated sequence folder"
        )
    indices = _select(_store_frame_indices(root), frames, root)
    n_frames = len(_store_frame_indices(root))
    poses = _true_poses(root, n_frames)
    load = StoredFrames(str(root))
    return _points_truth(
        trees,
        load,
        poses,
        indices,
        min_trunk_points=min_trunk_points,
        surface_tolerance_m=surface_tolerance_m,
        height_band_m=height_band_m,
        depth_tolerance_per_m=depth_tolerance_per_m,
    )


def inventory_trees(inventory: Inventory) -> TruthTrees:
    """A field inventory's trees as :class:`TruthTrees`: ids 1..T in the file's order (the
    inventory's own ids are text), positions as measured (the stem at breast height), heights
    NaN where not measured."""
    trees = inventory.trees
    return TruthTrees(
        ids=np.arange(1, len(trees) + 1, dtype=np.int64),
        x_m=np.array([t.x_m for t in trees], dtype=np.float64),
        y_m=np.array([t.y_m for t in trees], dtype=np.float64),
        diameter_m=np.array([t.dbh_m for t in trees], dtype=np.float64),
        height_m=np.array([t.height_m for t in trees], dtype=np.float64),
    )


def frame_truth_of_trees(
    path: Path | str,
    trees: TruthTrees,
    *,
    frames: npt.ArrayLike | None = None,
    min_trunk_points: int = 30,
    surface_tolerance_m: float = 0.15,
    height_band_m: float = 1.0,
    depth_tolerance_per_m: float = 0.005,
) -> dict[int, FrameTruth]:
    """The trees of ``trees`` (a field inventory) each stored frame shows, ``"points"`` method.

    As :func:`frame_truth` on a store, except that the trees are given and the frames' camera
    frames are the recording's STORED poses (``trajectory/poses``): a real recording has no true
    poses, and the inventory is taken to be in the world frame of those poses. Parameters as in
    :func:`frame_truth`.
    """
    _check_params(min_trunk_points, surface_tolerance_m, height_band_m)
    root = Path(path)
    if not _is_store(root):
        raise ValueError(f"{root}: not an ingested store ({POSES_KEY}.npy)")
    poses = np.asarray(ArrayStore(root).read(POSES_KEY), dtype=np.float64)
    indices = _select(_store_frame_indices(root), frames, root)
    load = StoredFrames(str(root))
    return _points_truth(
        trees,
        load,
        poses,
        indices,
        min_trunk_points=min_trunk_points,
        surface_tolerance_m=surface_tolerance_m,
        height_band_m=height_band_m,
        depth_tolerance_per_m=depth_tolerance_per_m,
    )


def _frame_truth(
    trees: TruthTrees, counts: IntArray, pose: FloatArray, min_points: int, method: str
) -> FrameTruth:
    shown = np.flatnonzero(counts >= min_points)
    order = shown[np.argsort(trees.ids[shown], kind="stable")]
    return FrameTruth(
        ids=trees.ids[order].copy(),
        trees=trees_in_camera(trees, pose)[order],
        trunk_points=counts[order].astype(np.int64),
        method=method,
    )


def _label_counts(
    trees: TruthTrees,
    points: npt.NDArray[np.float32],
    instance: npt.NDArray[np.int32],
    semantic: npt.NDArray[np.uint8],
) -> IntArray:
    """Labelled trunk pixels with a finite point, per tree of ``trees`` (shape (T,))."""
    finite = np.all(np.isfinite(points), axis=-1)
    ids = instance[finite & (semantic == SurfaceClass.TRUNK) & (instance >= 0)].astype(np.int64)
    if len(trees) == 0:
        return np.zeros(0, dtype=np.int64)
    lookup = np.full(int(max(trees.ids.max(), ids.max(initial=0))) + 1, -1, dtype=np.int64)
    lookup[trees.ids] = np.arange(len(trees))
    slots = lookup[ids]
    return np.bincount(slots[slots >= 0], minlength=len(trees)).astype(np.int64)


def _point_counts(
    trees: TruthTrees,
    points: npt.ArrayLike,
    pose: FloatArray,
    tolerance_m: float,
    band_m: float,
    depth_tolerance: float,
) -> IntArray:
    """Finite points on each tree's trunk as the camera sees it, at its height (shape (T,))."""
    if len(trees) == 0:
        return np.zeros(0, dtype=np.int64)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    height = pts @ pose[2, :3]  # world z minus the camera's
    pts = pts[np.abs(height) <= band_m]
    bearing = np.arctan2(pts[:, 1], pts[:, 0])
    rng = np.hypot(pts[:, 0], pts[:, 1])
    order = np.argsort(bearing, kind="stable")
    sorted_bearing = bearing[order]
    cam = trees_in_camera(trees, pose)
    dist = np.hypot(cam[:, 0], cam[:, 1])
    radius = cam[:, 2] / 2
    centre = np.arctan2(cam[:, 1], cam[:, 0])
    half = np.arcsin(np.minimum(1.0, (radius + tolerance_m) / np.maximum(dist, 1e-9)))
    lo = np.searchsorted(sorted_bearing, centre - half, side="left")
    hi = np.searchsorted(sorted_bearing, centre + half, side="right")
    slack = tolerance_m + depth_tolerance * dist * dist
    best = np.full(len(pts), np.inf)
    owner = np.full(len(pts), -1, dtype=np.int64)
    for t in np.flatnonzero((hi > lo) & (dist > radius)):
        idx = order[lo[t] : hi[t]]
        # the seen surface lies between the trunk's front (dist - r) and its sides (~dist)
        gap = np.abs(rng[idx] - (dist[t] - radius[t] / 2))
        take = (gap <= radius[t] / 2 + slack[t]) & (gap < best[idx])
        best[idx[take]] = gap[take]
        owner[idx[take]] = t
    return np.bincount(owner[owner >= 0], minlength=len(trees)).astype(np.int64)


def _points_truth(
    trees: TruthTrees,
    load: StoredFrames,
    poses: npt.NDArray[np.float64],
    indices: Iterable[int],
    *,
    min_trunk_points: int,
    surface_tolerance_m: float,
    height_band_m: float,
    depth_tolerance_per_m: float,
) -> dict[int, FrameTruth]:
    """Per stored frame ``i`` of ``indices``: the trees it shows by their points near the trunk
    surface (``"points"`` method), in the camera frame of ``poses[i]`` (4 x 4, camera -> world)."""
    return {
        i: _frame_truth(
            trees,
            _point_counts(
                trees,
                load.points(i),
                poses[i],
                surface_tolerance_m,
                height_band_m,
                depth_tolerance_per_m,
            ),
            poses[i],
            min_trunk_points,
            "points",
        )
        for i in indices
    }
