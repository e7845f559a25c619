"""Boxes that stand on the ground: bottom at the tree's foot, top at the frame's highest point."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.geometry.boxes import Box3D
from pipeline.geometry.transforms import apply, invert
from pipeline.labels import LabelConfig, check_feet, frame_labels, label_sequence, prepare_clusters


def cylinder(x: float, y: float, z0: float, z1: float, radius: float = 0.15) -> np.ndarray:
    """16 x 15 points on a vertical cylinder surface from z0 to z1 (world frame)."""
    angles = np.arange(16) * (2 * math.pi / 16)
    heights = np.linspace(z0, z1, 15)
    a, h = np.meshgrid(angles, heights)
    return np.column_stack([x + radius * np.cos(a.ravel()), y + radius * np.sin(a.ravel()),
                            h.ravel()])  # fmt: skip


# The map's cluster of the tree at (5, 1): ground removal cut it off 0.5 m above the ground (z 0).
MAP_TRUNK = cylinder(5.0, 1.0, 0.5, 6.0)
HULLS = prepare_clusters(MAP_TRUNK, np.zeros(len(MAP_TRUNK), dtype=np.int64), [0])
FOOT = {0: np.array([5.0, 1.0, 0.0])}


def seen_frame(pose: np.ndarray, top_m: float = 3.0) -> np.ndarray:
    """The frame's points, camera frame: the near half of the trunk from the ground up to
    ``top_m`` (the image's top edge cuts it there), and ground points around the foot."""
    surface = cylinder(5.0, 1.0, 0.0, top_m, radius=0.14)
    near = surface[surface[:, 0] <= 5.0]
    rng = np.random.default_rng(0)
    ground = np.column_stack([rng.uniform(4.6, 5.4, 40), rng.uniform(0.6, 1.4, 40),
                              np.full(40, 0.05)])  # fmt: skip
    world = np.vstack([near, ground])
    return apply(invert(pose), world).astype(np.float32)


def test_box_stands_on_the_foot_and_ends_at_the_highest_seen_point() -> None:
    pose = np.eye(4)
    pose[2, 3] = 1.5  # camera 1.5 m above the ground
    frame = seen_frame(pose)
    (label,) = frame_labels(HULLS, pose, frame, feet=FOOT)
    box = label.box
    assert box.z - box.dz / 2 == pytest.approx(-1.5)  # the ground, in the camera frame
    assert box.z + box.dz / 2 == pytest.approx(3.0 - 1.5, abs=1e-6)  # highest trunk point seen
    np.testing.assert_allclose([box.x, box.y, box.dx, box.dy], [5.0, 1.0, 0.3, 0.3], atol=1e-9)
    # The count: the frame's points in the box from 0.2 m above the ground up (the ground's
    # points at 0.05 m are not the tree's).
    pts = frame.astype(np.float64)
    above = pts[pts[:, 2] >= -1.5 + 0.2]
    assert label.points_inside == int(box.contains(above).sum())
    assert label.points_inside == np.count_nonzero(
        (pts[:, 2] >= -1.3) & (np.abs(pts[:, 0] - 5) <= 0.15) & (np.abs(pts[:, 1] - 1) <= 0.15)
    )
    # Without a foot: the cluster's own box, as before (bottom where the map's cluster starts).
    (bare,) = frame_labels(HULLS, pose, frame)
    assert bare.box.z - bare.box.dz / 2 == pytest.approx(0.5 - 1.5)
    assert bare.box.z + bare.box.dz / 2 == pytest.approx(6.0 - 1.5)


def test_organized_frame_and_label_sequence_give_the_same_boxes() -> None:
    pose = np.eye(4)
    pose[:3, 3] = (0.5, -0.2, 1.4)
    frame = seen_frame(pose, top_m=4.0)
    (label,) = frame_labels(HULLS, pose, frame, feet=FOOT)
    assert label.box.z + label.box.dz / 2 == pytest.approx(4.0 - 1.4, abs=1e-6)
    pad = np.full((-len(frame) % 8, 3), np.nan, np.float32)
    grid = np.vstack([frame, pad]).reshape(-1, 8, 3)
    assert frame_labels(HULLS, pose, grid, feet=FOOT) == (label,)
    frames = [frame, frame[:0]]
    per_frame = label_sequence(HULLS, np.stack([pose, pose]), frames.__getitem__, feet=FOOT)
    assert per_frame == ((label,), ())


def test_only_ground_points_in_view_is_no_label() -> None:
    pose = np.eye(4)
    pose[2, 3] = 1.5
    frame = seen_frame(pose)
    pts = frame.astype(np.float64)
    ground_only = frame[-40:]  # the ground points 0.05 m up (the trunk's lowest ring is gone)
    pts = pts[-40:]
    assert frame_labels(HULLS, pose, ground_only, feet=FOOT) == ()
    # Visibility off: the column up to the top of the cluster.
    config = LabelConfig(min_points_inside=0)
    (label,) = frame_labels(HULLS, pose, ground_only, config, feet=FOOT)
    assert label.points_inside == 0
    assert (label.box.z - label.box.dz / 2, label.box.z + label.box.dz / 2) == pytest.approx(
        (-1.5, 4.5)
    )
    # Clearance 0: the ground points count, and the box ends at the highest of them.
    config = LabelConfig(ground_clearance_m=0.0)
    (label,) = frame_labels(HULLS, pose, ground_only, config, feet=FOOT)
    assert label.points_inside == int(Box3D(5, 1, 0, 0.3, 0.3, 10).contains(pts).sum())
    assert label.box.z + label.box.dz / 2 == pytest.approx(0.05 - 1.5, abs=1e-6)


def test_feet_are_checked() -> None:
    with pytest.raises(ValueError, match="foot of cluster 0"):
        check_feet({0: [1.0, 2.0]})
    with pytest.raises(ValueError, match="foot of cluster 3"):
        frame_labels(HULLS, np.eye(4), np.zeros((0, 3)), feet={3: [np.nan, 0, 0]})
    with pytest.raises(ValueError, match="ground_clearance_m"):
        LabelConfig(ground_clearance_m=-0.1)
