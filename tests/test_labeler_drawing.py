"""The review view's draw box, rectangle selection and display extras as plain state and geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labeler.display import DisplayExtras, detail_centre
from labeler.drawing import (
    DEFAULT_DRAW_SIZE_M,
    DrawTool,
    check_box_fields,
    default_box,
    edited_box,
    free_points_in_rectangle,
    moved_box,
)
from labeler.geometry import CameraView
from pipeline.geometry.boxes import Box3D


def test_default_box_is_centred_with_the_default_size() -> None:
    box = default_box(np.array([1.5, -2.0, 0.25]))
    assert box == Box3D(1.5, -2.0, 0.25, *DEFAULT_DRAW_SIZE_M)


def test_edited_box_replaces_fields_and_keeps_the_yaw() -> None:
    box = Box3D(1.0, 2.0, 3.0, 1.0, 1.0, 2.0, yaw=0.5)
    assert edited_box(box, {"x": 4.0, "dz": 3.5}) == Box3D(4.0, 2.0, 3.0, 1.0, 1.0, 3.5, yaw=0.5)
    assert box.x == 1.0  # the original is untouched


def test_edited_box_refuses_unknown_fields_and_invalid_sizes() -> None:
    box = Box3D(1.0, 2.0, 3.0, 1.0, 1.0, 2.0)
    with pytest.raises(ValueError, match=r"unknown box fields \['yaw', 'zz'\]"):
        edited_box(box, {"zz": 1.0, "yaw": 0.1})
    with pytest.raises(ValueError, match="box sizes must be >= 0"):
        edited_box(box, {"dx": -1.0})
    check_box_fields({"x": 1.0, "dy": 2.0})  # known fields pass


def test_moved_box_keeps_size_and_yaw() -> None:
    box = Box3D(1.0, 2.0, 3.0, 1.0, 1.5, 2.0, yaw=-0.25)
    assert moved_box(box, (7.0, 8.0, 9.0)) == Box3D(7.0, 8.0, 9.0, 1.0, 1.5, 2.0, yaw=-0.25)


def test_free_points_in_rectangle_exact_toy() -> None:
    # identity camera at the origin looking along +z, 90 degree field of view: u = x / (2 z) + 0.5
    camera = CameraView((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), math.pi / 2, 1.0)
    points = np.array(
        [
            [0.0, 0.0, 1.0],  # 0: free, in the rectangle
            [0.1, 0.1, 1.0],  # 1: ground
            [0.1, -0.1, 1.0],  # 2: in cluster 3
            [0.5, 0.0, 1.0],  # 3: u = 0.75, outside
            [0.0, 0.0, -1.0],  # 4: behind the camera
            [-0.1, 0.0, 2.0],  # 5: u = 0.475, in
        ],
        dtype=np.float32,
    )
    ground = np.array([False, True, False, False, False, False])
    labels = np.array([-1, -1, 3, -1, -1, -1], dtype=np.int32)
    inside = free_points_in_rectangle(points, ground, labels, camera, (0.6, 0.6), (0.4, 0.4))
    assert inside.dtype == np.int64
    assert inside.tolist() == [0, 5]


def test_draw_tool_state() -> None:
    tool = DrawTool()
    assert tool.move((1.0, 1.0, 1.0)) is None and tool.box is None
    with pytest.raises(ValueError, match="no box"):
        tool.edit({"x": 1.0})
    start = tool.start((0.0, 0.0, 1.0))
    assert tool.box == start == default_box((0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="box sizes must be >= 0"):
        tool.edit({"dy": -2.0})
    assert tool.box == start  # a refused edit leaves the box as it was
    assert tool.edit({"dy": 2.0}) == Box3D(0.0, 0.0, 1.0, 1.0, 2.0, 3.0)
    assert tool.move((5.0, 0.0, 1.0)) == Box3D(5.0, 0.0, 1.0, 1.0, 2.0, 3.0)
    assert tool.select(np.array([], dtype=np.int64)) is None and tool.rect is None
    kept = tool.select(np.array([4, 9], dtype=np.int64))
    assert kept is not None and kept.tolist() == [4, 9]
    tool.reset()
    assert tool.box is None and tool.rect is None


def test_detail_centre_prefers_the_selection_then_the_look_at() -> None:
    centre = detail_centre((1.0, 2.0, 3.0), (9.0, 9.0, 9.0))
    assert centre is not None and centre.tolist() == [1.0, 2.0, 3.0]
    look = detail_centre(None, (9.0, 8.0, 7.0))
    assert look is not None and look.dtype == np.float64 and look.tolist() == [9.0, 8.0, 7.0]
    assert detail_centre(None, None) is None


def test_display_extras_send_detail_colours_only_when_they_change() -> None:
    extras = DisplayExtras()
    assert extras.toggle_ground() and extras.ground
    assert not extras.toggle_ground()
    extras.show_detail(np.array([0, 2], dtype=np.int64))
    red = np.array([[255, 0, 0], [255, 0, 0]], dtype=np.uint8)
    assert extras.colors_changed(red)  # first time: send
    assert not extras.colors_changed(red.copy())  # same colours: keep
    blue = red[:, ::-1].copy()
    assert extras.colors_changed(blue)
    assert extras.detail_colors is blue
    extras.show_detail(np.array([1], dtype=np.int64))
    assert extras.detail_colors is None  # new indices: colours are sent again
    extras.toggle_ground()
    extras.reset()
    assert (extras.ground, extras.detail, extras.detail_colors) == (False, None, None)
