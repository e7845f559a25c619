"""A tree map against the world's trees: trees found, missed and false; position and diameter
errors per tree.

Mapped trees and true trees (world frame, metres) are paired one to one by linear assignment on
their 2-D centre distance, pairs farther apart than ``match_distance_m`` not allowed
(:func:`pipeline.evaluation.detection.match_clusters`). A paired true tree is *found*, an unpaired
one *missed*, an unpaired mapped tree *false*.

Near the path
    A walk only sees the trees along it, so the figures are also given for the true trees that
    came within ``near_path_m`` (default 7 m, horizontally) of a camera position of the walk, and
    for the mapped trees that are paired with one of them or, unpaired, lie themselves within
    ``near_path_m`` of the path.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from pipeline.evaluation.detection import match_clusters
from pipeline.evaluation.truth import TruthTrees
from pipeline.tracking.tree_map import TreeMap

__all__ = ["TreeMapEvaluation", "TreeMapScores", "distance_to_path", "evaluate_tree_map"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class TreeMapScores:
    """Counts and error summaries of one selection of trees (NaN without pairs).

    ``*_error_m`` are ``(median, 90th percentile, max)`` of the absolute errors, metres;
    ``diameter_bias_m`` is the mean signed error (map minus truth).
    """

    truth_trees: int
    map_trees: int
    found: int
    missed: int
    false: int
    position_error_m: tuple[float, float, float]
    diameter_error_m: tuple[float, float, float]
    diameter_bias_m: float

    @property
    def recall(self) -> float:
        return self.found / self.truth_trees if self.truth_trees else math.nan

    @property
    def precision(self) -> float:
        total = self.found + self.false
        return self.found / total if total else math.nan

    def as_dict(self) -> dict[str, float | int]:
        out: dict[str, float | int] = {}
        for key, value in asdict(self).items():
            if isinstance(value, tuple):
                for name, v in zip(("median", "p90", "max"), value, strict=True):
                    out[f"{name}_{key}"] = v
            else:
                out[key] = value
        out["recall"], out["precision"] = self.recall, self.precision
        return out


@dataclass(frozen=True, eq=False)
class TreeMapEvaluation:
    """Per-pair details and the summaries (module docstring).

    Attributes
    ----------
    truth_ids, map_ids : ndarray of shape (P,), int64
        The paired trees.
    position_error_m : ndarray of shape (P,)
        Centre distance of each pair, metres.
    diameter_error_m : ndarray of shape (P,)
        Mapped minus true diameter, metres.
    missed_ids, false_ids : ndarray of int64
        True trees without a mapped one; mapped trees without a true one.
    all_trees : TreeMapScores
    near_path : TreeMapScores or None
        The trees near the path (None when no path was given).
    match_distance_m, near_path_m : float
    """

    truth_ids: IntArray
    map_ids: IntArray
    position_error_m: FloatArray
    diameter_error_m: FloatArray
    missed_ids: IntArray
    false_ids: IntArray
    all_trees: TreeMapScores
    near_path: TreeMapScores | None
    match_distance_m: float
    near_path_m: float


def distance_to_path(xy: npt.ArrayLike, path_xy: npt.ArrayLike) -> FloatArray:
    """Horizontal distance of each point (N, 2) to the nearest of the path's points (K, 2), m."""
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    path = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    if len(path) == 0:
        raise ValueError("the path needs at least one position")
    if len(pts) == 0:
        return np.zeros(0)
    return np.asarray(cKDTree(path).query(pts)[0], dtype=np.float64)


def _spread(values: FloatArray) -> tuple[float, float, float]:
    if len(values) == 0:
        return (math.nan, math.nan, math.nan)
    a = np.abs(values)
    return (float(np.median(a)), float(np.percentile(a, 90)), float(a.max()))


def _scores(
    truth_sel: npt.NDArray[np.bool_],
    map_sel: npt.NDArray[np.bool_],
    pairs: npt.NDArray[np.intp],
    pos: FloatArray,
    dd: FloatArray,
) -> TreeMapScores:
    keep = truth_sel[pairs[:, 1]] if len(pairs) else np.zeros(0, dtype=bool)
    found = int(keep.sum())
    paired_map = np.zeros(len(map_sel), dtype=bool)
    if len(pairs):
        paired_map[pairs[:, 0]] = True
    false = int(np.count_nonzero(map_sel & ~paired_map))
    return TreeMapScores(
        truth_trees=int(truth_sel.sum()),
        map_trees=int(map_sel.sum()),
        found=found,
        missed=int(truth_sel.sum()) - found,
        false=false,
        position_error_m=_spread(pos[keep]),
        diameter_error_m=_spread(dd[keep]),
        diameter_bias_m=float(dd[keep].mean()) if found else math.nan,
    )


def evaluate_tree_map(
    tree_map: TreeMap,
    truth: TruthTrees,
    *,
    path_xy: npt.ArrayLike | None = None,
    near_path_m: float = 7.0,
    match_distance_m: float = 1.0,
) -> TreeMapEvaluation:
    """Score a tree map against the true trees (module docstring).

    Parameters
    ----------
    tree_map : TreeMap
        Mapped trees, world frame.
    truth : TruthTrees
        True trees, world frame (:func:`pipeline.evaluation.truth.world_trees`).
    path_xy : array-like of shape (K, 2), optional
        Camera positions of the walk (world x, y, metres), e.g. ``poses[:, :2, 3]``; gives
        :attr:`TreeMapEvaluation.near_path`.
    near_path_m : float, default=7.0
        Distance from the path of the trees counted as near it, metres, > 0.
    match_distance_m : float, default=1.0
        Largest centre distance of a pair, metres, > 0.
    """
    for name, value in (("near_path_m", near_path_m), ("match_distance_m", match_distance_m)):
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a number > 0, got {value!r}")
    m = match_clusters(tree_map.xy, truth.xy, max_distance_m=match_distance_m)
    pairs = np.asarray(m.pairs, dtype=np.intp).reshape(-1, 2)
    pos = np.hypot(*(tree_map.xy[pairs[:, 0]] - truth.xy[pairs[:, 1]]).T).reshape(-1)
    dd = (tree_map.diameter_m[pairs[:, 0]] - truth.diameter_m[pairs[:, 1]]).reshape(-1)
    n_map, n_truth = len(tree_map), len(truth)
    all_trees = _scores(np.ones(n_truth, bool), np.ones(n_map, bool), pairs, pos, dd)
    near = None
    if path_xy is not None:
        truth_near = distance_to_path(truth.xy, path_xy) <= near_path_m
        map_near = distance_to_path(tree_map.xy, path_xy) <= near_path_m
        if len(pairs):  # a paired mapped tree counts where its true tree does
            map_near[pairs[:, 0]] = truth_near[pairs[:, 1]]
        near = _scores(truth_near, map_near, pairs, pos, dd)
    return TreeMapEvaluation(
        truth_ids=truth.ids[pairs[:, 1]],
        map_ids=tree_map.ids[pairs[:, 0]],
        position_error_m=pos,
        diameter_error_m=dd,
        missed_ids=truth.ids[np.asarray(m.misses, dtype=np.intp)],
        false_ids=tree_map.ids[np.asarray(m.false_positives, dtype=np.intp)],
        all_trees=all_trees,
        near_path=near,
        match_distance_m=float(match_distance_m),
        near_path_m=float(near_path_m),
    )
