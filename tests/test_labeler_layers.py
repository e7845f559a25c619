"""The pure geometry of the review view's detection, track and replay layers (exact toy answers)."""

from __future__ import annotations

import numpy as np
import pytest

from labeler.layer_view import SEGMENTS_PER_TRUNK, layers_legend_html, trunk_lines
from labeler.layers import (
    DETECTION_COLOR,
    TRACK_PALETTE,
    TREE_MAP_COLOR,
    cylinder_segments,
    frustum_segments,
    segment_colors,
    track_colors,
    trunks_to_world,
)
from labeler.state import DRAW_COLOR, SELECTED_COLOR, STATUS_COLORS, TRAJECTORY_COLOR
from pipeline.detectors.base import TreeDetection


def yaw_pose(yaw: float, t: tuple[float, float, float]) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.eye(4)
    pose[:2, :2] = [[c, -s], [s, c]]
    pose[:3, 3] = t
    return pose


def test_trunks_to_world_moves_the_bottom_centre_with_the_pose() -> None:
    # camera at (10, 20, 1.5) looking along world +y (yaw 90 deg): camera x -> world y
    pose = yaw_pose(np.pi / 2, (10.0, 20.0, 1.5))
    rows = np.array([[4.0, 1.0, -1.5, 0.3, 6.0, 0.9], [2.0, -2.0, -1.4, 0.5, 4.0, 0.2]])
    world = trunks_to_world(rows, pose)
    np.testing.assert_allclose(
        world,
        [[9.0, 24.0, 0.0, 0.3, 6.0, 0.9], [12.0, 22.0, 0.1, 0.5, 4.0, 0.2]],
        atol=1e-12,
    )
    assert np.array_equal(rows[:, 0], [4.0, 2.0])  # the input is not changed


def test_trunks_to_world_agrees_with_box_transformed() -> None:
    """For a z-up pose the world trunk is the detection's box moved with Box3D.transformed."""
    pose = yaw_pose(0.7, (3.0, -2.0, 0.25))
    det = TreeDetection(5.0, 1.5, -1.2, 0.4, 3.0, score=0.8)
    world = trunks_to_world(
        [[det.x_m, det.y_m, det.z_bottom_m, det.diameter_m, det.height_m]], pose
    )
    box = det.to_box().transformed(pose)
    x, y, zb, d, h = world[0]
    assert (d, h) == (box.dx, box.dz)
    np.testing.assert_allclose([x, y, zb + h / 2], box.center, atol=1e-12)


def test_trunks_to_world_rejects_bad_input() -> None:
    assert trunks_to_world(np.zeros((0, 6)), np.eye(4)).shape == (0, 6)
    with pytest.raises(ValueError, match="shape"):
        trunks_to_world(np.zeros((2, 3)), np.eye(4))
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        trunks_to_world(np.zeros((1, 5)), np.eye(3))
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        trunks_to_world(np.zeros((1, 5)), bad)


def test_cylinder_segments_rings_and_verticals() -> None:
    rows = np.array([[1.0, 2.0, 0.5, 0.4, 3.0], [-5.0, 0.0, 0.0, 1.0, 2.0]])
    seg = cylinder_segments(rows, sides=4, verticals=2)
    assert seg.shape == (2 * (2 * 4 + 2), 2, 3) and seg.dtype == np.float32
    first = seg[:10].astype(np.float64)
    # bottom ring of trunk 0: radius 0.2 around (1, 2) at z 0.5, angles 0, 90, 180, 270 deg
    np.testing.assert_allclose(
        first[0:4, 0], [[1.2, 2.0, 0.5], [1.0, 2.2, 0.5], [0.8, 2.0, 0.5], [1.0, 1.8, 0.5]],
        atol=1e-6,
    )  # fmt: skip
    np.testing.assert_allclose(first[0:4, 1], np.roll(first[0:4, 0], -1, axis=0), atol=1e-6)
    np.testing.assert_allclose(first[4:8, :, 2], 3.5, atol=1e-6)  # the top ring
    np.testing.assert_allclose(  # verticals at 0 and 180 deg, bottom to top
        first[8:10], [[[1.2, 2.0, 0.5], [1.2, 2.0, 3.5]], [[0.8, 2.0, 0.5], [0.8, 2.0, 3.5]]],
        atol=1e-6,
    )  # fmt: skip
    radius = np.hypot(seg[10:18, :, 0] + 5.0, seg[10:18, :, 1])
    np.testing.assert_allclose(radius, 0.5, atol=1e-6)
    assert cylinder_segments(np.zeros((0, 5))).shape == (0, 2, 3)
    with pytest.raises(ValueError, match="divide"):
        cylinder_segments(rows, sides=12, verticals=5)
    with pytest.raises(ValueError, match="sides"):
        cylinder_segments(rows, sides=2)


