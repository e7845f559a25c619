"""Sparsify against a straightforward per-point reference (a Python loop over the points).

The reference follows the documented definition only: squared range ``(x*x + y*y) + z*z`` in
float32, elevation ``atan2(z, hypot(x, y))`` and azimuth ``atan2(y, x)`` in float64, cells of
equal angle over the configured range and the camera's field of view (edges within
``EDGE_TOLERANCE_RAD`` kept), the nearest point per cell, ties to the lower index, cells in
line-major order. Both the fast path (intrinsics given) and the general path must match it,
and so must the rows (points and intensity) of :func:`sparsify`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline import sparsify as sparsify_module
from pipeline.sparsify import EDGE_TOLERANCE_RAD, SparsifyConfig, sparsify, sparsify_indices


def back_project(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """A depth map (H, W) through a pinhole camera: float32 (H, W, 3) in our frame."""
    d = np.asarray(depth, dtype=np.float32)
    h, w = d.shape
    a = (np.arange(w, dtype=np.float32) - np.float32(cx)) / np.float32(fx)
    b = (np.arange(h, dtype=np.float32) - np.float32(cy)) / np.float32(fy)
    with np.errstate(invalid="ignore"):
        return np.stack([d, -(a[None, :] * d), -(b[:, None] * d)], axis=-1)


def reference(pts: np.ndarray, config: SparsifyConfig, fx: float) -> list[int]:
    """Kept flat indices, one point at a time."""
    flat = pts.reshape(-1, 3)
    w = pts.shape[1]
    lo_el, hi_el = math.radians(config.min_elevation_deg), math.radians(config.max_elevation_deg)
    if config.azimuth_fov_deg is None:
        half = math.atan(w / (2 * fx))
    else:
        half = math.radians(config.azimuth_fov_deg) / 2
    n_az = config.n_azimuth_bins or w
    limit = None if config.max_range_m is None else np.float32(config.max_range_m**2)
    best: dict[int, tuple[np.float32, int]] = {}
    with np.errstate(over="ignore", invalid="ignore"):
        for i, (x, y, z) in enumerate(flat.astype(np.float32)):
            s = (x * x + y * y) + z * z
            if not (np.isfinite(s) and s > 0) or (limit is not None and s > limit):
                continue
            xd, yd, zd = float(x), float(y), float(z)
            elevation = math.atan2(zd, math.hypot(xd, yd))
            azimuth = math.atan2(yd, xd)
            tol = EDGE_TOLERANCE_RAD
            if not (
                lo_el - tol <= elevation <= hi_el + tol and -half - tol <= azimuth <= half + tol
            ):
                continue
            line = min(max(math.floor((elevation - lo_el) / (hi_el - lo_el) * config.n_lines), 0),
                       config.n_lines - 1)  # fmt: skip
            column = min(max(math.floor((azimuth + half) / (2 * half) * n_az), 0), n_az - 1)
            cell = line * n_az + column
            if cell not in best or s < best[cell][0]:
                best[cell] = (s, i)
    return [best[cell][1] for cell in sorted(best)]


def random_frame(seed: int) -> tuple[np.ndarray, dict[str, float], SparsifyConfig]:
    """A random camera and depth map with NaN, the origin, inf and quantised depths; odd seeds
    are mirrored (ties, decided by the index)."""
    rng = np.random.default_rng(1000 + seed)
    h, w = int(rng.integers(30, 70)), int(rng.integers(40, 100))
    fx = float(rng.uniform(20.0, 60.0))
    fy = fx * float(rng.uniform(0.8, 1.2))
    cx, cy = float(rng.uniform(0.4, 0.6) * w), float(rng.uniform(0.4, 0.6) * h)
    depth = np.round(rng.uniform(1.0, 12.0, (h, w)), 1)
    if seed % 2:  # mirrored about a centred principal point: exactly equal ranges, ties
        cx, cy = (w - 1) / 2, (h - 1) / 2
        depth = np.minimum(depth, depth[::-1, ::-1])
        depth = np.minimum(depth, depth[:, ::-1])
    u = rng.random((h, w))
    depth[u < 0.25] = np.nan
    depth[(u >= 0.25) & (u < 0.27)] = 0.0
    depth[(u >= 0.27) & (u < 0.28)] = np.inf
    config = SparsifyConfig(
        n_lines=int(rng.integers(4, 24)),
        min_elevation_deg=float(rng.uniform(-60, -10)),
        max_elevation_deg=float(rng.uniform(10, 60)),
        n_azimuth_bins=int(rng.integers(8, 40)),
        max_range_m=None if seed % 2 else float(rng.uniform(4, 10)),
    )
    camera = {"fx_px": fx, "fy_px": fy, "cx_px": cx, "cy_px": cy}
    return back_project(depth, fx, fy, cx, cy), camera, config


@pytest.mark.parametrize("seed", range(6))
def test_both_paths_match_the_reference(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    pts, camera, config = random_frame(seed)
    expected = reference(pts, config, camera["fx_px"])
    assert len(expected) > 20
    general = sparsify_indices(pts, config=config, fx_px=camera["fx_px"])

    def no_general(*args: object) -> None:
        raise AssertionError("the fast path should have run")

    monkeypatch.setattr(sparsify_module, "_select_general", no_general)
    fast = sparsify_indices(pts, config=config, **camera)
    assert fast.dtype == np.int64 and fast.tolist() == expected
    assert general.tolist() == expected


@pytest.mark.parametrize("seed", range(3))
def test_rows_are_the_kept_points_and_their_grey_levels(seed: int) -> None:
    pts, camera, config = random_frame(seed)
    expected = reference(pts, config, camera["fx_px"])
    flat = pts.reshape(-1, 3)
    rng = np.random.default_rng(seed)
    rgb8 = rng.integers(0, 256, size=pts.shape, dtype=np.uint8)
    rgb_float = rgb8.astype(np.float32) + np.float32(0.25)
    for colors in (rgb8, rgb_float):
        out = sparsify(pts, config=config, colors=colors, **camera)
        assert out.dtype == np.float32 and out.shape == (len(expected), 4)
        np.testing.assert_array_equal(out[:, :3], flat[expected])
        picked = colors.reshape(-1, 3)[expected].astype(np.float64)
        grey = ((picked[:, 0] + picked[:, 1]) + picked[:, 2]) / 3.0 / 255.0
        np.testing.assert_array_equal(out[:, 3], grey.astype(np.float32))
    np.testing.assert_array_equal(sparsify(pts, config=config, **camera)[:, 3], 0.0)


def test_float64_float16_and_strided_clouds_give_the_same_rows() -> None:
    pts, camera, config = random_frame(4)
    fx = camera["fx_px"]
    expected = reference(pts, config, fx)
    flat = pts.reshape(-1, 3)
    wide = pts.astype(np.float64)
    np.testing.assert_array_equal(sparsify(wide, config=config, fx_px=fx)[:, :3], flat[expected])
    # A strided view (every other column of a wider cloud) and a read-only one: same rows.
    doubled = np.repeat(pts, 2, axis=1)[:, ::2]
    assert not doubled.flags.c_contiguous
    np.testing.assert_array_equal(sparsify(doubled, config=config, **camera), sparsify(pts, config=config, **camera))  # fmt: skip
    frozen = pts.copy()
    frozen.setflags(write=False)
    np.testing.assert_array_equal(sparsify(frozen, config=config, **camera)[:, :3], flat[expected])
    # float16 (not compiled for): the general path and np.take, rows cast to float32.
    half = pts.astype(np.float16)
    kept = sparsify_indices(half, config=config, fx_px=fx)
    rows = sparsify(half, config=config, fx_px=fx)
    np.testing.assert_array_equal(rows[:, :3], half.reshape(-1, 3)[kept].astype(np.float32))
