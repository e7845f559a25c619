"""Per-cluster tree measures: box, base, height, trunk position and DBH."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.cluster.geometry import measure_cluster, measure_clusters

TRUNK_XY = np.array([4.0, -2.0])


def _slope(xy: np.ndarray) -> np.ndarray:
    """Ground z = 0.5 + 0.2 x - 0.1 y (about 13 degrees)."""
    xy = np.asarray(xy, dtype=np.float64)
    return 0.5 + 0.2 * xy[:, 0] - 0.1 * xy[:, 1]


def _tree(
    rng: np.random.Generator,
    *,
    xy: np.ndarray = TRUNK_XY,
    dbh_m: float = 0.3,
    height_m: float = 8.0,
    arc_deg: float = 120.0,
    n: int = 8000,
    noise_m: float = 0.01,
    foliage: bool = True,
) -> np.ndarray:
    """A tapered trunk on the sloped ground, seen from -x over ``arc_deg``, with foliage blobs.

    The radius shrinks 1 cm per metre of height and is ``dbh_m / 2`` at 1.3 m above the ground at
    the trunk's centre. Points start 0.15 m above the ground (a ground-removed map).
    """
    base = float(_slope(xy[None])[0])
    half = np.radians(arc_deg) / 2
    angle = np.pi + rng.uniform(-half, half, n)  # the side facing a camera at -x
    h = rng.uniform(0.0, height_m, n)
    radius = dbh_m / 2 + 0.01 * (1.3 - h)
    pts = np.column_stack(
        [xy[0] + radius * np.cos(angle), xy[1] + radius * np.sin(angle), base + h]
    )
    pts = pts[pts[:, 2] >= _slope(pts[:, :2]) + 0.15]
    parts = [pts + rng.normal(0.0, noise_m, pts.shape)]
    if foliage:
        for centre, count in (
            ((-0.35, 0.1, 1.35), 25),
            ((0.1, -0.5, 3.0), 300),
            ((0, 0, 7.0), 600),
        ):
            blob = [*xy.tolist(), base]
            parts.append(np.array(blob) + np.array(centre) + rng.normal(0.0, 0.12, (count, 3)))
    return np.vstack(parts)


def test_one_sided_tapered_trunk_on_a_slope() -> None:
    rng = np.random.default_rng(0)
    pts = _tree(rng)
    geo = measure_cluster(pts, ground_height=_slope)
    base = float(_slope(TRUNK_XY[None])[0])
    assert geo.point_count == len(pts)
    assert geo.dbh_m is not None
    assert geo.dbh_fit_rms_m is not None
    assert geo.arc_deg is not None
    assert geo.trunk_xy is not None
    assert geo.dbh_m == pytest.approx(0.3, rel=0.1)
    assert np.linalg.norm(geo.trunk_xy - TRUNK_XY) < 0.03
    assert geo.base_z_m == pytest.approx(base, abs=0.05)
    top = pts[:, 2].max()
    assert geo.height_m == pytest.approx(top - base, rel=0.05)
    assert 90.0 < geo.arc_deg < 140.0
    assert geo.dbh_fit_rms_m < 0.02
    np.testing.assert_allclose(geo.box.center, (pts.min(0) + pts.max(0)) / 2)
    np.testing.assert_allclose(geo.box.size, pts.max(0) - pts.min(0))
    assert geo.box.yaw == 0.0


def test_without_ground_model_the_base_is_the_lowest_point() -> None:
    rng = np.random.default_rng(1)
    pts = _tree(rng, foliage=False)
    geo = measure_cluster(pts)
    assert geo.base_z_m == pytest.approx(pts[:, 2].min())
    assert geo.height_m == pytest.approx(np.ptp(pts[:, 2]))
    assert geo.dbh_m is not None  # the slice sits a little high but still on the trunk


def test_too_thin_slice_gives_no_dbh_but_a_box() -> None:
    rng = np.random.default_rng(2)
    trunk = _tree(rng, foliage=False, n=3000)
    above = trunk[:, 2] - float(_slope(TRUNK_XY[None])[0])
    sparse = trunk[(np.abs(above - 1.3) > 0.1) | (rng.random(len(trunk)) < 0.02)]
    geo = measure_cluster(sparse, ground_height=_slope)
    assert geo.dbh_m is None
    assert geo.dbh_fit_rms_m is None
    assert geo.arc_deg is None
    assert geo.box.dz > 7.0
    low = sparse[sparse[:, 2] <= sparse[:, 2].min() + 1.0, :2]
    assert geo.trunk_xy is not None
    np.testing.assert_allclose(geo.trunk_xy, np.median(low, axis=0))


def test_a_bad_fit_never_raises() -> None:
    # A flat wall of points at breast height: collinear slice, no circle; a 3 m "trunk": too big.
    y = np.linspace(-1.0, 1.0, 200)
    wall = np.column_stack([np.zeros(200), y, np.full(200, 1.3)])
    geo = measure_cluster(np.vstack([wall, [[0.0, 0.0, 0.0]]]))
    assert geo.dbh_m is None
    assert geo.trunk_xy is not None
    rng = np.random.default_rng(3)
    big = _tree(rng, xy=np.zeros(2), dbh_m=3.0, foliage=False, n=4000)
    assert measure_cluster(big, ground_height=_slope).dbh_m is None


def test_measure_clusters_skips_noise_and_counts_points() -> None:
    rng = np.random.default_rng(4)
    trees = [
        _tree(rng, xy=np.array([x, y]), n=n, foliage=False)
        for x, y, n in ((0.0, 0.0, 2000), (5.0, 1.0, 3000), (-3.0, 4.0, 1500))
    ]
    noise = rng.uniform(-5.0, 5.0, (400, 3))
    points = np.vstack([*trees, noise])
    labels = np.concatenate(
        [np.full(len(t), label) for t, label in zip(trees, (7, 0, 3), strict=True)]
    )
    labels = np.concatenate([labels, np.full(len(noise), -1)])
    shuffle = rng.permutation(len(points))
    result = measure_clusters(points[shuffle], labels[shuffle], ground_height=_slope)
    assert list(result) == [0, 3, 7]
    for tree, label in zip(trees, (7, 0, 3), strict=True):
        geo = result[label]
        assert geo.point_count == len(tree)
        single = measure_cluster(tree, ground_height=_slope)
        np.testing.assert_allclose(geo.box.as_array(), single.box.as_array())
        assert geo.dbh_m == pytest.approx(0.3, rel=0.1)
    assert measure_clusters(noise, np.full(len(noise), -1)) == {}


def test_validation() -> None:
    with pytest.raises(ValueError, match="empty"):
        measure_cluster(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="shape"):
        measure_cluster(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="finite"):
        measure_cluster(np.array([[0.0, 0.0, np.inf]]))
    with pytest.raises(ValueError, match="breast_height_m"):
        measure_cluster(np.zeros((5, 3)), breast_height_m=0.0)
    with pytest.raises(ValueError, match="labels must have shape"):
        measure_clusters(np.zeros((5, 3)), np.zeros(4, dtype=int))
    with pytest.raises(ValueError, match="integers"):
        measure_clusters(np.zeros((5, 3)), np.zeros(5))
    with pytest.raises(ValueError, match="ground_height"):
        measure_cluster(np.zeros((5, 3)), ground_height=lambda xy: np.full(len(xy), np.nan))
