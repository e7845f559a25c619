"""Ground truth of simulated sequences: world trees and the trees each frame shows."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pipeline.evaluation.truth import frame_truth, trees_in_camera, world_trees
from pipeline.ingest.open import open_source
from pipeline.ingest.run import ingest_source
from pipeline.io.sequence.folder import (
    POSES_FILE,
    POSES_TRUE_FILE,
    TREES_FILE,
    Calibration,
    Frame,
    TreeRecord,
    frame_path,
    write_calibration,
    write_frame,
    write_poses,
    write_trees_csv,
)
from pipeline.sim import CameraIntrinsics, SceneConfig, SimConfig, generate_sequence
from pipeline.sim.primitives import SurfaceClass

H, W = 10, 20


def _yaw_pose(yaw_deg: float, t: tuple[float, float, float]) -> np.ndarray:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    pose = np.eye(4)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:3, 3] = t
    return pose


def _hand_folder(root: Path) -> Path:
    """Two frames, four trees with known label counts; true poses differ from poses.txt."""
    root.mkdir()
    write_calibration(root, Calibration(10.0, 10.0, 10.0, 5.0, W, H, 0.1))
    true = np.stack([_yaw_pose(0, (0, 0, 1.3)), _yaw_pose(90, (1, 2, 1.3))])
    drifted = true.copy()
    drifted[:, 0, 3] += 5.0
    times = np.array([0.0, 0.1])
    write_poses(root / POSES_FILE, times, drifted)
    (root / "ground_truth").mkdir()
    write_poses(root / POSES_TRUE_FILE, times, true)
    write_trees_csv(
        root / TREES_FILE,
        [
            TreeRecord(0, 3.0, 0.0, 0.2, 10.0, 0.0, 0.0),
            TreeRecord(1, 4.0, 1.0, 0.3, 10.0, 0.0, 0.0),
            TreeRecord(2, 5.0, -1.0, 0.4, 10.0, 0.0, 0.0),
            TreeRecord(7, 6.0, 2.0, 0.5, 12.0, 10.0, 90.0),
        ],
    )
    for index in range(2):
        points = np.full((H, W, 3), 1.0, dtype=np.float32)
        instance = np.full((H, W), -1, dtype=np.int32)
        semantic = np.full((H, W), SurfaceClass.GROUND, dtype=np.uint8)
        flat_i, flat_s, flat_p = instance.reshape(-1), semantic.reshape(-1), points.reshape(-1, 3)
        # tree 0: exactly 30 trunk pixels (shown); tree 1: 29 (not shown)
        flat_i[0:30], flat_s[0:30] = 0, SurfaceClass.TRUNK
        flat_i[30:59], flat_s[30:59] = 1, SurfaceClass.TRUNK
        # tree 2: 40 pixels but branch, not trunk (not shown)
        flat_i[60:100], flat_s[60:100] = 2, SurfaceClass.BRANCH
        # tree 7: 40 trunk pixels in frame 0, 10 of them without depth (30 left: shown);
        # in frame 1 15 of them without depth (25 left: not shown)
        flat_i[100:140], flat_s[100:140] = 7, SurfaceClass.TRUNK
        flat_p[100 : 110 + 5 * index] = np.nan
        write_frame(frame_path(root, index), Frame(points, None, instance, semantic))
    return root


def test_world_trees_positions_at_breast_height(tmp_path: Path) -> None:
    trees = world_trees(_hand_folder(tmp_path / "seq"))
    assert trees.ids.tolist() == [0, 1, 2, 7]
    # tree 7 leans 10 degrees towards +y: its axis at 1.3 m is 1.3 * tan(10 deg) further along y
    assert trees.x_m.tolist()[:3] == [3.0, 4.0, 5.0]
    assert trees.x_m[3] == pytest.approx(6.0, abs=1e-12)
    assert trees.y_m[3] == pytest.approx(2.0 + 1.3 * math.tan(math.radians(10.0)), abs=1e-12)
    assert trees.diameter_m.tolist() == [0.2, 0.3, 0.4, 0.5]
    assert trees.rows().shape == (4, 3)


def test_frame_truth_from_labels_counts_and_true_camera_frame(tmp_path: Path) -> None:
    root = _hand_folder(tmp_path / "seq")
    truth = frame_truth(root)
    assert sorted(truth) == [0, 1]
    f0, f1 = truth[0], truth[1]
    assert f0.method == "labels"
    assert f0.ids.tolist() == [0, 7] and f0.trunk_points.tolist() == [30, 30]
    assert f1.ids.tolist() == [0] and f1.trunk_points.tolist() == [30]
    # frame 0: identity pose at the origin, so camera x, y are the world x, y
    y7 = 2.0 + 1.3 * math.tan(math.radians(10.0))
    np.testing.assert_allclose(f0.trees, [[3.0, 0.0, 0.2], [6.0, y7, 0.5]], atol=1e-12)
    # frame 1: camera at (1, 2) looking along world +y: tree 0 at (3, 0) is 2 m behind (x = -2)
    # and 2 m to the right (y = -2) - the TRUE pose, not the drifted one of poses.txt
    np.testing.assert_allclose(f1.trees, [[-2.0, -2.0, 0.2]], atol=1e-12)
    assert frame_truth(root, min_trunk_points=29)[0].ids.tolist() == [0, 1, 7]
    assert sorted(frame_truth(root, frames=[1])) == [1]


def test_trees_in_camera_matches_the_inverse_pose(tmp_path: Path) -> None:
    trees = world_trees(_hand_folder(tmp_path / "seq"))
    pose = _yaw_pose(30, (1.0, -2.0, 0.7))
    rows = trees_in_camera(trees, pose)
    world = np.column_stack([trees.xy, np.full(len(trees), 0.7), np.ones(len(trees))])
    cam = (np.linalg.inv(pose) @ world.T).T
    np.testing.assert_allclose(rows[:, :2], cam[:, :2], atol=1e-12)
    with pytest.raises(ValueError, match="4, 4"):
        trees_in_camera(trees, np.eye(3))


def test_frame_truth_from_store_uses_points_and_rejects_labels(tmp_path: Path) -> None:
    root = _hand_folder(tmp_path / "seq")
    # frame 0: 40 points on tree 0's trunk circle at the camera's height, 40 points 0.5 m
    # outside tree 1's circle, 40 points on tree 2's circle but 2 m above the camera
    angles = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    ring = np.column_stack([np.cos(angles), np.sin(angles)])
    points = np.full((H, W, 3), np.nan, dtype=np.float32)
    flat = points.reshape(-1, 3)
    flat[0:40] = np.column_stack([[3.0, 0.0] + 0.1 * ring, np.full(40, 0.0)])
    flat[40:80] = np.column_stack([[4.0, 1.0] + 0.65 * ring, np.full(40, 0.0)])
    flat[80:120] = np.column_stack([[5.0, -1.0] + 0.2 * ring, np.full(40, 2.0)])
    # 40 points 1 m in front of tree 0, on its bearing: outside its depth window
    flat[120:160] = np.column_stack([np.full(40, 2.0), np.linspace(-0.05, 0.05, 40), np.zeros(40)])
    write_frame(frame_path(root, 0), Frame(points))
    store = tmp_path / "store"
    ingest_source(open_source(root), store)
    truth = frame_truth(store)
    assert truth[0].method == "points"
    assert truth[0].ids.tolist() == [0] and truth[0].trunk_points.tolist() == [40]
    np.testing.assert_allclose(truth[0].trees, [[3.0, 0.0, 0.2]], atol=1e-12)
    assert len(truth[1]) == 0  # frame 1 has all its points at (1, 1, 1) in the camera frame
    assert world_trees(store).ids.tolist() == [0, 1, 2, 7]
    with pytest.raises(ValueError, match="no per-pixel labels"):
        frame_truth(store, method="labels")
    # a depth window wide enough takes the points in front as well
    wide = frame_truth(store, frames=[0], depth_tolerance_per_m=0.2)
    assert wide[0].trunk_points.tolist() == [80]
    with pytest.raises(ValueError, match="depth_tolerance_per_m"):
        frame_truth(store, depth_tolerance_per_m=-1.0)


def test_bad_inputs_raise_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no such directory"):
        world_trees(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="neither a sequence folder"):
        frame_truth(tmp_path / "empty")
    root = _hand_folder(tmp_path / "seq")
    with pytest.raises(ValueError, match="min_trunk_points"):
        frame_truth(root, min_trunk_points=0)
    with pytest.raises(ValueError, match="method"):
        frame_truth(root, method="pixels")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="out of range"):
        frame_truth(root, frames=[2])
    (root / POSES_TRUE_FILE).unlink()
    with pytest.raises(ValueError, match=r"poses_true\.txt: missing"):
        frame_truth(root)
    (root / TREES_FILE).unlink()
    with pytest.raises(ValueError, match=r"trees\.csv: missing"):
        world_trees(root)


def test_simulated_folder_shows_trees_in_front_of_the_camera(tmp_path: Path) -> None:
    config = SimConfig(
        seed=4,
        scene=SceneConfig(
            layout="rows", plot_size_m=16.0, row_tree_spacing_m=3.0, row_spacing_m=4.0
        ),
        camera=CameraIntrinsics().resized(160, 90),
        n_frames=48,
        frame_stride=8,
        drift=None,
    )
    root = tmp_path / "sim"
    generate_sequence(root, config)
    truth = frame_truth(root)
    assert len(truth) == 6
    half_fov = math.atan2(config.camera.width_px / 2, config.camera.fx_px)
    shown = np.concatenate([t.trees for t in truth.values()])
    assert len(shown) >= 6
    assert np.all(shown[:, 0] > 0)
    assert np.all(np.abs(np.arctan2(shown[:, 1], shown[:, 0])) <= half_fov + 0.1)
    assert all(np.all(t.trunk_points >= 30) for t in truth.values())
    ids = set(np.concatenate([t.ids for t in truth.values()]).tolist())
    assert ids <= set(world_trees(root).ids.tolist())
