"""Transforms and the one box convention, with exact toy answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.geometry.boxes import (
    Box3D,
    KittiBox,
    axis_aligned_from_points,
    from_kitti,
    kitti_corners,
    project_box_2d,
    to_kitti,
)
from pipeline.geometry.transforms import (
    apply,
    check_transform,
    invert,
    pose_matrix,
    quat_xyzw_to_matrix,
    yaw_of,
)


def _yaw_transform(yaw: float, t: tuple[float, float, float]) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    m = np.eye(4)
    m[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    m[:3, 3] = t
    return m


def test_quaternion_toy_answers() -> None:
    np.testing.assert_allclose(quat_xyzw_to_matrix([0, 0, 0, 1]), np.eye(3))
    # 90 degrees about z: x -> y.
    h = math.sqrt(0.5)
    r = quat_xyzw_to_matrix([0, 0, h, h])
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    # Not normalised on input: same rotation.
    np.testing.assert_allclose(quat_xyzw_to_matrix([0, 0, 2, 2]), r, atol=1e-12)
    assert quat_xyzw_to_matrix([[0, 0, 0, 1], [0, 0, h, h]]).shape == (2, 3, 3)
    with pytest.raises(ValueError, match="non-zero"):
        quat_xyzw_to_matrix([0, 0, 0, 0])
    with pytest.raises(ValueError, match="4 components"):
        quat_xyzw_to_matrix([0, 0, 1])


def test_apply_invert_and_check() -> None:
    t = pose_matrix([1.0, 2.0, 3.0], [0, 0, math.sqrt(0.5), math.sqrt(0.5)])
    p = np.array([[1.0, 0.0, 0.0], [np.nan, 0.0, 0.0]], dtype=np.float32)
    out = apply(t, p)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out[0], [1.0, 3.0, 3.0], atol=1e-6)
    assert np.isnan(out[1, 0])
    np.testing.assert_allclose(invert(t) @ t, np.eye(4), atol=1e-12)
    assert yaw_of(t) == pytest.approx(math.pi / 2)
    check_transform(t)
    bad = t.copy()
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="proper rotation"):
        check_transform(bad)
    with pytest.raises(ValueError, match=r"shape \(4, 4\)"):
        check_transform(np.eye(3))
    with pytest.raises(ValueError, match="NaN"):
        check_transform(np.full((4, 4), np.nan))


def test_box_corners_contains_and_fit() -> None:
    box = Box3D(1.0, 2.0, 3.0, 2.0, 4.0, 6.0, 0.0)
    corners = box.corners()
    np.testing.assert_allclose(corners.min(axis=0), [0.0, 0.0, 0.0])
    np.testing.assert_allclose(corners.max(axis=0), [2.0, 4.0, 6.0])
    pts = np.array([[1, 2, 3], [2, 4, 6], [2.01, 2, 3], [np.nan, 2, 3]], dtype=float)
    assert box.contains(pts).tolist() == [True, True, False, False]
    rotated = Box3D(0, 0, 0, 4.0, 1.0, 1.0, math.pi / 2)  # long along world y
    assert rotated.contains(np.array([[0, 1.9, 0], [1.9, 0, 0]])).tolist() == [True, False]
    fitted = axis_aligned_from_points(np.array([[0, 0, 0], [1, 2, 3], [np.nan, 9, 9]]))
    assert fitted == Box3D(0.5, 1.0, 1.5, 1.0, 2.0, 3.0, 0.0)
    with pytest.raises(ValueError, match="zero finite points"):
        axis_aligned_from_points(np.full((2, 3), np.nan))
    with pytest.raises(ValueError, match=">= 0"):
        Box3D(0, 0, 0, -1, 1, 1)


def test_box_transformed_by_yaw() -> None:
    box = Box3D(1.0, 0.0, 0.5, 2.0, 1.0, 1.0, 0.0)
    moved = box.transformed(_yaw_transform(math.pi / 2, (10.0, 0.0, 1.0)))
    assert moved.x == pytest.approx(10.0)
    assert moved.y == pytest.approx(1.0)
    assert moved.z == pytest.approx(1.5)
    assert moved.yaw == pytest.approx(math.pi / 2)
    tilt = pose_matrix([0, 0, 0], [math.sin(0.1), 0, 0, math.cos(0.1)])
    with pytest.raises(ValueError, match="tilts"):
        box.transformed(tilt)


def test_kitti_conversion_toy_answer_and_round_trip() -> None:
    # A tree 10 m ahead, 2 m to the left, standing on z = -1.5 (camera 1.5 m above ground).
    tree = Box3D(10.0, 2.0, 0.5, 0.4, 0.3, 4.0, 0.0)
    k = to_kitti(tree)
    assert (k.h, k.w, k.l) == (4.0, 0.3, 0.4)
    assert (k.x, k.y, k.z) == pytest.approx((-2.0, 1.5, 10.0))
    assert k.ry == pytest.approx(-math.pi / 2)
    assert k.alpha == pytest.approx(-math.pi / 2 - math.atan2(-2.0, 10.0))
    back = from_kitti(k)
    np.testing.assert_allclose(back.as_array(), tree.as_array(), atol=1e-12)
    # Corners agree between the two frames.
    ours = tree.corners()
    theirs = kitti_corners(k)
    np.testing.assert_allclose(np.sort(theirs[:, 2]), np.sort(ours[:, 0]), atol=1e-12)


def test_kitti_yaw_round_trip_many() -> None:
    rng = np.random.default_rng(0)
    for yaw in rng.uniform(-math.pi, math.pi, 50):
        box = Box3D(5.0, -1.0, 0.0, 4.0, 1.8, 1.5, float(yaw))
        back = from_kitti(to_kitti(box))
        assert math.cos(back.yaw - yaw) == pytest.approx(1.0)
        np.testing.assert_allclose(np.sort(back.corners(), axis=0), np.sort(box.corners(), axis=0))


def test_projection() -> None:
    p2 = np.array([[500.0, 0, 300, 0], [0, 500.0, 200, 0], [0, 0, 1, 0]])
    k = KittiBox(h=2.0, w=1.0, l=1.0, x=0.0, y=1.0, z=10.0, ry=0.0)
    x1, y1, x2, y2 = project_box_2d(kitti_corners(k), p2)  # type: ignore[misc]
    # Nearest face at z = 9.5: x = +-0.5 -> u = 300 +- 26.3; top y = -1 -> v = 200 - 52.6.
    assert x1 == pytest.approx(300 - 500 * 0.5 / 9.5)
    assert x2 == pytest.approx(300 + 500 * 0.5 / 9.5)
    assert y1 == pytest.approx(200 - 500 * 1.0 / 9.5)
    assert y2 == pytest.approx(200 + 500 * 1.0 / 9.5)
    behind = KittiBox(h=1, w=1, l=1, x=0, y=0, z=-5, ry=0)
    assert project_box_2d(kitti_corners(behind), p2) is None
    clipped = project_box_2d(kitti_corners(k), p2, image_wh=(310, 400))
    assert clipped is not None
    assert clipped[2] == 309
