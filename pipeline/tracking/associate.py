"""Global nearest-neighbour data association: Hungarian assignment inside a chi-square gate."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

__all__ = ["Assignment", "associate"]

IntArray = npt.NDArray[np.intp]

#: Cost of a pair outside the gate inside the assignment problem: larger than any gated sum.
_OUTSIDE = 1e12


@dataclass(frozen=True, eq=False)
class Assignment:
    """Result of :func:`associate`.

    Attributes
    ----------
    tracks, detections : ndarray of shape (K,), intp
        Pair ``k`` is track ``tracks[k]`` with detection ``detections[k]``; by increasing track.
    unmatched_tracks, unmatched_detections : ndarray, intp
        The rows and columns of the cost matrix left without a partner, increasing.
    """

    tracks: IntArray
    detections: IntArray
    unmatched_tracks: IntArray
    unmatched_detections: IntArray


def associate(
    d2: npt.ArrayLike, gate: float, *, row_penalty: npt.ArrayLike | None = None
) -> Assignment:
    """Pair tracks (rows) with detections (columns) of the squared distances ``d2``.

    Only pairs with ``d2 <= gate`` may be formed. Among the assignments with the most such pairs
    the one with the smallest total ``d2`` is taken (the Hungarian algorithm,
    ``scipy.optimize.linear_sum_assignment``, on ``d2`` with pairs outside the gate priced above
    any gated total). When no track has two gated detections and no detection two gated tracks,
    that assignment is simply every gated pair, and the Hungarian step is skipped.

    Parameters
    ----------
    d2 : array-like of shape (N, M)
        Squared Mahalanobis distances, >= 0 (NaN counts as outside the gate).
    gate : float
        Largest admissible ``d2``, > 0.
    row_penalty : array-like of shape (N,), optional
        Added to the cost of every pair of a row in the assignment (not to the gate test):
        with ``gate`` for tentative tracks and 0 for confirmed ones, confirmed tracks win
        conflicts.
    """
    cost = np.asarray(d2, dtype=np.float64)
    if cost.ndim != 2:
        raise ValueError(f"d2 must have shape (N, M), got {cost.shape}")
    if not gate > 0:
        raise ValueError(f"gate must be > 0, got {gate!r}")
    n, m = cost.shape
    inside = cost <= gate
    if n == 0 or m == 0 or not inside.any():
        return Assignment(_empty(), _empty(), np.arange(n), np.arange(m))
    if inside.sum(axis=0).max() <= 1 and inside.sum(axis=1).max() <= 1:
        rows, cols = np.nonzero(inside)
    else:
        priced = cost if row_penalty is None else cost + np.asarray(row_penalty)[:, None]
        rows, cols = linear_sum_assignment(np.where(inside, priced, _OUTSIDE))
        keep = inside[rows, cols]
        rows, cols = rows[keep], cols[keep]
    free_rows = np.ones(n, dtype=bool)
    free_rows[rows] = False
    free_cols = np.ones(m, dtype=bool)
    free_cols[cols] = False
    return Assignment(
        rows.astype(np.intp),
        cols.astype(np.intp),
        np.flatnonzero(free_rows),
        np.flatnonzero(free_cols),
    )


def _empty() -> IntArray:
    return np.zeros(0, dtype=np.intp)
