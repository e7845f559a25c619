"""Geometry of the review view: re-centring, level of detail, batched box edges, picking, projection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labeler.geometry import (
    CameraView,
    ViewFrame,
    box_segments,
    pick_box,
    quaternion_matrix,
    voxel_downsample,
)
from pipeline.geometry.boxes import Box3D


def test_recentring_round_trips_large_world_coordinates() -> None:
    rng = np.random.default_rng(0)
    # UTM-like coordinates: float32 would lose centimetres here, the view frame keeps them
    world = np.array([500_000.0, 4_500_000.0, 300.0]) + rng.uniform(-40, 40, size=(1000, 3))
    frame = ViewFrame.around(world)
    assert frame.origin == tuple(np.round((world.min(0) + world.max(0)) / 2))
    view = frame.to_view(world)
    assert np.abs(view).max() < 45
    # what the browser holds (float32) is accurate to well under a millimetre ...
    assert np.abs(frame.to_world(view.astype(np.float32)) - world).max() < 1e-4
    # ... and an edit made in view coordinates (float64) comes back exactly enough
    edit = np.array([12.345678, -3.21, 0.5])
    assert np.abs(frame.to_world(edit) - (frame.offset + edit)).max() < 1e-9
    box = Box3D(500_010.25, 4_499_990.5, 301.0, 1.0, 2.0, 3.0, 0.3)
    back = frame.box_to_world(frame.box_to_view(box))
    assert np.abs(back.as_array() - box.as_array()).max() < 1e-6
    assert ViewFrame.around(np.zeros((0, 3))).origin == (0.0, 0.0, 0.0)
    assert ViewFrame.around([[np.nan, 0, 0], [2.0, 2.0, 2.0]]).origin == (2.0, 2.0, 2.0)


def test_voxel_downsample_meets_the_budget_deterministically() -> None:
    rng = np.random.default_rng(1)
    points = rng.uniform(0, 20, size=(50_000, 3)).astype(np.float32)
    keep = voxel_downsample(points, 5_000)
    assert 0 < len(keep) <= 5_000
    assert np.all(np.diff(keep) > 0)
    np.testing.assert_array_equal(keep, voxel_downsample(points, 5_000))
    np.testing.assert_array_equal(voxel_downsample(points[:10], 100), np.arange(10))
    # all points in one place: the voxels cannot thin them, the stride does
    same = np.zeros((5_000, 3), dtype=np.float32)
    assert len(voxel_downsample(same, 10)) == 1
    with pytest.raises(ValueError, match="budget"):
        voxel_downsample(points, 0)


def test_box_segments_are_the_twelve_edges_of_box3d() -> None:
    boxes = [Box3D(1, 2, 3, 2, 1, 4, 0.0), Box3D(-5, 0, 1, 1, 3, 2, math.pi / 5)]
    segments = box_segments(np.array([b.as_array() for b in boxes]))
    assert segments.shape == (24, 2, 3) and segments.dtype == np.float32
    for k, box in enumerate(boxes):
        corners = box.corners()
        ends = segments[12 * k : 12 * (k + 1)].reshape(-1, 3)
        # every segment end is a corner, every corner ends three segments
        distance = np.linalg.norm(ends[:, None, :] - corners[None, :, :], axis=2)
        assert np.all(distance.min(axis=1) < 1e-5)
        assert np.bincount(distance.argmin(axis=1), minlength=8).tolist() == [3] * 8
        lengths = sorted(
            np.linalg.norm(
                segments[12 * k : 12 * (k + 1), 1] - segments[12 * k : 12 * (k + 1), 0], axis=1
            )
        )
        assert np.allclose(lengths, sorted([box.dx] * 4 + [box.dy] * 4 + [box.dz] * 4), atol=1e-5)
    assert box_segments(np.zeros((0, 7))).shape == (0, 2, 3)


def test_pick_box_takes_the_first_box_along_the_ray() -> None:
    near = Box3D(0, 0, 0, 1, 1, 1)
    far = Box3D(0, 0, -5, 1, 1, 1)
    turned = Box3D(10, 0, 0, 4, 0.2, 1, math.pi / 2)  # long along y after the turn
    boxes = np.array([far.as_array(), near.as_array(), turned.as_array()])
    down = (0.0, 0.0, -1.0)
    assert pick_box(boxes, (0, 0, 10), down) == 1
    assert pick_box(boxes, (0, 0, -3), down) == 0  # below the near box
    assert pick_box(boxes, (10, 1.5, 10), down) == 2  # only inside because of the yaw
    assert pick_box(boxes, (14.0, 0, 10), down) is None  # 4 m from its centre: too far
    assert pick_box(boxes, (0.8, 0, 10), down) == 1  # a near miss picks the nearest centre
    assert pick_box(boxes, (1.5, 0, 10), down) is None
    assert pick_box(boxes, (0, 0, 10), (0.0, 0.0, 1.0)) is None  # looking away
    assert pick_box(np.zeros((0, 7)), (0, 0, 0), down) is None
    assert pick_box(boxes, (0, 0, 10), (0.0, 0.0, 0.0)) is None


def test_camera_projection_matches_the_opencv_convention() -> None:
    # identity rotation: looking along +z, x right, y down
    cam = CameraView(wxyz=(1, 0, 0, 0), position=(0, 0, 0), fov_y=math.pi / 2, aspect=2.0)
    uv, front = cam.project([[0, 0, 5], [5, 0, 5], [0, 5, 5], [0, 0, -5]])
    np.testing.assert_allclose(uv[:3], [[0.5, 0.5], [0.75, 0.5], [0.5, 1.0]])
    assert front.tolist() == [True, True, True, False]
    inside = cam.in_rectangle([[0, 0, 5], [5, 0, 5], [0, 0, -5]], (0.6, 0.4), (0.4, 0.6))
    assert inside.tolist() == [True, False, False]
    np.testing.assert_allclose(quaternion_matrix((0, 1, 0, 0)), np.diag([1.0, -1.0, -1.0]))
