"""Density-scaled discovery rules (issue 11 item 8): surface density and noise of a map."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.cluster.density import MapDensity, measure_density, scaled_count, scaled_distance
from pipeline.cluster.run import ClusterConfig, _scaled


def _plane(spacing_m: float, noise_m: float = 0.0, size_m: float = 1.0) -> np.ndarray:
    g = np.arange(0.0, size_m, spacing_m)
    x, y = np.meshgrid(g, g)
    z = np.random.default_rng(0).normal(size=x.size) * noise_m
    return np.column_stack([x.ravel(), y.ravel(), z])


def test_density_of_a_grid_is_its_points_per_square_metre() -> None:
    """A 1 cm grid holds 10,000 points per m^2; a 2 cm grid a quarter of that."""
    fine = measure_density(_plane(0.01), radius_m=0.05, samples=200)
    coarse = measure_density(_plane(0.02), radius_m=0.05, samples=200)
    assert fine.surface_density_per_m2 == pytest.approx(10_000, rel=0.06)
    assert coarse.surface_density_per_m2 == pytest.approx(2_500, rel=0.1)
    assert fine.surface_noise_m == pytest.approx(0.0, abs=1e-9)


def test_noise_is_the_surface_thickness() -> None:
    noisy = measure_density(_plane(0.01, noise_m=0.01), radius_m=0.05, samples=300)
    assert noisy.surface_noise_m == pytest.approx(0.01, rel=0.15)


def test_scaled_rules() -> None:
    half = MapDensity(10_000.0, 0.016, 100)
    assert scaled_count(2000, half, 20_000.0) == 1000
    assert scaled_count(1, half, 1e9) == 1
    assert scaled_distance(0.02, half, 0.008) == pytest.approx(0.04)
    assert scaled_distance(0.02, MapDensity(1.0, 0.001, 1), 0.008) == 0.02  # never below
    cfg, note = _scaled(ClusterConfig(density_scaled=True), _plane(0.02))
    assert cfg.min_cluster_points == pytest.approx(2000 * 2_500 / 20_000, rel=0.1)
    assert cfg.min_candidate_points <= cfg.min_cluster_points
    assert cfg.trunk.inlier_m == 0.02 and "min_cluster_points" in note
    with pytest.raises(ValueError, match="at least 4"):
        measure_density(np.zeros((3, 3)))
