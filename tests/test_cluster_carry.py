"""Run-to-run carry-over (``pipeline.cluster.carry``) and ``footprint_overlap``: exact toy cases."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.cluster.carry import MATCH_MIN_OVERLAP, plan_carry_over, redrawn_points
from pipeline.geometry.boxes import Box3D, footprint_overlap


def _box(x: float, y: float, dx: float = 1.0, dy: float = 1.0) -> Box3D:
    return Box3D(x, y, 1.0, dx, dy, 2.0, 0.0)


def test_footprint_overlap_is_relative_to_the_smaller_footprint() -> None:
    assert footprint_overlap(_box(0, 0), _box(0.5, 0)) == 0.5
    assert footprint_overlap(_box(0, 0, 2, 2), _box(0.5, 0.5)) == 1.0  # inside the larger one
    assert footprint_overlap(_box(0, 0), _box(3, 0)) == 0.0
    assert footprint_overlap(_box(0, 0, 0, 1), _box(0, 0)) == 0.0  # an empty footprint


def test_each_old_cluster_takes_the_free_new_cluster_it_overlaps_most() -> None:
    old = [_box(0, 0), _box(0.2, 0), _box(10, 10)]
    new = [_box(0.6, 0), _box(0.1, 0), _box(5, 5)]
    plan = plan_carry_over(old, new, new_is_manual=[False, False, False])
    # old 0 takes new 1 (overlap 0.9); old 1 then gets new 0 (0.6); old 2 overlaps nothing
    assert plan.matches == ((0, 1), (1, 0))
    assert plan.unmatched == (2,)


def test_manual_new_clusters_and_small_overlaps_never_match() -> None:
    old = [_box(0, 0)]
    assert plan_carry_over(old, [_box(0, 0)], new_is_manual=[True]).unmatched == (0,)
    below = _box(1.0 - MATCH_MIN_OVERLAP + 0.01, 0)  # overlap just under the threshold
    assert plan_carry_over(old, [below], new_is_manual=[False]).matches == ()
    at = _box(0.5, 0)
    assert plan_carry_over(old, [at], new_is_manual=[False], min_overlap=0.5).matches == ((0, 0),)


def test_ties_go_to_the_later_new_cluster() -> None:
    plan = plan_carry_over([_box(0, 0)], [_box(0.5, 0), _box(-0.5, 0)], new_is_manual=[False] * 2)
    assert plan.matches == ((0, 1),)


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="new_is_manual has 1 entries for 2 new boxes"):
        plan_carry_over([], [_box(0, 0), _box(1, 1)], new_is_manual=[False])
    with pytest.raises(ValueError, match=r"min_overlap must be in \[0, 1\]"):
        plan_carry_over([], [], new_is_manual=[], min_overlap=1.5)


def test_a_drawn_box_takes_the_free_non_ground_points_inside_it() -> None:
    points = np.array([[0, 0, 1], [0.2, 0, 1], [0.3, 0, 1], [0.1, 0, 0.1], [3, 0, 1]], float)
    labels = np.array([-1, 4, -1, -1, -1], np.int32)
    ground = np.array([False, False, False, True, False])
    mask = redrawn_points(_box(0, 0), points, labels, ground)
    assert mask.tolist() == [True, False, True, False, False]
