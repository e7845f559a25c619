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


def _candidates(sample: np.ndarray, n: int, seed: int, tilt_deg: float | None = 30.0):
    rng = np.random.default_rng(seed)
    triples = rng.integers(0, len(sample), size=(n, 3))
    a, b, c = sample[triples[:, 0]], sample[triples[:, 1]], sample[triples[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    valid = norms > 1e-9
    normals[valid] /= norms[valid, None]
    normals[normals[:, 2] < 0] *= -1
    if tilt_deg is not None:
        valid &= normals[:, 2] >= np.cos(np.radians(tilt_deg))
    offsets = -np.einsum("ij,ij->i", normals, a)
    return normals, offsets, np.flatnonzero(valid)


def _forest_floor(n: int, rng: np.random.Generator) -> np.ndarray:
    xy = rng.uniform(-15, 15, (n, 2))
    z = 0.07 * xy[:, 0] + 0.2 * np.sin(xy[:, 1] / 3) + rng.normal(0, 0.03, n)
    ground = np.column_stack([xy, z])
    trunks = np.vstack(
        [_trunk(x, y, 0.07 * x, n // 20, rng) for x, y in [(3, 2), (-5, 4), (8, -7)]]
    )
    clutter = rng.uniform([-15, -15, 0], [15, 15, 6], (n // 10, 3))
    return np.vstack([ground, trunks, clutter])


@pytest.mark.parametrize(("seed", "tilt"), [(0, 30.0), (1, 30.0), (2, None), (3, 10.0)])
def test_bounded_scoring_picks_the_same_candidate_as_counting_every_point(
    seed: int, tilt: float | None
) -> None:
    """The box bounds only skip work: the winner (first of the most inliers) is the plain count's."""
    from pipeline.ground.ransac import _best_candidate, _best_candidate_dense

    rng = np.random.default_rng(seed)
    sample = _forest_floor(20_000, rng)
    sample -= sample.mean(axis=0)
    normals, offsets, valid = _candidates(sample, 1000, seed, tilt)
    assert len(sample) * len(valid) > 10_000_000  # the bounded path, not the small-problem one
    for distance in (0.5, 0.2):
        fast = _best_candidate(sample, normals, offsets, valid, distance)
        plain = _best_candidate_dense(sample, normals, offsets, valid, distance)
        assert fast == plain


def test_bounded_scoring_breaks_ties_like_counting_every_point() -> None:
    """A perfectly flat floor: many candidates tie for the most inliers; the first one wins."""
    from pipeline.ground.ransac import _best_candidate, _best_candidate_dense

    rng = np.random.default_rng(5)
    flat = np.column_stack([rng.uniform(-10, 10, (40_000, 2)), np.zeros(40_000)])
    flat[:, :2] = np.round(flat[:, :2], 1)  # a lattice: exact zeros and repeated points
    blob = rng.normal([2, 2, 1.0], 0.3, (4000, 3))
    sample = np.vstack([flat, blob])
    normals, offsets, valid = _candidates(sample, 600, 5)
    counts = np.count_nonzero(np.abs(sample @ normals[valid].T + offsets[valid]) <= 0.5, axis=0)
    assert np.count_nonzero(counts == counts.max()) > 1  # there are ties
    fast = _best_candidate(sample, normals, offsets, valid, 0.5)
    assert fast == _best_candidate_dense(sample, normals, offsets, valid, 0.5)
    assert fast == valid[np.argmax(counts)]


def test_refit_is_the_total_least_squares_plane_of_the_inliers() -> None:
    from pipeline.ground.ransac import _refit

    rng = np.random.default_rng(6)
    points = _forest_floor(100_000, rng) + np.array([1000.0, -2000.0, 50.0])  # far from 0
    normal = np.array([0.0, 0.0, 1.0])
    offset = -50.0
    refit, refit_offset = _refit(points, normal, offset, 0.5, points[:1000].mean(axis=0))
    inliers = points[np.abs(points @ normal + offset) <= 0.5]
    centre = inliers.mean(axis=0)
    expected = np.linalg.svd(inliers - centre, full_matrices=False)[2][-1]
    expected *= np.sign(expected @ normal)
    np.testing.assert_allclose(refit, expected, atol=1e-12)
    assert refit_offset == pytest.approx(-expected @ centre, abs=1e-9)


def test_ransac_on_a_big_cloud_matches_a_plain_reimplementation() -> None:
    """End to end, against the straightforward algorithm (count every point, SVD refits)."""
    rng = np.random.default_rng(7)
    points = _forest_floor(120_000, rng)
    cfg = RansacConfig(score_sample=40_000)
    plane = ransac_ground(points, cfg)

    sample_rng = np.random.default_rng(cfg.seed)
    sample = points[sample_rng.choice(len(points), cfg.score_sample, replace=False)]
    centre = sample.mean(axis=0)
    sample = sample - centre
    triples = sample_rng.integers(0, len(sample), size=(cfg.iterations, 3))
    a, b, c = sample[triples[:, 0]], sample[triples[:, 1]], sample[triples[:, 2]]
    normals = np.cross(b - a, c - a)
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    normals[normals[:, 2] < 0] *= -1
    valid = np.flatnonzero(normals[:, 2] >= np.cos(np.radians(cfg.max_tilt_deg)))
    offsets = -np.einsum("ij,ij->i", normals, a)
    counts = np.count_nonzero(np.abs(sample @ normals[valid].T + offsets[valid]) <= 0.5, axis=0)
    best = valid[np.argmax(counts)]
    normal, offset = normals[best], offsets[best] - normals[best] @ centre
    for _ in range(cfg.refine_steps):
        inliers = points[np.abs(points @ normal + offset) <= 0.5]
        mid = inliers.mean(axis=0)
        fitted = np.linalg.svd(inliers - mid, full_matrices=False)[2][-1]
        normal = fitted if fitted @ normal >= 0 else -fitted
        offset = -normal @ mid
    np.testing.assert_allclose(plane.normal, normal, atol=1e-12)
    np.testing.assert_array_equal(plane.ground, np.abs(points @ normal + offset) <= 0.5)


def test_terrain_recovers_a_known_height_field_and_the_threshold_boundary() -> None:
    # Ground z = 0.1 x + 0.3 sin(y / 2) on a dense 10 cm grid: the model must follow it.
    xy = np.mgrid[-8:8:0.1, -8:8:0.1].reshape(2, -1).T
    ground = np.column_stack([xy, 0.1 * xy[:, 0] + 0.3 * np.sin(xy[:, 1] / 2)])
    probe_xy = np.array([[-4.0, 1.0], [0.0, -3.0], [5.0, 4.0]])
    truth = 0.1 * probe_xy[:, 0] + 0.3 * np.sin(probe_xy[:, 1] / 2)
    cfg = TerrainConfig(low_percentile=0.0, smooth_cells=1)
    # Probes 1 cm below and above the 0.15 m threshold over the true surface.
    below = np.column_stack([probe_xy, truth + 0.14])
    above = np.column_stack([probe_xy, truth + 0.16])
    model = terrain_ground(np.vstack([ground, below, above]), cfg)
    np.testing.assert_allclose(model.height_at(probe_xy), truth, atol=0.01)
    n = len(ground)
    assert model.ground[:n].all()
    assert model.ground[n : n + 3].all() and not model.ground[n + 3 :].any()
    np.testing.assert_allclose(model.height_above(above), [0.16] * 3, atol=0.01)


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"cell_m": 0.0}, "cell_m"),
        ({"cell_m": float("inf")}, "cell_m"),
        ({"height_m": -0.1}, "height_m"),
        ({"height_m": "0.1"}, "height_m"),
        ({"low_percentile": 50.5}, "low_percentile"),
        ({"low_percentile": float("nan")}, "low_percentile"),
        ({"min_points_per_cell": 0}, "min_points_per_cell"),
        ({"min_points_per_cell": 2.5}, "min_points_per_cell"),
        ({"refine_steps": -1}, "refine_steps"),
        ({"smooth_cells": True}, "smooth_cells"),
    ],
)
def test_terrain_config_rejects_bad_values(changes: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        TerrainConfig(**changes)  # type: ignore[arg-type]


def test_terrain_refuses_a_grid_spanning_kilometres() -> None:
    rng = np.random.default_rng(4)
    points = np.vstack([_ground(20000, rng), [[10_000.0, 10_000.0, 0.0]]])
    with pytest.raises(ValueError, match="remove far outliers"):
        terrain_ground(points)
    assert terrain_ground(points[:-1]).ground.mean() > 0.97
    with pytest.raises(ValueError, match="finite"):
        terrain_ground(np.array([[0.0, 0.0, np.nan]] * 30))
    with pytest.raises(ValueError, match="shape"):
        terrain_ground(np.zeros((30, 2)))


def test_terrain_of_a_part_with_the_whole_maps_corner_has_the_whole_maps_cells() -> None:
    # Ground with a 0.4 m step every 1.3 m along x: cell boundaries decide each cell's height.
    rng = np.random.default_rng(3)
    xy = rng.uniform(0.0, 12.0, size=(60_000, 2))
    z = 0.4 * np.floor(xy[:, 0] / 1.3)
    pts = np.column_stack([xy, z])
    whole = terrain_ground(pts, TerrainConfig(smooth_cells=1, refine_steps=0))
    part = pts[(xy[:, 0] > 4.3) & (xy[:, 0] < 9.1)]
    cfg = TerrainConfig(smooth_cells=1, refine_steps=0)
    aligned = terrain_ground(part, cfg, grid_origin_xy=pts[:, :2].min(axis=0))
    shifted = terrain_ground(part, cfg)
    inner = part[(part[:, 0] > 6.0) & (part[:, 0] < 8.0), :2]
    np.testing.assert_allclose(aligned.height_at(inner), whole.height_at(inner), atol=1e-9)
    assert np.abs(shifted.height_at(inner) - whole.height_at(inner)).max() > 0.05
    with pytest.raises(ValueError, match="grid_origin_xy"):
        terrain_ground(part, cfg, grid_origin_xy=[0.0, np.nan])
    with pytest.raises(ValueError, match="grid_origin_xy"):
        terrain_ground(part, cfg, grid_origin_xy=[0.0])
