"""Ground that can't be fooled: the RANSAC plane's check, the terrain fallback, the run's summary."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.cluster.run import ClusterConfig, cluster_map
from pipeline.ground.check import PlaneCheckConfig, check_plane
from pipeline.ground.ransac import GroundPlane, ransac_ground


def stems(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A terrestrial-laser plot cleaned of its ground: 14 trunks (radius 0.12-0.25 m, 4 m of
    surface from z 0) on a 4 m grid, no ground point. Returns the points and the trunk centres."""
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(4) * 4.0, np.arange(4) * 4.0)
    xy = np.column_stack([gx.ravel(), gy.ravel()])[:14] + rng.uniform(-0.5, 0.5, (14, 2))
    parts = []
    for x, y in xy:
        r = rng.uniform(0.12, 0.25)
        angle, z = rng.uniform(0, 2 * np.pi, 5000), rng.uniform(0, 4, 5000)
        parts.append(np.column_stack([x + r * np.cos(angle), y + r * np.sin(angle), z]))
    return np.vstack(parts), xy


def flat_plot(rng: np.random.Generator) -> np.ndarray:
    xy = rng.uniform(-10, 10, (20000, 2))
    ground = np.column_stack([xy, rng.normal(0, 0.02, len(xy))])
    angle, z = rng.uniform(0, 2 * np.pi, 3000), rng.uniform(0, 4, 3000)
    trunk = np.column_stack([2 + 0.15 * np.cos(angle), 2 + 0.15 * np.sin(angle), z])
    return np.vstack([ground, trunk])


def test_a_plane_under_the_map_passes() -> None:
    points = flat_plot(np.random.default_rng(0))
    plane = ransac_ground(points)
    check = check_plane(points, plane, 0.5)
    assert check.ok and check.reason is None
    assert check.above_fraction == 1.0
    assert check.near_fraction == 1.0
    assert check.cells == 100  # the 20 x 20 m plot in 2 m cells


def test_a_canopy_plane_and_a_curved_slope_fail() -> None:
    points, _ = stems()
    # A plane at z = 3 through the trunks: only the points above 2.5 m are "above" it (~ 3/8).
    canopy = GroundPlane(np.array([0.0, 0.0, 1.0]), -3.0, np.zeros(len(points), dtype=bool))
    check = check_plane(points, canopy, 0.5)
    assert check.above_fraction == pytest.approx(np.mean(points[:, 2] >= 2.5))
    assert check.reason is not None and "lie above the RANSAC plane" in check.reason
    # A valley, z = 0.05 x^2: a plane fits the middle; the cells up the sides are far from it.
    rng = np.random.default_rng(1)
    xy = rng.uniform(-10, 10, (30000, 2))
    valley = np.column_stack([xy, 0.05 * xy[:, 0] ** 2])
    plane = ransac_ground(valley)
    check = check_plane(valley, plane, 0.5)
    assert check.above_fraction >= 0.9
    assert check.near_fraction < 0.6
    assert check.reason is not None and "not a plane" in check.reason
    with pytest.raises(ValueError, match="min_near_fraction"):
        PlaneCheckConfig(min_near_fraction=0.0)
    with pytest.raises(ValueError, match="distance_m"):
        check_plane(valley, plane, 0.0)


def test_ground_free_plot_falls_back_to_the_terrain_and_says_so() -> None:
    points, truth = stems()
    result = cluster_map(points)  # ground="ransac" by default
    assert result.ground_used == "terrain"
    assert len(result.notes) == 1 and "lie above the RANSAC plane" in result.notes[0]
    found = np.array([c.geometry.trunk_xy for c in result.proposed])
    assert len(found) == 14
    nearest = np.linalg.norm(found[:, None] - truth[None], axis=2).min(axis=0)
    assert nearest.max() < 0.05  # every stem found, at its centre
    line = result.summary()
    assert line.startswith("14 proposed, 0 candidates (ground: terrain; terrain model used: ")
    # Trusting the plane (the paper's rule) loses stems: the plane cuts through them.
    trusted = cluster_map(points, ClusterConfig(plane_check=None))
    assert trusted.ground_used == "ransac" and trusted.notes == ()
    assert len(trusted.proposed) < 14


def test_a_run_that_proposes_nothing_says_why() -> None:
    rng = np.random.default_rng(2)
    xy = rng.uniform(-10, 10, (20000, 2))
    ground = np.column_stack([xy, rng.normal(0, 0.02, len(xy))])
    only_ground = cluster_map(ground)
    assert only_ground.clusters == ()
    assert only_ground.summary() == (
        "0 clusters found: every one of the map's 20,000 points is ground; check the ground "
        "settings (ground: ransac)"
    )
    # 1,203 scattered points above the ground: DBSCAN finds no cluster of 100 points.
    scattered = np.column_stack([rng.uniform(-10, 10, (1203, 2)), rng.uniform(1, 3, 1203)])
    result = cluster_map(np.vstack([ground, scattered]))
    assert result.clusters == ()
    assert result.summary().startswith(
        "0 clusters found: the map has 1,203 non-ground points and DBSCAN (eps 0.1 m, 10 "
        "samples) found "
    )
    assert result.summary().endswith("none of 100 points or more; check the fusion range "
                                     "(ground: ransac)")  # fmt: skip
