"""Stereo cloud -> pseudo-lidar sparsification (scan lines x azimuth cells, nearest point kept)."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from pipeline import sparsify as sparsify_module
from pipeline.sparsify import SparsifyConfig, sparsify, sparsify_indices
from pipeline.sparsify.kernels import BAND, OUT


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


def test_uint8_colours_give_the_float_mean_exactly() -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform([1, -3, -2], [10, 3, 2], size=(5000, 3)).astype(np.float32)
    colors = rng.integers(0, 256, size=(5000, 3), dtype=np.uint8)
    colors[:3] = [[255, 255, 255], [0, 0, 0], [255, 255, 254]]
    a = sparsify(pts, fx_px=50.0, image_width_px=64, colors=colors)
    b = sparsify(pts, fx_px=50.0, image_width_px=64, colors=colors.astype(np.float64))
    np.testing.assert_array_equal(a, b)  # the integer sum path and mean(float64) agree bit for bit
    assert np.all(a[:, 3] <= 1.0) and np.any(a[:, 3] > 0.0)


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


# --- The fast path: organized clouds back-projected through a pinhole camera ----------------------


def camera_cloud(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Back-project a depth map (H, W) like ``pipeline.io.formats.depth`` does: float32, our frame."""
    d = np.asarray(depth, dtype=np.float32)
    h, w = d.shape
    a = (np.arange(w, dtype=np.float32) - np.float32(cx)) / np.float32(fx)
    b = (np.arange(h, dtype=np.float32) - np.float32(cy)) / np.float32(fy)
    with np.errstate(invalid="ignore"):  # 0 * inf for an infinite depth on the optical axis
        return np.stack([d, -(a[None, :] * d), -(b[:, None] * d)], axis=-1)


def random_case(seed: int) -> tuple[np.ndarray, dict[str, Any], SparsifyConfig]:
    """A random camera, depth map (NaN, 0, inf, quantised depths) and lidar config.

    Odd seeds centre the principal point and mirror the depth map, so that mirrored pixels in one
    cell have exactly the same range: ties, resolved by index.
    """
    rng = np.random.default_rng(seed)
    h, w = (int(n) for n in rng.integers(24, 90, size=2))
    fx, fy = (float(f) for f in rng.uniform(15.0, 80.0, size=2))
    depth = rng.choice([1.0, 2.5, 4.0], size=(h, w)) + np.round(rng.uniform(0, 8, (h, w)), 1)
    if seed % 2:
        cx, cy = (w - 1) / 2, (h - 1) / 2
        depth = np.minimum(depth, depth[::-1, ::-1])
        depth = np.minimum(depth, depth[:, ::-1])
    else:
        cx = float(rng.choice([round(w / 2), rng.uniform(0.3, 0.7) * w]))
        cy = float(rng.choice([round(h / 2), rng.uniform(0.3, 0.7) * h]))
    u = rng.random((h, w))
    depth[u < 0.2] = np.nan
    depth[(u >= 0.2) & (u < 0.22)] = 0.0  # a point at the origin: skipped
    depth[(u >= 0.22) & (u < 0.23)] = np.inf
    config = SparsifyConfig(
        n_lines=int(rng.integers(1, 40)),
        min_elevation_deg=float(rng.uniform(-70, -5)),
        max_elevation_deg=float(rng.uniform(5, 70)),
        azimuth_fov_deg=None if rng.random() < 0.6 else float(rng.uniform(20, 150)),
        n_azimuth_bins=None if rng.random() < 0.3 else int(rng.integers(1, 60)),
        max_range_m=None if rng.random() < 0.6 else float(rng.uniform(3, 10)),
    )
    camera = {"fx_px": fx, "fy_px": fy, "cx_px": cx, "cy_px": cy}
    return camera_cloud(depth, fx, fy, cx, cy), camera, config


def general_only(pts: np.ndarray, camera: dict[str, Any], config: SparsifyConfig) -> np.ndarray:
    """The general path (no principal point, so no fast path)."""
    return sparsify_indices(pts, config=config, fx_px=camera["fx_px"])


def forbid(monkeypatch: pytest.MonkeyPatch, name: str) -> None:
    def boom(*args: object) -> None:
        raise AssertionError(f"{name} should not run")

    monkeypatch.setattr(sparsify_module, name, boom)


