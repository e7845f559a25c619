"""Ground removal: RANSAC plane and terrain-following ground."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.ground.ransac import RansacConfig, ransac_ground
from pipeline.ground.terrain import TerrainConfig, terrain_ground


def _ground(n: int, rng: np.random.Generator, slope: float = 0.0) -> np.ndarray:
    xy = rng.uniform(-10, 10, (n, 2))
    z = slope * xy[:, 0] + rng.normal(0, 0.02, n)
    return np.column_stack([xy, z])


def _trunk(x: float, y: float, base_z: float, n: int, rng: np.random.Generator) -> np.ndarray:
    angle = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(0, 4, n)
    return np.column_stack([x + 0.15 * np.cos(angle), y + 0.15 * np.sin(angle), base_z + z])


def test_ransac_finds_the_flat_ground() -> None:
    rng = np.random.default_rng(0)
    ground = _ground(5000, rng)
    trunks = _trunk(2, 2, 0, 2000, rng)
    plane = ransac_ground(np.vstack([ground, trunks]))
    assert plane.normal[2] == pytest.approx(1.0, abs=0.02)
    assert abs(plane.offset) < 0.1
    assert plane.ground[:5000].all()
    # Trunk points within 0.5 m of the ground go with it (the paper's threshold).
    trunk_mask = plane.ground[5000:]
    assert trunk_mask[trunks[:, 2] < 0.4].all()
    assert not trunk_mask[trunks[:, 2] > 0.6].any()
    np.testing.assert_allclose(plane.signed_height([[0, 0, 1.0]]), [1.0], atol=0.05)


def test_tilt_limit_keeps_a_wall_from_winning() -> None:
    rng = np.random.default_rng(1)
    ground = _ground(2000, rng)
    wall = np.column_stack(
        [np.full(8000, 3.0), rng.uniform(-10, 10, 8000), rng.uniform(0, 10, 8000)]
    )
    points = np.vstack([ground, wall])
    assert ransac_ground(points).normal[2] > 0.99
    free = ransac_ground(points, RansacConfig(max_tilt_deg=None))
    assert abs(free.normal[0]) > 0.99  # the bigger plane is the wall
    with pytest.raises(ValueError, match="tilt limit"):
        ransac_ground(wall, RansacConfig(max_tilt_deg=5, iterations=50))


def test_ransac_is_deterministic_and_validates() -> None:
    rng = np.random.default_rng(2)
    points = _ground(3000, rng)
    a, b = ransac_ground(points), ransac_ground(points)
    np.testing.assert_array_equal(a.normal, b.normal)
    with pytest.raises(ValueError, match="at least 3"):
        ransac_ground(points[:2])
    with pytest.raises(ValueError, match="finite"):
        ransac_ground(np.full((5, 3), np.nan))
    with pytest.raises(ValueError, match="distance_m"):
        RansacConfig(distance_m=0)


def test_terrain_follows_a_slope_and_spares_trunks() -> None:
    rng = np.random.default_rng(3)
    slope = 0.25  # 14 degrees
    ground = _ground(40000, rng, slope=slope)
    trunk_xy = [(-6.0, 2.0), (0.0, -3.0), (6.0, 4.0)]
    trunks = np.vstack([_trunk(x, y, slope * x, 1500, rng) for x, y in trunk_xy])
    points = np.vstack([ground, trunks])
    model = terrain_ground(points)
    assert model.ground[:40000].mean() > 0.97
    terrain_removed = int(model.ground[40000:].sum())
    plane = ransac_ground(points)
    plane_removed = int(plane.ground[40000:].sum())
    assert terrain_removed < plane_removed / 2
    heights = model.height_at(np.array([[5.0, 0.0], [-5.0, 0.0]]))
    np.testing.assert_allclose(heights, [1.25, -1.25], atol=0.15)


def test_terrain_validation() -> None:
    with pytest.raises(ValueError, match="smooth_cells"):
        TerrainConfig(smooth_cells=2)
    with pytest.raises(ValueError, match="N >= 1"):
        terrain_ground(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="no grid cell"):
        terrain_ground(np.zeros((5, 3)), TerrainConfig(min_points_per_cell=10))
