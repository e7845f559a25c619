"""Evaluation against ground truth: matching, detection metrics, DBH errors, label errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.evaluation import (
    dbh_errors,
    detection_metrics,
    hull_vertices,
    label_errors,
    match_clusters,
    observable_trees,
)
from pipeline.geometry.boxes import Box3D
from pipeline.labels import FrameLabel
from pipeline.sim import CameraIntrinsics, HeightField, SceneConfig
from pipeline.sim.primitives import ConeSet, EllipsoidSet, SurfaceClass
from pipeline.sim.scene import Scene, Tree
from pipeline.sim.truth import seen_trunks

# ---------------------------------------------------------------- matching and detection


def test_match_pairs_within_the_distance_and_lists_the_rest() -> None:
    clusters = [[0.0, 0.0], [1.0, 0.0], [5.0, 5.0]]
    trees = [[0.1, 0.0], [1.0, 0.2], [3.0, 3.0]]
    m = match_clusters(clusters, trees, max_distance_m=0.5)
    assert m.pairs.tolist() == [[0, 0], [1, 1]]
    np.testing.assert_allclose(m.distances_m, [0.1, 0.2])
    assert m.false_positives.tolist() == [2]
    assert m.misses.tolist() == [2]
    assert m.tree_of() == {0: 0, 1: 1}


def test_hungarian_takes_the_most_pairs_not_the_nearest_first() -> None:
    # Greedy nearest-first pairs B with T1 (0.15 m) and leaves A and T2 (0.75 m apart) alone;
    # the assignment pairs A-T1 and B-T2 (0.3 m each).
    m = match_clusters([[0.0, 0.0], [0.45, 0.0]], [[0.3, 0.0], [0.75, 0.0]], max_distance_m=0.5)
    assert m.pairs.tolist() == [[0, 0], [1, 1]]
    np.testing.assert_allclose(m.distances_m, [0.3, 0.3])
    assert len(m.false_positives) == 0 and len(m.misses) == 0
    # Among the matchings with the most pairs, the least total distance wins.
    m = match_clusters([[0.0, 0.0], [1.0, 0.0]], [[0.9, 0.0], [0.1, 0.0]], max_distance_m=2.0)
    assert m.pairs.tolist() == [[0, 1], [1, 0]]


def test_match_distance_gate_z_ignored_and_empty_inputs() -> None:
    m = match_clusters([[0.0, 0.0, 7.0]], [[0.5, 0.0]], max_distance_m=0.5)
    assert m.pairs.tolist() == [[0, 0]]  # exactly at the limit counts; z is ignored
    m = match_clusters([[0.0, 0.0]], [[0.5001, 0.0]], max_distance_m=0.5)
    assert m.pairs.shape == (0, 2) and m.false_positives.tolist() == [0]
    assert m.misses.tolist() == [0]
    m = match_clusters(np.zeros((0, 2)), [[1.0, 1.0], [2.0, 2.0]])
    assert m.misses.tolist() == [0, 1] and len(m.false_positives) == 0
    with pytest.raises(ValueError, match="max_distance_m"):
        match_clusters([[0.0, 0.0]], [[0.0, 0.0]], max_distance_m=0.0)
    with pytest.raises(ValueError, match="finite"):
        match_clusters([[np.nan, 0.0]], [[0.0, 0.0]])


def test_detection_metrics_count_only_evaluated_trees() -> None:
    clusters = [[0.0, 0.0], [2.0, 0.0], [4.0, 0.0], [9.0, 9.0]]
    trees = [[0.0, 0.1], [2.0, 0.1], [4.0, 0.1], [6.0, 0.0], [8.0, 0.0]]
    m = match_clusters(clusters, trees)
    evaluated = [True, True, False, True, True]  # tree 2 was never observable
    d = detection_metrics(m, len(clusters), len(trees), evaluated)
    assert (d.trees, d.found, d.proposed, d.false_clusters, d.extra) == (4, 2, 4, 1, 1)
    assert d.recall == pytest.approx(0.5)
    assert d.false_rate == pytest.approx(0.25)
    everything = detection_metrics(m, len(clusters), len(trees))
    assert (everything.trees, everything.found, everything.extra) == (5, 3, 0)
    none = detection_metrics(match_clusters(np.zeros((0, 2)), np.zeros((0, 2))), 0, 0)
    assert (none.recall, none.false_rate) == (1.0, 0.0)
    with pytest.raises(ValueError, match="evaluated"):
        detection_metrics(m, 4, 5, [True])


def test_dbh_errors_of_matched_evaluated_trees() -> None:
    m = match_clusters([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0], [6.0, 0.0]],
                       [[0.0, 0.0], [2.0, 0.0], [4.0, 0.0], [6.0, 0.0]])  # fmt: skip
    est = [0.22, 0.28, np.nan, 0.50]
    true = [0.20, 0.30, 0.40, 0.10]
    s = dbh_errors(m, est, true, evaluated=[True, True, True, False])
    assert (s.count, s.missing) == (2, 1)  # tree 3 not evaluated; cluster 2 has no DBH
    assert s.mae_m == pytest.approx(0.02)
    assert s.bias_m == pytest.approx(0.0)
    assert s.rmse_m == pytest.approx(0.02)
    assert s.max_abs_m == pytest.approx(0.02)
    assert math.isnan(dbh_errors(m, [np.nan] * 4, true).mae_m)


def test_observable_trees_need_enough_frames_at_breast_height() -> None:
    breast = np.array([[0, 5, 1], [0, 5, 0], [2, 5, 1], [0, 5, 1]])
    assert observable_trees(breast, min_frames=3).tolist() == [False, True, True]
    assert observable_trees(breast, min_frames=1, min_pixels=2).tolist() == [True, True, False]
    with pytest.raises(ValueError, match="min_frames and min_pixels"):
        observable_trees(breast, min_frames=0)


def test_hull_vertices_of_a_filled_cube() -> None:
    g = np.linspace(0.0, 1.0, 5)
    cube = np.stack(np.meshgrid(g, g, g), axis=-1).reshape(-1, 3)
    vertices = hull_vertices(cube)
    assert len(vertices) == 8
    assert {tuple(v) for v in vertices} == {
        (x, y, z) for x in (0, 1) for y in (0, 1) for z in (0, 1)
    }
    assert hull_vertices(cube[:3]).shape == (3, 3)  # too few for a hull: all points


# ---------------------------------------------------------------- label errors


def _box_points(lo: list[float], hi: list[float]) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                     for z in (lo[2], hi[2])])  # fmt: skip


def test_label_errors_exact_per_bin_with_missing_and_false_labels() -> None:
    # Tree 4's seen trunk fills the world box [1, 2] x [-0.5, 0.5] x [0, 1].
    gt = {4: _box_points([1.0, -0.5, 0.0], [2.0, 0.5, 1.0])}
    frame0 = np.eye(4)  # camera at the origin looking along +x: GT box centre (1.5, 0, 0.5)
    frame1 = np.eye(4)
    frame1[0, 3] = -6.0  # 6 m further back: GT centre at x = 7.5 (bin 5-10)
    poses = np.stack([frame0, frame1])
    label = FrameLabel(7, Box3D(1.6, -0.05, 0.5, 1.2, 1.0, 1.0), 10)
    false = FrameLabel(8, Box3D(3.0, 0.0, 0.5, 0.2, 0.2, 1.0), 3)
    per_frame = ((label, false), ())
    visible = np.zeros((2, 5), dtype=bool)
    visible[:, 4] = True
    ev = label_errors(per_frame, {7: 4}, gt, poses, visible=visible, bins=(0, 5, 10))
    assert ev.frame.tolist() == [0] and ev.cluster_id.tolist() == [7]
    assert ev.tree_id.tolist() == [4]
    np.testing.assert_allclose(ev.delta, [[0.1, -0.05, 0.2, 0.0]], atol=1e-12)
    np.testing.assert_allclose(ev.error_m, [0.2])
    np.testing.assert_allclose(ev.centre_m, [math.hypot(0.1, 0.05)])
    np.testing.assert_allclose(ev.range_m, [1.5])
    near, far = ev.bins
    assert (near.count, near.missing, near.false) == (1, 0, 1)
    assert near.p95_m == pytest.approx(0.2) and near.max_m == pytest.approx(0.2)
    assert (far.count, far.missing, far.false) == (0, 1, 0)
    assert math.isnan(far.p95_m)
    # Without visibility nothing is missing; trees=() counts no tree's missing labels.
    assert label_errors(per_frame, {7: 4}, gt, poses, bins=(0, 5, 10)).bins[1].missing == 0
    assert label_errors(per_frame, {7: 4}, gt, poses, visible=visible, trees=(),
                        bins=(0, 5, 10)).bins[1].missing == 0  # fmt: skip


def test_label_errors_use_the_true_camera_frame() -> None:
    # The label was computed with a drifted pose; the ground truth uses the true pose.
    gt = {0: _box_points([4.0, -0.1, 0.0], [4.2, 0.1, 2.0])}
    yaw = math.radians(90.0)  # the true camera looks along +y from (4.1, -3, 0)
    true = np.eye(4)
    true[:3, :3] = [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0],
                    [0, 0, 1]]  # fmt: skip
    true[:3, 3] = [4.1, -3.0, 0.0]
    label = FrameLabel(0, Box3D(3.0, 0.0, 1.0, 0.2, 0.2, 2.0), 50)  # exactly right in that frame
    ev = label_errors(((label,),), {0: 0}, gt, true[None])
    np.testing.assert_allclose(ev.delta, [[0.0, 0.0, 0.0, 0.0]], atol=1e-12)
    with pytest.raises(ValueError, match="true pose per frame"):
        label_errors(((label,), ()), {0: 0}, gt, true[None])
    with pytest.raises(ValueError, match="hull"):
        label_errors(((label,),), {0: 9}, gt, true[None])


# ---------------------------------------------------------------- seen trunks (simulator)


def _one_tree_scene(distance_m: float, radius_m: float) -> Scene:
    flat = HeightField(0.0, (0.0, 0.0), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    cones = ConeSet(
        np.array([[distance_m, 0.0, -0.3], [distance_m, 0.0, 2.0]]),
        np.array([[0.0, 0.0, 6.3], [0.0, 1.0, 0.5]]),
        np.array([6.3, math.hypot(1.0, 0.5)]),
        [radius_m, 0.03],
        [radius_m, 0.01],
        [0, 0],
        [SurfaceClass.TRUNK, SurfaceClass.BRANCH],
        np.full((2, 3), 100),
    )
    empty = EllipsoidSet(np.zeros((0, 3)), np.zeros((0, 3)), [], [], np.zeros((0, 3)))
    tree = Tree(0, distance_m, 0.0, 0.0, 2 * radius_m, 6.0, 0.0, 0.0, 1.0)
    path = np.array([[0.0, 0.0], [1.0, 0.0]])
    return Scene(SceneConfig(), flat, (tree,), cones, empty, path)


def test_seen_trunks_sample_the_visible_trunk_surface_within_range() -> None:
    scene = _one_tree_scene(distance_m=3.0, radius_m=0.15)
    camera = CameraIntrinsics().resized(160, 90)
    pose = np.eye(4)
    pose[2, 3] = 1.3
    seen = seen_trunks(scene, camera, pose[None], range_m=6.0, min_height_m=0.5)
    pts = seen.points[0]
    radial = np.hypot(pts[:, 0] - 3.0, pts[:, 1])
    np.testing.assert_allclose(radial, 0.15, atol=1e-4)  # trunk surface only, no branch
    assert pts[:, 0].max() <= 3.0 + 1e-6  # the front half: x <= axis
    assert pts[:, 2].min() >= 0.5  # below min_height_m left out
    assert seen.pixels[0, 0] > seen.breast_pixels[0, 0] > 0
    far = seen_trunks(scene, camera, pose[None], range_m=2.0)
    assert far.points == {} and far.pixels.tolist() == [[0]]
    with pytest.raises(ValueError, match="range_m"):
        seen_trunks(scene, camera, pose[None], range_m=0.0)
