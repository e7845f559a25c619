"""Trunk model of tree clusters and the trunk check of the clustering stage (exact toy scenes)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import numpy.typing as npt
import pytest

from pipeline.cluster.run import ClusterConfig, cluster_map
from pipeline.cluster.trunk import TrunkConfig, fit_trunk, trunk_mask

FloatArray = npt.NDArray[np.float64]


def _trunk(
    centre: tuple[float, float],
    radius_m: float,
    *,
    lean: tuple[float, float] = (0.0, 0.0),
    taper: float = 0.0,
    h: tuple[float, float] = (0.55, 4.0),
    facing_deg: float = 180.0,
    arc_deg: float = 200.0,
) -> FloatArray:
    """Noise-free points of the seen side of a leaning, tapering trunk on flat ground (z = 0):
    2 cm apart in height, every 8 degrees over ``arc_deg`` around the direction ``facing_deg``."""
    heights = np.arange(h[0], h[1], 0.02)
    angles = np.radians(facing_deg + np.arange(-arc_deg / 2, arc_deg / 2 + 1e-9, 8.0))
    hh, aa = np.meshgrid(heights, angles, indexing="ij")
    r = radius_m + taper * hh
    x = centre[0] + lean[0] * hh + r * np.cos(aa)
    y = centre[1] + lean[1] * hh + r * np.sin(aa)
    return np.column_stack([x.ravel(), y.ravel(), hh.ravel()])


def _blob(centre: tuple[float, float, float], radii: tuple[float, float, float]) -> FloatArray:
    """A dense ellipsoid surface (bush, crown, foliage)."""
    u, v = np.meshgrid(np.radians(np.arange(0, 360, 2.0)), np.radians(np.arange(2, 178, 2.0)))
    unit = np.column_stack([(np.sin(v) * np.cos(u)).ravel(), (np.sin(v) * np.sin(u)).ravel(),
                            np.cos(v).ravel()])  # fmt: skip
    return np.asarray(centre) + unit * np.asarray(radii)


def _ground(half_m: float = 4.0, step_m: float = 0.05) -> FloatArray:
    g = np.arange(-half_m, half_m + 1e-9, step_m)
    xx, yy = np.meshgrid(g, g)
    return np.column_stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)])


# ---------------------------------------------------------------- fit_trunk and trunk_mask


def test_fit_trunk_recovers_a_leaning_tapered_trunk() -> None:
    pts = _trunk((1.0, 2.0), 0.15, lean=(0.05, -0.02), taper=-0.01)
    model = fit_trunk(pts, pts[:, 2])
    assert model is not None
    np.testing.assert_allclose(model.centre_at(1.3), [1.0 + 0.065, 2.0 - 0.026], atol=0.003)
    assert float(model.radius_at(1.3)) == pytest.approx(0.15 - 0.013, abs=0.002)
    np.testing.assert_allclose(model.lean, [0.05, -0.02], atol=0.005)
    assert model.h_lo == pytest.approx(0.4, abs=0.2) and model.h_hi == pytest.approx(4.0, abs=0.2)
    assert model.rms_m < 0.004  # the lean moves the centre by 1 cm across a 0.2 m slice
    assert model.arc_deg == pytest.approx(200.0, abs=10.0)
    # Heights outside the support hold the axis and radius of its ends.
    np.testing.assert_allclose(model.centre_at(10.0), model.centre_at(model.h_hi))


@pytest.mark.parametrize(
    ("name", "points"),
    [
        ("bush: too low", _blob((0.0, 0.0, 0.5), (0.6, 0.6, 0.5))),
        ("crown: no trunk below it", _blob((0.0, 0.0, 4.0), (1.5, 1.5, 1.5))),
        ("log: too low", _trunk((0.0, 0.0), 0.15, h=(0.0, 0.3))),
        # Slices are 0.2 m from a multiple of 0.2 m: the top one here is [1.2, 1.4) < 1.6 m.
        ("stump: below 1.6 m", _trunk((0.0, 0.0), 0.15, h=(0.55, 1.35))),
        ("wall: no circle", np.column_stack([np.tile(np.linspace(0, 1, 40), 300),
                                              np.zeros(12000),
                                              np.repeat(np.linspace(0.5, 3.5, 300), 40)])),
    ],
)  # fmt: skip
def test_clutter_has_no_trunk(name: str, points: FloatArray) -> None:
    assert fit_trunk(points, points[:, 2]) is None, name


def test_a_trunk_hidden_below_counts_when_it_starts_low_enough() -> None:
    # Low foliage hides the trunk up to 2.3 m: its slices start at 2.2 m (multiples of 0.2 m).
    hidden = _trunk((0.0, 0.0), 0.05, h=(2.3, 4.0))
    model = fit_trunk(hidden, hidden[:, 2])
    assert model is not None and model.h_lo == pytest.approx(2.2)
    assert fit_trunk(hidden, hidden[:, 2], TrunkConfig(max_base_height_m=2.1)) is None


def test_trunk_mask_keeps_the_fitted_cylinder_plus_the_margin() -> None:
    trunk = _trunk((0.0, 0.0), 0.1)
    model = fit_trunk(trunk, trunk[:, 2])
    assert model is not None
    r = float(model.radius_at(1.3))
    c = model.centre_at(1.3)
    probe = np.array([[c[0] + r - 1e-6, c[1], 1.3], [c[0] + r + 0.01, c[1], 1.3],
                      [c[0], c[1] + r + 0.019, 1.3], [c[0], c[1] + r + 0.021, 1.3]])  # fmt: skip
    assert trunk_mask(probe, probe[:, 2], model, 0.0).tolist() == [True, False, False, False]
    assert trunk_mask(probe, probe[:, 2], model, 0.02).tolist() == [True, True, True, False]


def test_trunk_bad_arguments() -> None:
    with pytest.raises(ValueError, match="slice_m"):
        TrunkConfig(slice_m=0.0)
    with pytest.raises(ValueError, match="max_lean_deg"):
        TrunkConfig(max_lean_deg=60.0)
    with pytest.raises(ValueError, match="min_slices"):
        TrunkConfig(min_slices=1)
    with pytest.raises(ValueError, match="margin_m"):
        TrunkConfig(margin_m=-0.01)
    with pytest.raises(ValueError, match="min_slice_points"):
        TrunkConfig(min_slice_points=20, max_slice_points=10)
    with pytest.raises(ValueError, match="heights"):
        fit_trunk(np.zeros((10, 3)), np.zeros(9))


# ---------------------------------------------------------------- cluster_map with trunks


def _scene() -> tuple[FloatArray, FloatArray]:
    """Flat ground, two trunks 2 m apart, a bush of 2,000+ points and a ghost ring behind one
    trunk (the surface a TSDF leaves behind a thin trunk: its axis 0.22 m off the trunk's,
    radius 0.12 m -- trunk-shaped, but overlapping the real trunk)."""
    a = _trunk((-1.0, 0.0), 0.12)
    b = _trunk((1.0, 0.5), 0.09, facing_deg=200.0)
    off = 0.22 * np.array([math.cos(math.radians(20)), math.sin(math.radians(20))])
    ghost = _trunk((1.0 + off[0], 0.5 + off[1]), 0.12, facing_deg=20.0, arc_deg=300.0,
                   h=(1.0, 3.5))  # fmt: skip
    bush = _blob((0.0, -2.5, 0.6), (0.5, 0.5, 0.35))
    points = np.concatenate([_ground(), a, b, ghost, bush])
    return points, np.array([[-1.0, 0.0], [1.0, 0.5]])


def test_cluster_map_proposes_trunks_and_keeps_clutter_as_candidates() -> None:
    points, stems = _scene()
    cfg = ClusterConfig(eps_m=0.1, min_samples=5, min_cluster_points=1000)
    result = cluster_map(points, cfg)
    proposed = result.proposed
    assert len(proposed) == 2  # the ghost arc is no second tree
    xy = np.array([c.geometry.trunk_xy for c in proposed])
    order = np.argsort(xy[:, 0])
    np.testing.assert_allclose(xy[order], stems, atol=0.01)
    dbh = [proposed[i].geometry.dbh_m for i in order]
    assert dbh == pytest.approx([0.24, 0.18], abs=0.006)
    # A trunk's points are the trunk's: nothing beyond its fitted radius (margin 0).
    for c in proposed:
        own = points[result.labels == c.label]
        d = np.hypot(own[:, 0] - c.geometry.trunk_xy[0], own[:, 1] - c.geometry.trunk_xy[1])
        assert d.max() <= c.geometry.dbh_m / 2 + 0.005
    assert all(c.point_count > 0.97 * 4498 for c in proposed)  # nearly all of the trunk's points
    # The bush and the ghost (a DBSCAN cluster of its own here) are candidates.
    candidates = sorted((c for c in result.clusters if c.is_candidate), key=lambda c: c.label)
    centres = sorted((round(c.geometry.box.x, 1), round(c.geometry.box.y, 1)) for c in candidates)
    assert centres == [(0.0, -2.5), (1.2, 0.6)]
    # The paper's rule: every cluster of min_cluster_points is proposed, with all its points.
    plain = cluster_map(points, replace(cfg, trunks=False))
    assert len(plain.proposed) == 4 and not any(c.is_candidate for c in plain.clusters)


def test_a_ghost_joined_to_its_trunk_is_no_second_tree() -> None:
    # The same ghost, joined to the trunk by a bridge of points: one cluster; after the trunk,
    # the rest still holds a trunk-shaped ring, which overlaps the first and is dropped.
    points, _ = _scene()
    bridge = _trunk((1.0, 0.5), 0.16, facing_deg=20.0, arc_deg=360.0, h=(1.0, 3.5))
    cfg = ClusterConfig(eps_m=0.1, min_samples=5, min_cluster_points=1000)
    result = cluster_map(np.concatenate([points, bridge]), cfg)
    assert len(result.proposed) == 2
    assert sum(c.is_candidate for c in result.clusters) == 1  # the bush


def test_cluster_config_bad_arguments() -> None:
    with pytest.raises(ValueError, match="max_trunks_per_cluster"):
        ClusterConfig(max_trunks_per_cluster=0)
    with pytest.raises(ValueError, match="trunk_clearance_m"):
        ClusterConfig(trunk_clearance_m=-0.1)
    with pytest.raises(ValueError, match="stack_margin_m"):
        ClusterConfig(stack_margin_m=-0.1)
