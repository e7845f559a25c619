"""Run-to-run carry-over: which cluster of a new clustering run is the same tree as one of the last.

Review work (accepted, deleted, drawn by hand) is made on one run of a sequence's map; the next run
(new parameters, a refined map) proposes new clusters. A reviewed cluster of the previous run hands
its decision to the new cluster whose x-y footprint overlaps it most (at least ``min_overlap`` of
the smaller footprint, :func:`~pipeline.geometry.boxes.footprint_overlap`); each new cluster takes
at most one. A hand-drawn cluster that matches none is re-created from the new map's points inside
its box (:func:`redrawn_points`). Pure: the clustering service applies the plan to its rows.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.geometry.boxes import Box3D, footprint_overlap
from pipeline.types import BoolArray, FloatArray, Int32Array

MATCH_MIN_OVERLAP = 0.3
"""Least footprint overlap (of the smaller footprint, 0..1) of the same tree in two runs."""


@dataclass(frozen=True)
class CarryPlan:
    """How the previous run's reviewed clusters map onto a new run's clusters.

    Attributes
    ----------
    matches : tuple of (int, int)
        ``(old index, new index)`` pairs, in the order of the old clusters: the new cluster takes
        the old one's decision.
    unmatched : tuple of int
        Old indices that match no new cluster (hand-drawn ones among them are to be redrawn).
    """

    matches: tuple[tuple[int, int], ...]
    unmatched: tuple[int, ...]


def plan_carry_over(
    old_boxes: Sequence[Box3D],
    new_boxes: Sequence[Box3D],
    *,
    new_is_manual: Sequence[bool],
    min_overlap: float = MATCH_MIN_OVERLAP,
) -> CarryPlan:
    """Match each old cluster, in order, to the free new cluster its footprint overlaps most.

    Parameters
    ----------
    old_boxes : sequence of Box3D
        The previous run's reviewed or hand-drawn clusters (world frame, metres).
    new_boxes : sequence of Box3D
        The new run's clusters.
    new_is_manual : sequence of bool
        Per new cluster: drawn by hand (never matched).
    min_overlap : float
        Least footprint overlap of a match, 0..1; ties go to the later new cluster.

    Returns
    -------
    CarryPlan
    """
    if len(new_is_manual) != len(new_boxes):
        raise ValueError(
            f"new_is_manual has {len(new_is_manual)} entries for {len(new_boxes)} new boxes"
        )
    if not 0.0 <= min_overlap <= 1.0:
        raise ValueError(f"min_overlap must be in [0, 1], got {min_overlap!r}")
    taken: set[int] = set()
    matches: list[tuple[int, int]] = []
    unmatched: list[int] = []
    for o, old in enumerate(old_boxes):
        best, best_overlap = None, min_overlap
        for i, new in enumerate(new_boxes):
            if i in taken or new_is_manual[i]:
                continue
            overlap = footprint_overlap(old, new)
            if overlap >= best_overlap:
                best, best_overlap = i, overlap
        if best is None:
            unmatched.append(o)
        else:
            taken.add(best)
            matches.append((o, best))
    return CarryPlan(matches=tuple(matches), unmatched=tuple(unmatched))


def redrawn_points(
    box: Box3D, points: FloatArray, labels: Int32Array, ground: BoolArray
) -> BoolArray:
    """Mask of the (N, 3) map ``points`` a hand-drawn ``box`` takes in a new run.

    The points inside the box that are not ``ground`` (N,) and in no cluster (``labels`` (N,) < 0).
    """
    return np.asarray(box.contains(points) & ~ground & (labels < 0), dtype=np.bool_)