def test_segment_colors_per_trunk_and_shared() -> None:
    shared = segment_colors(DETECTION_COLOR, 4, 3)
    assert shared.shape == (12, 2, 3) and np.all(shared == DETECTION_COLOR)
    each = segment_colors([[1, 2, 3], [4, 5, 6]], 2, 2)
    assert each.shape == (4, 2, 3)
    assert np.all(each[:2] == [1, 2, 3]) and np.all(each[2:] == [4, 5, 6])
    with pytest.raises(ValueError, match="colours"):
        segment_colors([[1, 2]], 1, 2)
    with pytest.raises(ValueError, match="colours"):
        segment_colors([[1, 2, 3]], 2, 2)  # one colour row for two trunks


def test_track_colors_by_id() -> None:
    colors = track_colors([0, 1, 12, 13, 5])
    assert np.array_equal(colors[0], colors[2]) and np.array_equal(colors[1], colors[3])
    assert np.array_equal(colors[4], TRACK_PALETTE[5])
    consecutive = track_colors(np.arange(40))
    assert np.all(np.any(consecutive[1:] != consecutive[:-1], axis=1))
    assert len({tuple(c) for c in TRACK_PALETTE.tolist()}) == len(TRACK_PALETTE)
    with pytest.raises(ValueError, match=">= 0"):
        track_colors([-1])


def test_layer_colours_differ_from_the_review_colours() -> None:
    review = {*STATUS_COLORS.values(), TRAJECTORY_COLOR, DRAW_COLOR, SELECTED_COLOR}
    for color in (DETECTION_COLOR, TREE_MAP_COLOR):
        distance = min(np.abs(np.subtract(color, other)).sum() for other in review)
        assert distance >= 100, (color, distance)
    html = layers_legend_html()
    assert "model detections" in html and f"rgb{DETECTION_COLOR}" in html


def test_frustum_of_a_turned_camera() -> None:
    pose = yaw_pose(np.pi / 2, (1.0, 1.0, 2.0))  # looking along world +y
    seg = frustum_segments(pose, depth_m=2.0, half_width=0.5, half_height=0.25)
    assert seg.shape == (8, 2, 3)
    np.testing.assert_allclose(seg[:4, 0], np.tile([1.0, 1.0, 2.0], (4, 1)), atol=1e-12)
    # base corners 2 m ahead (world y = 3), 1 m to each side, 0.5 m up and down
    np.testing.assert_allclose(
        seg[:4, 1], [[0.0, 3.0, 2.5], [2.0, 3.0, 2.5], [2.0, 3.0, 1.5], [0.0, 3.0, 1.5]],
        atol=1e-12,
    )  # fmt: skip
    np.testing.assert_allclose(seg[4:, 1], np.roll(seg[4:, 0], -1, axis=0), atol=1e-12)
    with pytest.raises(ValueError, match="> 0"):
        frustum_segments(pose, depth_m=0.0)


def test_trunk_lines_in_view_coordinates() -> None:
    rows = np.array([[101.0, 52.0, 10.0, 0.2, 2.0, 0.5], [99.0, 48.0, 10.5, 0.3, 1.0, 0.4]])
    offset = np.array([100.0, 50.0, 10.0])
    segments, colors = trunk_lines(rows, track_colors([3, 4]), offset)
    assert segments.shape == (2 * SEGMENTS_PER_TRUNK, 2, 3) and colors.shape == segments.shape
    bottom = segments[:SEGMENTS_PER_TRUNK, :, 2]
    assert bottom.min() == pytest.approx(0.0) and bottom.max() == pytest.approx(2.0)
    centre = segments[: SEGMENTS_PER_TRUNK - 4].reshape(-1, 3)[:, :2].mean(axis=0)
    np.testing.assert_allclose(centre, [1.0, 2.0], atol=1e-6)
    assert np.all(colors[:SEGMENTS_PER_TRUNK] == TRACK_PALETTE[3])
    assert np.all(colors[SEGMENTS_PER_TRUNK:] == TRACK_PALETTE[4])
    assert rows[0, 0] == 101.0  # not changed in place
    one_colour = trunk_lines(rows, DETECTION_COLOR, offset)  # what viser is given: equal shapes
    assert one_colour[0].shape == one_colour[1].shape == (2 * SEGMENTS_PER_TRUNK, 2, 3)