def ties_broken(pts: np.ndarray, kept: np.ndarray, config: SparsifyConfig, fx: float) -> int:
    """Kept points whose range another point of their cell shares exactly (the index decided)."""
    flat = pts.reshape(-1, 3)
    s = sparsify_module._squared_range(flat)
    with np.errstate(invalid="ignore"):  # NaN points: their cell does not matter
        elevation, azimuth = sparsify_module._angles(flat.astype(np.float64))
        _, line = sparsify_module._bin(elevation, *sparsify_module._elevation_bins(config))
        lo, hi, n_az = sparsify_module._azimuth_setup(azimuth, config, fx, pts.shape[1])
        _, column = sparsify_module._bin(azimuth, lo, hi, n_az)
    cell = line * n_az + column
    return sum(int(np.count_nonzero((cell == cell[i]) & (s == s[i]))) > 1 for i in kept)


@pytest.mark.parametrize("seed", range(40))
def test_fast_path_is_identical_to_the_general_path(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    pts, camera, config = random_case(seed)
    expected = general_only(pts, camera, config)
    colors = np.random.default_rng(seed).integers(0, 256, size=pts.shape, dtype=np.uint8)
    expected_out = sparsify(pts, config=config, fx_px=camera["fx_px"], colors=colors)
    forbid(monkeypatch, "_select_general")
    np.testing.assert_array_equal(sparsify_indices(pts, config=config, **camera), expected)
    np.testing.assert_array_equal(
        sparsify(pts, config=config, colors=colors, **camera), expected_out
    )


def test_random_cases_exercise_ties_and_cell_edges() -> None:
    ties = band = shared = 0
    for seed in range(40):
        pts, camera, config = random_case(seed)
        kept = general_only(pts, camera, config)
        ties += ties_broken(pts, kept, config, camera["fx_px"])
        h, w = pts.shape[:2]
        grid = sparsify_module._ray_grid(
            h, w, camera["fx_px"], camera["fy_px"], camera["cx_px"], camera["cy_px"], config, w
        )
        band += len(grid.band)
        cells = grid.cell[grid.cell >= 0]
        shared += len(cells) - len(np.unique(cells))
    assert shared > 1000  # pixels whose cell holds earlier pixels: the nearest must be chosen
    assert ties > 50  # the mirrored clouds tie a lot
    assert band > 100  # rays on or near cell edges, binned from their points


def test_fast_path_on_a_720p_stereo_like_frame(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(7)
    depth = np.where(np.arange(720)[:, None] > 300, rng.uniform(2, 15, (720, 1280)), np.nan)
    camera = {"fx_px": 528.0, "fy_px": 528.0, "cx_px": 633.0, "cy_px": 373.0}
    pts = camera_cloud(depth, 528.0, 528.0, 633.0, 373.0)
    for config in (SparsifyConfig(), SparsifyConfig(n_azimuth_bins=None, max_range_m=12.0)):
        expected = general_only(pts, camera, config)
        with monkeypatch.context() as patch:
            forbid(patch, "_select_general")
            np.testing.assert_array_equal(sparsify_indices(pts, config=config, **camera), expected)
    # The plane clouds above are on their rays too (cx = (W - 1) / 2).
    wall = plane_cloud("wall")
    centred = {"fx_px": 528.0, "fy_px": 528.0, "cx_px": 639.5, "cy_px": 359.5}
    expected = sparsify_indices(wall, fx_px=528.0)
    forbid(monkeypatch, "_select_general")
    np.testing.assert_array_equal(sparsify_indices(wall, **centred), expected)


def test_fast_path_keeps_the_origin_and_nan_from_winning(monkeypatch: pytest.MonkeyPatch) -> None:
    depth = np.full((40, 50), 5.0)
    depth[:, :25] = 0.0  # left half: points at the origin
    depth[:20, 25:] = np.nan
    camera = {"fx_px": 30.0, "fy_px": 30.0, "cx_px": 24.5, "cy_px": 19.5}
    pts = camera_cloud(depth, 30.0, 30.0, 24.5, 19.5)
    config = SparsifyConfig(n_lines=8, n_azimuth_bins=6)
    expected = general_only(pts, camera, config)
    assert len(expected) and np.all(pts.reshape(-1, 3)[expected, 0] == 5.0)
    forbid(monkeypatch, "_select_general")
    np.testing.assert_array_equal(sparsify_indices(pts, config=config, **camera), expected)


def test_fast_path_max_range_is_inclusive(monkeypatch: pytest.MonkeyPatch) -> None:
    depth = np.full((21, 31), 5.0)  # the optical axis pixel (15, 10) is exactly 5 m away
    pts = camera_cloud(depth, 20.0, 20.0, 15.0, 10.0)
    config = SparsifyConfig(n_lines=3, n_azimuth_bins=3, max_range_m=5.0)
    camera = {"fx_px": 20.0, "fy_px": 20.0, "cx_px": 15.0, "cy_px": 10.0}
    expected = general_only(pts, camera, config)
    assert expected.tolist() == [10 * 31 + 15]  # the rest are farther
    forbid(monkeypatch, "_select_general")
    np.testing.assert_array_equal(sparsify_indices(pts, config=config, **camera), expected)


def test_clouds_off_their_rays_take_the_general_path(monkeypatch: pytest.MonkeyPatch) -> None:
    pts, camera, config = random_case(3)
    expected = general_only(pts, camera, config)
    forbid(monkeypatch, "_select_on_rays")
    # Wrong principal point (0.5 px), a cloud moved off its rays, unorganized and float64 clouds.
    off = dict(camera, cx_px=camera["cx_px"] + 0.5)
    np.testing.assert_array_equal(sparsify_indices(pts, config=config, **off), expected)
    shifted = pts + np.array([0.0, 0.01, 0.0], dtype=np.float32)
    np.testing.assert_array_equal(
        sparsify_indices(shifted, config=config, **camera), general_only(shifted, camera, config)
    )
    np.testing.assert_array_equal(
        sparsify_indices(pts.reshape(-1, 3), config=config, image_width_px=pts.shape[1], **camera),
        expected,
    )
    wide = pts.astype(np.float64)
    np.testing.assert_array_equal(sparsify_indices(wide, config=config, **camera), expected)
    # Too few sampled points to check (a nearly empty frame).
    sparse = np.full_like(pts, np.nan)
    sparse[5, 7] = pts[5, 7] if np.isfinite(pts[5, 7]).all() else [1.0, 0.0, 0.0]
    np.testing.assert_array_equal(
        sparsify_indices(sparse, config=config, **camera), general_only(sparse, camera, config)
    )


def test_bad_intrinsics_raise() -> None:
    pts = np.ones((4, 5, 3), dtype=np.float32)
    with pytest.raises(ValueError, match="fy_px"):
        sparsify(pts, fx_px=10.0, fy_px=0.0, cx_px=2.0, cy_px=1.5)
    with pytest.raises(ValueError, match="cx_px"):
        sparsify(pts, fx_px=10.0, fy_px=10.0, cx_px=math.nan, cy_px=1.5)
    with pytest.raises(ValueError, match="cy_px"):
        sparsify(pts, fx_px=10.0, fy_px=10.0, cx_px=2.0, cy_px=math.inf)


def test_fast_path_on_tiny_and_empty_clouds(monkeypatch: pytest.MonkeyPatch) -> None:
    camera = {"fx_px": 2.0, "fy_px": 2.0, "cx_px": 1.0, "cy_px": 0.5}
    config = SparsifyConfig(n_lines=2, n_azimuth_bins=None)
    tiny = camera_cloud(np.array([[1.0, 2.0, np.nan], [3.0, 0.5, 2.0]]), 2.0, 2.0, 1.0, 0.5)
    expected = general_only(tiny, camera, config)
    assert len(expected) == 5  # every point in a cell of its own
    empty = np.zeros((0, 3, 3), dtype=np.float32)
    assert len(sparsify(empty, config=config, **camera)) == 0
    forbid(monkeypatch, "_select_general")  # the sample is the whole cloud: checked exhaustively
    np.testing.assert_array_equal(sparsify_indices(tiny, config=config, **camera), expected)
    nothing = np.full((2, 3, 3), np.nan, dtype=np.float32)
    assert len(sparsify(nothing, config=config, **camera)) == 0


def test_fast_path_cells_with_more_than_255_slots(monkeypatch: pytest.MonkeyPatch) -> None:
    # One cell for the whole frame (thousands of entries) of two depths: ties everywhere. The
    # first-slot search must not wrap around in 8 bits (it once picked a later tied pixel).
    depth = np.random.default_rng(0).choice([3.0, 3.5], size=(60, 80))
    camera = {"fx_px": 40.0, "fy_px": 40.0, "cx_px": 39.5, "cy_px": 29.5}
    pts = camera_cloud(depth, 40.0, 40.0, 39.5, 29.5)
    config = SparsifyConfig(n_lines=1, n_azimuth_bins=1)
    grid = sparsify_module._ray_grid(60, 80, 40.0, 40.0, 39.5, 29.5, config, 80)
    assert np.count_nonzero(grid.cell == 0) > 255
    expected = general_only(pts, camera, config)
    forbid(monkeypatch, "_select_general")
    np.testing.assert_array_equal(sparsify_indices(pts, config=config, **camera), expected)


@pytest.mark.parametrize("seed", range(0, 40, 3))
def test_cell_table_holds_the_cell_of_every_ray_away_from_the_edges(seed: int) -> None:
    pts, camera, config = random_case(seed)
    h, w = pts.shape[:2]
    fx, fy, cx, cy = camera["fx_px"], camera["fy_px"], camera["cx_px"], camera["cy_px"]
    grid = sparsify_module._ray_grid(h, w, fx, fy, cx, cy, config, w)
    assert grid.cell.shape == (h * w,) and grid.cell.dtype == np.int32
    # Every ray, and the rays half a band width to either side, from the formulas of the docs.
    a = (cx - np.arange(w)) / fx
    b = (cy - np.arange(h)) / fy
    elevation = np.arctan2(b[:, None], np.hypot(1.0, a)[None, :]).ravel()
    azimuth = np.broadcast_to(np.arctan2(a, 1.0), (h, w)).ravel()
    el_bins = sparsify_module._elevation_bins(config)
    az_bins = sparsify_module._azimuth_setup(azimuth, config, fx, w)
    sure = grid.cell >= 0
    for shift in (-sparsify_module.RAY_TOLERANCE_RAD, 0.0, sparsify_module.RAY_TOLERANCE_RAD):
        for d_el, d_az in ((shift, 0.0), (0.0, shift)):
            in_el, line = sparsify_module._bin(elevation + d_el, *el_bins)
            in_az, column = sparsify_module._bin(azimuth + d_az, *az_bins)
            cell = line * az_bins[2] + column
            assert np.all(in_el[sure] & in_az[sure])
            np.testing.assert_array_equal(grid.cell[sure], cell[sure])
            assert not np.any((in_el & in_az)[grid.cell == OUT])
    np.testing.assert_array_equal(grid.band, np.flatnonzero(grid.cell == BAND))


def test_fast_path_on_a_720p_frame_with_ties_nan_and_origin(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    rng = np.random.default_rng(11)
    depth = np.round(rng.uniform(2, 15, (720, 1280)), 1)  # 0.1 m steps: many equal ranges
    depth = np.minimum(depth, depth[:, ::-1])  # mirrored about cx = 639.5: exact ties
    u = rng.random(depth.shape)
    depth[u < 0.3] = np.nan
    depth[(u >= 0.3) & (u < 0.31)] = 0.0  # points at the origin, also as a pair's first pixel
    depth[(u >= 0.31) & (u < 0.315)] = np.inf
    camera = {"fx_px": 528.0, "fy_px": 528.0, "cx_px": 639.5, "cy_px": 373.0}
    pts = camera_cloud(depth, 528.0, 528.0, 639.5, 373.0)
    configs = (SparsifyConfig(), SparsifyConfig(max_range_m=8.0), SparsifyConfig(max_range_m=1e-30))
    for config in configs:
        expected = general_only(pts, camera, config)
        with monkeypatch.context() as patch:
            forbid(patch, "_select_general")
            np.testing.assert_array_equal(sparsify_indices(pts, config=config, **camera), expected)
    assert len(expected) == 0  # max_range_m ** 2 rounds to 0 in float32: nothing in range
