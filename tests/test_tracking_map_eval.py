"""Tree map against the world's trees: found / missed / false, errors, the near-path filter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.evaluation.tree_map_eval import distance_to_path, evaluate_tree_map
from pipeline.evaluation.truth import TruthTrees
from pipeline.tracking import TreeMap


def _truth() -> TruthTrees:
    return TruthTrees(
        ids=np.array([0, 1, 2, 3]),
        x_m=np.array([0.0, 4.0, 8.0, 20.0]),
        y_m=np.array([2.0, -3.0, 2.0, 10.0]),
        diameter_m=np.array([0.2, 0.3, 0.4, 0.5]),
        height_m=np.full(4, 10.0),
    )


def _map(xy: list[tuple[float, float]], d: list[float]) -> TreeMap:
    n = len(xy)
    arr = np.array(xy, dtype=np.float64).reshape(-1, 2)
    return TreeMap(
        ids=np.arange(10, 10 + n), x_m=arr[:, 0], y_m=arr[:, 1], diameter_m=np.array(d),
        diameter_sd_m=np.full(n, 0.01), observations=np.full(n, 5), first_frame=np.zeros(n, int),
        last_frame=np.full(n, 9), z_bottom_m=np.zeros(n), height_m=np.full(n, 5.0),
    )  # fmt: skip


def test_found_missed_false_and_errors() -> None:
    # map: tree 0 off by (0.3, 0.4), tree 1 exact, one false tree near the path, one far away
    tree_map = _map([(0.3, 2.4), (4.0, -3.0), (12.0, 0.0), (30.0, 30.0)], [0.25, 0.28, 0.3, 0.3])
    path = np.column_stack([np.linspace(0, 10, 11), np.zeros(11)])
    ev = evaluate_tree_map(tree_map, _truth(), path_xy=path)
    assert ev.truth_ids.tolist() == [0, 1] and ev.map_ids.tolist() == [10, 11]
    np.testing.assert_allclose(ev.position_error_m, [0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(ev.diameter_error_m, [0.05, -0.02], atol=1e-12)
    assert ev.missed_ids.tolist() == [2, 3] and ev.false_ids.tolist() == [12, 13]
    a = ev.all_trees
    assert (a.truth_trees, a.map_trees, a.found, a.missed, a.false) == (4, 4, 2, 2, 2)
    assert a.position_error_m[0] == pytest.approx(0.25)
    assert a.diameter_error_m[0] == pytest.approx(0.035)
    assert a.diameter_bias_m == pytest.approx(0.015)
    # near the path (7 m): trees 0, 1, 2; map trees 10, 11 (paired) and 12 (2 m from the path)
    n = ev.near_path
    assert n is not None
    assert (n.truth_trees, n.map_trees, n.found, n.missed, n.false) == (3, 3, 2, 1, 1)
    assert n.recall == pytest.approx(2 / 3) and n.precision == pytest.approx(2 / 3)
    assert n.as_dict()["median_position_error_m"] == pytest.approx(0.25)


def test_match_distance_and_empty_map() -> None:
    tree_map = _map([(0.0, 3.2)], [0.2])
    assert evaluate_tree_map(tree_map, _truth()).all_trees.found == 0
    assert evaluate_tree_map(tree_map, _truth(), match_distance_m=1.5).all_trees.found == 1
    empty = evaluate_tree_map(TreeMap.empty(), _truth())
    assert empty.all_trees.missed == 4 and math.isnan(empty.all_trees.position_error_m[0])
    assert empty.near_path is None
    with pytest.raises(ValueError, match="near_path_m"):
        evaluate_tree_map(tree_map, _truth(), near_path_m=-1.0)


def test_distance_to_path() -> None:
    path = [[0.0, 0.0], [10.0, 0.0]]
    np.testing.assert_allclose(distance_to_path([[0.0, 3.0], [13.0, 4.0]], path), [3.0, 5.0])
    with pytest.raises(ValueError, match="at least one"):
        distance_to_path([[0.0, 0.0]], np.zeros((0, 2)))
