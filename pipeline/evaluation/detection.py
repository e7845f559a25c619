"""Tree detection against ground truth: Hungarian matching, recall, false clusters, DBH errors.

A proposed cluster is represented by one horizontal position (its trunk centre, or its box
centre); a ground-truth tree by its stem position. :func:`match_clusters` pairs them one to one
by linear assignment (Hungarian) on the x-y distance, allowing only pairs within
``max_distance_m``: among all matchings with the most pairs it takes the one with the least total
distance. Unpaired clusters are false positives, unpaired trees are misses.

Trees may be marked as not *evaluated* (e.g. never observable from the walk): they still take
part in the matching, so a cluster on such a tree is not a false positive, but they do not count
towards recall (a cluster on one is reported as ``extra``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

__all__ = ["DbhStats", "DetectionMetrics", "Matching", "dbh_errors", "detection_metrics",
           "match_clusters"]  # fmt: skip

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]


@dataclass(frozen=True, eq=False)
class Matching:
    """Result of :func:`match_clusters` (indices into the given arrays).

    Attributes
    ----------
    pairs : ndarray of shape (P, 2), intp
        ``[cluster_index, tree_index]`` rows, by increasing cluster index.
    distances_m : ndarray of shape (P,), float64
        x-y distance of each pair, metres.
    false_positives : ndarray of shape (F,), intp
        Unpaired clusters, ascending.
    misses : ndarray of shape (M,), intp
        Unpaired trees, ascending.
    """

    pairs: IntArray
    distances_m: FloatArray
    false_positives: IntArray
    misses: IntArray

    def tree_of(self) -> dict[int, int]:
        """Cluster index -> tree index of every pair."""
        return {int(c): int(t) for c, t in self.pairs}


def _xy(values: npt.ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 2))
    if arr.ndim != 2 or arr.shape[1] < 2:
        raise ValueError(
            f"{name} must have shape (N, 2) (or (N, 3): z is ignored), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr[:, :2])):
        raise ValueError(f"{name} must be finite")
    return arr[:, :2]


def match_clusters(
    clusters_xy: npt.ArrayLike, trees_xy: npt.ArrayLike, max_distance_m: float = 0.5
) -> Matching:
    """Pair clusters with ground-truth trees one to one (module docstring).

    Parameters
    ----------
    clusters_xy : array-like of shape (N, 2)
        Cluster positions (trunk centres or box centres), world x-y, metres.
    trees_xy : array-like of shape (M, 2)
        Ground-truth stem positions, world x-y, metres.
    max_distance_m : float, default=0.5
        Pairs farther apart than this are not allowed, metres, > 0.
    """
    if not (math.isfinite(max_distance_m) and max_distance_m > 0):
        raise ValueError(f"max_distance_m must be > 0, got {max_distance_m}")
    c, t = _xy(clusters_xy, "clusters_xy"), _xy(trees_xy, "trees_xy")
    empty = np.zeros(0, dtype=np.intp)
    if len(c) == 0 or len(t) == 0:
        return Matching(np.zeros((0, 2), np.intp), np.zeros(0), np.arange(len(c)),
                        np.arange(len(t)))  # fmt: skip
    dist = np.hypot(c[:, None, 0] - t[None, :, 0], c[:, None, 1] - t[None, :, 1])
    allowed = dist <= max_distance_m
    # Any disallowed pair costs more than every allowed matching together: the assignment first
    # maximises the number of allowed pairs, then minimises their total distance.
    big = max_distance_m * (min(len(c), len(t)) + 1) + 1.0
    rows, cols = linear_sum_assignment(np.where(allowed, dist, big))
    ok = allowed[rows, cols]
    rows, cols = rows[ok], cols[ok]
    order = np.argsort(rows)
    rows, cols = rows[order].astype(np.intp), cols[order].astype(np.intp)
    fp = np.setdiff1d(np.arange(len(c)), rows).astype(np.intp)
    miss = np.setdiff1d(np.arange(len(t)), cols).astype(np.intp)
    pairs = np.column_stack([rows, cols]) if len(rows) else np.zeros((0, 2), np.intp)
    return Matching(pairs, dist[rows, cols], fp if len(fp) else empty,
                    miss if len(miss) else empty)  # fmt: skip


@dataclass(frozen=True)
class DetectionMetrics:
    """Counts and rates of one matching.

    Attributes
    ----------
    trees : int
        Evaluated ground-truth trees.
    found : int
        Evaluated trees paired with a cluster.
    recall : float
        ``found / trees`` (1.0 when there are no trees).
    proposed : int
        Clusters.
    false_clusters : int
        Clusters paired with no tree.
    false_rate : float
        ``false_clusters / proposed`` (0.0 when there are no clusters).
    extra : int
        Clusters paired with a tree that is not evaluated.
    """

    trees: int
    found: int
    recall: float
    proposed: int
    false_clusters: int
    false_rate: float
    extra: int


def _evaluated(evaluated: npt.ArrayLike | None, n_trees: int) -> npt.NDArray[np.bool_]:
    if evaluated is None:
        return np.ones(n_trees, dtype=bool)
    mask = np.asarray(evaluated, dtype=bool)
    if mask.shape != (n_trees,):
        raise ValueError(f"evaluated must have shape ({n_trees},), got {mask.shape}")
    return mask


def detection_metrics(
    matching: Matching, n_clusters: int, n_trees: int, evaluated: npt.ArrayLike | None = None
) -> DetectionMetrics:
    """Recall and false-cluster rate of ``matching`` over ``n_clusters`` and ``n_trees``.

    ``evaluated`` (shape ``(n_trees,)``, bool) marks the trees that count; default all.
    """
    mask = _evaluated(evaluated, n_trees)
    matched_trees = matching.pairs[:, 1]
    found = int(np.count_nonzero(mask[matched_trees]))
    trees = int(np.count_nonzero(mask))
    false = len(matching.false_positives)
    return DetectionMetrics(
        trees=trees,
        found=found,
        recall=found / trees if trees else 1.0,
        proposed=int(n_clusters),
        false_clusters=false,
        false_rate=false / n_clusters if n_clusters else 0.0,
        extra=len(matched_trees) - found,
    )


@dataclass(frozen=True)
class DbhStats:
    """Errors ``estimate - truth`` of the matched, evaluated trees' diameters (metres).

    ``count`` pairs had an estimate, ``missing`` had none (the statistics are NaN when
    ``count`` is 0).
    """

    count: int
    missing: int
    mae_m: float
    rmse_m: float
    bias_m: float
    median_abs_m: float
    max_abs_m: float


def dbh_errors(
    matching: Matching,
    estimated_dbh_m: npt.ArrayLike,
    true_dbh_m: npt.ArrayLike,
    evaluated: npt.ArrayLike | None = None,
) -> DbhStats:
    """DBH error statistics over the pairs of ``matching``.

    Parameters
    ----------
    matching : Matching
    estimated_dbh_m : array-like of shape (N,)
        Per cluster, NaN where it has no estimate.
    true_dbh_m : array-like of shape (M,)
        Per tree.
    evaluated : array-like of shape (M,), bool, optional
        Trees that count; default all.
    """
    est = np.asarray(estimated_dbh_m, dtype=np.float64).reshape(-1)
    true = np.asarray(true_dbh_m, dtype=np.float64).reshape(-1)
    mask = _evaluated(evaluated, len(true))
    pairs = matching.pairs[mask[matching.pairs[:, 1]]] if len(matching.pairs) else matching.pairs
    values = est[pairs[:, 0]] - true[pairs[:, 1]]
    have = np.isfinite(values)
    err = values[have]
    nan = float("nan")
    if len(err) == 0:
        return DbhStats(0, len(values), nan, nan, nan, nan, nan)
    return DbhStats(
        count=len(err),
        missing=int(np.count_nonzero(~have)),
        mae_m=float(np.mean(np.abs(err))),
        rmse_m=float(np.sqrt(np.mean(err**2))),
        bias_m=float(np.mean(err)),
        median_abs_m=float(np.median(np.abs(err))),
        max_abs_m=float(np.max(np.abs(err))),
    )
