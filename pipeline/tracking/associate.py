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
    n_tracks, n_detections : int
        The shape of the cost matrix.
    """

    tracks: IntArray
    detections: IntArray
    n_tracks: int
    n_detections: int

    @property
    def unmatched_tracks(self) -> IntArray:
        """Rows without a partner, increasing."""
        return _free(self.tracks, self.n_tracks)

    @property
    def unmatched_detections(self) -> IntArray:
        """Columns without a partner, increasing."""
        return _free(self.detections, self.n_detections)


def _free(used: IntArray, n: int) -> IntArray:
    mask = np.ones(n, dtype=bool)
    mask[used] = False
    return np.flatnonzero(mask)


def associate(
    d2: npt.ArrayLike, gate: float, *, row_penalty: npt.ArrayLike | None = None
) -> Assignment:
    """Pair tracks (rows) with detections (columns) of the squared distances ``d2``.

    Only pairs with ``d2 <= gate`` may be formed. Among the assignments with the most such pairs
    the one with the smallest total ``d2`` (plus ``row_penalty``) is taken: the Hungarian
    algorithm, ``scipy.optimize.linear_sum_assignment``, with pairs outside the gate priced above
    any gated total. A gated pair whose track has no other gated detection and whose detection no
    other gated track is part of every such assignment; the Hungarian algorithm only runs on the
    tracks and detections left (none, in the common case of well separated trees).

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
    rows, cols = np.nonzero(cost <= gate)
    if len(rows) == 0:
        return Assignment(_EMPTY, _EMPTY, n, m)
    single = (np.bincount(rows, minlength=n)[rows] == 1) & (
        np.bincount(cols, minlength=m)[cols] == 1
    )
    if not single.all():
        busy_rows, busy_cols = np.unique(rows[~single]), np.unique(cols[~single])
        sub = cost[busy_rows[:, None], busy_cols]
        inside = sub <= gate
        if row_penalty is not None:
            sub = sub + np.asarray(row_penalty, dtype=np.float64)[busy_rows, None]
        r, c = linear_sum_assignment(np.where(inside, sub, _OUTSIDE))
        keep = inside[r, c]
        rows = np.concatenate([rows[single], busy_rows[r[keep]]])
        cols = np.concatenate([cols[single], busy_cols[c[keep]]])
        order = np.argsort(rows, kind="stable")
        rows, cols = rows[order], cols[order]
    return Assignment(rows.astype(np.intp), cols.astype(np.intp), n, m)


_EMPTY = np.zeros(0, dtype=np.intp)
_EMPTY.setflags(write=False)
