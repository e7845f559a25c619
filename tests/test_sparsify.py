"""Stereo cloud -> pseudo-lidar sparsification (scan lines x azimuth cells, nearest point kept)."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from pipeline.sparsify import SparsifyConfig, sparsify, sparsify_indices


def direction(elevation_deg: float, azimuth_deg: float, rng: float = 1.0) -> list[float]:
    """A point (our camera frame) at the given elevation, azimuth and range."""
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    return [
        rng * math.cos(el) * math.cos(az),
        rng * math.cos(el) * math.sin(az),
        rng * math.sin(el),
    ]


def cloud(*rows: list[float]) -> np.ndarray:
    return np.array(rows, dtype=np.float32)


# 4 lines of 10 deg over [-20, 20], one azimuth cell over a 90 deg field of view.
TOY = SparsifyConfig(
    n_lines=4, min_elevation_deg=-20, max_elevation_deg=20, azimuth_fov_deg=90, n_azimuth_bins=1
)


def test_points_land_on_their_lines_ordered_bottom_up() -> None:
    pts = cloud(direction(5, 0), direction(-15, 0), direction(15, 0), direction(-5, 0))
    assert sparsify_indices(pts, config=TOY).tolist() == [1, 3, 0, 2]
    out = sparsify(pts, config=TOY)
    assert out.dtype == np.float32 and out.shape == (4, 4)
    np.testing.assert_array_equal(out[:, :3], pts[[1, 3, 0, 2]])
    np.testing.assert_array_equal(out[:, 3], 0.0)  # stereo: no intensity


def test_line_edges_bottom_inclusive_top_edge_in_last_line() -> None:
    pts = cloud(
        direction(-20, 0), direction(-9.99, 0, 2.0), direction(-10.01, 0, 3.0), direction(20, 0)
    )
    # -20 (the bottom edge) -> line 0; -9.99 -> line 1; -10.01 -> line 0, farther than -20: dropped;
    # +20 (the top edge) -> line 3.
    assert sparsify_indices(pts, config=TOY).tolist() == [0, 1, 3]


def test_elevation_outside_range_is_dropped() -> None:
    pts = cloud(direction(36, 0), direction(35, 0), direction(-35, 0), direction(-36, 0))
    kept = sparsify_indices(pts, config=SparsifyConfig(n_azimuth_bins=1, azimuth_fov_deg=90))
    assert kept.tolist() == [2, 1]


def test_two_points_in_one_cell_keep_the_nearest_ties_by_index() -> None:
    pts = cloud(direction(1, 1, 5.0), direction(1.5, 1.2, 3.0), direction(-15, 0, 2.0))
    # 0 and 1 share line 2's only cell; 1 is nearer. Line 0 (point 2) comes first.
    assert sparsify_indices(pts, config=TOY).tolist() == [2, 1]
    same = cloud(direction(3, 0, 2.0), direction(3, 0, 2.0))
    assert sparsify_indices(same, config=TOY).tolist() == [0]


def test_azimuth_cells_span_the_camera_fov_edges_kept_beyond_dropped() -> None:
    # fx = 100 px, W = 200 px: hfov = 2 atan(1) = 90 deg, 200 cells of 0.45 deg.
    pts = cloud(
        direction(0, 45.0, 4.0),  # left edge -> cell 199
        direction(0, 44.7, 2.0),  # also cell 199, nearer: wins it
        direction(0, -45.0, 4.0),  # right edge -> cell 0
        direction(0, 46.0, 1.0),  # beyond the edge: dropped, not piled into cell 199
        direction(0, -60.0, 1.0),  # beyond: dropped
        direction(0, 0.1, 1.0),  # cell 100
    )
    per_column = SparsifyConfig(n_lines=1, n_azimuth_bins=None)
    kept = sparsify_indices(pts, config=per_column, fx_px=100.0, image_width_px=200)
    assert kept.tolist() == [2, 5, 1]
    # With 2 cells of 45 deg, the edge points are alone in cells 0 and 1.
    wide = SparsifyConfig(n_lines=1, n_azimuth_bins=2)
    edges = sparsify_indices(pts[[0, 2]], config=wide, fx_px=100.0, image_width_px=200)
    assert edges.tolist() == [1, 0]


def test_no_camera_fov_from_points_extent() -> None:
    pts = cloud(direction(0, -10), direction(0, 10), direction(0, -9.9, 0.5))
    config = SparsifyConfig(n_lines=1, n_azimuth_bins=2)
    # Extent [-10, 10]: -10 and -9.9 share cell 0 (nearer -9.9 wins), +10 is the top edge of cell 1.
    assert sparsify_indices(pts, config=config).tolist() == [2, 1]
    # No bin count and no width: square angular cells, ceil(20 / (70 / 128)) = 37 of 0.54 deg.
    assert sparsify_indices(pts, config=SparsifyConfig(n_azimuth_bins=None)).tolist() == [2, 1]


def test_organized_cloud_uses_grid_width_and_skips_nan_and_origin() -> None:
    grid = np.full((2, 3, 3), np.nan, dtype=np.float32)
    grid[0, 0] = direction(0, 30)
    grid[1, 2] = direction(0, -30)
    grid[0, 1] = 0.0  # the origin has no direction
    out = sparsify(grid, config=SparsifyConfig(n_lines=1, n_azimuth_bins=None), fx_px=1.0)  # W = 3
    np.testing.assert_array_equal(out[:, :3], grid.reshape(-1, 3)[[5, 0]])


def test_colors_give_grey_intensity_and_max_range_drops_far_points() -> None:
    pts = cloud(direction(-15, 0), direction(15, 0, 20.0))
    colors = np.array([[255, 0, 0], [30, 60, 90]], dtype=np.uint8)
    out = sparsify(pts, config=TOY, colors=colors)
    np.testing.assert_allclose(out[:, 3], [85 / 255, 60 / 255], rtol=1e-6)
    assert len(sparsify(pts, config=replace(TOY, max_range_m=15.0))) == 1


def test_deterministic_and_order_independent() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform([1, -3, -2], [10, 3, 2], size=(2000, 3)).astype(np.float32)
    a = sparsify(pts, fx_px=50.0, image_width_px=64)
    np.testing.assert_array_equal(a, sparsify(pts, fx_px=50.0, image_width_px=64))
    perm = rng.permutation(len(pts))
    np.testing.assert_array_equal(a, sparsify(pts[perm], fx_px=50.0, image_width_px=64))


def plane_cloud(kind: str, fx: float = 528.0, w: int = 1280, h: int = 720) -> np.ndarray:
    """A ZED 2-like 720p organized cloud of a wall 5 m ahead or a ground plane 1.5 m below."""
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([np.ones_like(u), -(u - (w - 1) / 2) / fx, -(v - (h - 1) / 2) / fx], axis=-1)
    if kind == "wall":
        t = np.full((h, w), 5.0)
    else:
        down = rays[..., 2] < 0
        t = np.where(down, -1.5 / np.where(down, rays[..., 2], -1.0), np.nan)  # sky: no depth
    return (rays * t[..., None]).astype(np.float32)


def test_720p_plane_reduction() -> None:
    wall = plane_cloud("wall")
    per_column = SparsifyConfig(n_azimuth_bins=None)
    out = sparsify(wall, config=per_column, fx_px=528.0)  # 128 lines x 1280 cells at most
    assert len(out) <= 128 * 1280
    assert 7.0 < wall.shape[0] * wall.shape[1] / len(out) < 7.6  # measured 7.30x
    assert wall.size / 3 / len(sparsify(wall, fx_px=528.0)) > 10  # default: 512 columns
    ground = plane_cloud("ground")
    # Every pixel counted (half of them sky without depth): over tenfold, as in the paper.
    assert 720 * 1280 / len(sparsify(ground, fx_px=528.0)) > 10


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_lines": 0},
        {"n_lines": True},
        {"min_elevation_deg": 35.0, "max_elevation_deg": 35.0},
        {"min_elevation_deg": 10.0, "max_elevation_deg": -10.0},
        {"max_elevation_deg": 91.0},
        {"azimuth_fov_deg": 0.0},
        {"azimuth_fov_deg": 400.0},
        {"n_azimuth_bins": 0},
        {"max_range_m": -1.0},
    ],
)
def test_bad_config_raises(kwargs: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match=r"n_lines|elevation|azimuth|range"):
        SparsifyConfig(**kwargs)


def test_bad_arguments_raise() -> None:
    pts = cloud(direction(0, 0))
    with pytest.raises(ValueError, match="shape"):
        sparsify(np.zeros((4, 2), dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        sparsify(np.zeros((2, 2, 4), dtype=np.float32))
    with pytest.raises(ValueError, match="floating"):
        sparsify(np.zeros((4, 3), dtype=np.int32))
    with pytest.raises(ValueError, match="image_width_px"):
        sparsify(pts, fx_px=100.0)  # unorganized: no width to go with fx
    with pytest.raises(ValueError, match="fx_px"):
        sparsify(pts, fx_px=0.0, image_width_px=10)
    with pytest.raises(ValueError, match="image_width_px"):
        sparsify(pts, image_width_px=0)
    with pytest.raises(ValueError, match="colors"):
        sparsify(pts, colors=np.zeros((2, 3)))
